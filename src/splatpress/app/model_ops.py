"""Whole-model operations that the command line runs: load, build the references, transform, write."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from splatpress.app.references import cameras_around, self_reference
from splatpress.cameras import Camera
from splatpress.codec import Encoded
from splatpress.defaults import DMSE_MAX
from splatpress.encoder import EncodeReport, EncoderSettings, compress_scene
from splatpress.errors import InputError
from splatpress.io.atomic import atomic_write_bytes
from splatpress.io.model_folder import Model, load_model, write_model
from splatpress.stages.colour_fit import ColourFit, compensate_culled
from splatpress.stages.cull import CullReport, cull
from splatpress.stages.scale_fit import Compensation


@dataclass
class References:
    """(camera, reference image) pairs and where they came from; with a source, also its held-out test views."""

    views: list[tuple[Camera, np.ndarray]]
    kind: str  # "source photos", "self: cameras.json" or "self: cameras around the scene"
    test: list[tuple[Camera, np.ndarray]] = field(default_factory=list)


def build_references(model: Model, source: str | os.PathLike[str] | None, resolution: int = -1,
                     progress: bool = True) -> References:
    """The training photos of ``source`` (its train split), or the model's own renders (self-referenced)."""
    if source is not None:
        from splatpress.io.dataset import load_dataset

        ds = load_dataset(source, resolution=resolution, eval_split=True, load_images=True)
        if not ds.train:
            raise InputError(f"{source}: no training views")
        return References([(v.camera, v.image) for v in ds.train], "source photos",
                          [(v.camera, v.image) for v in ds.test])
    if model.cameras:
        from splatpress.io.dataset import target_size

        cams = [c.resized(*target_size(c.width, c.height, resolution)) for c in model.cameras]
        return References(self_reference(model.scene, cams, progress), "self: cameras.json")
    return References(self_reference(model.scene, cameras_around(model.scene), progress),
                      "self: cameras around the scene")


@dataclass
class CullResult:
    """What :func:`cull_model` did: the culling log, the two compensations (None without), the ply written and
    the kind of references used."""

    report: CullReport
    scale: Compensation | None
    colour: ColourFit | None
    ply: Path
    references: str

    @property
    def final_psnr(self) -> float:
        """The objective's PSNR against the references after culling and both compensations."""
        gain = (self.scale.gain_db if self.scale else 0.0) + (self.colour.gain_db if self.colour else 0.0)
        return self.report.final_psnr + gain


def cull_model(model_path: str | os.PathLike[str], output: str | os.PathLike[str],
               source: str | os.PathLike[str] | None = None, resolution: int = -1, iterations: int = 32,
               dmse_max: float = DMSE_MAX, design: int = 1, exact: bool = True, verify: bool = True,
               objective: str = "views", compensate: bool = True, progress: bool = True) -> CullResult:
    """Cull a model, then (with ``compensate``) fit the scale and colour compensations
    (:func:`splatpress.stages.colour_fit.compensate_culled`) on the same references, and write the result (a ``.ply`` or
    a model folder)."""
    model = load_model(model_path)
    refs = build_references(model, source, resolution, progress)
    culled, report = cull(model.scene, refs.views, iterations=iterations, dmse_max=dmse_max, design=design,
                          exact=exact, verify=verify, objective=objective, progress=progress)
    scale = colour = None
    if compensate and iterations > 0:
        culled, scale, colour = compensate_culled(culled, refs.views, objective, progress=progress)
    ply = write_model(culled, output, cameras=model.cameras, iteration=model.iteration)
    return CullResult(report, scale, colour, ply, refs.kind)


def compress_full(model_path: str | os.PathLike[str], output: str | os.PathLike[str],
                  source: str | os.PathLike[str] | None = None, resolution: int = -1,
                  settings: EncoderSettings | None = None, progress: bool = True,
                  carry_cameras: bool = True) -> tuple[Encoded, EncodeReport]:
    """The whole encoder (thesis 8.4) on a model, written atomically to ``output``.

    References: the source's training photos, else the model's own renders (self-referenced). The report's PSNRs
    are on the source's held-out test views when it has them, else on the references. With ``carry_cameras`` the
    file carries the model's ``cameras.json``, else the source's cameras (training and test, as 3DGS writes
    them); a self-referenced scene without cameras carries none (its cameras are made up)."""
    model = load_model(model_path)
    settings = settings or EncoderSettings()
    refs = build_references(model, source, resolution, progress)
    if refs.test:
        evaluation, evaluation_kind = refs.test, f"{len(refs.test)} held-out test views"
    else:
        evaluation, evaluation_kind = refs.views, f"the {len(refs.views)} references ({refs.kind})"
    position_cameras = model.cameras or [cam for cam, _ in refs.views if refs.kind == "source photos"] or None
    carried = None
    if carry_cameras:
        carried = model.cameras or ([cam for cam, _ in [*refs.views, *refs.test]]
                                    if refs.kind == "source photos" else None)
    encoded, report = compress_scene(model.scene, refs.views, evaluation, position_cameras, settings,
                                     iteration=model.iteration, references_kind=refs.kind,
                                     evaluation_kind=evaluation_kind, progress=progress, carry_cameras=carried)
    atomic_write_bytes(output, encoded.data)
    report.settings["input_ply_bytes"] = model.ply_path.stat().st_size
    return encoded, report
