"""Whole-model operations the command line runs: load a model, choose its references, run, write.

:func:`cull_model` (culling and its compensations), :func:`compress_full` (the encoder of
:mod:`splatpress.encoder`), :func:`compress_codec_only` (the codec alone) and :func:`decompress_model` (a file back
to a ``.ply`` or a model folder). The references follow :func:`splatpress.app.references.choose_views`, the
background :func:`~splatpress.app.references.choose_background` (``white``: the command line's choice, None
to follow the model's ``cfg_args``). The SH operations are :mod:`splatpress.app.sh_ops`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from splatpress.app.references import choose_background, choose_views, with_self_references
from splatpress.background import is_white
from splatpress.cameras import Camera
from splatpress.cluster import cluster_map
from splatpress.codec import Encoded, encode_scene, spz
from splatpress.codec.files import load_compressed
from splatpress.codec.params import CodecParams
from splatpress.codec.targets import PlyTarget, SpzTarget, Written, format_of
from splatpress.defaults import DMSE_MAX, VERIFY_SHARE, VIEW_FOLDS
from splatpress.encoder import EncodeReport, EncoderSettings, compress_scene
from splatpress.io.atomic import atomic_write_bytes
from splatpress.io.dataset import AUTO_RESOLUTION
from splatpress.io.model_folder import Model, load_model, write_model
from splatpress.rate_control import Goal, TargetMissed, compress_to_goal
from splatpress.scene import GaussianScene
from splatpress.stages.colour_fit import ColourFit
from splatpress.stages.compensation import compensate_culled
from splatpress.stages.cull import DEFAULT_DESIGN, DEFAULT_ITERATIONS, CullReport, cull
from splatpress.stages.observations import importance
from splatpress.stages.scale_fit import ScaleFit


@dataclass
class CullResult:
    """What :func:`cull_model` did: the culling log, the two compensations (None without), the ply written and
    the kind of references used."""

    report: CullReport
    scale: ScaleFit | None
    colour: ColourFit | None
    ply: Path
    references: str
    #: The background and why (:func:`~splatpress.app.references.choose_background`).
    background: str = "black (the default)"

    @property
    def final_psnr(self) -> float:
        """The objective's PSNR against the references after culling and both compensations."""
        gain = (self.scale.gain_db if self.scale else 0.0) + (self.colour.gain_db if self.colour else 0.0)
        return self.report.final_psnr + gain


def cull_model(model_path: str | os.PathLike[str] | Model, output: str | os.PathLike[str],
               source: str | os.PathLike[str] | None = None, resolution: int = AUTO_RESOLUTION,
               iterations: int = DEFAULT_ITERATIONS, dmse_max: float = DMSE_MAX, design: int = DEFAULT_DESIGN,
               exact: bool = True, verify: bool = True, objective: str = "views", compensate: bool = True,
               progress: bool = True, white: bool | None = None, workers: int | None = None,
               scheduler: str | None = None, folds: int = VIEW_FOLDS,
               verify_share: float = VERIFY_SHARE) -> CullResult:
    """Cull a model (``folds``: culling's view folds; ``verify_share``: the share of a fold that verifies each
    batch), then (with ``compensate``) fit the scale and colour compensations
    (:func:`splatpress.stages.compensation.compensate_culled`) on the same references, and write the result (a
    ``.ply`` or a model folder). ``workers`` or ``scheduler``: the passes over the references on a Dask cluster
    (:func:`splatpress.cluster.cluster_map`), with the same result."""
    model = load_model(model_path)
    background, why = choose_background(model, white)
    refs = with_self_references(choose_views(model, source, resolution, background=background), model.scene,
                                progress)
    scale = colour = None
    with cluster_map(refs.views, workers, scheduler) as view_map:
        culled, report = cull(model.scene, refs.views, iterations=iterations, dmse_max=dmse_max, design=design,
                              exact=exact, verify=verify, objective=objective, progress=progress,
                              background=background, view_map=view_map, folds=folds,
                              verify_share=verify_share)
        if compensate and iterations > 0:
            culled, scale, colour = compensate_culled(culled, refs.views, objective, progress=progress,
                                                      background=background, view_map=view_map, folds=folds)
    ply = write_model(culled, output, cameras=model.cameras, iteration=model.iteration,
                      white_background=is_white(background))
    return CullResult(report, scale, colour, ply, refs.kind, why)


def output_target(output: str | os.PathLike[str], spz_version: int = spz.DEFAULT_VERSION,
                  position_cameras: Sequence[Camera] | None = None,
                  spz_reference: bool = False) -> SpzTarget | PlyTarget | None:
    """The format ``output``'s suffix asks for: :class:`SpzTarget` for ``.spz`` (its positions' bits chosen for
    ``position_cameras``, or the reference library's quantization with ``spz_reference``), :class:`PlyTarget` for
    ``.ply``, None (our codec) for anything else."""
    kind = format_of(output)
    if kind == "spz":
        return SpzTarget.reference(spz_version) if spz_reference else SpzTarget(spz_version, position_cameras)
    return PlyTarget() if kind == "ply" else None


