"""The projection's backward: ∂L/∂(μ', conic, opacity, colour) of every drawn splat to its raw parameters.

The derivative of the projection of :mod:`splatpress.render.project` (Kerbl et al. 2023, App. A), recomputed with
its own steps so the quantities are the drawn ones, in float64:

- conic = Σ'⁻¹, Σ' = J W Σ Wᵀ Jᵀ + 0.3·I (thesis Eq. 3.2) with J at the clamped point (no gradient through a
  clamped coordinate), Σ = R S Sᵀ Rᵀ (Eq. 4.1, paper Eq. 6) with R from the normalised quaternion (the
  normalisation is differentiated too), S = diag(exp(s)); μ' = f·x/z + c − ½; opacity = sigmoid(o);
- colour = max(SH(d)·L + ½, 0) with d = (μ − c_cam)/|μ − c_cam| (thesis Eq. 3.7–3.8): the SH coefficients
  (:func:`sh_backward`) and, through d, the means.

Each splat is one independent row, so the result is the same for any number of threads.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from splatpress.kernels.schedule import block_count, block_range, claimed
from splatpress.render.project import (
    jacobian_limits,
    opacity_of,
    projection_chain,
    sh_value,
    view_point,
)
from splatpress.sh import C0, C1, C2, C3

_SPLAT_BLOCK = 1024  # splats per claimed block of the per-splat kernels


@numba.njit(cache=True, inline="always")
def _row_pair(g0, g1, x0, x1, x2, y0, y1, y2):
    """The row g0·x + g1·y of a 2×2 matrix (its row (g0, g1)) times the 2×3 matrix with rows x and y."""
    return g0 * x0 + g1 * y0, g0 * x1 + g1 * y1, g0 * x2 + g1 * y2


@numba.njit(cache=True, inline="always")
def sh_backward(sh, i, m, x, y, z, g_r, g_g, g_b, g_sh):
    """∂L/∂L_{k,c} = Y_k(d)·∂L/∂c and ∂L/∂d = Σ_c ∂L/∂c Σ_k L_{k,c} ∂Y_k/∂d for computeColorFromSH, with the
    clamp at 0 already folded into ∂L/∂c = (g_r, g_g, g_b). Writes g_sh[i]; returns ∂L/∂d, d held fixed in
    length (the caller applies the normalisation)."""
    xx, yy, zz = x * x, y * y, z * z
    xy, yz, xz = x * y, y * z, x * z
    gx = 0.0
    gy = 0.0
    gz = 0.0
    for c in range(3):
        gc = g_r if c == 0 else (g_g if c == 1 else g_b)
        if gc == 0.0:
            continue
        g_sh[i, 0, c] = C0 * gc
        if m > 1:
            l1, l2, l3 = sh[i, 1, c], sh[i, 2, c], sh[i, 3, c]
            g_sh[i, 1, c] = -C1 * y * gc
            g_sh[i, 2, c] = C1 * z * gc
            g_sh[i, 3, c] = -C1 * x * gc
            gx += gc * (-C1 * l3)
            gy += gc * (-C1 * l1)
            gz += gc * (C1 * l2)
        if m > 4:
            l4, l5, l6, l7, l8 = sh[i, 4, c], sh[i, 5, c], sh[i, 6, c], sh[i, 7, c], sh[i, 8, c]
            g_sh[i, 4, c] = C2[0] * xy * gc
            g_sh[i, 5, c] = C2[1] * yz * gc
            g_sh[i, 6, c] = C2[2] * (2.0 * zz - xx - yy) * gc
            g_sh[i, 7, c] = C2[3] * xz * gc
            g_sh[i, 8, c] = C2[4] * (xx - yy) * gc
            gx += gc * (C2[0] * y * l4 - 2.0 * C2[2] * x * l6 + C2[3] * z * l7 + 2.0 * C2[4] * x * l8)
            gy += gc * (C2[0] * x * l4 + C2[1] * z * l5 - 2.0 * C2[2] * y * l6 - 2.0 * C2[4] * y * l8)
            gz += gc * (C2[1] * y * l5 + 4.0 * C2[2] * z * l6 + C2[3] * x * l7)
        if m > 9:
            l9, l10, l11, l12 = sh[i, 9, c], sh[i, 10, c], sh[i, 11, c], sh[i, 12, c]
            l13, l14, l15 = sh[i, 13, c], sh[i, 14, c], sh[i, 15, c]
            g_sh[i, 9, c] = C3[0] * y * (3.0 * xx - yy) * gc
            g_sh[i, 10, c] = C3[1] * xy * z * gc
            g_sh[i, 11, c] = C3[2] * y * (4.0 * zz - xx - yy) * gc
            g_sh[i, 12, c] = C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * gc
            g_sh[i, 13, c] = C3[4] * x * (4.0 * zz - xx - yy) * gc
            g_sh[i, 14, c] = C3[5] * z * (xx - yy) * gc
            g_sh[i, 15, c] = C3[6] * x * (xx - 3.0 * yy) * gc
            gx += gc * (
                C3[0] * 6.0 * xy * l9
                + C3[1] * yz * l10
                - C3[2] * 2.0 * xy * l11
                - C3[3] * 6.0 * xz * l12
                + C3[4] * (4.0 * zz - 3.0 * xx - yy) * l13
                + C3[5] * 2.0 * xz * l14
                + C3[6] * 3.0 * (xx - yy) * l15
            )
            gy += gc * (
                C3[0] * 3.0 * (xx - yy) * l9
                + C3[1] * xz * l10
                + C3[2] * (4.0 * zz - xx - 3.0 * yy) * l11
                - C3[3] * 6.0 * yz * l12
                - C3[4] * 2.0 * xy * l13
                - C3[5] * 2.0 * yz * l14
                - C3[6] * 6.0 * xy * l15
            )
            gz += gc * (
                C3[1] * xy * l10
                + C3[2] * 8.0 * yz * l11
                + C3[3] * (6.0 * zz - 3.0 * xx - 3.0 * yy) * l12
                + C3[4] * 8.0 * xz * l13
                + C3[5] * (xx - yy) * l14
            )
    return gx, gy, gz


@numba.njit(parallel=True, cache=True)
def project_backward_kernel(
    means, log_scales, quats, opacity_logits, sh, R, t, campos, fx, fy, cx, cy, width, height, radii, screen,
    g_means, g_log_scales, g_quats, g_opacity, g_sh, lanes,
):
    """Chain ∂L/∂(μ', conic, opacity, colour) of every drawn splat back to its raw parameters, in float64.

    Recomputes the forward quantities with the projection's own steps (:func:`~splatpress.render.project.
    rotation_scale` to :func:`~splatpress.render.project.screen_covariance`), so they are the drawn ones.
    """
    n = means.shape[0]
    m = sh.shape[1]
    limits = jacobian_limits(fx, fy, cx, cy, width, height)
    lim_x_pos, lim_x_neg, lim_y_pos, lim_y_neg = limits
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for blk in claimed(next_item, block_count(n, _SPLAT_BLOCK)):
            for i in block_range(blk, _SPLAT_BLOCK, n):
                if radii[i] <= 0:
                    continue
                g_u = screen[i, 0]
                g_v = screen[i, 1]
                g_ca = screen[i, 2]
                g_cb = screen[i, 3]
                g_cc = screen[i, 4]
                g_o = screen[i, 5]
                mx, my, mz = float(means[i, 0]), float(means[i, 1]), float(means[i, 2])
                px, py, pz = view_point(R, t, mx, my, mz)
                # --- opacity = sigmoid(o)
                op = opacity_of(opacity_logits[i])
                g_opacity[i] = g_o * op * (1.0 - op)
                # --- colour: SH(d)·L + 0.5 clamped at 0
                dx, dy, dz = mx - campos[0], my - campos[1], mz - campos[2]
                dn = math.sqrt(dx * dx + dy * dy + dz * dz)
                ux, uy, uz = dx, dy, dz
                if dn > 0.0:
                    ux, uy, uz = dx / dn, dy / dn, dz / dn
                g_rgb0 = 0.0
                g_rgb1 = 0.0
                g_rgb2 = 0.0
                for c in range(3):
                    if sh_value(sh, i, m, c, ux, uy, uz) + 0.5 > 0.0:  # the clamp at 0 passes no gradient
                        if c == 0:
                            g_rgb0 = screen[i, 6]
                        elif c == 1:
                            g_rgb1 = screen[i, 7]
                        else:
                            g_rgb2 = screen[i, 8]
                gdx, gdy, gdz = sh_backward(sh, i, m, ux, uy, uz, g_rgb0, g_rgb1, g_rgb2, g_sh)
                gmx = 0.0
                gmy = 0.0
                gmz = 0.0
                if dn > 0.0:  # d = v/|v|: ∂d/∂v = (I − d dᵀ)/|v|
                    dot = gdx * ux + gdy * uy + gdz * uz
                    gmx += (gdx - ux * dot) / dn
                    gmy += (gdy - uy * dot) / dn
                    gmz += (gdz - uz * dot) / dn
                # --- 2D mean μ' = f·p/z + c − 0.5
                g_px = g_u * fx / pz
                g_py = g_v * fy / pz
                g_pz = -(g_u * fx * px + g_v * fy * py) / (pz * pz)
                # --- the forward's Σ = M Mᵀ, M = R S (Eq. 4.1) and EWA (Eq. 3.2), J at the clamped point
                chain = projection_chain(quats, log_scales, i, R, px, py, pz, fx, fy, limits)
                qw, qx, qy, qz, qn, r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2 = chain[0:17]
                m00, m01, m02, m10, m11, m12, m20, m21, m22, c00, c01, c02, c11, c12, c22 = chain[17:32]
                txz, tyz, j00, j02, j11, j12 = chain[32:38]
                t00, t01, t02, t10, t11, t12, u0, u1, u2, v0, v1, v2, a, b, c = chain[38:53]
                det = a * c - b * b
                rx = px / pz
                ry = py / pz
                # --- conic (c, −b, a)/det → Σ' = [[a, b], [b, c]]
                id2 = 1.0 / (det * det)
                g_a = (-c * c * g_ca + b * c * g_cb - b * b * g_cc) * id2
                g_b = (2.0 * b * c * g_ca - (a * c + b * b) * g_cb + 2.0 * a * b * g_cc) * id2
                g_c = (-b * b * g_ca + a * b * g_cb - a * a * g_cc) * id2
                # symmetric G = ∂L/∂Σ' with the off-diagonal shared: G = [[g_a, g_b/2], [g_b/2, g_c]]
                h01 = 0.5 * g_b
                # ∂L/∂T = 2 G T Σ ;  (T Σ) rows are (u0, u1, u2) and (v0, v1, v2)
                d00, d01, d02 = _row_pair(g_a, h01, u0, u1, u2, v0, v1, v2)
                d10, d11, d12 = _row_pair(h01, g_c, u0, u1, u2, v0, v1, v2)
                dt00, dt01, dt02, dt10, dt11, dt12 = 2.0 * d00, 2.0 * d01, 2.0 * d02, 2.0 * d10, 2.0 * d11, 2.0 * d12
                # ∂L/∂Σ = Tᵀ G T (symmetric 3×3); first K = G T (2×3)
                k00, k01, k02 = _row_pair(g_a, h01, t00, t01, t02, t10, t11, t12)
                k10, k11, k12 = _row_pair(h01, g_c, t00, t01, t02, t10, t11, t12)
                s00 = t00 * k00 + t10 * k10
                s01 = t00 * k01 + t10 * k11
                s02 = t00 * k02 + t10 * k12
                s11 = t01 * k01 + t11 * k11
                s12 = t01 * k02 + t11 * k12
                s22 = t02 * k02 + t12 * k12
                # T = J W: ∂L/∂J
                g_j00 = dt00 * R[0, 0] + dt01 * R[0, 1] + dt02 * R[0, 2]
                g_j02 = dt00 * R[2, 0] + dt01 * R[2, 1] + dt02 * R[2, 2]
                g_j11 = dt10 * R[1, 0] + dt11 * R[1, 1] + dt12 * R[1, 2]
                g_j12 = dt10 * R[2, 0] + dt11 * R[2, 1] + dt12 * R[2, 2]
                iz2 = 1.0 / (pz * pz)
                g_pz += -fx * g_j00 * iz2 + fx * txz * g_j02 * iz2 - fy * g_j11 * iz2 + fy * tyz * g_j12 * iz2
                g_txz = -fx * g_j02 / pz
                g_tyz = -fy * g_j12 / pz
                if -lim_x_neg < rx < lim_x_pos:
                    g_px += g_txz / pz
                    g_pz += -g_txz * px * iz2
                if -lim_y_neg < ry < lim_y_pos:
                    g_py += g_tyz / pz
                    g_pz += -g_tyz * py * iz2
                # p = R μ + t
                gmx += R[0, 0] * g_px + R[1, 0] * g_py + R[2, 0] * g_pz
                gmy += R[0, 1] * g_px + R[1, 1] * g_py + R[2, 1] * g_pz
                gmz += R[0, 2] * g_px + R[1, 2] * g_py + R[2, 2] * g_pz
                g_means[i, 0] = gmx
                g_means[i, 1] = gmy
                g_means[i, 2] = gmz
                # Σ = M Mᵀ: ∂L/∂M = 2 (∂L/∂Σ) M
                gm00 = 2.0 * (s00 * m00 + s01 * m10 + s02 * m20)
                gm01 = 2.0 * (s00 * m01 + s01 * m11 + s02 * m21)
                gm02 = 2.0 * (s00 * m02 + s01 * m12 + s02 * m22)
                gm10 = 2.0 * (s01 * m00 + s11 * m10 + s12 * m20)
                gm11 = 2.0 * (s01 * m01 + s11 * m11 + s12 * m21)
                gm12 = 2.0 * (s01 * m02 + s11 * m12 + s12 * m22)
                gm20 = 2.0 * (s02 * m00 + s12 * m10 + s22 * m20)
                gm21 = 2.0 * (s02 * m01 + s12 * m11 + s22 * m21)
                gm22 = 2.0 * (s02 * m02 + s12 * m12 + s22 * m22)
                # M = R S: ∂L/∂s_b = Σ_a ∂L/∂M_ab R_ab, and ∂/∂log s = s ∂/∂s
                g_log_scales[i, 0] = s0 * (gm00 * r00 + gm10 * r10 + gm20 * r20)
                g_log_scales[i, 1] = s1 * (gm01 * r01 + gm11 * r11 + gm21 * r21)
                g_log_scales[i, 2] = s2 * (gm02 * r02 + gm12 * r12 + gm22 * r22)
                g00, g01, g02 = gm00 * s0, gm01 * s1, gm02 * s2
                g10, g11, g12 = gm10 * s0, gm11 * s1, gm12 * s2
                g20, g21, g22 = gm20 * s0, gm21 * s1, gm22 * s2
                # R(q̂) for q̂ = (w, x, y, z)
                gw = 2.0 * (-qz * g01 + qy * g02 + qz * g10 - qx * g12 - qy * g20 + qx * g21)
                gx = 2.0 * (qy * g01 + qz * g02 + qy * g10 - 2.0 * qx * g11 - qw * g12 + qz * g20 + qw * g21
                            - 2.0 * qx * g22)
                gy = 2.0 * (-2.0 * qy * g00 + qx * g01 + qw * g02 + qx * g10 + qz * g12 - qw * g20 + qz * g21
                            - 2.0 * qy * g22)
                gz = 2.0 * (-2.0 * qz * g00 - qw * g01 + qx * g02 + qw * g10 - 2.0 * qz * g11 + qy * g12 + qx * g20
                            + qy * g21)
                # q̂ = q/|q|: ∂L/∂q = (∂L/∂q̂ − q̂ (q̂·∂L/∂q̂))/|q|
                dot = gw * qw + gx * qx + gy * qy + gz * qz
                g_quats[i, 0] = (gw - qw * dot) / qn
                g_quats[i, 1] = (gx - qx * dot) / qn
                g_quats[i, 2] = (gy - qy * dot) / qn
                g_quats[i, 3] = (gz - qz * dot) / qn
