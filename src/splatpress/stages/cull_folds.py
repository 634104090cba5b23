"""Culling's view folds (:func:`splatpress.stages.cull.cull`'s ``folds`` and ``verify_share``): which views a
pass scores, which it renders to check a batch, and what those views show of the batch's cost.

Fold f of k holds the view groups f, f + k, f + 2k, … (groups of :data:`~splatpress.stages.scores.GROUP_VIEWS`
consecutive views), so that each fold samples the whole camera path; the groups that check a batch are every
⌈1/share⌉-th group of the next fold, spread along it the same way. A batch's real cost is the objective's change on
those views (:func:`real_change`): the pooled MSE's, or M·Δ(mean ln MSE_v) for the per-view objective, in the units
of the estimate it is checked against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from splatpress.stages.scores import VIEW_MSE_FLOOR, PartialScore, view_groups


def view_folds(count: int, folds: int) -> list[list[int]]:
    """The folds of ``count`` views' groups (:func:`view_groups`): fold f holds groups f, f + k, f + 2k, … (k
    ``folds``, at most one per group), so that each fold samples the whole camera path."""
    groups = len(view_groups(count))
    k = max(1, min(int(folds), groups))
    return [list(range(f, groups, k)) for f in range(k)]


def checked_groups(fold: Sequence[int], share: float) -> list[int]:
    """The groups of ``fold`` that verify a batch at ``share`` of them: every ⌈1/share⌉-th from its first (at
    least one; all of them at a share of 1), so that they spread along the camera path as the fold does."""
    if not 0.0 < share <= 1.0:
        raise ValueError(f"the verified share of a fold must be in (0, 1], not {share}")
    return list(fold[::max(1, math.ceil(1.0 / share - 1e-9))])


def fold_rows(fold: Sequence[int], checked: Sequence[int], count: int) -> np.ndarray:
    """The positions, in the per-view list of a pass over ``fold``'s groups of ``count`` views, of the views of
    the ``checked`` groups."""
    every = view_groups(count)
    starts = np.cumsum([0] + [len(every[g]) for g in fold])
    return np.concatenate([np.arange(starts[i], starts[i + 1]) for i, g in enumerate(fold) if g in checked])


@dataclass
class FoldError:
    """What some views show of a scene: each one's MSE, and their squared error and values summed (the pooled
    MSE's parts) — from a score pass's sums, or from plain renders (:meth:`of_errors`)."""

    view_mse: np.ndarray
    squared_error: float
    values: int

    @classmethod
    def of(cls, part: PartialScore) -> FoldError:
        return cls(part.view_mse, part.squared_error, part.values)

    @classmethod
    def of_errors(cls, errors: Sequence[tuple[float, int]]) -> FoldError:
        counts = np.asarray([n for _, n in errors], np.int64)
        return cls(np.asarray([se / max(n, 1) for se, n in errors], np.float64),
                   float(sum(se for se, _ in errors)), int(counts.sum()), counts)

    counts: np.ndarray | None = None  # each view's values (from plain renders)

    def views(self, rows: np.ndarray, like: FoldError) -> FoldError:
        """These errors on the views at ``rows`` alone, which ``like`` (plain renders of them) has the values of."""
        assert like.counts is not None
        mse = self.view_mse[rows]
        return FoldError(mse, float((mse * like.counts).sum()), int(like.counts.sum()), like.counts)

    def objective(self, objective: str) -> float:
        """The pooled MSE, or the geometric mean of the per-view MSEs (floored as :class:`SceneScore`'s)."""
        if objective == "pooled":
            return self.squared_error / max(self.values, 1)
        if self.view_mse.size == 0:
            return 0.0
        return float(np.exp(np.mean(np.log(np.maximum(self.view_mse, VIEW_MSE_FLOOR)))))


def real_change(after: FoldError, before: FoldError, objective: str) -> float:
    """The measured cost of a batch, in the units of its estimate: the pooled MSE's change, or M·Δ(mean ln MSE_v)
    (M the geometric-mean MSE before; the estimate of :meth:`SceneScore.objective_dmse` is its first order), on
    the views of one fold (all of them with one fold)."""
    m0, m1 = before.objective(objective), after.objective(objective)
    if objective == "pooled":
        return m1 - m0
    return m0 * math.log(m1 / m0) if m0 > 0 and m1 > 0 else m1 - m0
