"""The INRIA ``point_cloud.ply`` format: read and write a :class:`~splatpress.scene.GaussianScene`.

Vertex properties in the reference trainer's order: ``x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2
rot_0..3``. ``f_rest`` is channel-major: the R channel's M−1 AC coefficients first, then G, then B.
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from splatpress.errors import InputError
from splatpress.io.atomic import atomic_write_bytes
from splatpress.scene import GaussianScene

_REQUIRED = (
    ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    + [f"scale_{i}" for i in range(3)]
    + [f"rot_{i}" for i in range(4)]
)


def ply_property_names(sh_degree: int) -> list[str]:
    """Vertex property names in the order the reference trainer writes them."""
    m = (sh_degree + 1) ** 2
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (m - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    return names


# Vertex properties of the INRIA layout that carry nothing a scene needs (the reference writes zero normals).
_KNOWN_UNUSED = ("nx", "ny", "nz")


@dataclass
class PlyContents:
    """What :func:`read_ply_contents` found: the scene and what it left out.

    ``scene`` holds the valid splats (all of them unless invalid ones were dropped); ``total`` is the number of
    splats in the file, ``non_finite`` and ``zero_rotation`` count the invalid ones (a splat with both counts as
    non-finite), ``dropped`` says whether they were left out of ``scene``.
    """

    scene: GaussianScene
    total: int
    non_finite: int = 0
    zero_rotation: int = 0
    dropped: bool = False
    ignored_properties: tuple[str, ...] = ()
    ignored_elements: tuple[str, ...] = ()

    @property
    def invalid(self) -> int:
        return self.non_finite + self.zero_rotation

    def invalid_text(self) -> str:
        """'3 with NaN or Inf values, 1 with a zero-length rotation' (the non-zero parts)."""
        parts = [f"{self.non_finite:,} with NaN or Inf values" if self.non_finite else "",
                 f"{self.zero_rotation:,} with a zero-length rotation" if self.zero_rotation else ""]
        return ", ".join(p for p in parts if p)

    def notes(self, path: str | os.PathLike[str]) -> list[str]:
        """One line per thing left out, naming ``path``."""
        notes = []
        if self.dropped and self.invalid:
            notes.append(f"{path}: dropped {self.invalid:,} of {self.total:,} splats ({self.invalid_text()}; "
                         "--drop-invalid)")
        if self.ignored_properties:
            notes.append(f"{path}: ignored vertex properties splatpress does not use: "
                         f"{', '.join(self.ignored_properties)} (outputs do not carry them)")
        if self.ignored_elements:
            notes.append(f"{path}: ignored PLY elements other than 'vertex': {', '.join(self.ignored_elements)}")
        return notes


def read_ply(path: str | os.PathLike[str], drop_invalid: bool = False) -> GaussianScene:
    """Read an INRIA 3DGS ``point_cloud.ply`` (SH degree 0–3): :func:`read_ply_contents`'s scene."""
    return read_ply_contents(path, drop_invalid).scene


