"""The modified render pass: every splat's contribution and the exact change in squared error if it were removed.

For one camera and its reference image, a single pass yields per splat j (thesis chapters 5.3 and 6.2):

- the contribution I_j(s) = Σ_x T_j·α_j (Eq. 5.2, here in pixel units: divide by W·H for the image fraction);
- ΔSE_j = Σ_x Σ_channels (c̃_j(x) − c_gt(x))² − (c(x) − c_gt(x))² (Eq. 6.2–6.3), the change in squared error
  of the rendered image (clamped to [0, 1], as it is displayed and scored) when splat j is removed.

The colour after removing j comes from the partial colours (Eq. 6.4–6.5), accumulated in float64 because a
removal divides their differences by (1 − α_j), up to 100×; transmittances stay float32, so every skip and stop
decision is the renderer's. With E_m the colour of the first m
composited splats of a pixel and T_m the transmittance after them, the pixel keeps its first j splats, and every
later splat's weight grows by 1/(1 − α_j):

    c̃_j = E_j + (E_K' − E_{j+1}) / (1 − α_j) + T_K'·c_bg / (1 − α_j).

The thesis takes K' = K, the pixel's stop index before the removal (6.2.2). That is exact only while the stop
does not move, and on opaque surfaces it does: dividing the later transmittances by (1 − α_j) can lift them back
above the 1e-4 stop and reveal splats behind it. The exact treatment (the default) keeps compositing past the stop
while T ≥ 1e-4·(1 − α_max), α_max the largest α composited before the stop (removing splat j raises the later T
by 1/(1 − α_j) ≤ 1/(1 − α_max), at most 100×), and takes K' as the first k ≥ K with T_{k+1} < 1e-4·(1 − α_j).
It also scores the splat the stop came before: it is never composited, yet removing it lets the pixel go on
compositing the splats behind it, from (E_K, T_K) until their own stop.
``exact=False`` gives the thesis's formula.

Each (tile, splat) intersection is written by one tile only, and the per-splat reduction runs in a fixed order in
float64, so the result is identical for every thread count.

Like the renderer, the kernel does rows with many pixels to visit 16 pixels at a time without branches (same
operations, same bytes as its per-pixel walk): pass 1 composites the pixels before their stop that way and the
stops, tails and shadows one at a time; pass 2 computes the 16 α, then the moved stops of the pixels whose tail
the removal reaches (1e-4·(1 − α_j) at or below the T after the stop splat), then the removal formula.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numba
import numpy as np
from numba import prange
from tqdm import tqdm

from splatpress.cameras import Camera
from splatpress.render.binning import bin_tiles
from splatpress.render.composite import (
    _ALPHA_MAX,
    _ALPHA_MIN,
    _ONE,
    _T_STOP,
    _ZERO,
    P_B,
    P_CA,
    P_CB,
    P_CC,
    P_G,
    P_GATE,
    P_MX,
    P_MY,
    P_OP,
    P_R,
    balanced_tile_order,
    gaussian_power,
    row_masks,
    tile_table,
)
from splatpress.render.project import TILE, project
from splatpress.render.schedule import claim
from splatpress.render.simd import exp32, exp32_call, lowest_bit, popcount
from splatpress.scene import GaussianScene

F32 = np.float32
TILE_PIXELS = TILE * TILE
#: Rows with at least this many pixels to visit take the score pass's 16-lane loops (swept on the trained scene and
#: snowmiku_plush: 6 in both passes beat 4, 9 and 12 in either).
DENSE_ROW = 6


@numba.njit(cache=True, inline="always")
def _clip01(v: float) -> float:
    return min(1.0, max(0.0, v))


@numba.njit(cache=True, inline="always")
def _composite_step(ok, alpha, cr, cg, cbl, t, col_r, col_g, col_b, amax):
    """Pass 1 at a pixel before its stop, without branches: the renderer's step (float32 T and decisions) with the
    partial colour in float64 and the largest α composited so far. ``ok``: the splat counts at this pixel (exponent
    ≤ 0, α ≥ 1/255). Returns whether the pixel stops here (then it is left as it was) and its new state. Scalars
    in and out: array arguments would cost reference counting per call."""
    test_t = t * (_ONE - alpha)
    update = ok & (test_t >= _T_STOP)
    w = float(alpha * t)
    return (ok & (test_t < _T_STOP),
            test_t if update else t,
            col_r + float(cr) * w if update else col_r,
            col_g + float(cg) * w if update else col_g,
            col_b + float(cbl) * w if update else col_b,
            max(amax, alpha) if update else amax)


@numba.njit(cache=True, inline="always")
def _removal_step(ok, alpha, cr, cg, cbl, bg_r, bg_g, bg_b, t, col_r, col_g, col_b, end_r, end_g, end_b, end_t,
                  gt_r, gt_g, gt_b, err_r, err_g, err_b):
    """Pass 2 at a pixel before its stop, without branches: the splat's weight T·α and the change in squared error
    if it were removed (Eq. 6.5), from the partial colour before it, the colour ``end`` and transmittance ``end_t``
    at the pixel's stop after the removal, the reference ``gt`` and the shown image's error ``err``; then the
    pixel composites it. Returns (weight, ΔSE, new partial colour, new T); where not ``ok``, 0, 0 and the pixel as
    it was."""
    w = float(alpha * t)
    keep = 1.0 / (1.0 - float(alpha))
    t_keep = end_t * keep
    after_r = col_r + float(cr) * w
    after_g = col_g + float(cg) * w
    after_b = col_b + float(cbl) * w
    d = 0.0
    r = _clip01(col_r + (end_r - after_r) * keep + t_keep * bg_r) - gt_r
    d += r * r - err_r * err_r
    r = _clip01(col_g + (end_g - after_g) * keep + t_keep * bg_g) - gt_g
    d += r * r - err_g * err_g
    r = _clip01(col_b + (end_b - after_b) * keep + t_keep * bg_b) - gt_b
    d += r * r - err_b * err_b
    return (w if ok else 0.0,
            d if ok else 0.0,
            after_r if ok else col_r,
            after_g if ok else col_g,
            after_b if ok else col_b,
            t * (_ONE - alpha) if ok else t)


# The per-pixel state the 16-lane loops touch lives in one float64 row per tile row, field f of pixel lx at
# f·16 + lx: separate arrays would need runtime alias checks between every pair, which LLVM gives up on, and the
# loops would not vectorise. float32 values (T, α) are stored exactly as float64.
_T, _CR, _CG, _CB, _AMAX = (f * TILE for f in range(5))  # pass 1: T, partial colour, largest α composited
(_T2, _C2R, _C2G, _C2B, _ER, _EG, _EB, _ET, _GR, _GG, _GB, _XR, _XG, _XB, _FT, _FT1, _FT2, _FT3, _AL, _W, _D) = (
    f * TILE for f in range(21))
# pass 2: T, partial colour, E and T at the stop after the removal, the reference, the shown image's error, the
# T of the first four tail entries (0: none), and each lane's α, weight T·α and ΔSE for the current splat
_PASS1_FIELDS = 5
_PASS2_FIELDS = 21


@numba.njit(cache=True, inline="always")
def _tail_search(tails, lo, hi, threshold) -> int:
    """The last entry of a pixel's tail (rows ``lo:hi`` of ``tails``, T decreasing) at or above ``threshold``, for
    a threshold at or below the first entry's T: the splats up to it are composited once the stop moves. A binary
    search without branches on the data (they mispredict): each step keeps the upper half when it starts at or
    above the threshold."""
    n = hi - lo
    while n > 1:
        half = n >> 1
        lo = lo + half if tails[lo + half, 0] >= threshold else lo
        n -= half
    return lo


@numba.njit(cache=True, inline="always")
def _tail_entry(tails, lo, hi, threshold, t1, t2, t3) -> int:
    """:func:`_tail_search` with the T of the tail's entries 1–3 at hand (0 where the tail is shorter): most
    removals stop within them, found by three comparisons."""
    e = lo + (t1 >= threshold) + (t2 >= threshold) + (t3 >= threshold)
    return _tail_search(tails, e, hi, threshold) if e == lo + 3 else e


@numba.njit(cache=True, error_model="numpy")
def score_tile(tile, offsets, ranks, pack, width, height, tiles_x, gt, background, exact, contrib, dse, hits,
               dense_row) -> float:
    """Score one tile: fills ``contrib``, ``dse`` and ``hits`` (the pixels a splat is composited in) at this tile's
    intersections (list positions); returns the tile's squared error of the rendered (clamped) image against
    ``gt``. Rows with at least ``dense_row`` pixels to visit take the 16-lane loops (numpy's error model: a
    division that could raise would stop them vectorising; none here divides by zero)."""
    x0 = (tile % tiles_x) * TILE
    y0 = (tile // tiles_x) * TILE
    tw = min(TILE, width - x0)
    th = min(TILE, height - y0)
    start = offsets[tile]
    end = offsets[tile + 1]
    rows = np.zeros(TILE, np.uint32)
    row_mask = np.uint32((1 << tw) - 1)  # the pixels inside the image
    one = np.uint32(1)

    # pass 1: composite; for the exact treatment, go on past the stop recording the tail, and composite the stop
    # splat's removal (its "shadow") from (E_K, T_K) until its own stop
    comp = np.zeros(TILE, np.uint32)  # per row, the pixels before their stop
    tail = np.zeros(TILE, np.uint32)  # past the stop, until T falls below the pixel's tail bound
    shad = np.zeros(TILE, np.uint32)  # the stop splat's removal still compositing
    for ly in range(th):
        comp[ly] = row_mask
    n_live = tw * th
    s1 = np.zeros((TILE, _PASS1_FIELDS * TILE), np.float64)  # partial colours in float64: removals divide them
    s1[:, _T:_T + TILE] = 1.0
    bound = np.zeros((TILE, TILE), np.float32)  # the tail's end: no removal lifts T back above it
    stop_pos = np.full((TILE, TILE), end, np.int64)  # list position of the splat the stop came before
    final = np.zeros((TILE, TILE, 3), np.float64)
    final_t = np.ones((TILE, TILE), np.float32)
    shadow = np.zeros((TILE, TILE, 3), np.float64)
    shadow_t = np.ones((TILE, TILE), np.float32)
    cap = 4 * TILE_PIXELS
    tail_pix = np.empty(cap, np.int32)
    tail_val = np.empty((cap, 4), np.float64)  # T after the splat, then E after it
    n_tail = 0
    for j in range(start, end):
        if n_live == 0:
            break
        k = ranks[j]
        mx, my = pack[k, P_MX], pack[k, P_MY]
        ca, cb, cc = pack[k, P_CA], pack[k, P_CB], pack[k, P_CC]
        op, gate = pack[k, P_OP], pack[k, P_GATE]
        if row_masks(mx, my, ca, cb, cc, gate, x0, y0, rows) == 0:
            continue
        cr, cg, cbl = pack[k, P_R], pack[k, P_G], pack[k, P_B]
        for ly in range(th):
            live = comp[ly] | tail[ly] | shad[ly]
            m = rows[ly] & live
            if m == 0:
                continue
            py = F32(y0 + ly)
            v = s1[ly]
            mc = m & comp[ly]
            stops = np.uint32(0)
            if popcount(mc) >= dense_row:
                for lx in range(TILE):
                    pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                    on = ((mc >> np.uint32(lx)) & one) != 0
                    alpha = min(_ALPHA_MAX, op * exp32(pw))
                    ok = on & (pw <= _ZERO) & (alpha >= _ALPHA_MIN)
                    stop, t, r, g, b, am = _composite_step(ok, alpha, cr, cg, cbl, F32(v[_T + lx]), v[_CR + lx],
                                                           v[_CG + lx], v[_CB + lx], F32(v[_AMAX + lx]))
                    v[_T + lx] = t
                    v[_CR + lx] = r
                    v[_CG + lx] = g
                    v[_CB + lx] = b
                    v[_AMAX + lx] = am
                    stops |= np.uint32(stop) << np.uint32(lx)
            else:
                bits = mc
                while bits != 0:
                    lx = lowest_bit(bits)
                    bits &= bits - one
                    pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                    alpha = min(_ALPHA_MAX, op * exp32_call(pw))
                    ok = (pw <= _ZERO) & (alpha >= _ALPHA_MIN)
                    stop, t, r, g, b, am = _composite_step(ok, alpha, cr, cg, cbl, F32(v[_T + lx]), v[_CR + lx],
                                                           v[_CG + lx], v[_CB + lx], F32(v[_AMAX + lx]))
                    v[_T + lx] = t
                    v[_CR + lx] = r
                    v[_CG + lx] = g
                    v[_CB + lx] = b
                    v[_AMAX + lx] = am
                    stops |= np.uint32(stop) << np.uint32(lx)
            # the pixels that stop at this splat and those past their stop, one at a time
            rest = stops | (m & (tail[ly] | shad[ly]))
            while rest != 0:
                lx = lowest_bit(rest)
                rest &= rest - one
                bit = one << np.uint32(lx)
                pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                alpha = min(_ALPHA_MAX, op * exp32_call(pw))
                ok = (pw <= _ZERO) & (alpha >= _ALPHA_MIN)
                t = F32(v[_T + lx])
                test_t = t * (_ONE - alpha)
                if stops & bit:
                    stop_pos[ly, lx] = j
                    final[ly, lx, 0] = v[_CR + lx]
                    final[ly, lx, 1] = v[_CG + lx]
                    final[ly, lx, 2] = v[_CB + lx]
                    final_t[ly, lx] = t
                    comp[ly] &= ~bit
                    if not exact:
                        continue
                    shad[ly] |= bit
                    shadow_t[ly, lx] = t
                    shadow[ly, lx, 0] = v[_CR + lx]
                    shadow[ly, lx, 1] = v[_CG + lx]
                    shadow[ly, lx, 2] = v[_CB + lx]
                    # removing splat i lifts every later T by 1/(1 − α_i) ≤ 1/(1 − the largest α): below this
                    # bound no removal reveals the tail
                    bound[ly, lx] = _T_STOP * (_ONE - F32(v[_AMAX + lx]))
                    tail[ly] |= bit
                    composite = True
                else:
                    # past the stop, with few data-dependent branches: the shadow, then the tail
                    on_s = ok & ((shad[ly] & bit) != 0)
                    st = shadow_t[ly, lx]
                    st_next = st * (_ONE - alpha)
                    shadow_on = on_s & (st_next >= _T_STOP)
                    sw = float(alpha * st)
                    shadow[ly, lx, 0] = shadow[ly, lx, 0] + float(cr) * sw if shadow_on else shadow[ly, lx, 0]
                    shadow[ly, lx, 1] = shadow[ly, lx, 1] + float(cg) * sw if shadow_on else shadow[ly, lx, 1]
                    shadow[ly, lx, 2] = shadow[ly, lx, 2] + float(cbl) * sw if shadow_on else shadow[ly, lx, 2]
                    shadow_t[ly, lx] = st_next if shadow_on else st
                    shad[ly] &= ~(np.uint32(on_s & (st_next < _T_STOP)) << np.uint32(lx))
                    composite = ok & ((tail[ly] & bit) != 0)
                if not composite:
                    continue
                w = float(alpha * t)
                v[_CR + lx] += float(cr) * w
                v[_CG + lx] += float(cg) * w
                v[_CB + lx] += float(cbl) * w
                v[_T + lx] = test_t
                if n_tail == cap:
                    cap *= 2
                    grown_pix = np.empty(cap, np.int32)
                    grown_val = np.empty((cap, 4), np.float64)
                    grown_pix[:n_tail] = tail_pix[:n_tail]
                    grown_val[:n_tail] = tail_val[:n_tail]
                    tail_pix, tail_val = grown_pix, grown_val
                tail_pix[n_tail] = ly * TILE + lx
                tail_val[n_tail, 0] = test_t
                tail_val[n_tail, 1] = v[_CR + lx]
                tail_val[n_tail, 2] = v[_CG + lx]
                tail_val[n_tail, 3] = v[_CB + lx]
                n_tail += 1
                if test_t < bound[ly, lx]:
                    tail[ly] &= ~bit
            n_live -= popcount(live) - popcount(comp[ly] | tail[ly] | shad[ly])
    for ly in range(TILE):
        for lx in range(TILE):
            if stop_pos[ly, lx] == end:  # never stopped: the final colour is what was composited
                final[ly, lx, 0] = s1[ly, _CR + lx]
                final[ly, lx, 1] = s1[ly, _CG + lx]
                final[ly, lx, 2] = s1[ly, _CB + lx]
                final_t[ly, lx] = F32(s1[ly, _T + lx])
    # each pixel's tail entries, contiguous and in compositing order (a stable counting sort by pixel)
    tail_start = np.zeros(TILE_PIXELS + 1, np.int64)
    for e in range(n_tail):
        tail_start[tail_pix[e] + 1] += 1
    for p in range(TILE_PIXELS):
        tail_start[p + 1] += tail_start[p]
    fill = tail_start[:TILE_PIXELS].copy()
    tails = np.empty((max(n_tail, 1), 4), np.float64)
    for e in range(n_tail):
        p = tail_pix[e]
        tails[fill[p]] = tail_val[e]
        fill[p] += 1

    # pass 2's state; per pixel the reference and the rendered (clamped) image's error; the tile's squared error
    s2 = np.zeros((TILE, _PASS2_FIELDS * TILE), np.float64)
    s2[:, _T2:_T2 + TILE] = 1.0
    tile_se = 0.0
    for ly in range(th):
        v = s2[ly]
        for lx in range(tw):
            ft = float(final_t[ly, lx])
            # E and T at the stop after a removal: the final ones, unless the pixel has a tail (searched per splat)
            v[_ER + lx] = final[ly, lx, 0]
            v[_EG + lx] = final[ly, lx, 1]
            v[_EB + lx] = final[ly, lx, 2]
            v[_ET + lx] = ft
            v[_GR + lx] = float(gt[y0 + ly, x0 + lx, 0])
            v[_GG + lx] = float(gt[y0 + ly, x0 + lx, 1])
            v[_GB + lx] = float(gt[y0 + ly, x0 + lx, 2])
            v[_XR + lx] = _clip01(final[ly, lx, 0] + ft * background[0]) - v[_GR + lx]
            v[_XG + lx] = _clip01(final[ly, lx, 1] + ft * background[1]) - v[_GG + lx]
            v[_XB + lx] = _clip01(final[ly, lx, 2] + ft * background[2]) - v[_GB + lx]
            tile_se += v[_XR + lx] * v[_XR + lx]
            tile_se += v[_XG + lx] * v[_XG + lx]
            tile_se += v[_XB + lx] * v[_XB + lx]

    # the stop splat: it is not composited, but removing it lets the pixel go on (the shadow colour)
    if exact:
        for ly in range(th):
            v = s2[ly]
            for lx in range(tw):
                if stop_pos[ly, lx] == end:
                    continue
                st = float(shadow_t[ly, lx])
                r = _clip01(shadow[ly, lx, 0] + st * background[0]) - v[_GR + lx]
                d = r * r - v[_XR + lx] * v[_XR + lx]
                r = _clip01(shadow[ly, lx, 1] + st * background[1]) - v[_GG + lx]
                d += r * r - v[_XG + lx] * v[_XG + lx]
                r = _clip01(shadow[ly, lx, 2] + st * background[2]) - v[_GB + lx]
                d += r * r - v[_XB + lx] * v[_XB + lx]
                dse[stop_pos[ly, lx]] += d

    # pass 2: composite again; for every composited splat, its contribution and the removal's ΔSE
    live2 = np.zeros(TILE, np.uint32)  # the pixels before their stop
    last = start
    for ly in range(th):
        live2[ly] = row_mask
        for lx in range(tw):
            last = max(last, stop_pos[ly, lx])
            p = ly * TILE + lx
            n = tail_start[p + 1] - tail_start[p]
            for e, field in enumerate((_FT, _FT1, _FT2, _FT3)):
                if n > e:
                    s2[ly, field + lx] = tails[tail_start[p] + e, 0]
    stop_flat = stop_pos.ravel()
    by_stop = np.argsort(stop_flat, kind="mergesort")
    next_stop = 0
    bg_r, bg_g, bg_b = background[0], background[1], background[2]
    for j in range(start, last):
        while next_stop < TILE_PIXELS and stop_flat[by_stop[next_stop]] <= j:
            p = by_stop[next_stop]
            live2[p // TILE] &= ~(one << np.uint32(p % TILE))
            next_stop += 1
        k = ranks[j]
        mx, my = pack[k, P_MX], pack[k, P_MY]
        ca, cb, cc = pack[k, P_CA], pack[k, P_CB], pack[k, P_CC]
        op, gate = pack[k, P_OP], pack[k, P_GATE]
        if row_masks(mx, my, ca, cb, cc, gate, x0, y0, rows) == 0:
            continue
        cr, cg, cbl = pack[k, P_R], pack[k, P_G], pack[k, P_B]
        acc_i = 0.0
        acc_d = 0.0
        acc_n = 0
        for ly in range(th):
            m = rows[ly] & live2[ly]
            if m == 0:
                continue
            py = F32(y0 + ly)
            v = s2[ly]
            if popcount(m) >= dense_row:
                # α everywhere at once; the pixels whose tail this removal reaches: 1e-4·(1 − α) at or below the
                # T after the stop splat
                hit = np.uint32(0)
                reach = np.uint32(0)
                for lx in range(TILE):
                    pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                    on = ((m >> np.uint32(lx)) & one) != 0
                    alpha = min(_ALPHA_MAX, op * exp32(pw))
                    ok = on & (pw <= _ZERO) & (alpha >= _ALPHA_MIN)
                    hit |= np.uint32(ok) << np.uint32(lx)
                    reach |= np.uint32(ok & (float(_T_STOP * (_ONE - alpha)) <= v[_FT + lx])) << np.uint32(lx)
                    v[_AL + lx] = alpha
                # there, E and T at the moved stop, from the tail
                bits = reach
                while bits != 0:
                    lx = lowest_bit(bits)
                    bits &= bits - one
                    p = ly * TILE + lx
                    e = _tail_entry(tails, tail_start[p], tail_start[p + 1], float(_T_STOP * (_ONE - F32(v[_AL + lx]))),
                                    v[_FT1 + lx], v[_FT2 + lx], v[_FT3 + lx])
                    v[_ET + lx] = tails[e, 0]
                    v[_ER + lx] = tails[e, 1]
                    v[_EG + lx] = tails[e, 2]
                    v[_EB + lx] = tails[e, 3]
                for lx in range(TILE):
                    ok = ((hit >> np.uint32(lx)) & one) != 0
                    w, d, r, g, b, t = _removal_step(
                        ok, F32(v[_AL + lx]), cr, cg, cbl, bg_r, bg_g, bg_b, F32(v[_T2 + lx]), v[_C2R + lx],
                        v[_C2G + lx], v[_C2B + lx], v[_ER + lx], v[_EG + lx], v[_EB + lx], v[_ET + lx], v[_GR + lx],
                        v[_GG + lx], v[_GB + lx], v[_XR + lx], v[_XG + lx], v[_XB + lx])
                    v[_W + lx] = w
                    v[_D + lx] = d
                    v[_C2R + lx] = r
                    v[_C2G + lx] = g
                    v[_C2B + lx] = b
                    v[_T2 + lx] = t
                acc_n += popcount(hit)
                for lx in range(TILE):  # in pixel order, as the scalar path adds them
                    acc_i += v[_W + lx]
                    acc_d += v[_D + lx]
                bits = reach  # back to the final E and T
                while bits != 0:
                    lx = lowest_bit(bits)
                    bits &= bits - one
                    v[_ET + lx] = float(final_t[ly, lx])
                    v[_ER + lx] = final[ly, lx, 0]
                    v[_EG + lx] = final[ly, lx, 1]
                    v[_EB + lx] = final[ly, lx, 2]
            else:
                bits = m
                while bits != 0:
                    lx = lowest_bit(bits)
                    bits &= bits - one
                    pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                    if pw > _ZERO:
                        continue
                    alpha = min(_ALPHA_MAX, op * exp32_call(pw))
                    if alpha < _ALPHA_MIN:
                        continue
                    threshold = float(_T_STOP * (_ONE - alpha))
                    e_r, e_g, e_b, e_t = v[_ER + lx], v[_EG + lx], v[_EB + lx], v[_ET + lx]
                    if threshold <= v[_FT + lx]:
                        p = ly * TILE + lx
                        e = _tail_entry(tails, tail_start[p], tail_start[p + 1], threshold, v[_FT1 + lx], v[_FT2 + lx],
                                        v[_FT3 + lx])
                        e_t, e_r, e_g, e_b = tails[e, 0], tails[e, 1], tails[e, 2], tails[e, 3]
                    w, d, r, g, b, t = _removal_step(
                        True, alpha, cr, cg, cbl, bg_r, bg_g, bg_b, F32(v[_T2 + lx]), v[_C2R + lx], v[_C2G + lx],
                        v[_C2B + lx], e_r, e_g, e_b, e_t, v[_GR + lx], v[_GG + lx], v[_GB + lx], v[_XR + lx],
                        v[_XG + lx], v[_XB + lx])
                    v[_C2R + lx] = r
                    v[_C2G + lx] = g
                    v[_C2B + lx] = b
                    v[_T2 + lx] = t
                    acc_n += 1
                    acc_i += w
                    acc_d += d
        contrib[j] += acc_i
        dse[j] += acc_d
        hits[j] += acc_n
    return tile_se


@numba.njit(parallel=True, cache=True)
def _score_kernel(tile_order, offsets, ranks, pack, width, height, tiles_x, gt, background, exact, contrib, dse,
                  hits, tile_se, lanes, dense_row):
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            k = claim(next_item)
            if k >= tile_order.shape[0]:
                break
            tile = tile_order[k]
            tile_se[tile] = score_tile(tile, offsets, ranks, pack, width, height, tiles_x, gt, background, exact,
                                       contrib, dse, hits, dense_row)


@numba.njit(cache=True)
def _reduce_by_splat(ids, per_intersection, out):
    """out[ids[j]] += per_intersection[j] in intersection order: a fixed order, so a fixed float64 result."""
    for j in range(ids.shape[0]):
        out[ids[j]] += per_intersection[j]


@dataclass
class CameraScore:
    """One camera's scores, per splat (float64): contribution Σ_x T·α in pixels (Eq. 5.2 × W·H) and ΔSE (Eq. 6.3)."""

    contribution: np.ndarray
    delta_se: np.ndarray
    pixels: int
    squared_error: float  # of the rendered, clamped image against the reference
    hits: np.ndarray  # int64: the pixels each splat is composited in (the hit count of LightGaussian's score)


