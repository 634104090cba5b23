"""Scale compensation after culling: one log-scale offset for every splat left, fitted on the references.

Culling (chapter 6) removes splats whose individual removal costs least, but together they leave small gaps that
their neighbours used to share; the splats left are then, on the whole, slightly too small. The thesis meets the
same effect with the opacity boost of 8.2.3 (de-quantized opacity (q + b)/PF, b tuned after culling). Here the
correction is measured instead of fixed: a single offset δ added to every log-scale (every splat grows by e^δ),
chosen by a line search that renders the references and minimises culling's own objective (the mean per-view
ln MSE, or the pooled MSE). No gradients are taken: each trial is a full render of the references.

After deep culling the search picks a small positive δ (``benchmarks/cull_baselines.py`` prints it with the
PSNR it gains; docs/results.md); on a scene that has not been culled it keeps δ = 0, since it only accepts an
offset that lowers the error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from tqdm import tqdm

from splatpress.cameras import View
from splatpress.scene import GaussianScene
from splatpress.stages.cull_folds import view_folds
from splatpress.stages.scores import OBJECTIVES, view_errors
from splatpress.stages.view_map import ViewMap, view_map_for

#: Grid step of the search, in log-scale units (a 1 % size step).
STEP = 0.01
#: The search never goes beyond this offset either way (e^0.2 ≈ 1.22).
MAX_OFFSET = 0.2
#: Per-view MSE floor of the views objective here. Far below the score pass's ``VIEW_MSE_FLOOR`` (1e-5, 50 dB),
#: which would make every offset look alike when the references are the scene's own renders (self-referenced
#: culling leaves errors far under it); it only keeps a view that matches exactly from giving log 0.
FIT_MSE_FLOOR = 1e-14


@dataclass
class ScaleFit:
    """The offset chosen, the objective's error before and after (pooled MSE or the views' geometric-mean MSE),
    and every trial (offset, error) in the order it was made."""

    offset: float
    error_before: float
    error_after: float
    trials: list[tuple[float, float]] = field(default_factory=list)

    @property
    def gain_db(self) -> float:
        """10·log10(before/after): the objective's PSNR gained."""
        if self.error_after <= 0.0 or self.error_before <= 0.0:
            return 0.0
        return 10.0 * math.log10(self.error_before / self.error_after)


def with_scale_offset(scene: GaussianScene, offset: float) -> GaussianScene:
    """``scene`` with ``offset`` added to every log-scale (float32, as stored)."""
    return replace(scene, log_scales=(scene.log_scales.astype(np.float64) + offset).astype(np.float32))


def reference_error(scene: GaussianScene, views: Sequence[View],
                    objective: str = "views", background: np.ndarray | None = None) -> float:
    """The objective's error of ``scene`` against the references: the pooled MSE of all pixels (``"pooled"``) or
    the geometric mean of the per-view MSEs, each floored at ``FIT_MSE_FLOOR`` (``"views"``; −10·log10 of it is
    the mean per-view PSNR), from :func:`view_errors`."""
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, not {objective!r}")
    return objective_error(view_errors(scene, views, background), objective)


def _offset_errors(scene: GaussianScene, views: Sequence[View], first: int, offset: float,
                   background: np.ndarray | None) -> list[tuple[float, int]]:
    """A :mod:`~splatpress.stages.view_map` task: the group's :func:`view_errors` of the scene grown by
    ``offset``."""
    return view_errors(with_scale_offset(scene, offset), views, background)


def objective_error(errors: Sequence[tuple[float, int]], objective: str) -> float:
    """The objective's error from each view's (squared error, values): the pooled MSE, or the geometric mean of
    the per-view MSEs, each floored at ``FIT_MSE_FLOOR`` (what :func:`reference_error` returns)."""
    if objective == "pooled":
        return sum(se for se, _ in errors) / max(sum(size for _, size in errors), 1)
    logs = [math.log(max(se / size, FIT_MSE_FLOOR)) for se, size in errors]
    return math.exp(float(np.mean(logs))) if logs else 0.0


def fit_scale_offset(scene: GaussianScene, views: Sequence[View], objective: str = "views",
                     progress: bool = True, background: np.ndarray | None = None,
                     view_map: ViewMap | None = None, folds: int = 1) -> ScaleFit:
    """The offset δ that minimises :func:`reference_error` of ``with_scale_offset(scene, δ)``.

    A walk on a grid of ``STEP`` from δ = 0, up or down, while the error falls (at most ``MAX_OFFSET``), then one
    trial at the vertex of the parabola through the best grid point and its neighbours. The best trial wins; δ = 0
    unless some offset lowers the error. Every trial renders all ``views``, or with ``folds`` above 1 the first of
    that many view folds (:func:`~splatpress.stages.cull_folds.view_folds`, every k-th group of views along the
    camera path): one scalar is fitted, and a fold that samples the whole path measures it as every view does, at
    a k-th of the renders. ``view_map`` runs them where the views are (None: in this process; the same errors
    wherever).
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, not {objective!r}")
    views_at = view_map_for(views, view_map)
    groups = view_folds(len(views), folds)[0] if folds > 1 else None
    held = views_at.hold(scene)
    bar = tqdm(desc="scale compensation", unit="trial", disable=not progress)
    trials: dict[float, float] = {}

    def error(offset: float) -> float:
        offset = round(offset, 6)
        if offset not in trials:
            trials[offset] = objective_error(views_at.map_reduce(_offset_errors, held, offset, background,
                                                                  groups=groups), objective)
            bar.update()
            bar.set_postfix(offset=f"{offset:+.3f}")
        return trials[offset]

    base = error(0.0)
    direction = 1.0 if error(STEP) < base else -1.0
    best = 0.0
    limit = int(round(MAX_OFFSET / STEP))
    for k in range(1, limit + 1):
        candidate = direction * k * STEP
        if error(candidate) < error(best):
            best = candidate
        else:
            break
    if best != 0.0 or direction < 0:
        lo, hi = best - STEP, best + STEP
        f_lo, f_0, f_hi = error(lo), error(best), error(hi)
        curvature = f_lo - 2.0 * f_0 + f_hi
        if curvature > 0.0:
            vertex = best + 0.5 * STEP * (f_lo - f_hi) / curvature
            error(min(max(vertex, lo), hi))
    bar.close()
    chosen = min(trials, key=lambda o: (trials[o], abs(o)))
    if not trials[chosen] < base:
        chosen = 0.0
    return ScaleFit(chosen, base, trials[chosen], list(trials.items()))
