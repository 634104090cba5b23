"""A culling run that can be cut anywhere along it and continued deeper: the path rate control searches.

:func:`splatpress.stages.cull.cull` removes splats batch after batch; this run records the order (each kept batch
in the order design 1 chose it, cheapest first), so that every prefix of it — the scene after each pass, and every
point between two — is a scene that culling could have stopped at, and no further scoring pass is spent to reach
it. Continuing in stages at a doubled ΔMSE_MAX (rather than a fresh run at a deeper one) keeps the batches small,
which the culling approximation (Eq. 6.6) prices best, and keeps the run's start for targets near it.
:func:`find_cut` searches such a path for the cut at which a monotone measure of it meets an aim.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from tqdm import tqdm

from splatpress.cameras import View
from splatpress.defaults import VERIFY_SHARE
from splatpress.scene import GaussianScene
from splatpress.stages.cull import cull
from splatpress.stages.scores import PartialScore
from splatpress.stages.view_map import ViewMap

#: Past the encoder's own culling, the path deepens in at most this many stages, each at twice the ΔMSE_MAX of
#: the last (so down to 2⁵ times the settings'), each of ``STAGE_PASSES`` scoring passes.
DEEPEN_STAGES = 5
STAGE_PASSES = 4
#: :func:`find_cut`'s ITP search: evaluations allowed beyond bisection's, and the truncation's scale.
ITP_SLACK = 1
ITP_KAPPA = 0.2


class CullPath:
    """One culling run that goes as deep as a target needs, and every cut along it.

    It starts as ``iterations`` passes at ``dmse_max`` with the budget spread over ``budget_iterations`` (as the
    encoder's own culling, or its part before or after compaction, runs), so that a target near the default's size
    is cut from the default's path; :meth:`deepen` continues it in stages of ``STAGE_PASSES`` passes, each at twice
    the last stage's ΔMSE_MAX, until a test on the scene at its end holds. ``order`` is the original indices of the
    removed splats, batch after batch, each batch cheapest first."""

    def __init__(self, scene: GaussianScene, references: Sequence[View], iterations: int, dmse_max: float,
                 budget_iterations: int | None = None, objective: str = "views", progress: bool = True,
                 background: np.ndarray | None = None, view_map: ViewMap | None = None, folds: int = 1,
                 verify_share: float = VERIFY_SHARE) -> None:
        self.scene, self.references, self.objective, self.progress = scene, references, objective, progress
        self.folds, self.verify_share = folds, verify_share
        self.background = background
        self.view_map = view_map
        self.parts: list[np.ndarray] = []
        self.order = np.zeros(0, np.int64)  # the parts, concatenated
        self.reports: list[dict] = []
        self.stages = 0  # deepening stages run
        self.dmse_max = dmse_max
        self.seconds = 0.0
        self._end_scores: list[PartialScore] | None = None  # the last passes' fold sums of the scene at the end
        if iterations > 0:
            self._run(scene, iterations, self.dmse_max, None, budget_iterations)

    def keep(self, r: int) -> np.ndarray:
        keep = np.ones(self.scene.num_splats, bool)
        keep[self.order[:r]] = False
        return keep

    def cut(self, r: int) -> GaussianScene:
        """The scene without the first ``r`` splats of the order, in the original order."""
        return self.scene.subset(self.keep(r))

    @property
    def deepest(self) -> int:
        """The deepest cut that keeps a splat."""
        return min(self.order.size, self.scene.num_splats - 1)

    def _run(self, start: GaussianScene, iterations: int, dmse_max: float,
             stop: Callable[[int], bool] | None, budget_iterations: int | None = None) -> None:
        rows = np.flatnonzero(self.keep(self.order.size))  # original index of each splat of `start`

        def kept(_it: int, removed: np.ndarray) -> None:
            # recorded at once, so that ``stop`` sees the cut at the run's current end
            self.parts.append(rows[removed])
            self.order = np.concatenate([self.order, self.parts[-1]])

        def ended(scores: list[PartialScore]) -> None:
            self._end_scores = scores

        # a run that goes on from the last one's end takes that run's last passes as its first
        carried = self._end_scores if self._end_scores is not None and \
            self._end_scores[0].contribution.size == start.num_splats else None
        t0 = time.perf_counter()
        _, log = cull(start, self.references, iterations=iterations, dmse_max=dmse_max,
                      objective=self.objective, budget_iterations=budget_iterations,
                      progress=self.progress, on_batch=kept,
                      stop=None if stop is None else lambda: stop(self.order.size), background=self.background,
                      view_map=self.view_map, folds=self.folds, verify_share=self.verify_share, scores=carried,
                      on_end=ended)
        self.seconds += time.perf_counter() - t0
        self.reports.append(log.summary() | {"dmse_max": dmse_max})

    def deepen(self, reached: Callable[[int], bool]) -> bool:
        """Cull on past the end, stage by stage, until ``reached(cut)`` holds at the end; False if it does not
        when the path has run all its ``DEEPEN_STAGES`` stages (over every call)."""
        while self.stages < DEEPEN_STAGES:
            if reached(self.order.size):
                return True
            self.dmse_max *= 2.0
            self.stages += 1
            self._run(self.cut(self.order.size), STAGE_PASSES, self.dmse_max, reached)
        return reached(self.order.size)


def find_cut(proxy: Callable[[int], float], length: int, aim: float, decreasing: bool,
             progress: bool = True, known: Mapping[int, float] | None = None, resolution: int = 1) -> int:
    """The cut r in 0…``length`` at which ``proxy`` (monotone in r: ``decreasing`` for size, increasing for loss)
    meets ``aim``: the least culling whose proxy is at most the aim (size), or the most culling whose proxy is at
    most the aim (loss); the end of the range nearest the aim when no cut meets it. With ``resolution`` above 1,
    a cut whose proxy meets the aim, at most that many cuts from the exact one: rate control's proxies only rank
    cuts (what the tail makes of one is measured), so a cut a few splats off costs nothing and saves evaluations.

    A bracketing search (ITP): the proxy's line between the bracket's ends points at the crossing, and a point
    held near enough the middle keeps the count of evaluations within ``ITP_SLACK`` of bisection's on any proxy,
    and far below it on a smooth one. ``known`` (cut → proxy, values at hand) narrows the bracket first."""
    bar = tqdm(desc="rate control: find the cut", unit="eval", disable=not progress)
    values: dict[int, float] = {}

    def ok(r: int) -> bool:
        bar.update()
        values[r] = proxy(r)
        return values[r] <= aim

    try:
        if decreasing:  # ok is False … False True … True: the first True
            if ok(0):
                return 0
            if not ok(length):
                return length
        else:  # ok is True … True False … False: the last True
            if ok(length):
                return length
            if not ok(0):
                return 0
        lo, hi = 0, length  # ok(hi) == decreasing, ok(lo) != decreasing
        for r, value in (known or {}).items():  # the same invariant, from values already at hand
            if lo < r < hi:
                values[r] = value
                if (value <= aim) == decreasing:
                    hi = r
                else:
                    lo = r
        # ITP (interpolate, truncate, project: Oliveira and Takahashi, "An Enhancement of the Bisection Method
        # Average Performance Preserving Minmax Optimality"), on integers: the regula falsi point, moved at least
        # one cut toward the middle (so that the bracket closes from both sides), kept within the radius that
        # bisection's evaluation count allows
        tolerance = max(1, resolution)
        width0 = hi - lo
        steps = max(0, math.ceil(math.log2(width0 / tolerance))) + ITP_SLACK
        j = 0
        while hi - lo > tolerance:
            f_lo, f_hi = values[lo] - aim, values[hi] - aim
            width = hi - lo
            half = 0.5 * (lo + hi)
            falsi = half if f_lo == f_hi else lo + width * f_lo / (f_lo - f_hi)
            sigma = 1.0 if half >= falsi else -1.0
            delta = max(1.0, ITP_KAPPA * width * width / width0)
            guess = falsi + sigma * delta if delta <= abs(half - falsi) else half
            radius = tolerance * 2.0 ** (steps - j) / 2 - width / 2
            if abs(guess - half) > radius:
                guess = half - sigma * radius
            mid = min(max(int(round(guess)), lo + 1), hi - 1)
            j += 1
            if ok(mid) == decreasing:
                hi = mid
            else:
                lo = mid
        return hi if decreasing else lo
    finally:
        bar.close()