def read_ply_contents(path: str | os.PathLike[str], drop_invalid: bool = False) -> PlyContents:
    """Read an INRIA 3DGS ``point_cloud.ply`` (SH degree 0–3) and say what was left out.

    Properties other trainers add (Mip-Splatting's ``filter_3D``, colours, features) are read past and listed in
    :attr:`PlyContents.ignored_properties`: refusing them would refuse scenes whose Gaussians are complete, and the
    list tells the user that outputs lose them. A splat with a NaN or infinite parameter or a zero-length rotation
    quaternion cannot be rendered; without ``drop_invalid`` the file is refused naming the first one and the count,
    with it those splats are left out and counted.

    Raises :class:`InputError` with a one-line message naming the file for every malformed input.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        ply = PlyData.read(str(path))
    except Exception as exc:  # plyfile raises many types on malformed headers and short data
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: not a readable PLY file ({msg})") from None
    try:
        vertex = ply["vertex"]
    except KeyError:
        raise InputError(f"{path}: PLY has no 'vertex' element") from None
    data = vertex.data
    names = list(data.dtype.names or ())
    missing = [p for p in _REQUIRED if p not in names]
    if missing:
        raise InputError(f"{path}: missing vertex properties {', '.join(missing)} (not a 3DGS point_cloud.ply?)")
    rest = [n for n in names if n.startswith("f_rest_")]
    numbers = sorted(int(n[7:]) for n in rest if n[7:].isdigit())
    if len(numbers) != len(rest):
        odd = [n for n in rest if not n[7:].isdigit()]
        raise InputError(f"{path}: f_rest properties not named f_rest_<number>: {', '.join(odd)}")
    if numbers != list(range(len(rest))):
        gaps = [f"f_rest_{i}" for i in range(numbers[-1] + 1) if i not in set(numbers)]
        raise InputError(f"{path}: f_rest_* properties are not numbered 0..{len(rest) - 1}: missing "
                         f"{', '.join(gaps[:8])}{' …' if len(gaps) > 8 else ''}")
    rest = [f"f_rest_{i}" for i in numbers]
    m = len(rest) // 3 + 1
    degree = int(round(math.sqrt(m))) - 1
    if len(rest) % 3 or (degree + 1) ** 2 != m or degree > 3:
        raise InputError(f"{path}: {len(rest)} f_rest properties do not match SH degree 0-3 (0, 9, 24 or 45)")
    used = _REQUIRED + rest
    for name in used:
        kind = data.dtype[name]
        if kind.kind != "f" or kind.subdtype is not None:
            raise InputError(f"{path}: property '{name}' has type {kind}, expected float")
    n = len(data)
    if n == 0:
        raise InputError(f"{path}: scene has zero splats")

    def col(name: str) -> np.ndarray:
        return np.asarray(data[name], dtype=np.float32)

    means = np.stack([col("x"), col("y"), col("z")], axis=1)
    log_scales = np.stack([col(f"scale_{i}") for i in range(3)], axis=1)
    quats = np.stack([col(f"rot_{i}") for i in range(4)], axis=1)
    opacity = col("opacity")
    sh = np.empty((n, m, 3), dtype=np.float32)
    for c in range(3):
        sh[:, 0, c] = col(f"f_dc_{c}")
        for k in range(m - 1):
            sh[:, 1 + k, c] = col(f"f_rest_{c * (m - 1) + k}")
    non_finite = np.zeros(n, dtype=bool)
    first = None
    for name, arr in (("position", means), ("scale", log_scales), ("rotation", quats), ("opacity", opacity),
                      ("SH coefficient", sh)):
        bad = ~np.isfinite(arr.reshape(n, -1)).all(axis=1)
        if first is None and bad.any():
            first = f"non-finite {name} value (NaN or Inf) at splat {int(np.argmax(bad))}"
        non_finite |= bad
    zero_rotation = np.all(quats == 0.0, axis=1) & ~non_finite
    if first is None and zero_rotation.any():
        first = f"zero-length rotation quaternion at splat {int(np.argmax(zero_rotation))}"
    contents = PlyContents(GaussianScene(means, log_scales, quats, opacity, sh), n, int(non_finite.sum()),
                           int(zero_rotation.sum()), drop_invalid,
                           tuple(p for p in names if p not in used and p not in _KNOWN_UNUSED),
                           tuple(e.name for e in ply.elements if e.name != "vertex"))
    if contents.invalid:
        if not drop_invalid:
            raise InputError(f"{path}: {first}; {contents.invalid:,} of {n:,} splats are invalid "
                             f"({contents.invalid_text()}): pass --drop-invalid to leave them out")
        if contents.invalid == n:
            raise InputError(f"{path}: all {n:,} splats are invalid ({contents.invalid_text()})")
        contents.scene = contents.scene.subset(~(non_finite | zero_rotation))
    return contents


def scene_to_ply_array(scene: GaussianScene) -> np.ndarray:
    """The scene as the structured vertex array the reference trainer writes (normals zero)."""
    names = ply_property_names(scene.sh_degree)
    arr = np.zeros(scene.num_splats, dtype=[(name, "<f4") for name in names])
    m = scene.sh.shape[1]
    for i, axis in enumerate("xyz"):
        arr[axis] = scene.means[:, i]
    for c in range(3):
        arr[f"f_dc_{c}"] = scene.sh[:, 0, c]
        for k in range(m - 1):
            arr[f"f_rest_{c * (m - 1) + k}"] = scene.sh[:, 1 + k, c]
    arr["opacity"] = scene.opacity_logits
    for i in range(3):
        arr[f"scale_{i}"] = scene.log_scales[:, i]
    for i in range(4):
        arr[f"rot_{i}"] = scene.quats[:, i]
    return arr


def ply_bytes(scene: GaussianScene) -> bytes:
    """``scene`` as a binary little-endian INRIA ``point_cloud.ply``."""
    buffer = io.BytesIO()
    PlyData([PlyElement.describe(scene_to_ply_array(scene), "vertex")], text=False, byte_order="<").write(buffer)
    return buffer.getvalue()


def write_ply(scene: GaussianScene, path: str | os.PathLike[str]) -> None:
    """Write ``scene`` as a binary little-endian INRIA ``point_cloud.ply``, atomically."""
    atomic_write_bytes(path, ply_bytes(scene))