def compress_full(model_path: str | os.PathLike[str] | Model, output: str | os.PathLike[str],
                  source: str | os.PathLike[str] | None = None, resolution: int = AUTO_RESOLUTION,
                  settings: EncoderSettings | None = None, progress: bool = True,
                  carry_cameras: bool = True, spz_version: int = spz.DEFAULT_VERSION,
                  spz_reference: bool = False, goal: Goal | None = None, white: bool | None = None,
                  workers: int | None = None, scheduler: str | None = None) -> tuple[Encoded | Written, EncodeReport]:
    """The whole encoder (thesis 8.4) on a model, written atomically to ``output`` in the format its suffix names
    (:func:`output_target`: SPZ and PLY carry no cameras).

    References: the source's training photos, else the model's own renders (self-referenced). The report's PSNRs
    are on the source's held-out test views when it has them, else on the references. With ``carry_cameras`` the
    file carries the model's ``cameras.json``, else the source's cameras (training and test, as 3DGS writes
    them); a self-referenced scene without cameras carries none (its cameras are made up). With a ``goal`` (a
    size or a loss, :mod:`splatpress.rate_control`) the culling depth is chosen to meet it; a goal that cannot be
    met raises :class:`~splatpress.rate_control.TargetMissed` naming ``output``, and nothing is written. The
    background follows :func:`~splatpress.app.references.choose_background` (the report's ``settings`` say which
    and why); a ``.splatpress`` file records it. ``workers`` or ``scheduler``: culling's score passes on a Dask
    cluster (:func:`splatpress.cluster.cluster_map`), with the same bytes written."""
    model = load_model(model_path)
    settings = settings or EncoderSettings()
    background, why = choose_background(model, white)
    refs = with_self_references(choose_views(model, source, resolution, background=background), model.scene,
                                progress)
    if refs.test:
        evaluation, evaluation_kind = refs.test, f"{len(refs.test)} held-out test views"
    else:
        evaluation, evaluation_kind = refs.views, f"the {len(refs.views)} references ({refs.kind})"
    position_cameras = model.cameras or [cam for cam, _ in refs.views if not refs.self_referenced] or None
    carried = None
    if carry_cameras:
        carried = model.cameras or ([cam for cam, _ in [*refs.views, *refs.test]]
                                    if not refs.self_referenced else None)
    run = dict(iteration=model.iteration, references_kind=refs.kind, evaluation_kind=evaluation_kind,
               progress=progress, carry_cameras=carried,
               target=output_target(output, spz_version, position_cameras, spz_reference),
               background=background)
    with cluster_map(refs.views, workers, scheduler) as view_map:
        if goal is None:
            encoded, report = compress_scene(model.scene, refs.views, evaluation, position_cameras, settings,
                                             view_map=view_map, **run)
        else:
            try:
                encoded, report = compress_to_goal(model.scene, refs.views, evaluation, position_cameras, goal,
                                                   settings, view_map=view_map, **run)
            except TargetMissed as exc:
                raise TargetMissed(f"{output}: {exc}") from None
    atomic_write_bytes(output, encoded.data)
    report.settings["input_ply_bytes"] = model.ply_path.stat().st_size
    report.settings["background_from"] = why
    return encoded, report


#: The longest image side at which the codec alone measures each splat's importance over a model's cameras: the
#: precision classes rank splats by their share of the images, which a coarse render already gives.
IMPORTANCE_SIDE = 480


def importance_cameras(cameras: Sequence[Camera], side: int = IMPORTANCE_SIDE) -> list[Camera]:
    """``cameras`` at most ``side`` pixels on their longest side (the field of view kept)."""
    out = []
    for cam in cameras:
        k = min(1.0, side / max(cam.width, cam.height))
        out.append(cam.resized(max(1, round(cam.width * k)), max(1, round(cam.height * k))) if k < 1.0 else cam)
    return out


def compress_codec_only(model: str | os.PathLike[str] | Model, output: str | os.PathLike[str],
                        params: CodecParams | None = None, carry_cameras: bool = True,
                        spz_version: int = spz.DEFAULT_VERSION, white: bool | None = None,
                        spz_reference: bool = False, progress: bool = True) -> Encoded | Written:
    """Compress an INRIA model folder or ``.ply`` to ``output`` with the codec alone (no culling, no compaction),
    or convert it to the SPZ or PLY its suffix names.

    Positions use the model's ``cameras.json`` for l_j^min of Eq. 8.1 when it has one, else the extent rule; the
    file carries those cameras unless ``carry_cameras`` is False, and records the background of
    :func:`~splatpress.app.references.choose_background`. The lighting is not compacted, so its AC coefficients
    quantize at ``params.dense_ac_pf`` (:meth:`~splatpress.codec.params.CodecParams.for_lighting`). With
    cameras, each splat's precision class comes from its contribution to them (:mod:`splatpress.codec.precision`),
    rendered at most :data:`IMPORTANCE_SIDE` pixels wide.
    """
    loaded = load_model(model)
    target = output_target(output, spz_version, loaded.cameras, spz_reference)
    if target is not None:
        written = target.write(loaded.scene)
        atomic_write_bytes(output, written.data)
        return written
    params = (params or CodecParams()).for_lighting(compacted=False)
    weights = None
    if loaded.cameras and params.precision_classes > 1:
        weights = importance(loaded.scene, importance_cameras(loaded.cameras), progress)
    encoded = encode_scene(loaded.scene, loaded.cameras, params, iteration=loaded.iteration,
                           carry_cameras=loaded.cameras if carry_cameras else None,
                           white_background=is_white(choose_background(loaded, white)[0]), importance=weights)
    atomic_write_bytes(output, encoded.data)
    return encoded


def decompress_model(path: str | os.PathLike[str], output: str | os.PathLike[str]) -> tuple[GaussianScene, Path]:
    """Decode ``path`` and write it as an INRIA ply (``output`` ending in ``.ply``) or an INRIA model folder
    (``output/point_cloud/iteration_N/point_cloud.ply``, ``cfg_args`` with the background the file records and,
    when the file carries cameras, ``cameras.json``). Everything is decoded before anything is written. Returns the
    scene and the ply path."""
    loaded = load_compressed(path)
    return loaded.scene, write_model(loaded.scene, output, cameras=loaded.cameras, iteration=loaded.iteration,
                                     white_background=loaded.white_background)