def score_camera(scene: GaussianScene, camera: Camera, image: np.ndarray, exact: bool = True,
                 background: np.ndarray | None = None, *, dense_row: int = DENSE_ROW) -> CameraScore:
    """The modified render pass for one camera against its reference ``image`` (H, W, 3) in [0, 1]. Rows with at
    least ``dense_row`` pixels to visit take the 16-lane loops (1: every row, 17: none); the result is the same."""
    gt = np.ascontiguousarray(image, dtype=np.float32)
    if gt.shape != (camera.height, camera.width, 3):
        raise ValueError(f"reference image has shape {gt.shape}, camera {camera.name} is "
                         f"{camera.width}x{camera.height}")
    bg = np.zeros(3) if background is None else np.asarray(background, np.float64).reshape(3)
    proj = project(scene, camera)
    bins = bin_tiles(proj)
    pack, rows = tile_table(proj, bins)
    n_int = bins.num_intersections
    contrib_int = np.zeros(n_int, np.float64)
    dse_int = np.zeros(n_int, np.float64)
    hits_int = np.zeros(n_int, np.int64)
    tile_se = np.zeros(bins.tiles_x * bins.tiles_y, np.float64)
    _score_kernel(balanced_tile_order(bins), bins.offsets, rows, pack, camera.width, camera.height,
                  bins.tiles_x, gt, bg, exact, contrib_int, dse_int, hits_int, tile_se, numba.get_num_threads(),
                  int(dense_row))
    contribution = np.zeros(scene.num_splats, np.float64)
    delta_se = np.zeros(scene.num_splats, np.float64)
    _reduce_by_splat(bins.ids, contrib_int, contribution)
    _reduce_by_splat(bins.ids, dse_int, delta_se)
    hits = np.bincount(bins.ids, weights=hits_int, minlength=scene.num_splats).astype(np.int64)  # exact below 2^53
    return CameraScore(contribution, delta_se, camera.width * camera.height, float(tile_se.sum()), hits)


