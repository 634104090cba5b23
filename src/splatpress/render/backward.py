"""The differentiable renderer: a training forward pass and its exact backward (Kerbl et al. 2023, §5 and App. A).

The forward pass is the renderer (docs/rendering.md; :func:`splatpress.render.project`, tile binning, then a compositor
with the arithmetic of :mod:`splatpress.render.composite`, operation for operation), and it keeps what the backward
needs, as the reference rasterizer does: per pixel the final transmittance T_N and the list index of the last
splat that contributed (``n_contrib``).

The backward is the derivative of that exact forward function:

- compositing (thesis Eq. 3.4–3.6): C = Σ_k T_k α_k c_k + T_N·bg, T_{k+1} = T_k (1 − α_k), so for the k-th
  contributor of a pixel

      ∂C/∂c_k = T_k α_k,        ∂C/∂α_k = T_k c_k − R_k / (1 − α_k),   R_k = Σ_{i>k} T_i α_i c_i + T_N·bg,

  with R_k = C − Σ_{i≤k} T_i α_i c_i. The pixel's contributors are revisited front to back with the forward's own
  float32 arithmetic, so every T_k, every α ≥ 1/255 skip and the 1e-4 stop (the contributor list ends at
  ``n_contrib``) are the forward's decisions, bit for bit, with no division drift;
- α = min(0.99, o·G), G = exp(power) (Eq. 3.4): where the 0.99 clamp is active ∂α/∂o = ∂α/∂G = 0 (the reference
  CUDA kernel passes a gradient through the clamp; we differentiate the function we render);
- power = −½(a·dx² + c·dy²) − b·dx·dy with (dx, dy) = μ' − x: derivatives for the 2D mean and the conic;
- projection: conic = Σ'⁻¹, Σ' = J W Σ Wᵀ Jᵀ + 0.3·I (Eq. 3.2) with J at the clamped point (no gradient through
  a clamped coordinate), Σ = R S Sᵀ Rᵀ (Eq. 4.1, paper Eq. 6) with R from the normalised quaternion (the
  normalisation is differentiated too), S = diag(exp(s)); μ' = f·x/z + c − ½; opacity = sigmoid(o);
- colour = max(SH(d)·L + ½, 0) with d = (μ − c_cam)/|μ − c_cam| (thesis Eq. 3.7–3.8): the SH coefficients and,
  through d, the means.

Determinism: tiles run in parallel, and tile t writes the gradients of its (tile, splat) intersections only to its
own rows of an intersection buffer; the per-splat sums are then taken in the fixed intersection order, and the
projection backward is one independent row per splat. The result is the same for any number of threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba
import numpy as np
from numba import prange

from splatpress.cameras import Camera
from splatpress.kernels.schedule import claim
from splatpress.kernels.simd import exp32_call
from splatpress.render.binning import TileBins, balanced_tile_order, bin_tiles
from splatpress.render.pixel import (
    alpha_clamped,
    blend_weight,
    clamp_alpha,
    composited,
    power_at,
    splat_alpha,
    stops,
    transmit,
)
from splatpress.render.project import (
    TILE,
    Projection,
    covariance_3d,
    ewa_jacobian,
    jacobian_limits,
    opacity_of,
    project,
    rotation_scale,
    screen_covariance,
    sh_value,
    view_point,
)
from splatpress.scene import GaussianScene
from splatpress.sh import C0, C1, C2, C3

F32 = np.float32
_HALF = F32(0.5)
_ONE = F32(1.0)
_ZERO = F32(0.0)
TILE_PIXELS = TILE * TILE

#: Columns of the per-intersection and per-splat screen-space gradient: ∂L/∂μ'x, ∂L/∂μ'y, ∂L/∂(conic a, b, c),
#: ∂L/∂opacity (activated), ∂L/∂colour (r, g, b).
SCREEN_GRAD_COLUMNS = 9


@dataclass
class ForwardState:
    """A training forward pass: the image and what its backward needs."""

    proj: Projection
    bins: TileBins
    tile_order: np.ndarray  # tiles in the order the kernels visit them
    records: np.ndarray  # (intersections, RECORD_COLUMNS) float32: each intersection's splat, in list order
    rgb: np.ndarray  # (H, W, 3) float32, C + T_N·bg
    final_t: np.ndarray  # (H, W) float32, T_N
    n_contrib: np.ndarray  # (H, W) int32: list index (within the tile) of the last contributor, −1 if none
    background: np.ndarray  # (3,) float32
    camera: Camera
    sh_degree: int


@dataclass
class Gradients:
    """∂L/∂ of every raw scene parameter (float32, shapes of :class:`GaussianScene`) and the screen-space gradient.

    ``means2d`` is ∂L/∂μ' in pixels (N, 2); ``visible`` marks the splats drawn in this view (radius > 0).
    """

    means: np.ndarray
    log_scales: np.ndarray
    quats: np.ndarray
    opacity_logits: np.ndarray
    sh: np.ndarray
    means2d: np.ndarray
    visible: np.ndarray


# ----------------------------------------------------------------------------------------------------------
# Forward compositing that records T_N and the last contributor
# ----------------------------------------------------------------------------------------------------------

@numba.njit(cache=True, inline="always")
def tile_pixel_grid(tile, tiles_x, width, height, pxs, pys, inside):
    """Pixel coordinates of a tile's 256 slots (row-major); slots outside the image are marked not inside."""
    x0 = (tile % tiles_x) * TILE
    y0 = (tile // tiles_x) * TILE
    for p in range(TILE_PIXELS):
        lx = p % TILE
        ly = p // TILE
        pxs[p] = F32(x0 + lx)
        pys[p] = F32(y0 + ly)
        inside[p] = (x0 + lx < width) and (y0 + ly < height)


_RHO_SLACK = 1e-3  # added to the ellipse's level: float32 rounding of power is < 1e-5 here, so no pixel is missed
_PIXEL_SLACK = 1e-3  # pixels of slack on each side of an analytic row span


@numba.njit(cache=True, inline="always")
def ellipse_spans(mx, my, ca, cb, cc, gate, x0, y0, width, height, xlo, xhi):
    """The pixels of a tile where power ≥ ``gate`` is possible: rows ``row_lo ≤ r < row_hi`` (returned) of the
    tile, each with the column span [xlo[r], xhi[r]] in tile coordinates (empty if xlo[r] > xhi[r]).

    power ≥ gate ⇔ Q(d) = a·dx² + 2b·dx·dy + c·dy² ≤ ρ = −2·gate (the conic is positive definite, Eq. 3.3), an
    ellipse with half-extents √(ρ·c/det) across and √(ρ·a/det) down; for a row at offset dy the span is the root
    interval dx = (−b·dy ± √((b·dy)² − a(c·dy² − ρ)))/a. The level is widened by a small slack, so the spans are a
    superset of the pixels the exact per-pixel test accepts: compositing over them gives the result of visiting
    every pixel of the tile.
    """
    if gate >= 0.0:  # α = o·exp(power) ≥ 1/255 needs power ≥ gate > 0, but power ≤ 0
        return 0, 0
    xe = min(x0 + TILE, width) - 1
    ye = min(y0 + TILE, height) - 1
    a = float(ca)
    b = float(cb)
    c = float(cc)
    detq = a * c - b * b
    rho = -2.0 * float(gate) * (1.0 + 1e-6) + _RHO_SLACK
    if not (detq > 0.0 and a > 0.0):  # not positive definite (never for a dilated covariance): every pixel
        for r in range(ye - y0 + 1):
            xlo[r] = 0
            xhi[r] = xe - x0
        return 0, ye - y0 + 1
    fmx = float(mx)
    fmy = float(my)
    hx = math.sqrt(rho * c / detq) + _PIXEL_SLACK
    if fmx + hx < x0 or fmx - hx > xe:
        return 0, 0
    hy = math.sqrt(rho * a / detq) + _PIXEL_SLACK
    ylo = max(y0, int(math.ceil(fmy - hy)))
    yhi = min(ye, int(math.floor(fmy + hy)))
    if ylo > yhi:
        return 0, 0
    for y in range(ylo, yhi + 1):
        r = y - y0
        dy = fmy - y
        disc = b * b * dy * dy - a * (c * dy * dy - rho)
        if disc < 0.0:
            xlo[r] = 1
            xhi[r] = 0
            continue
        sq = math.sqrt(disc)
        # x = mx − dx with dx in [(−b·dy − √disc)/a, (−b·dy + √disc)/a]
        xlo[r] = max(x0, int(math.ceil(fmx - (-b * dy + sq) / a - _PIXEL_SLACK))) - x0
        xhi[r] = min(xe, int(math.floor(fmx - (-b * dy - sq) / a + _PIXEL_SLACK))) - x0
    return ylo - y0, yhi - y0 + 1


#: Columns of a packed intersection record: μ'x, μ'y, conic a, b, c, opacity, r, g, b, α-gate exponent.
RECORD_COLUMNS = 10
_SPLAT_BLOCK = 1024  # splats per claimed block of the per-splat kernels


@numba.njit(cache=True, inline="always")
def record_geometry(rec, j):
    """Intersection ``j``'s splat, as the compositing loops read it: 2D mean (x, y), conic (a, b, c), opacity and
    α gate; its colour is :func:`record_colour`."""
    return rec[j, 0], rec[j, 1], rec[j, 2], rec[j, 3], rec[j, 4], rec[j, 5], rec[j, 9]


@numba.njit(cache=True, inline="always")
def record_colour(rec, j):
    """Intersection ``j``'s splat colour (r, g, b)."""
    return rec[j, 6], rec[j, 7], rec[j, 8]


@numba.njit(parallel=True, cache=True)
def _gather_kernel(offsets, ids, means2d, conics, opacities, gates, colors, out, lanes):
    """out[j] = the splat record of intersection j: the compositing loops then read memory in order instead
    of jumping between splats (the lists are in depth order, the splats in storage order)."""
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            tile = claim(next_item)
            if tile >= offsets.shape[0] - 1:
                break
            for j in range(offsets[tile], offsets[tile + 1]):
                i = ids[j]
                out[j, 0] = means2d[i, 0]
                out[j, 1] = means2d[i, 1]
                out[j, 2] = conics[i, 0]
                out[j, 3] = conics[i, 1]
                out[j, 4] = conics[i, 2]
                out[j, 5] = opacities[i]
                out[j, 6] = colors[i, 0]
                out[j, 7] = colors[i, 1]
                out[j, 8] = colors[i, 2]
                out[j, 9] = gates[i]


@numba.njit(parallel=True, cache=True)
def _forward_kernel(tile_order, offsets, rec, width, height, tiles_x, background, out_rgb, out_t, out_last,
                    lanes):
    """The compositor of :mod:`splatpress.render.composite` (the per-pixel step of :mod:`splatpress.render.pixel`,
    so the same float32 operations and decisions), plus T_N and the index of the last contributor of every
    pixel. Its own loop, not :func:`~splatpress.render.composite.composite_tile`, because it records those two and
    visits only the pixels inside a splat's α ≥ 1/255 ellipse (:func:`ellipse_spans`), as the backward does."""
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            k = claim(next_item)
            if k >= tile_order.shape[0]:
                break
            tile = tile_order[k]
            pxs = np.empty(TILE_PIXELS, np.float32)
            pys = np.empty(TILE_PIXELS, np.float32)
            inside = np.empty(TILE_PIXELS, np.bool_)
            trans = np.ones(TILE_PIXELS, np.float32)
            acc = np.zeros((TILE_PIXELS, 3), np.float32)
            last = np.full(TILE_PIXELS, -1, np.int32)
            xlo = np.empty(TILE, np.int64)
            xhi = np.empty(TILE, np.int64)
            tile_pixel_grid(tile, tiles_x, width, height, pxs, pys, inside)
            active = inside.copy()
            n_active = 0
            for p in range(TILE_PIXELS):
                n_active += inside[p]
            x0 = (tile % tiles_x) * TILE
            y0 = (tile // tiles_x) * TILE
            start = offsets[tile]
            for j in range(start, offsets[tile + 1]):
                if n_active == 0:
                    break
                mx, my, ca, cb, cc, op, gate = record_geometry(rec, j)
                row_lo, row_hi = ellipse_spans(mx, my, ca, cb, cc, gate, x0, y0, width, height, xlo, xhi)
                if row_lo >= row_hi:
                    continue
                cr, cg, cbl = record_colour(rec, j)
                local = np.int32(j - start)
                for ly in range(row_lo, row_hi):
                    if xlo[ly] > xhi[ly]:
                        continue
                    dy = my - pys[ly * TILE]
                    for p in range(ly * TILE + xlo[ly], ly * TILE + xhi[ly] + 1):
                        if not active[p]:
                            continue
                        pw = power_at(ca, cb, cc, mx - pxs[p], dy)
                        if pw < gate:
                            continue
                        alpha = splat_alpha(op, pw)
                        if not composited(pw, alpha):
                            continue
                        t = trans[p]
                        test_t = transmit(t, alpha)
                        if stops(test_t):
                            active[p] = False
                            n_active -= 1
                            continue
                        w = blend_weight(alpha, t)
                        acc[p, 0] += cr * w
                        acc[p, 1] += cg * w
                        acc[p, 2] += cbl * w
                        trans[p] = test_t
                        last[p] = local
            for p in range(TILE_PIXELS):
                if not inside[p]:
                    continue
                x = x0 + p % TILE
                y = y0 + p // TILE
                t = trans[p]
                out_rgb[y, x, 0] = acc[p, 0] + t * background[0]
                out_rgb[y, x, 1] = acc[p, 1] + t * background[1]
                out_rgb[y, x, 2] = acc[p, 2] + t * background[2]
                out_t[y, x] = t
                out_last[y, x] = last[p]


def _scene_view(scene: GaussianScene, sh_degree: int | None) -> tuple[GaussianScene, int]:
    """The scene with only the SH bands up to ``sh_degree`` (the active degree while training)."""
    degree = scene.sh_degree if sh_degree is None else min(int(sh_degree), scene.sh_degree)
    m = (degree + 1) ** 2
    if m == scene.sh.shape[1]:
        return scene, degree
    return GaussianScene(scene.means, scene.log_scales, scene.quats, scene.opacity_logits,
                         np.ascontiguousarray(scene.sh[:, :m])), degree


def forward(
    scene: GaussianScene, camera: Camera, background: np.ndarray | None = None, sh_degree: int | None = None,
    colors: np.ndarray | None = None,
) -> ForwardState:
    """Render ``scene`` for training: the image of :func:`splatpress.render.render`, and per pixel T_N and the
    list index of the last contributor. ``sh_degree`` limits the SH bands used (the reference's active degree).

    ``colors`` (N, 3), when given, replaces the splats' SH colours (any sign, no clamp): the image is then
    Σ_k T_k α_k colors_k + T_N·bg, linear in ``colors`` for the scene's geometry."""
    view, degree = _scene_view(scene, sh_degree)
    proj = project(view, camera)
    if colors is not None:
        colors = np.ascontiguousarray(colors, dtype=np.float32)
        if colors.shape != (scene.num_splats, 3):
            raise ValueError(f"colors has shape {colors.shape}, expected {(scene.num_splats, 3)}")
        proj = replace(proj, colors=colors)
    bins = bin_tiles(proj)
    h, w = proj.height, proj.width
    bg = np.zeros(3, np.float32) if background is None else np.asarray(background, np.float32).reshape(3)
    rgb = np.empty((h, w, 3), np.float32)
    final_t = np.empty((h, w), np.float32)
    n_contrib = np.empty((h, w), np.int32)
    order = balanced_tile_order(bins)
    records = np.empty((bins.num_intersections, RECORD_COLUMNS), np.float32)
    lanes = numba.get_num_threads()
    _gather_kernel(bins.offsets, bins.ids, proj.means2d, proj.conics, proj.opacities, bins.gates, proj.colors,
                   records, lanes)
    _forward_kernel(order, bins.offsets, records, w, h, bins.tiles_x, bg, rgb, final_t, n_contrib, lanes)
    return ForwardState(proj, bins, order, records, rgb, final_t, n_contrib, bg, camera, degree)


# ----------------------------------------------------------------------------------------------------------
# Backward through the compositing
# ----------------------------------------------------------------------------------------------------------


@numba.njit(parallel=True, cache=True)
def _backward_tiles_kernel(tile_order, offsets, rec, width, height, tiles_x, rgb, n_contrib, grad_rgb, out,
                           lanes):
    """Per (tile, splat) intersection j, ∂L/∂(μ'x, μ'y, a, b, c, o, r, g, b) summed over the tile's pixels,
    written to ``out[j]`` (each row by its own tile only).

    Contributors are revisited front to back with the forward's float32 arithmetic, so T_k and every decision
    are the forward's. With g = ∂L/∂C of the pixel, the colour sums are folded into two scalars per pixel:
    g·C (fixed) and g·Σ_{i≤k} T_i α_i c_i (running), so g·∂C/∂α_k = T_k (g·c_k) − (g·C − g·Σ_{i≤k})/(1 − α_k).
    """
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            k = claim(next_item)
            if k >= tile_order.shape[0]:
                break
            tile = tile_order[k]
            pxs = np.empty(TILE_PIXELS, np.float32)
            pys = np.empty(TILE_PIXELS, np.float32)
            inside = np.empty(TILE_PIXELS, np.bool_)
            trans = np.ones(TILE_PIXELS, np.float32)
            g_acc = np.zeros(TILE_PIXELS, np.float32)  # g·Σ_{i≤k} T_i α_i c_i
            g_final = np.zeros(TILE_PIXELS, np.float32)  # g·C
            g0s = np.zeros(TILE_PIXELS, np.float32)
            g1s = np.zeros(TILE_PIXELS, np.float32)
            g2s = np.zeros(TILE_PIXELS, np.float32)
            last = np.full(TILE_PIXELS, -1, np.int32)
            xlo = np.empty(TILE, np.int64)
            xhi = np.empty(TILE, np.int64)
            tile_pixel_grid(tile, tiles_x, width, height, pxs, pys, inside)
            x0 = (tile % tiles_x) * TILE
            y0 = (tile // tiles_x) * TILE
            jmax = -1
            for p in range(TILE_PIXELS):
                if not inside[p]:
                    continue
                x = x0 + p % TILE
                y = y0 + p // TILE
                last[p] = n_contrib[y, x]
                jmax = max(jmax, last[p])
                g0 = grad_rgb[y, x, 0]
                g1 = grad_rgb[y, x, 1]
                g2 = grad_rgb[y, x, 2]
                g0s[p] = g0
                g1s[p] = g1
                g2s[p] = g2
                g_final[p] = g0 * rgb[y, x, 0] + g1 * rgb[y, x, 1] + g2 * rgb[y, x, 2]
            start = offsets[tile]
            for jj in range(jmax + 1):
                j = start + jj
                mx, my, ca, cb, cc, op, gate = record_geometry(rec, j)
                row_lo, row_hi = ellipse_spans(mx, my, ca, cb, cc, gate, x0, y0, width, height, xlo, xhi)
                if row_lo >= row_hi:
                    continue
                cr, cg, cbl = record_colour(rec, j)
                g_mx = _ZERO
                g_my = _ZERO
                g_ca = _ZERO
                g_cb = _ZERO
                g_cc = _ZERO
                g_op = _ZERO
                g_r = _ZERO
                g_g = _ZERO
                g_b = _ZERO
                for ly in range(row_lo, row_hi):
                    if xlo[ly] > xhi[ly]:
                        continue
                    dy = my - pys[ly * TILE]
                    for p in range(ly * TILE + xlo[ly], ly * TILE + xhi[ly] + 1):
                        if jj > last[p]:  # the forward's stop, as its last contributor: no stop test here
                            continue
                        dx = mx - pxs[p]
                        pw = power_at(ca, cb, cc, dx, dy)
                        if pw < gate:
                            continue
                        # α's factors G and o·G are kept for the derivatives, so not splat_alpha(op, pw)
                        gauss = exp32_call(pw)
                        raw = op * gauss
                        alpha = clamp_alpha(raw)
                        if not composited(pw, alpha):
                            continue
                        t = trans[p]
                        w = blend_weight(alpha, t)
                        d0 = g0s[p]
                        d1 = g1s[p]
                        d2 = g2s[p]
                        dc = d0 * cr + d1 * cg + d2 * cbl
                        acc = g_acc[p] + w * dc
                        g_acc[p] = acc
                        trans[p] = transmit(t, alpha)
                        # ∂C/∂c_k = T_k α_k
                        g_r += w * d0
                        g_g += w * d1
                        g_b += w * d2
                        if alpha_clamped(raw):
                            continue  # α clamped at 0.99: no gradient to o or to the Gaussian
                        dl_da = t * dc - (g_final[p] - acc) / (_ONE - alpha)
                        g_op += gauss * dl_da
                        dl_dp = raw * dl_da  # ∂α/∂power = o·G
                        g_ca -= _HALF * dx * dx * dl_dp
                        g_cb -= dx * dy * dl_dp
                        g_cc -= _HALF * dy * dy * dl_dp
                        g_mx -= (ca * dx + cb * dy) * dl_dp
                        g_my -= (cc * dy + cb * dx) * dl_dp
                out[j, 0] = g_mx
                out[j, 1] = g_my
                out[j, 2] = g_ca
                out[j, 3] = g_cb
                out[j, 4] = g_cc
                out[j, 5] = g_op
                out[j, 6] = g_r
                out[j, 7] = g_g
                out[j, 8] = g_b


@numba.njit(cache=True)
def _reduce_kernel(ids, per_intersection, out):
    """out[ids[j]] += per_intersection[j] in ascending j: a fixed order, so thread-count independent."""
    for j in range(ids.shape[0]):
        i = ids[j]
        for c in range(per_intersection.shape[1]):
            out[i, c] += per_intersection[j, c]


# ----------------------------------------------------------------------------------------------------------
# Backward through the projection, covariance and SH colour
# ----------------------------------------------------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def _sh_backward(sh, i, m, x, y, z, g_r, g_g, g_b, g_sh):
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
def _project_backward_kernel(
    means, log_scales, quats, opacity_logits, sh, R, t, campos, fx, fy, cx, cy, width, height, radii, screen,
    g_means, g_log_scales, g_quats, g_opacity, g_sh, lanes,
):
    """Chain ∂L/∂(μ', conic, opacity, colour) of every drawn splat back to its raw parameters, in float64.

    Recomputes the forward quantities with the projection's own steps (:func:`~splatpress.render.project.
    rotation_scale` to :func:`~splatpress.render.project.screen_covariance`), so they are the drawn ones.
    """
    n = means.shape[0]
    m = sh.shape[1]
    lim_x_pos, lim_x_neg, lim_y_pos, lim_y_neg = jacobian_limits(fx, fy, cx, cy, width, height)
    n_blocks = (n + _SPLAT_BLOCK - 1) // _SPLAT_BLOCK
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            blk = claim(next_item)
            if blk >= n_blocks:
                break
            for i in range(blk * _SPLAT_BLOCK, min(n, (blk + 1) * _SPLAT_BLOCK)):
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
                gdx, gdy, gdz = _sh_backward(sh, i, m, ux, uy, uz, g_rgb0, g_rgb1, g_rgb2, g_sh)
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
                (qw, qx, qy, qz, qn, r00, r01, r02, r10, r11, r12, r20, r21, r22,
                 s0, s1, s2) = rotation_scale(quats, log_scales, i)
                (m00, m01, m02, m10, m11, m12, m20, m21, m22,
                 c00, c01, c02, c11, c12, c22) = covariance_3d(r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2)
                txz, tyz, j00, j02, j11, j12 = ewa_jacobian(px, py, pz, fx, fy, lim_x_pos, lim_x_neg, lim_y_pos,
                                                            lim_y_neg)
                (t00, t01, t02, t10, t11, t12, u0, u1, u2, v0, v1, v2,
                 a, b, c) = screen_covariance(R, j00, j02, j11, j12, c00, c01, c02, c11, c12, c22)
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
                dt00 = 2.0 * (g_a * u0 + h01 * v0)
                dt01 = 2.0 * (g_a * u1 + h01 * v1)
                dt02 = 2.0 * (g_a * u2 + h01 * v2)
                dt10 = 2.0 * (h01 * u0 + g_c * v0)
                dt11 = 2.0 * (h01 * u1 + g_c * v1)
                dt12 = 2.0 * (h01 * u2 + g_c * v2)
                # ∂L/∂Σ = Tᵀ G T (symmetric 3×3); first K = G T (2×3)
                k00 = g_a * t00 + h01 * t10
                k01 = g_a * t01 + h01 * t11
                k02 = g_a * t02 + h01 * t12
                k10 = h01 * t00 + g_c * t10
                k11 = h01 * t01 + g_c * t11
                k12 = h01 * t02 + g_c * t12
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


def _screen_gradient(state: ForwardState, grad_rgb: np.ndarray, n: int) -> np.ndarray:
    """Per splat, ∂L/∂(μ'x, μ'y, a, b, c, o, r, g, b) summed over the image (float64, :data:`SCREEN_GRAD_COLUMNS`)."""
    proj, bins = state.proj, state.bins
    h, w = proj.height, proj.width
    grad_rgb = np.ascontiguousarray(grad_rgb, dtype=np.float32)
    if grad_rgb.shape != (h, w, 3):
        raise ValueError(f"grad_rgb has shape {grad_rgb.shape}, expected {(h, w, 3)}")
    per_int = np.zeros((bins.num_intersections, SCREEN_GRAD_COLUMNS), np.float32)
    _backward_tiles_kernel(state.tile_order, bins.offsets, state.records, w, h, bins.tiles_x, state.rgb,
                           state.n_contrib, grad_rgb, per_int, numba.get_num_threads())
    screen = np.zeros((n, SCREEN_GRAD_COLUMNS), np.float64)
    _reduce_kernel(bins.ids, per_int, screen)
    return screen


def colour_gradient(state: ForwardState, grad_rgb: np.ndarray) -> np.ndarray:
    """∂L/∂colour (N, 3) float64 given ∂L/∂rgb: Σ_p T_k(p) α_k(p) ∂L/∂C(p) per splat k, the transpose of the
    colours' linear map (:func:`forward` with ``colors``); splats not drawn get 0."""
    return _screen_gradient(state, grad_rgb, state.proj.radii.shape[0])[:, 6:9].copy()


def backward(state: ForwardState, scene: GaussianScene, grad_rgb: np.ndarray) -> Gradients:
    """∂L/∂(raw parameters) of ``scene`` given ∂L/∂rgb (H, W, 3) for the image of ``state``.

    SH coefficients above the pass's active degree get zero gradient.
    """
    proj = state.proj
    n = scene.num_splats
    screen = _screen_gradient(state, grad_rgb, n)
    m = (state.sh_degree + 1) ** 2
    g_means = np.zeros((n, 3), np.float32)
    g_log_scales = np.zeros((n, 3), np.float32)
    g_quats = np.zeros((n, 4), np.float32)
    g_opacity = np.zeros(n, np.float32)
    g_sh = np.zeros(scene.sh.shape, np.float32)
    cam = state.camera
    _project_backward_kernel(
        scene.means, scene.log_scales, scene.quats, scene.opacity_logits, scene.sh[:, :m],
        np.ascontiguousarray(cam.R, np.float64), np.ascontiguousarray(cam.t, np.float64),
        np.ascontiguousarray(cam.center, np.float64), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy),
        int(cam.width), int(cam.height), proj.radii, screen, g_means, g_log_scales, g_quats, g_opacity, g_sh,
        numba.get_num_threads(),
    )
    return Gradients(g_means, g_log_scales, g_quats, g_opacity, g_sh, screen[:, :2].astype(np.float32),
                     proj.radii > 0)
