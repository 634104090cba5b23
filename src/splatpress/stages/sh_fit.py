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

Everything per splat runs in float64 inside one numba kernel (the thesis notes float32 instabilities when the
model is barely regularised, 7.4.1); splats are independent and each is computed in a fixed order, so the result
is identical for any thread count.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np
from numba import prange

from splatpress.defaults import AC_PF
from splatpress.kernels.schedule import claim
from splatpress.scene import GaussianScene
from splatpress.sh import C0, C1, C2, C3, rgb_to_ycocg
from splatpress.stages.observations import Observations

F32 = np.float32

DEFAULT_LAMBDA = 1.0
DEFAULT_ALPHA = 0.9
#: λ of the degree change's fit (no column rule): a light ridge that keeps few-view splats from overfitting their
#: extra coefficients, which an unregularised fit does (``benchmarks/sh_compaction.py`` compares).
DEGREE_LAMBDA = 0.01
#: A column whose weighted squared norm is below this fraction of the largest one is treated as zero (no data).
_ZERO_COLUMN = 1e-12
#: A Cholesky pivot below this fraction of its diagonal entry marks the column as dependent on the kept ones.
_PIVOT_TOL = 1e-12
_CHUNK = 256


# ---------------------------------------------------------------------------------------------------------------
# The solver (Eq. 7.11 with 7.12–7.14 and the two passes), one splat at a time inside parallel kernels.
# ---------------------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _solve_kept(A, b, m, reg, keep, ch0, ch1, x, L, idx) -> None:
    """x[kept, ch0:ch1] = (A + diag(reg))_kept⁻¹ b[kept, ch0:ch1] by Cholesky, x[not kept, ch0:ch1] = 0.

    A pivot that vanishes (a column dependent on the kept columns before it, possible only where reg = 0) drops
    that column too: its coefficient is 0, as if it had not been kept."""
    s = 0
    for i in range(m):
        if keep[i]:
            idx[s] = i
            s += 1
        for c in range(ch0, ch1):
            x[i, c] = 0.0
    for p in range(s):
        ip = idx[p]
        for q in range(p + 1):
            L[p, q] = A[ip, idx[q]]
        L[p, p] += reg[ip]
    for p in range(s):
        ip = idx[p]
        d = L[p, p]
        for q in range(p):
            d -= L[p, q] * L[p, q]
        if not d > _PIVOT_TOL * (A[ip, ip] + reg[ip]):
            # dependent: a unit pivot with zero off-diagonals and a zero right-hand side gives a zero coefficient
            for q in range(p):
                L[p, q] = 0.0
            L[p, p] = 1.0
            for r in range(p + 1, s):
                L[r, p] = 0.0
            idx[p] = -1 - ip
            continue
        d = math.sqrt(d)
        L[p, p] = d
        for r in range(p + 1, s):
            v = L[r, p]
            for q in range(p):
                v -= L[r, q] * L[p, q]
            L[r, p] = v / d
    for c in range(ch0, ch1):
        # forward: L z = b, z kept in x[idx]
        for p in range(s):
            ip = idx[p]
            if ip < 0:
                continue
            v = b[ip, c]
            for q in range(p):
                iq = idx[q]
                if iq >= 0:
                    v -= L[p, q] * x[iq, c]
            x[ip, c] = v / L[p, p]
        # backward: Lᵀ x = z
        for p in range(s - 1, -1, -1):
            ip = idx[p]
            if ip < 0:
                continue
            v = x[ip, c]
            for r in range(p + 1, s):
                ir = idx[r]
                if ir >= 0:
                    v -= L[r, p] * x[ir, c]
            x[ip, c] = v / L[p, p]


@numba.njit(cache=True, inline="always")
def _quantizes_to_zero(v, pf) -> bool:
    return math.floor(0.5 + v * pf) == 0.0


