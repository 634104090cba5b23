"""Spherical-harmonics energy compaction and SH degree change after training (thesis chapter 7.4).

Per splat k and colour channel, the lighting coefficients L (M per channel) are replaced by the ridge solution

    L' = argmin_x ‖√W·(Y x − C)‖² + ‖Γ x‖²  =  (Yᵀ W Y + ΓᵀΓ)⁻¹ Yᵀ W C                 (Eq. 7.9, 7.11)

with one row per camera i that sees the splat: Y_i = SH basis at d_i = normalize(μ_k − c_i) (Eq. 7.8), C_i the
splat's colour for that camera as the original scene draws it, and Γ = √λ·diag(0, 1, …, 1) (Eq. 7.10: the DC
term is not regularised). The colour model is YCoCg (7.4.1 "Color model"). On top of the closed form:

- contribution weighting (Eq. 7.12–7.13): the rows are weighted by the splat's contribution to each camera (the
  weights and their normalisation: :mod:`splatpress.stages.observations`);
- the column rule (Eq. 7.14): AC column i is zeroed (L'_i = 0) when |cosine similarity| > α with an earlier
  column j < i of the weighted basis, cos(i, j) = (YᵀWY)_ij / √((YᵀWY)_ii (YᵀWY)_jj); every earlier column
  counts, kept or not, as the thesis states (the rule is not transitive);
- two-pass regularisation (7.4.1): the coefficients of the first solve that quantize to zero
  (q(x) = ⌊½ + x·PF⌋ = 0, Eq. 8.2 with the codec's AC precision factor) are forced to exactly zero in their channel
  and the remaining ones re-solved.

The target colours C are the original scene's colours as drawn: SH(d)·L + 0.5 clamped at 0 (the renderer's colour
rule, docs/rendering.md), minus the 0.5 offset, converted to YCoCg. A splat no camera sees keeps its DC coefficients
and loses its AC ones (the regulariser alone decides). Degree change uses the same solver with the lower degree's
basis fitted to the original degree's colours (:func:`change_degree`); raising the degree pads with zeros.

Everything per splat runs in float64 inside one numba kernel (:mod:`splatpress.stages.sh_solver`; the thesis
notes float32 instabilities when the model is barely regularised, 7.4.1); splats are independent and each is
computed in a fixed order, so the result is identical for any thread count.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from splatpress.defaults import AC_PF
from splatpress.scene import GaussianScene
from splatpress.sh import rgb_to_ycocg
from splatpress.stages.observations import ObservationBlocks, Observations
from splatpress.stages.sh_solver import gram_kernel, scene_kernel

F32 = np.float32

DEFAULT_LAMBDA = 1.0
DEFAULT_ALPHA = 0.9
#: λ of the degree change's fit (no column rule): a light ridge that keeps few-view splats from overfitting their
#: extra coefficients, which an unregularised fit does (``benchmarks/sh_compaction.py`` compares).
DEGREE_LAMBDA = 0.01


def tikhonov_diagonal(m: int, lam: float) -> np.ndarray:
    """diag(ΓᵀΓ) of Eq. 7.10: (0, λ, …, λ) for M = ``m`` coefficients per channel."""
    reg = np.full(m, float(lam))
    reg[0] = 0.0
    return reg


def check_parameters(lam: float, alpha: float) -> None:
    if not (math.isfinite(lam) and lam >= 0.0):
        raise ValueError(f"lambda must be a finite number >= 0, got {lam!r}")
    if not (0.0 < alpha <= 1.0):
        raise ValueError(f"alpha must lie in (0, 1] (1 turns the column rule off), got {alpha!r}")


def solve_normal_equations(gram: np.ndarray, rhs: np.ndarray, lam: float | np.ndarray = DEFAULT_LAMBDA,
                           alpha: float = DEFAULT_ALPHA, pf: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The batched solver on given normal equations: gram = YᵀWY (N, M, M), rhs = YᵀWC (N, M, 3).

    ``lam`` is λ of Eq. 7.10 (ΓᵀΓ = diag(0, λ, …, λ)) or the whole diagonal of ΓᵀΓ, (M,); ``alpha`` the column
    rule's threshold (Eq. 7.14; 1 turns it off); ``pf`` the AC precision factor of the second pass (None: one pass).
    Returns L' (N, M, 3) float64 and the number of AC columns the column rule removed per splat."""
    gram = np.ascontiguousarray(gram, np.float64)
    rhs = np.ascontiguousarray(rhs, np.float64)
    if gram.ndim != 3 or gram.shape[1] != gram.shape[2] or rhs.shape != (gram.shape[0], gram.shape[1], 3):
        raise ValueError(f"gram {gram.shape} and rhs {rhs.shape} must be (N, M, M) and (N, M, 3)")
    m = gram.shape[1]
    reg = tikhonov_diagonal(m, float(lam)) if np.ndim(lam) == 0 else np.asarray(lam, np.float64).reshape(m)
    check_parameters(float(reg.max(initial=0.0)), alpha)
    out = np.zeros_like(rhs)
    removed = np.zeros(gram.shape[0], np.int32)
    gram_kernel(gram, rhs, reg, float(alpha), 0.0 if pf is None else float(pf), out, removed,
                numba.get_num_threads())
    return out, removed


