"""Whole-model SH operations the command line runs: energy compaction and SH degree change (thesis chapter 7).

Both need only cameras and each splat's contribution to them, never the images; the cameras follow
:func:`splatpress.app.references.choose_views` (a source's training cameras, the test split held out; else the
model's ``cameras.json``; else cameras around the scene: the same cameras the self-referenced culling uses).
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from splatpress.app.references import choose_background, choose_views
from splatpress.background import is_white
from splatpress.codec.params import CodecParams
from splatpress.errors import InputError
from splatpress.io.dataset import AUTO_RESOLUTION
from splatpress.io.model_folder import Model, load_model, write_model
from splatpress.stages.observations import REFERENCE_PIXELS, observe_blocks
from splatpress.stages.sh_fit import (
    DEFAULT_ALPHA,
    DEFAULT_LAMBDA,
    DEGREE_LAMBDA,
    ac_zero_fraction,
    change_degree,
    check_parameters,
    compact,
    mean_ac_norm,
    pad_degree,
    truncate_degree,
)

#: The column rule of the degree change's fit: 1 turns it off (the fit keeps every lower-degree basis).
DEGREE_ALPHA = 1.0


@dataclass
class ShReport:
    """What an SH operation did: splats, cameras, parameters, sparsity and AC energy before and after, timings."""

    operation: str
    splats: int
    degree_before: int
    degree_after: int
    cameras: int
    references: str
    lam: float | None = None
    alpha: float | None = None
    ac_pf: float = field(default_factory=lambda: CodecParams().ac_pf)
    reference_pixels: float = REFERENCE_PIXELS
    seen_splats: int | None = None
    zero_before: dict[str, float] = field(default_factory=dict)
    zero_after: dict[str, float] = field(default_factory=dict)
    ac_norm_before: float = 0.0
    ac_norm_after: float = 0.0
    contribution_seconds: float = 0.0
    solver_seconds: float = 0.0

    def to_json(self) -> dict:
        return asdict(self)


def compact_model(model_path: str | os.PathLike[str] | Model, output: str | os.PathLike[str],
                  source: str | os.PathLike[str] | None = None, resolution: int = AUTO_RESOLUTION,
                  lam: float = DEFAULT_LAMBDA, alpha: float = DEFAULT_ALPHA,
                  progress: bool = True, white: bool | None = None) -> tuple[ShReport, Path]:
    """SH energy compaction of a model (thesis 7.4), written as a ``.ply`` or a model folder (whose ``cfg_args``
    keeps the background of :func:`~splatpress.app.references.choose_background`: compaction itself needs none)."""
    model = load_model(model_path)
    scene = model.scene
    pf = CodecParams().ac_pf
    _validate(lam, alpha)  # before the (long) contribution pass
    refs = choose_views(model, source, resolution, load_images=False)
    cameras, kind = [v.camera for v in refs.views], refs.kind
    start = time.perf_counter()
    # the contribution passes run as the solver asks for each block of splats: their time is the rest
    out, result = compact(scene, observe_blocks(scene, cameras, progress=progress), lam=lam, alpha=alpha, ac_pf=pf)
    contribution_seconds = time.perf_counter() - start - result.seconds
    report = ShReport("compact", scene.num_splats, scene.sh_degree, out.sh_degree, len(cameras), kind, lam, alpha,
                      pf, seen_splats=int(result.seen.sum()), zero_before=ac_zero_fraction(scene.sh, pf),
                      zero_after=ac_zero_fraction(out.sh, pf), ac_norm_before=mean_ac_norm(scene.sh),
                      ac_norm_after=mean_ac_norm(out.sh), contribution_seconds=contribution_seconds,
                      solver_seconds=result.seconds)
    ply = write_model(out, output, cameras=model.cameras, iteration=model.iteration,
                      white_background=is_white(choose_background(model, white)[0]))
    return report, ply


def _validate(lam: float, alpha: float) -> None:
    try:
        check_parameters(lam, alpha)
    except ValueError as exc:
        raise InputError(str(exc)) from None


def change_degree_model(model_path: str | os.PathLike[str] | Model, output: str | os.PathLike[str], degree: int,
                        source: str | os.PathLike[str] | None = None, resolution: int = AUTO_RESOLUTION,
                        lam: float = DEGREE_LAMBDA, alpha: float = DEGREE_ALPHA, truncate: bool = False,
                        progress: bool = True, white: bool | None = None) -> tuple[ShReport, Path]:
    """A model at another SH degree: lowered by the solver (or plain truncation), raised by zero padding; a model
    folder's ``cfg_args`` keeps the background, as in :func:`compact_model`."""
    if not 0 <= degree <= 3:
        raise InputError(f"--degree must be 0, 1, 2 or 3, got {degree}")
    _validate(lam, alpha)
    model = load_model(model_path)
    scene = model.scene
    operation = ("unchanged" if degree == scene.sh_degree else "pad" if degree > scene.sh_degree
                 else "truncate" if truncate else "fit")
    report = ShReport(operation, scene.num_splats, scene.sh_degree, degree, 0, "none")
    if degree >= scene.sh_degree:
        out = pad_degree(scene, degree)
    elif truncate:
        out = truncate_degree(scene, degree)
    else:
        refs = choose_views(model, source, resolution, load_images=False)
        cameras, kind = [v.camera for v in refs.views], refs.kind
        start = time.perf_counter()
        out, result = change_degree(scene, degree, observe_blocks(scene, cameras, progress=progress), lam=lam,
                                    alpha=alpha)
        assert result is not None
        report.contribution_seconds = time.perf_counter() - start - result.seconds
        report.cameras, report.references, report.lam, report.alpha = len(cameras), kind, lam, alpha
        report.seen_splats = int(result.seen.sum())
        report.solver_seconds = result.seconds
    pf = report.ac_pf
    report.zero_before, report.zero_after = ac_zero_fraction(scene.sh, pf), ac_zero_fraction(out.sh, pf)
    report.ac_norm_before, report.ac_norm_after = mean_ac_norm(scene.sh), mean_ac_norm(out.sh)
    ply = write_model(out, output, cameras=model.cameras, iteration=model.iteration,
                      white_background=is_white(choose_background(model, white)[0]))
    return report, ply