@numba.njit(cache=True)
def _fit(A, b, m, reg, alpha, pf, x, keep, keep_c, L, idx) -> int:
    """Solve one splat from its normal equations: A = YᵀWY (m, m), b = YᵀWC (m, 3) → x (m, 3).

    Column rule (Eq. 7.14) when ``alpha`` < 1, closed form (Eq. 7.11) with ΓᵀΓ = diag(reg), then, when ``pf`` > 0,
    the second pass: per channel, the AC coefficients that quantize to zero are forced to zero and the rest
    re-solved. Returns the number of AC columns the column rule removed (zero-norm columns included)."""
    dmax = 0.0
    for i in range(m):
        dmax = max(dmax, A[i, i])
    removed = 0
    for i in range(m):
        keep[i] = A[i, i] > _ZERO_COLUMN * dmax or (i == 0 and A[0, 0] > 0.0)
        if i > 0 and not keep[i]:
            removed += 1
    if alpha < 1.0:
        for i in range(1, m):
            if not keep[i]:
                continue
            for j in range(i):
                if not A[j, j] > _ZERO_COLUMN * dmax:
                    continue  # a column without data has no direction
                if abs(A[i, j]) > alpha * math.sqrt(A[i, i] * A[j, j]):
                    keep[i] = False
                    removed += 1
                    break
    _solve_kept(A, b, m, reg, keep, 0, 3, x, L, idx)
    if pf > 0.0:
        for c in range(3):
            changed = False
            keep_c[0] = keep[0]
            for i in range(1, m):
                keep_c[i] = keep[i] and not _quantizes_to_zero(x[i, c], pf)
                changed = changed or (keep[i] and not keep_c[i])
            if changed:
                _solve_kept(A, b, m, reg, keep_c, c, c + 1, x, L, idx)
    return removed


_GRAM_BLOCK = 64  # splats per claimed block


@numba.njit(parallel=True, cache=True)
def _gram_kernel(gram, rhs, reg, alpha, pf, out, removed, lanes):
    n, m = gram.shape[0], gram.shape[1]
    n_blocks = (n + _GRAM_BLOCK - 1) // _GRAM_BLOCK
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        keep = np.empty(m, np.bool_)
        keep_c = np.empty(m, np.bool_)
        L = np.empty((m, m), np.float64)
        idx = np.empty(m, np.int64)
        x = np.empty((m, 3), np.float64)
        while True:
            blk = claim(next_item)
            if blk >= n_blocks:
                break
            for k in range(blk * _GRAM_BLOCK, min(n, (blk + 1) * _GRAM_BLOCK)):
                removed[k] = _fit(gram[k], rhs[k], m, reg, alpha, pf, x, keep, keep_c, L, idx)
                out[k] = x


