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
from typing import Generic, Protocol, TypeVar

import numpy as np
from tqdm import tqdm

from splatpress.cameras import View
from splatpress.render import render
from splatpress.render.removal import CameraScore, score_camera
from splatpress.scene import GaussianScene

#: Per-view MSE floor of the view-weighted objective (50 dB): views matched better than this (a self-referenced
#: start) weigh the same, instead of dividing by an MSE of float rounding.
VIEW_MSE_FLOOR = 1e-5

OBJECTIVES = ("views", "pooled")

T = TypeVar("T")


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


#: Views per group. A pass sums each group's views in their order, then the groups' sums pairwise in a fixed
#: tree (:func:`tree_sum`): float addition does not associate, and this order is the same whether one process
#: scores every group or a cluster's workers share them (:mod:`splatpress.cluster`), so the sums are the same bytes.
GROUP_VIEWS = 8


@dataclass
class PartialScore:
    """The sums of :class:`SceneScore` over some views, before dividing by their number: what one group of views
    (or a subtree of groups) gives, and what a worker sends back."""

    contribution: np.ndarray  # Σ_v I_k(v) / pixels(v)
    delta_se: np.ndarray
    delta_rel: np.ndarray
    hits: np.ndarray
    view_mse: np.ndarray  # of these views, in their order
    values: int
    squared_error: float

    def __add__(self, other: PartialScore) -> PartialScore:
        """This group's sums followed by ``other``'s (the later views)."""
        return PartialScore(self.contribution + other.contribution, self.delta_se + other.delta_se,
                            self.delta_rel + other.delta_rel, self.hits + other.hits,
                            np.concatenate([self.view_mse, other.view_mse]), self.values + other.values,
                            self.squared_error + other.squared_error)

    def subset(self, keep: np.ndarray) -> PartialScore:
        """The per-splat sums restricted to ``keep`` (the per-view totals unchanged)."""
        return replace(self, contribution=self.contribution[keep], delta_se=self.delta_se[keep],
                       delta_rel=self.delta_rel[keep], hits=self.hits[keep])

    def finish(self) -> SceneScore:
        """The scene-level scores: I_k of Eq. 5.3 is the mean over the views."""
        return SceneScore(self.contribution / max(self.view_mse.size, 1), self.delta_se, self.values,
                          self.squared_error, self.hits, self.delta_rel, self.view_mse)


def view_groups(count: int, size: int = GROUP_VIEWS) -> list[range]:
    """The groups of :data:`GROUP_VIEWS` consecutive views (the last one shorter) of ``count`` views."""
    return [range(start, min(start + size, count)) for start in range(0, count, size)]


def tree_sum(parts: Sequence[T], add: Callable[[T, T], T]) -> T:
    """``parts`` summed pairwise, level by level ((0 + 1) + (2 + 3), …; an odd last one carried up): the one
    order every way of scoring the groups uses."""
    level = list(parts)
    if not level:
        raise ValueError("nothing to sum")
    while len(level) > 1:
        level = [add(level[i], level[i + 1]) if i + 1 < len(level) else level[i] for i in range(0, len(level), 2)]
    return level[0]


class TreeSum(Generic[T]):
    """:func:`tree_sum`'s order, with the parts given one at a time: it holds at most one partial sum per bit of
    the count so far (log2 of the groups, plus one), never every group's per-splat arrays at once.

    The level-by-level tree of n parts is the same as this binary counter's: each complete subtree of 2^b parts
    is summed as soon as its last part arrives, and at the end the subtrees left, one per set bit of n, are
    added from the smallest (the latest parts) up, which is where the level-by-level tree carries its odd parts.
    """

    def __init__(self, add: Callable[[T, T], T]) -> None:
        self.add = add
        self._stack: list[tuple[int, T]] = []  # (parts summed, their sum), sizes strictly decreasing

    def push(self, part: T) -> None:
        size, value = 1, part
        while self._stack and self._stack[-1][0] == size:
            below, left = self._stack.pop()
            value = self.add(left, value)
            size += below
        self._stack.append((size, value))

    def total(self) -> T:
        if not self._stack:
            raise ValueError("nothing to sum")
        _, value = self._stack.pop()
        while self._stack:
            value = self.add(self._stack.pop()[1], value)
        return value


def score_group(scene: GaussianScene, views: Sequence[View], exact: bool = True,
                background: np.ndarray | None = None,
                on_camera: Callable[[int, CameraScore], None] | None = None) -> PartialScore:
    """The sums of one group of views, in their order: each view's pass (:func:`score_camera`) added in."""
    contribution = np.zeros(scene.num_splats, np.float64)
    delta_se = np.zeros(scene.num_splats, np.float64)
    delta_rel = np.zeros(scene.num_splats, np.float64)
    hits = np.zeros(scene.num_splats, np.int64)
    view_mse = np.zeros(len(views), np.float64)
    values = 0
    squared_error = 0.0
    for index, (camera, image) in enumerate(views):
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
    return PartialScore(contribution, delta_se, delta_rel, hits, view_mse, values, squared_error)


