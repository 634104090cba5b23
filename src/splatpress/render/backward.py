"""The exact backward of the training forward pass (Kerbl et al. 2023, §5 and App. A).

The forward pass (:mod:`splatpress.render.train_forward`) renders the image and keeps, per pixel, the final
transmittance T_N and the last contributor; this module differentiates through the compositing and hands the
screen-space gradient to the projection's backward (:mod:`splatpress.render.project_backward`).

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
- projection, covariance, opacity and SH colour (thesis Eq. 3.2, 4.1, 3.7–3.8): in
  :mod:`splatpress.render.project_backward`.

Determinism: tiles run in parallel, and tile t writes the gradients of its (tile, splat) intersections only to its
own rows of an intersection buffer; the per-splat sums are then taken in the fixed intersection order, and the
projection backward is one independent row per splat. The result is the same for any number of threads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numba import prange

from splatpress.kernels.schedule import claimed_in
from splatpress.kernels.simd import exp32_call
from splatpress.render.pixel import alpha_clamped, blend_weight, clamp_alpha, composited, power_at, transmit
from splatpress.render.project import TILE
from splatpress.render.project_backward import project_backward_kernel
from splatpress.render.train_forward import (
    TILE_PIXELS,
    ForwardState,
    ellipse_spans,
    record_colour,
    record_geometry,
    tile_pixels,
)
from splatpress.scene import GaussianScene

F32 = np.float32
_HALF = F32(0.5)
_ONE = F32(1.0)
_ZERO = F32(0.0)

#: Columns of the per-intersection and per-splat screen-space gradient: ∂L/∂μ'x, ∂L/∂μ'y, ∂L/∂(conic a, b, c),
#: ∂L/∂opacity (activated), ∂L/∂colour (r, g, b).
SCREEN_GRAD_COLUMNS = 9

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
        for tile in claimed_in(next_item, tile_order):
            pxs, pys, inside, x0, y0 = tile_pixels(tile, tiles_x, width, height)
            trans = np.ones(TILE_PIXELS, np.float32)
            g_acc = np.zeros(TILE_PIXELS, np.float32)  # g·Σ_{i≤k} T_i α_i c_i
            g_final = np.zeros(TILE_PIXELS, np.float32)  # g·C
            g0s = np.zeros(TILE_PIXELS, np.float32)
            g1s = np.zeros(TILE_PIXELS, np.float32)
            g2s = np.zeros(TILE_PIXELS, np.float32)
            last = np.full(TILE_PIXELS, -1, np.int32)
            xlo = np.empty(TILE, np.int64)
            xhi = np.empty(TILE, np.int64)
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
    colours' linear map (:func:`~splatpress.render.train_forward.forward` with ``colors``); splats not drawn get 0."""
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
    project_backward_kernel(
        scene.means, scene.log_scales, scene.quats, scene.opacity_logits, scene.sh[:, :m],
        np.ascontiguousarray(cam.R, np.float64), np.ascontiguousarray(cam.t, np.float64),
        np.ascontiguousarray(cam.center, np.float64), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy),
        int(cam.width), int(cam.height), proj.radii, screen, g_means, g_log_scales, g_quats, g_opacity, g_sh,
        numba.get_num_threads(),
    )
    return Gradients(g_means, g_log_scales, g_quats, g_opacity, g_sh, screen[:, :2].astype(np.float32),
                     proj.radii > 0)