#: Per-view MSE floor of the view-weighted objective (50 dB): views matched better than this (a self-referenced
#: start) weigh the same, instead of dividing by an MSE of float rounding.
VIEW_MSE_FLOOR = 1e-5

OBJECTIVES = ("views", "pooled")


@dataclass
class SceneScore:
    """Scores summed over cameras.

    ``contribution`` is I_k of Eq. 5.3 (the mean over cameras of the fraction of each image the splat draws);
    ``delta_se`` is ΔSE_k of Eq. 6.3 summed over every pixel and channel of every image, and ``delta_mse`` the
    same averaged (ΔMSE_k, 6.3).

    The pooled ΔMSE weighs every pixel alike, so views that are matched worst (the largest squared error) dominate
    it, while the quality people report is the mean over views of each view's PSNR. ``delta_rel`` is
    Σ_v ΔSE_k(v) / SE(v) (per-view MSE floored at ``VIEW_MSE_FLOOR``): to first order, the change in
    Σ_v ln MSE(v), i.e. in the mean per-view PSNR, that removing splat k causes. ``objective_dmse("views")``
    expresses it in MSE units at the views' geometric-mean MSE M — the pooled ΔMSE when all views are matched
    equally well — so that ΔMSE_MAX means the same for both objectives.
    """

    contribution: np.ndarray
    delta_se: np.ndarray
    values: int  # pixels × channels summed over the cameras
    squared_error: float  # of the current renders against the references, summed
    hits: np.ndarray  # int64: composited pixels summed over the cameras
    delta_rel: np.ndarray  # Σ_v ΔSE_k(v) / SE(v), the per-view squared errors floored
    view_mse: np.ndarray  # each view's MSE against its reference (not floored)

    @property
    def delta_mse(self) -> np.ndarray:
        return self.delta_se / max(self.values, 1)

    @property
    def mse(self) -> float:
        return self.squared_error / max(self.values, 1)

    @property
    def geo_mse(self) -> float:
        """Geometric mean of the floored per-view MSEs: −10·log10 of it is the mean per-view PSNR."""
        if self.view_mse.size == 0:
            return 0.0
        return float(np.exp(np.mean(np.log(np.maximum(self.view_mse, VIEW_MSE_FLOOR)))))

    def objective_mse(self, objective: str = "views") -> float:
        """The scene's error under ``objective``: the pooled MSE, or the views' geometric-mean MSE."""
        return self.mse if objective == "pooled" else self.geo_mse

    def psnr(self, objective: str = "views") -> float:
        """The pooled PSNR, or the mean of the per-view PSNRs (not floored; inf where a view matches exactly)."""
        if objective == "pooled":
            return 10.0 * math.log10(1.0 / self.mse) if self.mse > 0 else math.inf
        if self.view_mse.size == 0 or (self.view_mse <= 0).any():
            return math.inf
        return float(np.mean(-10.0 * np.log10(self.view_mse)))

    def objective_dmse(self, objective: str = "views") -> np.ndarray:
        """Each splat's removal cost under ``objective`` in MSE units: ΔMSE_k (pooled) or M·delta_rel_k / V."""
        if objective == "pooled":
            return self.delta_mse
        return self.geo_mse * self.delta_rel / max(self.view_mse.size, 1)

    def subset(self, keep: np.ndarray) -> SceneScore:
        """The per-splat arrays restricted to ``keep`` (the per-view totals unchanged)."""
        return replace(self, contribution=self.contribution[keep], delta_se=self.delta_se[keep],
                       hits=self.hits[keep], delta_rel=self.delta_rel[keep])


