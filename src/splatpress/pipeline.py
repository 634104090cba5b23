"""Whole-model operations that the command line runs: load, build the references, transform, write."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from splatpress.cameras import Camera
from splatpress.cull import CullReport, cull
from splatpress.errors import InputError
from splatpress.model import Model, load_model, write_model
from splatpress.reference import cameras_around, self_reference


@dataclass
class References:
    """(camera, reference image) pairs and where they came from."""

    views: list[tuple[Camera, np.ndarray]]
    kind: str  # "source photos", "self: cameras.json" or "self: cameras around the scene"


def build_references(model: Model, source: str | os.PathLike[str] | None, resolution: int = -1,
                     progress: bool = True) -> References:
    """The training photos of ``source`` (its train split), or the model's own renders (self-referenced)."""
    if source is not None:
        from splatpress.dataset import load_dataset

        ds = load_dataset(source, resolution=resolution, eval_split=True, load_images=True)
        if not ds.train:
            raise InputError(f"{source}: no training views")
        return References([(v.camera, v.image) for v in ds.train], "source photos")
    if model.cameras:
        from splatpress.dataset import target_size

        cams = [c.resized(*target_size(c.width, c.height, resolution)) for c in model.cameras]
        return References(self_reference(model.scene, cams, progress), "self: cameras.json")
    return References(self_reference(model.scene, cameras_around(model.scene), progress),
                      "self: cameras around the scene")


def cull_model(model_path: str | os.PathLike[str], output: str | os.PathLike[str],
               source: str | os.PathLike[str] | None = None, resolution: int = -1, iterations: int = 32,
               dmse_max: float = 5e-10, design: int = 1, exact: bool = True,
               progress: bool = True) -> tuple[CullReport, Path, str]:
    """Cull a model and write the result (a ``.ply`` or a model folder). Returns the report, the ply written and
    the kind of references used."""
    model = load_model(model_path)
    refs = build_references(model, source, resolution, progress)
    culled, report = cull(model.scene, refs.views, iterations=iterations, dmse_max=dmse_max, design=design,
                          exact=exact, progress=progress)
    ply = write_model(culled, output, cameras=model.cameras, iteration=model.iteration)
    return report, ply, refs.kind
