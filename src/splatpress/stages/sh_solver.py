"""The solver of SH energy compaction: per splat, the weighted ridge regression of thesis Eq. 7.9–7.14 in numba.

For splat k, :func:`scene_kernel` builds the rows of Eq. 7.8 (the SH basis at each observing camera's direction,
weighted by the row weights of :mod:`splatpress.stages.observations`, the target the scene's drawn colour in
YCoCg), the normal equations YᵀWY + ΓᵀΓ and YᵀWC (Eq. 7.10–7.13), and solves them by Cholesky (Eq. 7.11) after
the column rule (Eq. 7.14), then re-solves with the coefficients that quantize to zero held at zero (the second
pass of 7.4.1); :func:`gram_kernel` solves given normal equations the same way. The face and its argument are in
:mod:`splatpress.stages.sh_fit`.

Everything per splat runs in float64 (the thesis notes float32 instabilities when the model is barely
regularised, 7.4.1); splats are independent and each is computed in a fixed order, so the result is identical for
any thread count.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from splatpress.kernels.schedule import block_count, block_range, claimed
from splatpress.sh import C0, C1, C2, C3

#: A column whose weighted squared norm is below this fraction of the largest one is treated as zero (no data).
_ZERO_COLUMN = 1e-12
#: A Cholesky pivot below this fraction of its diagonal entry marks the column as dependent on the kept ones.
_PIVOT_TOL = 1e-12
_CHUNK = 256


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


@numba.njit(cache=True, inline="always")
def _fit_scratch(m):
    """One lane's scratch for :func:`_fit` on m coefficients, allocated once and overwritten for every splat:
    ``(x, keep, keep_c, L, idx)`` of shapes (m, 3), (m,), (m,), (m, m), (m,)."""
    return (np.empty((m, 3), np.float64), np.empty(m, np.bool_), np.empty(m, np.bool_),
            np.empty((m, m), np.float64), np.empty(m, np.int64))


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
def gram_kernel(gram, rhs, reg, alpha, pf, out, removed, lanes):
    n, m = gram.shape[0], gram.shape[1]
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        x, keep, keep_c, L, idx = _fit_scratch(m)
        for blk in claimed(next_item, block_count(n, _GRAM_BLOCK)):
            for k in block_range(blk, _GRAM_BLOCK, n):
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
def scene_kernel(means, sh, centres, ptr, index, weight, m_out, reg, alpha, pf, out, total, removed, lanes):
    """Per splat: gather the cameras that see it, build A = Σ_i w_i y_i y_iᵀ and b = Σ_i w_i y_i c_iᵀ (the weighted
    Eq. 7.8 system, never stored for more than one splat), then :func:`_fit` in YCoCg; ``out`` gets RGB."""
    n = means.shape[0]
    m_in = sh.shape[1]
    n_cam = centres.shape[0]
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
        x, keep, keep_c, L, idx = _fit_scratch(m_out)
        for ci in claimed(next_item, block_count(n, _CHUNK)):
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
