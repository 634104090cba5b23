"""Colour compensation after culling: the least-squares base colours for the geometry left (beyond the thesis).

With the geometry fixed, a render is linear in the splats' colours: pixel p of view v is
C_v(p) = Σ_k w_vk(p)·c_vk + T_N·bg with the compositing weights w = T_k·α_k (thesis Eq. 3.4–3.6). Changing
every splat's DC coefficient by δ_k / C0 changes its colour by δ_k in every view (Eq. 3.7–3.8, where the colour is
not clamped at 0) and the image by W_v·δ. The fit solves the weighted ridge problem

    min_δ  Σ_v ω_v ‖W_v δ − r_v‖² + λ Σ_k s_k ‖δ_k‖²,   r_v = ref_v − clip(C_v),   s_k = Σ_v ω_v Σ_p w_vk(p),

whose normal equations (Σ_v ω_v W_vᵀW_v + λ·diag(s)) δ = Σ_v ω_v W_vᵀ r_v are solved by conjugate gradients
preconditioned with diag(s): W_vᵀr_v, s and every product W_vᵀW_v·x come from one pass of
:func:`splatpress.render.colour_pass.colour_pass` per view (a render with the colours, and its transpose). W_v
does not change during the solve, so the right-hand side's pass keeps each view's log of blends
(:class:`~splatpress.render.colour_pass.ColourLog`) in a per-process arena
(:mod:`splatpress.stages.colour_logs`), and the
products of the views whose logs fitted walk the log instead of rendering again: the same sums, bit for bit.
The view weights follow culling's objective: ω_v = 1 for the pooled MSE; for the mean per-view ln MSE,
ω_v = 1/SE_v, its second-order model (Δ ln SE_v ≈ ΔSE_v / SE_v). The ridge s_k holds back the splats the views
barely see. No step size and no training loop: the quadratic is solved, and the result is kept only if it lowers
the objective's real error (renders clamped to [0, 1]).

Why: culling removes splats whose colours their neighbours' colours were trained beside; once they are gone the
neighbours' colours are no longer the best ones for the references. Weighting the views by
ω_v = 1/SE_v rather than 1 follows culling's per-view objective; ``benchmarks/cull_baselines.py`` measures the
fit's gain after culling (docs/results.md).
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from tqdm import tqdm

from splatpress.cameras import View
from splatpress.render.colour_pass import colour_pass
from splatpress.render.project import project
from splatpress.scene import GaussianScene
from splatpress.sh import C0
from splatpress.stages.colour_logs import LOG_BYTES, LogArena
from splatpress.stages.scale_fit import FIT_MSE_FLOOR, objective_error
from splatpress.stages.scores import OBJECTIVES, image_error, view_errors
from splatpress.stages.view_map import ViewMap, view_map_for

#: λ of the ridge, relative to each splat's (weighted) contribution s_k: a smaller λ fits the references more
#: closely and needs more conjugate-gradient iterations.
RIDGE = 0.03
#: Conjugate-gradient iterations at most, and the relative residual ‖r‖/‖b‖ at which they stop. Each iteration
#: is a colour pass of every reference (or a walk over its kept log); the first few take most of the gain (CG
#: reduces the largest error components first), so the cap is low. It was chosen on the trained fixtures'
#: encodes, where a higher cap changed neither the splats culling removes nor the test PSNR beyond a run's noise.
ITERATIONS = 4
TOLERANCE = 0.02
_ARENA = LogArena(LOG_BYTES)  # this process's logs of the fit under way


@dataclass
class ColourFit:
    """What the fit did: CG iterations run, final relative residual, the objective's error before and after
    (pooled MSE or the views' geometric-mean MSE, as :func:`splatpress.stages.scale_fit.reference_error`), whether the
    new colours were kept, and the mean |δ| over splats and channels (colour units, 0–1)."""

    iterations: int
    residual: float
    error_before: float
    error_after: float
    accepted: bool
    mean_change: float

    @property
    def gain_db(self) -> float:
        """10·log10(before/after) when the colours were kept, else 0."""
        if not self.accepted or self.error_after <= 0.0 or self.error_before <= 0.0:
            return 0.0
        return 10.0 * math.log10(self.error_before / self.error_after)


def with_colour_change(scene: GaussianScene, delta: np.ndarray) -> GaussianScene:
    """``scene`` with δ (N, 3), in colour units, added to every splat's base colour (DC coefficient += δ / C0)."""
    sh = scene.sh.copy()
    sh[:, 0, :] = (sh[:, 0, :].astype(np.float64) + np.asarray(delta, np.float64) / C0).astype(np.float32)
    return replace(scene, sh=sh)


def _view_weight(se: float, values: int, objective: str) -> float:
    """ω_v: 1 (pooled) or 1/SE_v (views; SE_v floored at ``FIT_MSE_FLOOR`` per value, as in
    :func:`reference_error`, so that an exact view gets a finite weight)."""
    return 1.0 if objective == "pooled" else 1.0 / max(se, FIT_MSE_FLOOR * values)


@dataclass
class ColourSums:
    """The fit's right-hand side over some views: Σ ω_v W_vᵀ r_v, the ridge's Σ ω_v W_vᵀ 1, and each view's
    (squared error, values) and ω_v, in view order."""

    rhs: np.ndarray
    seen: np.ndarray
    errors: list[tuple[float, int]]
    weights: list[float]

    def __add__(self, other: ColourSums) -> ColourSums:
        return ColourSums(self.rhs + other.rhs, self.seen + other.seen, self.errors + other.errors,
                          self.weights + other.weights)


def _colour_sums(scene: GaussianScene, views: Sequence[View], first: int, objective: str,
                 background: np.ndarray | None, token: str) -> ColourSums:
    """A :mod:`~splatpress.stages.view_map` task: the group's residuals against renders on ``background``,
    weights and right-hand sides; each view's log kept for fit ``token`` where it fits."""
    n = scene.num_splats
    sums = ColourSums(np.zeros((n, 3)), np.zeros((n, 3)), [], [])
    for i, (camera, image) in enumerate(views):
        view = colour_pass(scene, camera, background=background, image=image, log_into=_ARENA.lend(token))
        _ARENA.keep(token, first + i, view.log)
        values = camera.width * camera.height * 3
        weight = _view_weight(view.squared_error, values, objective)
        sums.errors.append((view.squared_error, values))
        sums.weights.append(weight)
        sums.rhs += weight * view.transpose
        sums.seen += weight * view.weight[:, None]
    return sums


def _normal_products(scene: GaussianScene, views: Sequence[View], first: int, x: np.ndarray,
                     weights: np.ndarray, token: str) -> np.ndarray:
    """A :mod:`~splatpress.stages.view_map` task: Σ_v ω_v W_vᵀ W_v x over the group (the colours ``x`` rendered
    alone, on black, and taken back through the transpose: from the view's kept log, else one colour pass)."""
    out = np.zeros((scene.num_splats, 3))
    for i, (camera, _) in enumerate(views):
        log = _ARENA.log(token, first + i)
        view = colour_pass(scene, camera, colours=x) if log is None else log.normal_pass(x)
        out += weights[first + i] * view.transpose
    return out


def _changed_errors(scene: GaussianScene, views: Sequence[View], first: int, delta: np.ndarray,
                    background: np.ndarray | None, token: str) -> list[tuple[float, int]]:
    """A :mod:`~splatpress.stages.view_map` task: the group's view errors with the colour change applied (from
    the view's kept log and the changed scene's colours, else a render: the same image either way)."""
    changed = with_colour_change(scene, delta)
    errors = []
    for i, view in enumerate(views):
        log = _ARENA.log(token, first + i)
        if log is None:
            errors += view_errors(changed, [view], background)
        else:
            errors.append(image_error(log.image(project(changed, view[0]).colors, background), view[1]))
    return errors


def _release_logs(scene: GaussianScene, views: Sequence[View], first: int, token: str) -> int:
    """A :mod:`~splatpress.stages.view_map` task: fit ``token`` is over in the process the group ran in."""
    _ARENA.release(token)
    return 0


def fit_colours(scene: GaussianScene, views: Sequence[View], objective: str = "views",
                ridge: float = RIDGE, iterations: int = ITERATIONS, tolerance: float = TOLERANCE,
                progress: bool = True, background: np.ndarray | None = None,
                view_map: ViewMap | None = None) -> tuple[GaussianScene, ColourFit]:
    """Solve the module's ridge problem for the base-colour change δ and return the scene with it (or ``scene``
    itself when it would not lower the objective's error) and what happened.

    The residual is taken against renders on ``background`` (None: black), the references' own; the normal
    operator renders the colours alone on black, since C = A·c + T_N·bg is affine in c and A is its linear part.

    Deterministic for any thread count and wherever ``view_map`` runs the views (None: in this process): the
    colour pass is, the views' sums are added in the view map's fixed tree, and the
    solver is plain float64 numpy in a fixed order.
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, not {objective!r}")
    n = scene.num_splats
    views_at = view_map_for(views, view_map)
    held = views_at.hold(scene)
    bar = tqdm(total=len(views) * (iterations + 1), desc="colour compensation", unit="view", disable=not progress)
    token = uuid.uuid4().hex  # names this fit's logs in every process the views are in
    try:
        sums = views_at.map_reduce(_colour_sums, held, objective, background, token, seen=bar.update)
        weights = np.asarray(sums.weights)
        rhs, seen = sums.rhs, sums.seen
        before = objective_error(sums.errors, objective)
        reg = ridge * seen
        inverse = np.where(seen > 0.0, 1.0 / np.where(seen > 0.0, seen, 1.0), 0.0)  # Jacobi on diag(s)

        def normal_operator(x: np.ndarray) -> np.ndarray:
            return reg * x + views_at.map_reduce(_normal_products, held, x, weights, token, seen=bar.update)

        delta = np.zeros((n, 3))
        r = rhs.copy()
        z = inverse * r
        p = z.copy()
        rz = float((r * z).sum())
        norm_b = float(np.sqrt((rhs ** 2).sum()))
        done, rel = 0, (0.0 if norm_b == 0.0 else 1.0)
        while done < iterations and norm_b > 0.0 and rel > tolerance:
            q = normal_operator(p)
            curvature = float((p * q).sum())
            if not curvature > 0.0:
                break
            step = rz / curvature
            delta += step * p
            r -= step * q
            done += 1
            rel = float(np.sqrt((r ** 2).sum())) / norm_b
            z = inverse * r
            rz_next = float((r * z).sum())
            p = z + (rz_next / rz) * p
            rz = rz_next
        bar.close()
        if done == 0:
            return scene, ColourFit(0, rel, before, before, False, 0.0)
        fitted = with_colour_change(scene, delta)
        after = objective_error(views_at.map_reduce(_changed_errors, held, delta, background, token), objective)
        accepted = after < before
        fit = ColourFit(done, rel, before, after, accepted, float(np.abs(delta).mean()))
        return (fitted if accepted else scene), fit
    finally:
        views_at.map_reduce(_release_logs, held, token)