def score_views(scene: GaussianScene, views: Sequence[tuple[Camera, np.ndarray]], exact: bool = True,
                background: np.ndarray | None = None, progress: bool = True, desc: str = "score",
                on_camera: Callable[[int, CameraScore], None] | None = None) -> SceneScore:
    """Score ``scene`` against every (camera, reference image) pair; cameras are summed in their given order."""
    contribution = np.zeros(scene.num_splats, np.float64)
    delta_se = np.zeros(scene.num_splats, np.float64)
    delta_rel = np.zeros(scene.num_splats, np.float64)
    hits = np.zeros(scene.num_splats, np.int64)
    view_mse = np.zeros(len(views), np.float64)
    values = 0
    squared_error = 0.0
    for index, (camera, image) in enumerate(tqdm(views, desc=desc, unit="view", disable=not progress, leave=False)):
        cs = score_camera(scene, camera, image, exact, background)
        contribution += cs.contribution / cs.pixels
        delta_se += cs.delta_se
        view_mse[index] = cs.squared_error / (3 * cs.pixels)
        delta_rel += cs.delta_se / (3 * cs.pixels * max(view_mse[index], VIEW_MSE_FLOOR))
        hits += cs.hits
        values += 3 * cs.pixels
        squared_error += cs.squared_error
        if on_camera is not None:
            on_camera(index, cs)
    return SceneScore(contribution / max(len(views), 1), delta_se, values, squared_error, hits, delta_rel, view_mse)
