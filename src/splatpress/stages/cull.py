"""The culling controller (thesis 6.3, design 1; the k-d tree design 2 of 6.3.2 as an option).

Each iteration scores the current scene against the reference images (:mod:`splatpress.stages.scores`), then removes
a set S of splats:

- candidates C = {j : ΔMSE_j < ΔMSE_MAX};
- cull_budget = Σ_{k ∈ C} I_k / iterations_left (Eq. 6.11);
- design 1 adds candidates to S in ascending m(ΔMSE_j / ΔMSE_MAX) (Eq. 6.13) until Σ_{k ∈ S} I_k ≥ cull_budget
  (Eq. 6.12); m keeps small |x| first and spreads negative ΔMSE over iterations;
- design 2 instead takes as many candidates as possible that are pairwise far apart in space, through a k-d tree
  in which a splat descends only when |μ_i − P_i| > A·Σ_ii (Eq. 6.14).

Removed splats are first disabled (opacity 0) and the arrays compacted once disabled splats exceed 5 %. Every
iteration logs the splats left, the estimated ΔMSE of S (the culling approximation, Eq. 6.6), the real ΔMSE
measured at the next scoring pass, and the PSNR against the references (Fig. 6.8).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from tqdm import tqdm

from splatpress.cameras import View
from splatpress.defaults import DMSE_MAX
from splatpress.scene import GaussianScene
from splatpress.stages.scores import OBJECTIVES, SceneScore
from splatpress.stages.view_map import ViewMap, view_map_for

DISABLED_LOGIT = np.float32(-1e4)  # sigmoid → 0: the splat never reaches α ≥ 1/255
COMPACT_FRACTION = 0.05
#: Culling iterations of ``splatpress cull`` and of the encoder, in all.
DEFAULT_ITERATIONS = 32
#: The selection rule: 1, the contribution budget (thesis 6.3.1); 2, the dispersed k-d tree selection (6.3.2).
DEFAULT_DESIGN = 1


def mapping(x: np.ndarray, a: float = 0.3) -> np.ndarray:
    """m(x) of Eq. 6.13: x for x ≥ 0; a²/(2(1−a))·(sqrt(1 − 4(1−a)x/a²) − 1) for x < 0."""
    x = np.asarray(x, dtype=np.float64)
    neg = a * a / (2.0 * (1.0 - a)) * (np.sqrt(np.maximum(1.0 - 4.0 * (1.0 - a) * x / (a * a), 0.0)) - 1.0)
    return np.where(x >= 0.0, x, neg)


def cull_budget(contribution: np.ndarray, candidates: np.ndarray, iterations_left: int) -> float:
    """Eq. 6.11: the candidates' total contribution spread over the iterations left."""
    return float(contribution[candidates].sum()) / max(iterations_left, 1)


def select_design1(delta_mse: np.ndarray, contribution: np.ndarray, dmse_max: float, iterations_left: int,
                   a: float = 0.3, shrink: float = 1.0) -> np.ndarray:
    """Indices of S for design 1 (Eq. 6.11–6.13), in the order they were added; ``shrink`` scales the budget
    (after a rejected batch, see :func:`cull`)."""
    candidates = np.flatnonzero(delta_mse < dmse_max)
    if candidates.size == 0:
        return candidates
    budget = shrink * cull_budget(contribution, candidates, iterations_left)
    keys = mapping(delta_mse[candidates] / dmse_max, a)
    ordered = candidates[np.argsort(keys, kind="stable")]
    if iterations_left <= 1 and shrink >= 1.0:
        return ordered
    spent = np.cumsum(contribution[ordered])
    count = int(np.searchsorted(spent, budget, side="left")) + 1  # include the splat that reaches the budget
    return ordered[: min(count, ordered.size)]


def select_design2(delta_mse: np.ndarray, dmse_max: float, means: np.ndarray, variances: np.ndarray,
                   strictness: float = 3.0) -> np.ndarray:
    """Indices of S for design 2 (6.3.2): a k-d tree over the candidates in which a splat descends only when it is
    far from the splitting plane (Eq. 6.14: |μ_i − P_i| > A·Σ_ii, A = ``strictness``); splats that stay at a node
    straddle its plane. S takes, bottom up, as many splats as possible such that every root-to-leaf path holds at
    most one of them, so any two splats of S are separated by some plane they are both far from."""
    candidates = np.flatnonzero(delta_mse < dmse_max)
    chosen: list[int] = []

    def build(idx: np.ndarray, depth: int) -> bool:
        """Choose within ``idx``; returns whether a splat was chosen somewhere below (blocking this path)."""
        if idx.size == 0:
            return False
        if idx.size == 1 or depth > 64:
            chosen.append(int(idx[0]))
            return True
        pts = means[idx]
        axis = int(np.argmax(pts.var(axis=0)))
        plane = float(pts[:, axis].mean())
        offset = pts[:, axis] - plane
        far = np.abs(offset) > strictness * variances[idx, axis]
        left, right, stay = idx[far & (offset < 0)], idx[far & (offset >= 0)], idx[~far]
        if stay.size == idx.size:  # nobody can descend: they all straddle the plane, keep one
            chosen.append(int(idx[0]))
            return True
        below = build(left, depth + 1) | build(right, depth + 1)
        if not below and stay.size:
            chosen.append(int(stay[0]))
            return True
        return below

    build(candidates, 0)
    return np.sort(np.asarray(chosen, dtype=np.int64))


