"""Culling's scores over many views: the per-camera score passes summed into scene-level objectives.

Each camera's pass (:func:`splatpress.render.removal.score_camera`) gives per splat its contribution (thesis
Eq. 5.2) and ΔSE (Eq. 6.2–6.3) against that camera's reference image. :func:`score_views` sums them over the
cameras in their given order into :class:`SceneScore`: I_k of Eq. 5.3 (the mean over cameras of the image fraction
a splat draws), ΔSE_k and ΔMSE_k of Eq. 6.3, and, beyond the thesis, the per-view objective (``"views"``: the
change in the mean per-view PSNR) that culling, the scale fit and the colour fit share (:data:`OBJECTIVES`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from tqdm import tqdm

from splatpress.cameras import View
from splatpress.render.removal import CameraScore, score_camera
from splatpress.scene import GaussianScene

#: Per-view MSE floor of the view-weighted objective (50 dB): views matched better than this (a self-referenced
#: start) weigh the same, instead of dividing by an MSE of float rounding.
VIEW_MSE_FLOOR = 1e-5

OBJECTIVES = ("views", "pooled")


@dataclass
class SceneScore:
    """Scores summed over cameras.

    ``contribution`` is I_k of Eq. 5.3 (the mean over cameras of the fraction of each image the splat draws);
    ``delta_se`` is ΔSE_k of Eq. 6.3 summed over every pixel and channel of every image, and ``delta_mse`` the
    same averaged (ΔMSE_k, 6.3).

    The pooled ΔMSE weighs every pixel alike, so views that are matched worst (the largest squared error) dominate
    it, while the quality people report is the mean over views of each view's PSNR. ``delta_rel`` is
    Σ_v ΔSE_k(v) / SE(v) (per-view MSE floored at ``VIEW_MSE_FLOOR``): to first order, the change in
    Σ_v ln MSE(v), i.e. in the mean per-view PSNR, that removing splat k causes. ``objective_dmse("views")``
    expresses it in MSE units at the views' geometric-mean MSE M — the pooled ΔMSE when all views are matched
    equally well — so that ΔMSE_MAX means the same for both objectives.
    """

    contribution: np.ndarray
    delta_se: np.ndarray
    values: int  # pixels × channels summed over the cameras
    squared_error: float  # of the current renders against the references, summed
    hits: np.ndarray  # int64: composited pixels summed over the cameras
    delta_rel: np.ndarray  # Σ_v ΔSE_k(v) / SE(v), the per-view squared errors floored
    view_mse: np.ndarray  # each view's MSE against its reference (not floored)

    @property
    def delta_mse(self) -> np.ndarray:
        return self.delta_se / max(self.values, 1)

    @property
    def mse(self) -> float:
        return self.squared_error / max(self.values, 1)

    @property
    def geo_mse(self) -> float:
        """Geometric mean of the floored per-view MSEs: −10·log10 of it is the mean per-view PSNR."""
        if self.view_mse.size == 0:
            return 0.0
        return float(np.exp(np.mean(np.log(np.maximum(self.view_mse, VIEW_MSE_FLOOR)))))

    def objective_mse(self, objective: str = "views") -> float:
        """The scene's error under ``objective``: the pooled MSE, or the views' geometric-mean MSE."""
        return self.mse if objective == "pooled" else self.geo_mse

    def psnr(self, objective: str = "views") -> float:
        """The pooled PSNR, or the mean of the per-view PSNRs (not floored; inf where a view matches exactly)."""
        if objective == "pooled":
            return 10.0 * math.log10(1.0 / self.mse) if self.mse > 0 else math.inf
        if self.view_mse.size == 0 or (self.view_mse <= 0).any():
            return math.inf
        return float(np.mean(-10.0 * np.log10(self.view_mse)))

    def objective_dmse(self, objective: str = "views") -> np.ndarray:
        """Each splat's removal cost under ``objective`` in MSE units: ΔMSE_k (pooled) or M·delta_rel_k / V."""
        if objective == "pooled":
            return self.delta_mse
        return self.geo_mse * self.delta_rel / max(self.view_mse.size, 1)

    def subset(self, keep: np.ndarray) -> SceneScore:
        """The per-splat arrays restricted to ``keep`` (the per-view totals unchanged)."""
        return replace(self, contribution=self.contribution[keep], delta_se=self.delta_se[keep],
                       hits=self.hits[keep], delta_rel=self.delta_rel[keep])


def score_views(scene: GaussianScene, views: Sequence[View], exact: bool = True,
                background: np.ndarray | None = None, progress: bool = True, desc: str = "score",
                on_camera: Callable[[int, CameraScore], None] | None = None) -> SceneScore:
    """Score ``scene`` against every (camera, reference image) pair; cameras are summed in their given order."""
    contribution = np.zeros(scene.num_splats, np.float64)
    delta_se = np.zeros(scene.num_splats, np.float64)
    delta_rel = np.zeros(scene.num_splats, np.float64)
    hits = np.zeros(scene.num_splats, np.int64)
    view_mse = np.zeros(len(views), np.float64)
    values = 0
    squared_error = 0.0
    for index, (camera, image) in enumerate(tqdm(views, desc=desc, unit="view", disable=not progress, leave=False)):
        cs = score_camera(scene, camera, image, exact, background)
        contribution += cs.contribution / cs.pixels
        delta_se += cs.delta_se
        view_mse[index] = cs.squared_error / (3 * cs.pixels)
        delta_rel += cs.delta_se / (3 * cs.pixels * max(view_mse[index], VIEW_MSE_FLOOR))
        hits += cs.hits
        values += 3 * cs.pixels
        squared_error += cs.squared_error
        if on_camera is not None:
            on_camera(index, cs)
    return SceneScore(contribution / max(len(views), 1), delta_se, values, squared_error, hits, delta_rel, view_mse)
