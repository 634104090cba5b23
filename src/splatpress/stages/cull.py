"""The culling controller (thesis 6.3, design 1; the k-d tree design 2 of 6.3.2 as an option).

Each iteration scores the current scene against the reference images (:mod:`splatpress.stages.scores`), then removes
a set S of splats:

- candidates C = {j : ΔMSE_j < ΔMSE_MAX};
- cull_budget = Σ_{k ∈ C} I_k / iterations_left (Eq. 6.11);
- design 1 adds candidates to S in ascending m(ΔMSE_j / ΔMSE_MAX) (Eq. 6.13) until Σ_{k ∈ S} I_k ≥ cull_budget
  (Eq. 6.12); m keeps small |x| first and spreads negative ΔMSE over iterations;
- design 2 instead takes as many candidates as possible that are pairwise far apart in space, through a k-d tree
  in which a splat descends only when |μ_i − P_i| > A·Σ_ii (Eq. 6.14).

The selection rules are in :mod:`.cull_select`. Beyond the thesis, the scores can come from folds of the views
(:mod:`.cull_folds`): after a run's first pass, each pass scores one fold in turn and the other folds' sums stand as
their last pass left them (:func:`cull`'s ``folds``).

Removed splats are first disabled (opacity 0) and the arrays compacted once disabled splats exceed 5 %. Every
iteration logs the splats left, the estimated ΔMSE of S (the culling approximation, Eq. 6.6), the real ΔMSE
measured at the next scoring pass, and the PSNR against the references (Fig. 6.8).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from tqdm import tqdm

from splatpress.cameras import View
from splatpress.defaults import DMSE_MAX, VERIFY_SHARE
from splatpress.scene import GaussianScene
from splatpress.stages.cull_folds import FoldError, checked_groups, fold_rows, real_change, view_folds
from splatpress.stages.cull_select import select_design1, select_design2
from splatpress.stages.scores import (
    OBJECTIVES,
    PartialScore,
    SceneScore,
    tree_sum,
)
from splatpress.stages.view_map import ViewMap, view_map_for

DISABLED_LOGIT = np.float32(-1e4)  # sigmoid → 0: the splat never reaches α ≥ 1/255
COMPACT_FRACTION = 0.05
#: Culling iterations of ``splatpress cull`` and of the encoder, in all.
DEFAULT_ITERATIONS = 32
#: The selection rule: 1, the contribution budget (thesis 6.3.1); 2, the dispersed k-d tree selection (6.3.2).
DEFAULT_DESIGN = 1


@dataclass
class CullIteration:
    iteration: int
    splats_left: int
    removed: int
    estimated_dmse: float  # Σ_{j ∈ S} ΔMSE_j
    # MSE after the removal minus MSE before, measured at the next pass (on its fold; with ``verify_share`` 0, the
    # fold's change since its last measurement less the real costs of the other batches since)
    real_dmse: float | None
    psnr: float  # of the scene at the start of the iteration against the references
    allowance: float = 0.0  # |S|·ΔMSE_MAX: what the batch may cost before verification rejects it
    rejected: bool = False  # the batch cost more than its allowance and was put back
    checked: int = 1  # the batches its fold's change was measured over: itself, and those since the fold's last pass
    rendered: bool = False  # its fold was rendered without it, to measure its own cost (an estimate had failed)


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


@dataclass
class _Pending:
    """A batch removed and not yet verified: its splats and their opacities, its log line, and the folds' sums and
    the scores it was chosen from (put back if it is rejected)."""

    chosen: np.ndarray
    logits: np.ndarray
    log: CullIteration
    slots: list[PartialScore]
    scores: SceneScore


@dataclass
class _Check:
    """What a fold's next pass checks a batch against: the fold's errors at its last measurement on the current
    path (its own pass, or plain renders of its checked views, whose positions in the pass's per-view list are
    ``rows`` where they are not all of them), the batches removed since, and the real costs of those of them
    checked already (on other folds)."""

    before: FoldError
    rows: np.ndarray | None = None
    batches: int = 0
    measured: float = 0.0


def _mask(rows: np.ndarray, like: np.ndarray) -> np.ndarray:
    """A mask shaped as ``like``, true at ``rows``."""
    out = np.zeros_like(like)
    out[rows] = True
    return out


def _rendered(slot: PartialScore, errors: Sequence[tuple[float, int]]) -> PartialScore:
    """``slot`` with the per-view errors of plain renders of its views (in its order) in place of its own."""
    fresh = FoldError.of_errors(errors)
    return replace(slot, view_mse=fresh.view_mse, squared_error=fresh.squared_error, values=fresh.values)


def _combined(slots: Sequence[PartialScore]) -> SceneScore:
    """The folds' sums as one pass's scores (in :func:`tree_sum`'s order over the folds)."""
    return tree_sum(list(slots), PartialScore.__add__).finish()


def _chosen(dmse: np.ndarray, contribution: np.ndarray, work: GaussianScene, design: int, dmse_max: float,
            iterations_left: int, a: float, shrink: float, strictness: float) -> np.ndarray:
    """The batch a pass takes (design 1, Eq. 6.11–6.13, or design 2) given each splat's objective ΔMSE ``dmse``
    (inf for the splats already culled)."""
    if design == 1:
        return select_design1(dmse, contribution, dmse_max, iterations_left, a, shrink)
    variances = np.exp(2.0 * work.log_scales.astype(np.float64)).max(axis=1)
    return select_design2(dmse, dmse_max, work.means.astype(np.float64), np.repeat(variances[:, None], 3, axis=1),
                          strictness)


def _masked_dmse(scores: SceneScore, enabled: np.ndarray, objective: str) -> np.ndarray:
    return np.where(enabled, scores.objective_dmse(objective), np.inf)


def _reselect(scores: SceneScore, enabled: np.ndarray, objective: str, **selection) -> np.ndarray:
    """:func:`_chosen` applied to other scores of the same scene (``cull``'s ``on_scores``)."""
    return _chosen(_masked_dmse(scores, enabled, objective), scores.contribution, **selection)


REJECT_SHRINK = 0.25  # a rejected batch's budget is retried at this fraction; accepted batches double it back to 1


def cull(scene: GaussianScene, views: Sequence[View], iterations: int = DEFAULT_ITERATIONS,
         dmse_max: float = DMSE_MAX, a: float = 0.3, design: int = DEFAULT_DESIGN, exact: bool = True,
         strictness: float = 3.0, verify: bool = True, objective: str = "views",
         budget_iterations: int | None = None, progress: bool = True,
         on_iteration: Callable[[int, GaussianScene], None] | None = None,
         on_batch: Callable[[int, np.ndarray], None] | None = None,
         stop: Callable[[], bool] | None = None,
         background: np.ndarray | None = None,
         view_map: ViewMap | None = None, folds: int = 1, verify_share: float = VERIFY_SHARE,
         scores: Sequence[PartialScore] | None = None,
         on_end: Callable[[list[PartialScore]], None] | None = None,
         on_scores: Callable[[int, GaussianScene, np.ndarray, SceneScore, np.ndarray,
                              Callable[[SceneScore], np.ndarray]], None] | None = None
         ) -> tuple[GaussianScene, CullReport]:
    """Remove splats whose removal costs little against the (camera, reference image) ``views``, whose images
    are composited on ``background`` (None: black): every score pass renders on it.

    ``iterations`` is the number of score passes (plus one final pass that measures the last batch: plain renders
    of its fold, or, where ``on_end`` takes the last passes' sums, a score pass). With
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

    ``folds`` (beyond the thesis): with k > 1 folds of the views (:func:`view_folds`), the first pass scores
    every view and each later pass only one fold, in turn; the other folds' sums are those of their last pass,
    restricted to the splats left. So a pass costs 1/k of a full one, plus a plain render of the next fold's
    views before each batch, against which the next pass verifies that batch (the fold's views standing for all:
    an estimate of the batch's real cost, exact with one fold). Each splat's score still sums every view, some of
    them up to k − 1 batches old; the batches are small (the budget is spread over every iteration), so what a
    batch changes in the scores of the splats left is mostly a neighbour's share, which the fold scored next
    catches up on. The log's PSNRs are of those sums. ``verify_share``: the share of the next fold's view groups
    rendered before a batch and so checked (:func:`.cull_folds.checked_groups`; 1: all of them): a share s cuts
    those renders to s of a fold, the check then standing on fewer views. At 0 nothing is rendered for the
    checks: a pass measures its fold's change since the fold's last measurement (over the last k batches with k
    folds), and a batch's real cost is that change less the real costs of the others, as their own checks on the
    other folds measured them. Where that estimate exceeds the batch's allowance, the fold's views are rendered
    without the batch, which gives its own cost on them exactly, and that decides: so a batch is put back only on
    its own measured cost, and the render is the fold's measurement of the scene put back.

    ``scores``: the folds' sums of ``scene`` against ``views`` at hand (a previous run's last passes, which
    ``on_end`` hands over, in the order of the scene it returns), taken by the first pass instead of scoring
    the same scene again: a run that goes on from another's end (:mod:`splatpress.stages.cull_path`) spends no
    pass on its start.

    ``view_map``: where the score passes run (:mod:`splatpress.stages.view_map`, holding the same ``views``; None:
    in this process); the sums, and so the result, are the same bytes wherever they run.

    ``on_scores(it, work, enabled, scores, chosen, select)``, for measurements: after each pass's selection, the
    scene the pass scored (``work`` with the rows not ``enabled`` culled), the scores the batch was chosen from,
    the batch, and ``select``, the same selection applied to other scores of that scene (so that a benchmark can
    compare the folds' estimate with a full pass, ``benchmarks/fold_estimate.py``).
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
    pending: _Pending | None = None  # the unverified batch
    shrink = 1.0
    fold_groups = view_folds(len(views), folds)
    passes = view_map_for(views, view_map).score_passes(progress)
    passes.start(scene, exact, background)
    if scores is not None and (len(scores) != len(fold_groups) or
                               any(s.contribution.shape != (scene.num_splats,) for s in scores)):
        raise ValueError(f"scores of {len(scores)} folds and {scores[0].contribution.size:,} splats for "
                         f"{len(fold_groups)} folds and a scene of {scene.num_splats:,}")
    slots: list[PartialScore] = list(scores) if scores is not None else []
    # what each fold's next pass checks against: set before each batch for the fold that checks it, or, with
    # verify_share 0 (beyond one fold), at each fold's own passes, so that a pass checks every batch since its
    # fold's last one together and no view is rendered for it
    windowed = verify_share == 0.0 and len(fold_groups) > 1
    checks: list[_Check | None] = [None] * len(fold_groups)
    if windowed and slots:  # given sums, some older than the scene: the folds' errors now are rendered
        checks = [_Check(FoldError.of_errors(passes.errors(work, index, enabled, g))) for g in fold_groups]
    bar = tqdm(range(iterations + 1), desc="cull", unit="pass", disable=not progress)
    for it in bar:
        last_pass = it == iterations
        desc = "final score" if last_pass else f"score {it + 1}/{iterations}"
        fold = it % len(fold_groups)
        if not slots:
            slots = [passes.partial(work, index, enabled, desc, g) for g in fold_groups]
            if windowed:
                checks = [_Check(FoldError.of(slot)) for slot in slots]
        elif last_pass and on_end is None:
            # the last pass only measures the last batch and the final PSNR: plain renders of the fold give both
            # (its per-splat sums, which no one reads after it, stay as they were)
            slots[fold] = _rendered(slots[fold], passes.errors(work, index, enabled, fold_groups[fold]))
        elif it > 0:
            slots[fold] = passes.partial(work, index, enabled, desc, fold_groups[fold])
        scores_now = _combined(slots)
        if report is None:
            start = scores_now.psnr(objective)
            report = CullReport(scene.num_splats, scene.num_splats, start, start)
        if pending is not None:
            batch, pending = pending, None
            log, check = batch.log, checks[fold]
            assert check is not None
            after = FoldError.of(slots[fold])
            change = real_change(after if check.rows is None else after.views(check.rows, check.before),
                                 check.before, objective)
            log.real_dmse, log.checked = change - check.measured, check.batches
            without = None  # the fold's errors with the batch put back, where they were rendered
            if verify and log.real_dmse > log.allowance and log.checked > 1:
                # the estimate leans on the other batches' costs measured on other folds: before the batch is put
                # back, its own cost on this fold is measured, exactly, from a render of the fold without it
                work.opacity_logits[batch.chosen] = batch.logits
                without = FoldError.of_errors(passes.errors(work, index, enabled | _mask(batch.chosen, enabled),
                                                            fold_groups[fold]))
                work.opacity_logits[batch.chosen] = DISABLED_LOGIT
                log.real_dmse, log.checked, log.rendered = real_change(after, without, objective), 1, True
            if verify and log.real_dmse > log.allowance:
                log.rejected = True
                work.opacity_logits[batch.chosen] = batch.logits
                enabled[batch.chosen] = True
                slots, scores_now = batch.slots, batch.scores
                shrink *= REJECT_SHRINK
                for other in checks:  # the batch never happened
                    if other is not None:
                        other.batches -= 1
                if windowed:  # this fold's errors on the scene put back, for its next check
                    checks[fold] = _Check(without if without is not None else FoldError.of_errors(
                        passes.errors(work, index, enabled, fold_groups[fold])))
            else:
                for f, other in enumerate(checks):
                    if other is not None and f != fold:
                        other.measured += log.real_dmse
                if windowed:
                    checks[fold] = _Check(after)
                shrink = min(1.0, 2.0 * shrink)
                if on_batch is not None:
                    on_batch(log.iteration, index[batch.chosen])
                last_pass = last_pass or (stop is not None and stop())
                if on_iteration is not None:
                    on_iteration(log.iteration, work.subset(enabled))
                if int((~enabled).sum()) > COMPACT_FRACTION * enabled.size:
                    work = work.subset(enabled)
                    index = index[enabled]
                    slots = [slot.subset(enabled) for slot in slots]
                    scores_now = scores_now.subset(enabled)
                    enabled = np.ones(work.num_splats, bool)
        bar.set_postfix(splats=int(enabled.sum()), psnr=f"{scores_now.psnr(objective):.2f}")
        if last_pass:
            break
        dmse = _masked_dmse(scores_now, enabled, objective)
        selection = dict(work=work, design=design, dmse_max=dmse_max, iterations_left=total - it, a=a,
                         shrink=shrink, strictness=strictness)
        chosen = _chosen(dmse, scores_now.contribution, **selection)
        if on_scores is not None:
            on_scores(it, work, enabled, scores_now, chosen,
                      functools.partial(_reselect, enabled=enabled, objective=objective, **selection))
        log = CullIteration(it, int(enabled.sum()), int(chosen.size),
                            float(dmse[chosen].sum()) if chosen.size else 0.0, None,
                            scores_now.psnr(objective),
                            chosen.size * dmse_max)
        report.iterations.append(log)
        if chosen.size == 0:  # no candidate left: every later pass would score this same scene
            log.real_dmse = 0.0
            break
        # what the fold the next pass scores shows before the batch: that pass's own sums with one fold (fresh
        # now), else a plain render of its views, or, windowed, its last measurement
        following = (it + 1) % len(fold_groups)
        if len(fold_groups) == 1:
            checks[0] = _Check(FoldError.of(slots[0]))
        elif not windowed:
            groups = fold_groups[following]
            checked = checked_groups(groups, verify_share)
            checks[following] = _Check(FoldError.of_errors(passes.errors(work, index, enabled, checked)),
                                       fold_rows(groups, checked, len(views)) if checked != groups else None)
        for check in checks:
            if check is not None:
                check.batches += 1
        pending = _Pending(chosen, work.opacity_logits[chosen].copy(), log, list(slots), scores_now)
        enabled[chosen] = False
        work.opacity_logits[chosen] = DISABLED_LOGIT
    assert report is not None
    final = work.subset(enabled)
    report.final_splats = final.num_splats
    report.final_psnr = scores_now.psnr(objective)
    order = np.argsort(index[enabled], kind="stable")
    if on_end is not None:
        on_end([slot.subset(enabled).subset(order) for slot in slots])
    return final.subset(order), report