@dataclass
class FitResult:
    """A solved scene: ``sh`` (N, M', 3) float32 RGB; ``seen`` the splats some camera sees; ``column_rule`` the
    AC columns per splat the column rule removed (Eq. 7.14; M' − 1 for unseen splats); ``seconds`` the solver time."""

    sh: np.ndarray
    seen: np.ndarray
    column_rule: np.ndarray
    seconds: float


def _blocks(scene: GaussianScene, observations: Observations | ObservationBlocks) -> ObservationBlocks:
    """``observations`` as blocks: one :class:`Observations` is the block of every splat."""
    if isinstance(observations, Observations):
        if observations.num_splats != scene.num_splats:
            raise ValueError(f"observations are for {observations.num_splats} splats, the scene has "
                             f"{scene.num_splats}")
        return [(range(scene.num_splats), observations)]
    return observations


def fit_sh(scene: GaussianScene, observations: Observations | ObservationBlocks, degree: int | None = None,
           lam: float = DEFAULT_LAMBDA, alpha: float = DEFAULT_ALPHA, pf: float | None = None) -> FitResult:
    """Fit degree-``degree`` lighting coefficients (default: the scene's) to the scene's drawn colours at the
    observed directions: weighted ridge regression (Eq. 7.11–7.13) in YCoCg, column rule (7.14) and, with ``pf``,
    the two-pass regularisation. A splat no camera sees keeps its DC coefficients, its AC ones become zero.
    ``observations``: all of them, or blocks of consecutive splats (:func:`~splatpress.stages.observations.
    observe_blocks`), which must cover every splat in order."""
    degree = scene.sh_degree if degree is None else int(degree)
    if not 0 <= degree <= scene.sh_degree:
        raise ValueError(f"the solver fits degrees 0..{scene.sh_degree}, got {degree}")
    check_parameters(lam, alpha)
    m_out = (degree + 1) ** 2
    n = scene.num_splats
    out = np.empty((n, m_out, 3), F32)
    total = np.zeros(n, np.float64)
    removed = np.zeros(n, np.int32)
    seconds, covered = 0.0, 0
    for block, obs in _blocks(scene, observations):
        if block.start != covered or obs.num_splats != len(block):
            raise ValueError(f"observation block {block} does not continue from splat {covered}")
        covered = block.stop
        start = time.perf_counter()
        # chunks of splats are claimed by the threads one at a time (splatpress.kernels.schedule), so a core shared
        # with another process does not hold the others up; every splat is solved alone, so the result is the
        # same for any schedule and any blocks
        rows = slice(block.start, block.stop)
        scene_kernel(scene.means[rows], scene.sh[rows], obs.centres, obs.ptr, obs.index, obs.weight, m_out,
                     tikhonov_diagonal(m_out, lam), float(alpha), 0.0 if pf is None else float(pf), out[rows],
                     total[rows], removed[rows], numba.get_num_threads())
        seconds += time.perf_counter() - start
    if covered != n:
        raise ValueError(f"the observations cover {covered} splats, the scene has {n}")
    return FitResult(out, total > 0.0, removed, seconds)


