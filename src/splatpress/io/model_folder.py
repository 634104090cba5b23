"""Locating and loading a trained model: an INRIA model folder or a bare ``.ply``."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from splatpress.cameras import Camera
from splatpress.errors import InputError
from splatpress.io.ply import read_ply_contents
from splatpress.scene import GaussianScene

_ITERATION = re.compile(r"^iteration_(\d+)$")
# The trainer's option in cfg_args, a Python Namespace repr: ``..., white_background=True, ...``.
_WHITE_BACKGROUND = re.compile(r"\bwhite_background\s*=\s*(True|False)\b")


@dataclass
class Model:
    """A loaded scene, the ply it came from, and the cameras of ``cameras.json`` when the folder has one.

    ``notes`` are one-line remarks on what the reader left out (dropped splats, ignored properties), for the user.
    ``white_background`` is what the folder's ``cfg_args`` records (None: no cfg_args, or it does not say).
    """

    scene: GaussianScene
    ply_path: Path
    cameras: list[Camera] | None
    iteration: int | None
    notes: list[str] = field(default_factory=list)
    white_background: bool | None = None
    #: The cfg_args file that gave ``white_background``, to name it in messages.
    cfg_args: Path | None = None


def find_ply(model: str | os.PathLike[str]) -> tuple[Path, int | None]:
    """The ply of ``model``: the file itself, or ``point_cloud/iteration_N/point_cloud.ply`` with the highest N."""
    path = Path(model)
    if path.is_file():
        return path, None
    if not path.is_dir():
        raise InputError(f"{path}: no such model folder or .ply file")
    root = path / "point_cloud"
    found: list[tuple[int, Path]] = []
    if root.is_dir():
        for child in root.iterdir():
            match = _ITERATION.match(child.name)
            if match and (child / "point_cloud.ply").is_file():
                found.append((int(match.group(1)), child / "point_cloud.ply"))
    if found:
        iteration, ply = max(found)
        return ply, iteration
    if (path / "point_cloud.ply").is_file():
        return path / "point_cloud.ply", None
    raise InputError(f"{path}: no point_cloud/iteration_*/point_cloud.ply or point_cloud.ply in the model folder")


def load_model(model: str | os.PathLike[str] | Model, drop_invalid: bool = False) -> Model:
    """Load a model folder (scene of the highest iteration plus ``cameras.json`` if present) or a bare ply.

    A :class:`Model` already loaded is returned as it is. ``drop_invalid``: see
    :func:`splatpress.io.ply.read_ply_contents`.
    """
    from splatpress.io.cameras_json import read_cameras_json

    if isinstance(model, Model):
        return model
    ply, iteration = find_ply(model)
    contents = read_ply_contents(ply, drop_invalid=drop_invalid)
    cameras = None
    folder = Path(model) if Path(model).is_dir() else None
    if folder is not None and (folder / "cameras.json").is_file():
        cameras = read_cameras_json(folder / "cameras.json")
    white, cfg = None, None
    if folder is not None and (folder / "cfg_args").is_file():
        cfg = folder / "cfg_args"
        white = read_white_background(cfg)
    return Model(contents.scene, ply, cameras, iteration, contents.notes(ply), white, cfg)


def read_white_background(cfg_args: Path) -> bool | None:
    """The ``white_background`` option a 3DGS ``cfg_args`` records (None when it does not name it)."""
    try:
        text = cfg_args.read_text(errors="replace")
    except OSError as exc:
        raise InputError(f"{cfg_args}: cannot read ({exc.strerror or exc})") from None
    match = _WHITE_BACKGROUND.search(text)
    return None if match is None else match.group(1) == "True"


DEFAULT_ITERATION = 30000


def write_model(scene: GaussianScene, output: str | os.PathLike[str], cameras: list[Camera] | None = None,
                iteration: int | None = None, cfg_args: str | None = None, white_background: bool = False) -> Path:
    """Write ``scene`` as a ``.ply`` (``output`` ending in ``.ply``) or as an INRIA model folder
    (``point_cloud/iteration_N/point_cloud.ply``, ``cfg_args`` and, given cameras, ``cameras.json``).

    ``cfg_args`` is the text of the folder's ``cfg_args`` (the trainer's ``Namespace(...)`` of its options); by
    default the two options a viewer reads, the SH degree and the background (``white_background``). A folder is
    written whole or not at all (:func:`splatpress.io.atomic.atomic_folder`). Returns the ply's path."""
    from splatpress.io.atomic import atomic_folder, atomic_write
    from splatpress.io.cameras_json import write_cameras_json
    from splatpress.io.ply import write_ply

    out = Path(output)
    if out.suffix.lower() == ".ply":
        write_ply(scene, out)
        return out
    relative = Path("point_cloud") / f"iteration_{DEFAULT_ITERATION if iteration is None else iteration}"
    with atomic_folder(out) as stage:
        write_ply(scene, stage / relative / "point_cloud.ply")
        if cameras:
            write_cameras_json(cameras, stage / "cameras.json")
        with atomic_write(stage / "cfg_args") as handle:
            text = (f"Namespace(sh_degree={scene.sh_degree}, white_background={bool(white_background)})"
                    if cfg_args is None else cfg_args)
            handle.write(text.encode())
    return out / relative / "point_cloud.ply"