def view_errors(scene: GaussianScene, views: Sequence[View],
                background: np.ndarray | None = None) -> list[tuple[float, int]]:
    """Each view's (squared error, values) of ``scene``'s render, clamped to [0, 1] as the score pass clamps it and
    composited on ``background`` (None: black), against the view's reference."""
    return [image_error(render(scene, camera, background).rgb, image) for camera, image in views]


def image_error(rgb: np.ndarray, image: np.ndarray) -> tuple[float, int]:
    """(squared error, values) of a render ``rgb`` (H, W, 3), clamped to [0, 1], against the reference ``image``:
    one expression, so that every path to a view's error sums it in the same order."""
    shown = np.clip(rgb, 0.0, 1.0).astype(np.float64)
    return float(((shown - np.asarray(image, dtype=np.float64)) ** 2).sum()), shown.size


def empty_score(num_splats: int) -> SceneScore:
    """The scores of no view at all."""
    zeros = np.zeros(num_splats, np.float64)
    return SceneScore(zeros, zeros.copy(), 0, 0.0, np.zeros(num_splats, np.int64), zeros.copy(), np.zeros(0))


def score_views(scene: GaussianScene, views: Sequence[View], exact: bool = True,
                background: np.ndarray | None = None, progress: bool = True, desc: str = "score",
                on_camera: Callable[[int, CameraScore], None] | None = None) -> SceneScore:
    """Score ``scene`` against every (camera, reference image) pair, summed by groups (:data:`GROUP_VIEWS`) and
    the groups by :func:`tree_sum`; ``on_camera(i, score)`` sees each view's pass, ``i`` its index in ``views``."""
    if not views:
        return empty_score(scene.num_splats)
    bar = tqdm(total=len(views), desc=desc, unit="view", disable=not progress, leave=False)
    total: TreeSum[PartialScore] = TreeSum(PartialScore.__add__)
    for group in view_groups(len(views)):
        def seen(i: int, cs: CameraScore, start: int = group.start) -> None:
            bar.update()
            if on_camera is not None:
                on_camera(start + i, cs)
        total.push(score_group(scene, [views[i] for i in group], exact, background, seen))
    bar.close()
    return total.total().finish()


class ScorePasses(Protocol):
    """Where culling's score passes run (:func:`splatpress.stages.cull.cull`): in this process
    (:class:`LocalPasses`) or on a cluster's workers (:class:`splatpress.cluster.ClusterPasses`), with the same
    sums in either.

    ``start`` is told the scene a culling run begins with; each pass then runs on the scene the run holds,
    which is always ``scene.subset(rows)`` with the opacity of the rows not ``enabled`` set to the culled value,
    so that a worker holding ``scene`` needs only the two masks to rebuild it. ``partial`` scores the views of
    some of the groups (:func:`view_groups`; None: all), summed in :func:`tree_sum`'s order over them; ``score``
    is every view's, finished; ``errors`` is each view's (squared error, values) of a plain render.
    """

    def start(self, scene: GaussianScene, exact: bool, background: np.ndarray | None) -> None: ...

    def partial(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray, desc: str,
                groups: Sequence[int] | None = None) -> PartialScore: ...

    def score(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray, desc: str) -> SceneScore: ...

    def errors(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray,
               groups: Sequence[int]) -> list[tuple[float, int]]: ...


class LocalPasses:
    """Score passes in this process, over ``views``."""

    def __init__(self, views: Sequence[View], progress: bool = True) -> None:
        self.views = views
        self.progress = progress
        self.exact = True
        self.background: np.ndarray | None = None

    def start(self, scene: GaussianScene, exact: bool, background: np.ndarray | None) -> None:
        self.exact, self.background = exact, background

    def partial(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray, desc: str,
                groups: Sequence[int] | None = None) -> PartialScore:
        every = view_groups(len(self.views))
        chosen = [every[g] for g in (range(len(every)) if groups is None else groups)]
        if not chosen:
            empty = empty_score(work.num_splats)
            return PartialScore(empty.contribution, empty.delta_se, empty.delta_rel, empty.hits, empty.view_mse, 0,
                                0.0)
        bar = tqdm(total=sum(len(g) for g in chosen), desc=desc, unit="view", disable=not self.progress,
                   leave=False)
        total: TreeSum[PartialScore] = TreeSum(PartialScore.__add__)
        for group in chosen:
            total.push(score_group(work, [self.views[i] for i in group], self.exact, self.background,
                                   lambda _i, _cs: bar.update()))
        bar.close()
        return total.total()

    def score(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray, desc: str) -> SceneScore:
        return score_views(work, self.views, self.exact, self.background, self.progress, desc)

    def errors(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray,
               groups: Sequence[int]) -> list[tuple[float, int]]:
        every = view_groups(len(self.views))
        return [error for g in groups for error in view_errors(work, [self.views[i] for i in every[g]],
                                                                self.background)]