@dataclass
class CullIteration:
    iteration: int
    splats_left: int
    removed: int
    estimated_dmse: float  # Σ_{j ∈ S} ΔMSE_j
    real_dmse: float | None  # MSE after the removal minus MSE before, measured at the next pass
    psnr: float  # of the scene at the start of the iteration against the references
    allowance: float = 0.0  # |S|·ΔMSE_MAX: what the batch may cost before verification rejects it
    rejected: bool = False  # the batch cost more than its allowance and was put back


@dataclass
class CullReport:
    initial_splats: int
    final_splats: int
    initial_psnr: float
    final_psnr: float
    iterations: list[CullIteration] = field(default_factory=list)

    @property
    def rejected(self) -> int:
        return sum(it.rejected for it in self.iterations)

    def to_json(self) -> dict:
        return {**{k: v for k, v in asdict(self).items() if k != "iterations"}, "rejected": self.rejected,
                "iterations": [asdict(it) for it in self.iterations]}

    def summary(self) -> dict:
        """The encoder report's line for the run: splats and PSNR before and after, batches rejected, passes."""
        return {"initial_splats": self.initial_splats, "final_splats": self.final_splats,
                "initial_psnr": self.initial_psnr, "final_psnr": self.final_psnr, "rejected": self.rejected,
                "iterations": len(self.iterations)}


def _real_change(after: SceneScore, before: SceneScore, objective: str) -> float:
    """The measured cost of a batch, in the units of its estimate: the pooled MSE's change, or M·Δ(mean ln MSE_v)
    (M the geometric-mean MSE before; the estimate of :meth:`SceneScore.objective_dmse` is its first order)."""
    if objective == "pooled":
        return after.mse - before.mse
    m0, m1 = before.geo_mse, after.geo_mse
    return m0 * math.log(m1 / m0) if m0 > 0 and m1 > 0 else m1 - m0


REJECT_SHRINK = 0.25  # a rejected batch's budget is retried at this fraction; accepted batches double it back to 1