@numba.njit(cache=True, fastmath={"contract"})
def _rows(dx, dy, dz, w, rows, m_in, m_out, sh, k, Y, Yw, T) -> None:
    """The weighted system of splat k over its ``rows`` observations, one row per column of the outputs: the basis
    Y (m_in, rows) at the unit directions (Eq. 7.8), Yw = Y·w for the first m_out functions, and T (3, rows) the
    colours the original draws (SH·L + 0.5 clamped at 0) minus 0.5, in YCoCg (the targets C)."""
    for r in range(rows):
        x, y, z = dx[r], dy[r], dz[r]
        n = math.sqrt(x * x + y * y + z * z)
        if n > 0.0:
            x, y, z = x / n, y / n, z / n
        Y[0, r] = C0
        if m_in > 1:
            Y[1, r] = -C1 * y
            Y[2, r] = C1 * z
            Y[3, r] = -C1 * x
        if m_in > 4:
            xx, yy, zz = x * x, y * y, z * z
            xy, yz, xz = x * y, y * z, x * z
            Y[4, r] = C2[0] * xy
            Y[5, r] = C2[1] * yz
            Y[6, r] = C2[2] * (2.0 * zz - xx - yy)
            Y[7, r] = C2[3] * xz
            Y[8, r] = C2[4] * (xx - yy)
            if m_in > 9:
                Y[9, r] = C3[0] * y * (3.0 * xx - yy)
                Y[10, r] = C3[1] * xy * z
                Y[11, r] = C3[2] * y * (4.0 * zz - xx - yy)
                Y[12, r] = C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy)
                Y[13, r] = C3[4] * x * (4.0 * zz - xx - yy)
                Y[14, r] = C3[5] * z * (xx - yy)
                Y[15, r] = C3[6] * x * (xx - 3.0 * yy)
    for c in range(3):
        for r in range(rows):
            T[c, r] = 0.0
    for l in range(m_in):
        s0, s1, s2 = float(sh[k, l, 0]), float(sh[k, l, 1]), float(sh[k, l, 2])
        for r in range(rows):
            T[0, r] += Y[l, r] * s0
            T[1, r] += Y[l, r] * s1
            T[2, r] += Y[l, r] * s2
    for r in range(rows):
        red = max(T[0, r] + 0.5, 0.0) - 0.5
        green = max(T[1, r] + 0.5, 0.0) - 0.5
        blue = max(T[2, r] + 0.5, 0.0) - 0.5
        T[0, r] = 0.25 * red + 0.5 * green + 0.25 * blue
        T[1, r] = 0.5 * red - 0.5 * blue
        T[2, r] = -0.25 * red + 0.5 * green - 0.25 * blue
    for i in range(m_out):
        for r in range(rows):
            Yw[i, r] = Y[i, r] * w[r]


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def _normal_equations(Y, Yw, T, rows, m, A, b) -> None:
    """A = Yᵀ W Y (m, m) and b = Yᵀ W C (m, 3) from the row-major outputs of :func:`_rows` (sums over the rows
    reassociated, so they vectorise; the same code path for every splat and thread count)."""
    for i in range(m):
        for j in range(i, m):
            acc = 0.0
            for r in range(rows):
                acc += Yw[i, r] * Y[j, r]
            A[i, j] = acc
            A[j, i] = acc
        for c in range(3):
            acc = 0.0
            for r in range(rows):
                acc += Yw[i, r] * T[c, r]
            b[i, c] = acc