def compact(scene: GaussianScene, observations: Observations | ObservationBlocks, lam: float = DEFAULT_LAMBDA,
            alpha: float = DEFAULT_ALPHA, ac_pf: float = AC_PF, two_pass: bool = True
            ) -> tuple[GaussianScene, FitResult]:
    """SH energy compaction of every splat (thesis 7.4): a copy of ``scene`` with compacted lighting coefficients.

    ``ac_pf``: the AC precision factor whose zeros the second pass enforces (pass the codec's; the default is the
    codec's default, :data:`splatpress.defaults.AC_PF`). A degree-0 scene has nothing to compact and is returned
    as is."""
    pf = float(ac_pf)
    out = scene.copy()
    if scene.sh_degree == 0:
        check_parameters(lam, alpha)
        seen = np.zeros(scene.num_splats, bool)
        for block, obs in _blocks(scene, observations):
            seen[block.start:block.stop] = obs.total_weight() > 0
        return out, FitResult(out.sh.copy(), seen, np.zeros(scene.num_splats, np.int32), 0.0)
    result = fit_sh(scene, observations, lam=lam, alpha=alpha, pf=pf if two_pass else None)
    out.sh = result.sh
    return out, result


def pad_degree(scene: GaussianScene, degree: int) -> GaussianScene:
    """``scene`` at a higher (or equal) SH degree: the new coefficients are zero, the colours unchanged."""
    if degree < scene.sh_degree or degree > 3:
        raise ValueError(f"pad to a degree between {scene.sh_degree} and 3, got {degree}")
    out = scene.copy()
    sh = np.zeros((scene.num_splats, (degree + 1) ** 2, 3), F32)
    sh[:, : scene.sh.shape[1]] = scene.sh
    out.sh = sh
    return out


def truncate_degree(scene: GaussianScene, degree: int) -> GaussianScene:
    """``scene`` with the coefficients above ``degree`` dropped (the plain truncation)."""
    if not 0 <= degree <= scene.sh_degree:
        raise ValueError(f"truncate to a degree between 0 and {scene.sh_degree}, got {degree}")
    out = scene.copy()
    out.sh = np.ascontiguousarray(scene.sh[:, : (degree + 1) ** 2])
    return out


def change_degree(scene: GaussianScene, degree: int, observations: Observations | ObservationBlocks | None = None,
                  lam: float = DEGREE_LAMBDA, alpha: float = 1.0) -> tuple[GaussianScene, FitResult | None]:
    """``scene`` at SH ``degree``: lower degrees by fitting the lower basis to the original colours at the observed
    directions (:func:`fit_sh`, needs ``observations``), higher degrees by zero padding."""
    if not 0 <= degree <= 3:
        raise ValueError(f"SH degree must be 0..3, got {degree}")
    if degree >= scene.sh_degree:
        return pad_degree(scene, degree), None
    if observations is None:
        raise ValueError("lowering the SH degree needs observations (cameras and contributions)")
    result = fit_sh(scene, observations, degree=degree, lam=lam, alpha=alpha)
    out = scene.copy()
    out.sh = result.sh
    return out, result


# ---------------------------------------------------------------------------------------------------------------
# Measures of the AC coefficients (thesis 7.5).
# ---------------------------------------------------------------------------------------------------------------

CHANNELS = ("Y", "Co", "Cg")


def ac_zero_fraction(sh: np.ndarray, pf: float = AC_PF) -> dict[str, float]:
    """Fraction of AC coefficients that quantize to zero in YCoCg (q(x) = ⌊½ + x·PF⌋ = 0, Eq. 8.2; ``pf`` defaults
    to the codec's default AC precision factor): overall and per Y, Co, Cg channel."""
    pf = float(pf)
    ac = rgb_to_ycocg(np.asarray(sh, np.float64)[:, 1:])
    if ac.size == 0:
        return {"all": 1.0, **{c: 1.0 for c in CHANNELS}}
    zero = np.floor(0.5 + ac * pf) == 0.0
    return {"all": float(zero.mean()), **{c: float(zero[..., i].mean()) for i, c in enumerate(CHANNELS)}}


def mean_ac_norm(sh: np.ndarray) -> float:
    """The mean over splats of the L2 norm of the AC coefficients (all channels, in YCoCg)."""
    ac = rgb_to_ycocg(np.asarray(sh, np.float64)[:, 1:])
    if ac.shape[0] == 0:
        return 0.0
    return float(np.sqrt((ac * ac).sum(axis=(1, 2))).mean())