def cull(scene: GaussianScene, views: Sequence[View], iterations: int = DEFAULT_ITERATIONS,
         dmse_max: float = DMSE_MAX, a: float = 0.3, design: int = DEFAULT_DESIGN, exact: bool = True,
         strictness: float = 3.0, verify: bool = True, objective: str = "views",
         budget_iterations: int | None = None, progress: bool = True,
         on_iteration: Callable[[int, GaussianScene], None] | None = None,
         on_batch: Callable[[int, np.ndarray], None] | None = None,
         stop: Callable[[], bool] | None = None,
         background: np.ndarray | None = None,
         view_map: ViewMap | None = None, scores: SceneScore | None = None,
         on_end: Callable[[SceneScore], None] | None = None) -> tuple[GaussianScene, CullReport]:
    """Remove splats whose removal costs little against the (camera, reference image) ``views``, whose images
    are composited on ``background`` (None: black): every score pass renders on it.

    ``iterations`` is the number of score passes (plus one final pass that measures the last batch). With
    ``verify`` (beyond the thesis), each batch S is checked at the next pass against the promise of ΔMSE_MAX —
    at most ΔMSE_MAX per removed splat, i.e. real ΔMSE_S ≤ |S|·ΔMSE_MAX: a batch for which the culling
    approximation (Eq. 6.6) failed worse than that is put back, and the batch is chosen again from the scores of
    the restored scene (which are the previous pass's, so no extra pass is spent) with its budget cut to
    ``REJECT_SHRINK`` of Eq. 6.11's; each accepted batch doubles it back towards 1. The training-view MSE then
    rises by at most (splats removed)·ΔMSE_MAX. ``verify=False`` is the thesis's controller.

    ``objective`` (beyond the thesis) is what a removal costs: ``"pooled"`` is the thesis's ΔMSE (every pixel of
    every view alike), ``"views"`` the change in the mean per-view PSNR expressed in MSE units
    (:meth:`SceneScore.objective_dmse`), the quality that 3DGS evaluations report. Pooled, the worst-matched
    views dominate: removals that help them a little are taken even where they cost the well-matched views far
    more in dB. PSNRs in the log follow the objective (pooled PSNR, or the mean of the per-view PSNRs).

    ``budget_iterations`` (default ``iterations``) is the number of iterations the budget of Eq. 6.11 is spread
    over: a run that stops early so that other steps can come before the last iterations (the encoder, thesis 8.4)
    passes the total, so that its last pass does not take every candidate.

    Returns the culled scene (splats in their original order) and the per-iteration log. ``on_iteration(it,
    scene)`` sees the scene left after each iteration's removal (its splats in no particular order);
    ``on_batch(it, removed)`` the original indices of each kept batch, in the order the selection took them
    (design 1: cheapest first), so that every prefix of the batches' concatenation is a scene between two
    iterations (the rate control of :mod:`splatpress.rate_control` cuts there); ``stop()``, asked after each
    kept batch, ends the run there when it returns True (no further pass is spent).

    ``scores``: the scores of ``scene`` against ``views`` at hand (a previous run's last pass, which ``on_end``
    hands over: its scores of the scene it returns, in that scene's order), taken by the first pass instead of
    scoring the same scene again; a run that goes on from another's end (:mod:`splatpress.stages.cull_path`)
    spends no pass on its start.

    ``view_map``: where the score passes run (:mod:`splatpress.stages.view_map`, holding the same ``views``; None:
    in this process); the sums, and so the result, are the same bytes wherever they run.
    """
    if design not in (1, 2):
        raise ValueError(f"culling design must be 1 or 2, not {design}")
    if objective not in OBJECTIVES:
        raise ValueError(f"culling objective must be one of {OBJECTIVES}, not {objective!r}")
    total = iterations if budget_iterations is None else max(int(budget_iterations), iterations)
    work = scene.copy()
    index = np.arange(scene.num_splats)  # original index of each row of `work`
    enabled = np.ones(scene.num_splats, bool)
    report: CullReport | None = None
    pending: tuple[np.ndarray, np.ndarray, CullIteration, SceneScore] | None = None  # the unverified batch
    shrink = 1.0
    passes = view_map_for(views, view_map).score_passes(progress)
    passes.start(scene, exact, background)
    bar = tqdm(range(iterations + 1), desc="cull", unit="pass", disable=not progress)
    for it in bar:
        last_pass = it == iterations
        if it == 0 and scores is not None:
            if scores.contribution.shape != (scene.num_splats,):
                raise ValueError(f"scores of {scores.contribution.size:,} splats for a scene of {scene.num_splats:,}")
        else:
            scores = passes.score(work, index, enabled,
                                  "final score" if last_pass else f"score {it + 1}/{iterations}")
        if report is None:
            start = scores.psnr(objective)
            report = CullReport(scene.num_splats, scene.num_splats, start, start)
        if pending is not None:
            chosen, logits, log, before = pending
            pending = None
            log.real_dmse = _real_change(scores, before, objective)
            if verify and log.real_dmse > log.allowance:
                log.rejected = True
                work.opacity_logits[chosen] = logits
                enabled[chosen] = True
                scores = before
                shrink *= REJECT_SHRINK
            else:
                shrink = min(1.0, 2.0 * shrink)
                if on_batch is not None:
                    on_batch(log.iteration, index[chosen])
                last_pass = last_pass or (stop is not None and stop())
                if on_iteration is not None:
                    on_iteration(log.iteration, work.subset(enabled))
                if int((~enabled).sum()) > COMPACT_FRACTION * enabled.size:
                    work = work.subset(enabled)
                    index = index[enabled]
                    scores = scores.subset(enabled)
                    enabled = np.ones(work.num_splats, bool)
        bar.set_postfix(splats=int(enabled.sum()), psnr=f"{scores.psnr(objective):.2f}")
        if last_pass:
            break
        dmse = np.where(enabled, scores.objective_dmse(objective), np.inf)
        if design == 1:
            chosen = select_design1(dmse, scores.contribution, dmse_max, total - it, a, shrink)
        else:
            variances = np.exp(2.0 * work.log_scales.astype(np.float64)).max(axis=1)
            chosen = select_design2(dmse, dmse_max, work.means.astype(np.float64),
                                    np.repeat(variances[:, None], 3, axis=1), strictness)
        log = CullIteration(it, int(enabled.sum()), int(chosen.size),
                            float(dmse[chosen].sum()) if chosen.size else 0.0, None,
                            scores.psnr(objective),
                            chosen.size * dmse_max)
        report.iterations.append(log)
        if chosen.size == 0:  # no candidate left: every later pass would score this same scene
            log.real_dmse = 0.0
            break
        pending = (chosen, work.opacity_logits[chosen].copy(), log, scores)
        enabled[chosen] = False
        work.opacity_logits[chosen] = DISABLED_LOGIT
    assert report is not None
    final = work.subset(enabled)
    report.final_splats = final.num_splats
    report.final_psnr = scores.psnr(objective)
    order = np.argsort(index[enabled], kind="stable")
    if on_end is not None:
        on_end(scores.subset(enabled).subset(order))
    return final.subset(order), report