@numba.njit(parallel=True, cache=True)
def _scene_kernel(means, sh, centres, ptr, index, weight, m_out, reg, alpha, pf, out, total, removed, lanes):
    """Per splat: gather the cameras that see it, build A = Σ_i w_i y_i y_iᵀ and b = Σ_i w_i y_i c_iᵀ (the weighted
    Eq. 7.8 system, never stored for more than one splat), then :func:`_fit` in YCoCg; ``out`` gets RGB."""
    n = means.shape[0]
    m_in = sh.shape[1]
    n_cam = centres.shape[0]
    n_chunks = (n + _CHUNK - 1) // _CHUNK
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        # scratch for one splat's system, allocated once per lane and overwritten for every splat
        cursor = np.empty(n_cam, np.int64)
        dx = np.empty(n_cam, np.float64)
        dy = np.empty(n_cam, np.float64)
        dz = np.empty(n_cam, np.float64)
        w = np.empty(n_cam, np.float64)
        Y = np.empty((16, n_cam), np.float64)
        Yw = np.empty((16, n_cam), np.float64)
        T = np.empty((3, n_cam), np.float64)
        A = np.empty((m_out, m_out), np.float64)
        b = np.empty((m_out, 3), np.float64)
        keep = np.empty(m_out, np.bool_)
        keep_c = np.empty(m_out, np.bool_)
        L = np.empty((m_out, m_out), np.float64)
        idx = np.empty(m_out, np.int64)
        x = np.empty((m_out, 3), np.float64)
        while True:
            ci = claim(next_item)
            if ci >= n_chunks:
                break
            k0 = ci * _CHUNK
            k1 = min(n, k0 + _CHUNK)
            for c in range(n_cam):
                cursor[c] = ptr[c] + np.searchsorted(index[ptr[c]:ptr[c + 1]], k0)
            for k in range(k0, k1):
                mx, my, mz = float(means[k, 0]), float(means[k, 1]), float(means[k, 2])
                rows = 0
                wsum = 0.0
                for c in range(n_cam):
                    p = cursor[c]
                    if p >= ptr[c + 1] or index[p] != k:
                        continue
                    cursor[c] = p + 1
                    dx[rows] = mx - centres[c, 0]
                    dy[rows] = my - centres[c, 1]
                    dz[rows] = mz - centres[c, 2]
                    w[rows] = float(weight[p])
                    wsum += w[rows]
                    rows += 1
                total[k] = wsum
                if wsum <= 0.0:  # no data: the DC stays, the regulariser zeroes the AC
                    for i in range(m_out):
                        for c in range(3):
                            out[k, i, c] = sh[k, 0, c] if i == 0 else 0.0
                    removed[k] = m_out - 1
                    continue
                _rows(dx, dy, dz, w, rows, m_in, m_out, sh, k, Y, Yw, T)
                _normal_equations(Y, Yw, T, rows, m_out, A, b)
                removed[k] = _fit(A, b, m_out, reg, alpha, pf, x, keep, keep_c, L, idx)
                for i in range(m_out):  # YCoCg -> RGB (splatpress.sh.ycocg_to_rgb)
                    tmp = x[i, 0] - x[i, 2]
                    out[k, i, 0] = tmp + x[i, 1]
                    out[k, i, 1] = x[i, 0] + x[i, 2]
                    out[k, i, 2] = tmp - x[i, 1]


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
    _gram_kernel(gram, rhs, reg, float(alpha), 0.0 if pf is None else float(pf), out, removed,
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


def fit_sh(scene: GaussianScene, observations: Observations, degree: int | None = None,
           lam: float = DEFAULT_LAMBDA, alpha: float = DEFAULT_ALPHA, pf: float | None = None) -> FitResult:
    """Fit degree-``degree`` lighting coefficients (default: the scene's) to the scene's drawn colours at the
    observed directions: weighted ridge regression (Eq. 7.11–7.13) in YCoCg, column rule (7.14) and, with ``pf``,
    the two-pass regularisation. A splat no camera sees keeps its DC coefficients, its AC ones become zero."""
    if observations.num_splats != scene.num_splats:
        raise ValueError(f"observations are for {observations.num_splats} splats, the scene has {scene.num_splats}")
    degree = scene.sh_degree if degree is None else int(degree)
    if not 0 <= degree <= scene.sh_degree:
        raise ValueError(f"the solver fits degrees 0..{scene.sh_degree}, got {degree}")
    check_parameters(lam, alpha)
    m_out = (degree + 1) ** 2
    n = scene.num_splats
    out = np.empty((n, m_out, 3), F32)
    total = np.zeros(n, np.float64)
    removed = np.zeros(n, np.int32)
    start = time.perf_counter()
    # chunks of splats are claimed by the threads one at a time (splatpress.kernels.schedule), so a core shared
    # with another process does not hold the others up; every splat is solved alone, so the result is the same
    # for any schedule
    _scene_kernel(scene.means, scene.sh, observations.centres, observations.ptr, observations.index,
                  observations.weight, m_out, tikhonov_diagonal(m_out, lam), float(alpha),
                  0.0 if pf is None else float(pf), out, total, removed, numba.get_num_threads())
    seconds = time.perf_counter() - start
    return FitResult(out, total > 0.0, removed, seconds)


def compact(scene: GaussianScene, observations: Observations, lam: float = DEFAULT_LAMBDA,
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
        return out, FitResult(out.sh.copy(), observations.total_weight() > 0, np.zeros(scene.num_splats, np.int32),
                              0.0)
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


def change_degree(scene: GaussianScene, degree: int, observations: Observations | None = None,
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
