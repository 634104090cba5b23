"""Culling's selection rules (thesis 6.3): which splats one iteration removes, given each splat's ΔMSE and
contribution.

- design 1 (6.3.1): candidates C = {j : ΔMSE_j < ΔMSE_MAX}, a budget of Eq. 6.11, and the candidates taken in
  ascending m(ΔMSE_j / ΔMSE_MAX) (Eq. 6.13) until their contribution reaches it (Eq. 6.12);
- design 2 (6.3.2): as many candidates as possible that are pairwise far apart in space, through a k-d tree
  (Eq. 6.14).

The controller that scores, selects, verifies and removes is :func:`splatpress.stages.cull.cull`.
"""

from __future__ import annotations

import numpy as np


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
