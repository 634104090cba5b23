"""The modified render pass: every splat's contribution and the exact change in squared error if it were removed.

Long (over 400 lines) because the score kernel is one numba function per tile (:func:`score_tile`): its two
passes share the tile's scratch arrays and its log, and the formula below is what they compute; the
scene-level objectives over many views are in :mod:`splatpress.stages.scores`.

For one camera and its reference image, a single pass yields per splat j (thesis chapters 5.3 and 6.2):

- the contribution I_j(s) = Σ_x T_j·α_j (Eq. 5.2, here in pixel units: divide by W·H for the image fraction);
- ΔSE_j = Σ_x Σ_channels (c̃_j(x) − c_gt(x))² − (c(x) − c_gt(x))² (Eq. 6.2–6.3), the change in squared error
  of the rendered image (clamped to [0, 1], as it is displayed and scored) when splat j is removed.

With E_m the colour of the first m composited splats of a pixel, T_m the transmittance after them and K its stop,
removing splat j keeps the first j splats and lifts every later splat's weight by 1/(1 − α_j) (Eq. 6.4–6.5):

    c̃_j = E_j + (E_K' − E_{j+1}) / (1 − α_j) + T_K'·c_bg / (1 − α_j).

The thesis takes K' = K, the pixel's stop index before the removal (6.2.2). That is exact only while the stop
does not move, and on opaque surfaces it does: dividing the later transmittances by (1 − α_j) can lift them back
above the 1e-4 stop and reveal splats behind it. The exact treatment (the default) keeps compositing past the stop
while T ≥ 1e-4·(1 − α_max), α_max the largest α composited before the stop (removing splat j raises the later T
by 1/(1 − α_j) ≤ 1/(1 − α_max), at most 100×), and takes K' as the first k ≥ K with T_{k+1} < 1e-4·(1 − α_j).
It also scores the splat the stop came before: it is never composited, yet removing it lets the pixel go on
compositing the splats behind it, from (E_K, T_K) until their own stop.
``exact=False`` gives the thesis's formula.

The kernel evaluates the same formula in a form that needs no partial colour E_j. With the pixel's shown colour
c = E_K + T_K·c_bg, R_{j+1} = c − E_{j+1} the closed colour of what it composites after j (the background
included) and M_j = (E_K' + T_K'·c_bg) − c the change at the moved stop (0 while it does not move):

    c̃_j − c = (α_j·R_{j+1} + M_j) / (1 − α_j) − T_j·α_j·c_j,
    ΔSE_j(x) = Σ_channels (clip(c̃_j) − clip(c))·(clip(c̃_j) + clip(c) − 2·c_gt).

Pass 1 composites front to back in float32 exactly as the renderer does (every skip and stop decision, and c, are
the renderer's) and logs α_j and T_j·α_j of every composited splat and pixel; pass 2 walks the log back to front,
so that R grows by T_j·α_j·c_j per splat in float64: the difference the removal divides by (1 − α_j), up to 100×,
is summed directly instead of left as the difference of two sums, and c's float32 rounding enters ΔSE only
multiplied by c̃_j − c. The tails past the stop and the stop splat's removal are kept relative to the stop, in
float64.

Each (tile, splat) intersection is written by one tile only, and the per-splat reduction runs in a fixed order in
float64, so the result is identical for every thread count.

Like the renderer, the kernel does rows with many pixels to visit 16 pixels at a time without branches (same
operations, same bytes as its per-pixel walk): pass 1 composites the pixels before their stop that way and the
stops, tails and shadows one at a time; pass 2 checks the 16 pixels for a moved stop (1e-4·(1 − α_j) at or below
the T after the stop splat), searches the tail where it moved, then evaluates the removal 16 at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numba import prange

from splatpress.cameras import Camera
from splatpress.kernels.schedule import claimed_in
from splatpress.kernels.simd import lowest_bit, popcount
from splatpress.render.binning import bin_tiles
from splatpress.render.composite import (
    P_B,
    P_G,
    P_R,
    balanced_tile_order,
    tile_box,
    tile_splat,
    tile_table,
)
from splatpress.render.pixel import (
    SKIP,
    STOP,
    blend_weight,
    clip01,
    composited,
    gaussian_power,
    lifted_stop,
    pixel_step,
    splat_alpha,
    splat_alpha_lanes,
    stops,
    transmit,
)
from splatpress.render.project import TILE, project
from splatpress.scene import GaussianScene

F32 = np.float32
_ZERO = F32(0.0)
TILE_PIXELS = TILE * TILE
#: Rows with at least this many pixels to visit take the score pass's 16-lane loops (swept with
#: ``benchmarks/score_speed.py`` on the trained scene and snowmiku_plush against 4, 9 and 12).
DENSE_ROW = 6
#: The first size of each thread's pass-1 log (floats) and tail (entries): most tiles of a 1080p frame fit.
SCRATCH = (1 << 18, 4 * TILE_PIXELS)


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


# The per-pixel state the 16-lane loops touch lives in one array per pass, field f of pixel (lx, ly) at
# [ly, f·16 + lx]: with separate arrays LLVM would need runtime alias checks between every pair, which it gives up on,
# and the loops would not vectorise. The loops index it in place: a row view per iteration takes and drops a
# reference (atomic operations), which slowed the score pass. They read and write the log directly,
# from a position LLVM can see is ≥ 0: numba wraps negative indices, and the per-lane wraparound kept the log's
# loops scalar.
_P1 = 5  # pass 1, float32: T, colour, the largest α composited
_T, _CR, _CG, _CB, _AMAX = (f * TILE for f in range(_P1))
_P2 = 17  # pass 2, float64: R, the shown colour, the reference, the T of the first four tail entries (0: none),
# the change M of the shown colour at the moved stop, and the current splat's ΔSE per lane
(_RR, _RG, _RB, _SR, _SG, _SB, _GR, _GG, _GB, _FT, _FT1, _FT2, _FT3, _MR, _MG, _MB, _D) = (
    f * TILE for f in range(_P2))


@numba.njit(cache=True, inline="always")
def _channel_dse(shown, change, gt) -> float:
    """(clip(c + Δc) − gt)² − (clip(c) − gt)² as a product of the difference and the sum: exact to the rounding of
    Δc however small it is."""
    u = clip01(shown + change)
    s = clip01(shown)
    return (u - s) * (u + s - 2.0 * gt)


@numba.njit(cache=True, inline="always")
def _removal_dse(alpha, w, cr, cg, cbl, r_r, r_g, r_b, m_r, m_g, m_b, s_r, s_g, s_b, gt_r, gt_g, gt_b) -> float:
    """ΔSE of removing a splat (Eq. 6.5, rearranged): with R the closed colour of what the pixel composites after
    it (down to its stop, the background through T_K included) and M the change of that colour when the stop moves
    (the tail, 0 if it does not), the shown colour changes by Δc = (α·R + M)/(1 − α) − T·α·c."""
    keep = 1.0 / (1.0 - alpha)
    ak = alpha * keep
    d = _channel_dse(s_r, ak * r_r + keep * m_r - w * cr, gt_r)
    d += _channel_dse(s_g, ak * r_g + keep * m_g - w * cg, gt_g)
    d += _channel_dse(s_b, ak * r_b + keep * m_b - w * cbl, gt_b)
    return d


@numba.njit(cache=True, error_model="numpy")
def score_tile(tile, offsets, ranks, pack, width, height, tiles_x, gt, background, exact, contrib, dse, hits,
               dense_row, log, vis, tail_pix, tail_val, tails):
    """Score one tile: fills ``contrib``, ``dse`` and ``hits`` (the pixels a splat is composited in) at this tile's
    intersections (list positions). Rows with at least ``dense_row`` pixels to visit take the 16-lane loops (numpy's
    error model: a division that could raise would stop them vectorising; none here divides by zero).

    ``log``, ``vis`` (one row per row and splat of the tile at least), ``tail_pix``, ``tail_val`` and ``tails``
    (as long as ``tail_pix``) are the caller's scratch. Returns the tile's squared error of the rendered (clamped)
    image against ``gt`` and 0, or, before writing anything, 1 when ``log`` or 2 when the tail arrays are too
    short: the caller grows that one and scores the tile again. Growing them here instead (arrays reassigned inside
    the loops) slowed both passes, the thesis's formula too."""
    x0, y0, tw, th = tile_box(tile, tiles_x, width, height)
    start = offsets[tile]
    end = offsets[tile + 1]
    rows = np.zeros(TILE, np.uint32)
    row_mask = np.uint32((1 << tw) - 1)  # the pixels inside the image
    one = np.uint32(1)

    # pass 1: composite as the renderer does (the per-pixel step of :mod:`splatpress.render.pixel`), logging each
    # composited splat's α and weight; for the exact treatment, go on past the stop recording the tail, and
    # composite the stop splat's removal (its "shadow") from T_K until its own stop, both relative to the stop.
    # Its 16-lane row is not the renderer's ``_dense_row``: it also logs α and T·α and keeps the largest α.
    comp = np.zeros(TILE, np.uint32)  # per row, the pixels before their stop
    tail = np.zeros(TILE, np.uint32)  # past the stop, until T falls below the pixel's tail bound
    shad = np.zeros(TILE, np.uint32)  # the stop splat's removal still compositing
    for ly in range(th):
        comp[ly] = row_mask
    n_live = tw * th
    s1 = np.zeros((TILE, _P1 * TILE), np.float32)
    s1[:, _T:_T + TILE] = 1.0
    bound = np.zeros((TILE, TILE), np.float32)  # the tail's end: no removal lifts T back above it
    stop_pos = np.full((TILE, TILE), end, np.int64)  # list position of the splat the stop came before
    final = np.zeros((TILE, TILE, 3), np.float32)
    final_t = np.ones((TILE, TILE), np.float32)
    shadow = np.zeros((TILE, TILE, 3), np.float64)  # relative to the stop
    shadow_t = np.ones((TILE, TILE), np.float32)
    tail_u = np.zeros((TILE, TILE, 3), np.float64)  # the tail's colour, relative to the stop
    tail_t = np.ones((TILE, TILE), np.float32)
    cap = tail_pix.shape[0]  # tail entries: the pixel, and in ``tail_val`` T after the splat and the tail's colour
    n_tail = 0
    # pass 1's log for pass 2: per (splat, row) where pixels composite, the list position, the row's mask (bits
    # 0–15), row (16–19) and layout (bit 20: 16 α then 16 weights, else an (α, weight) pair per pixel in lane
    # order), and where its values start in ``log``
    n_vis = 0
    l_cap = log.shape[0]
    n_l = 0
    for j in range(start, end):
        if n_live == 0:
            break
        k, mx, my, ca, cb, cc, op, gate, reached = tile_splat(pack, ranks, j, x0, y0, rows)
        if reached == 0:
            continue
        cr, cg, cbl = pack[k, P_R], pack[k, P_G], pack[k, P_B]
        for ly in range(th):
            live = comp[ly] | tail[ly] | shad[ly]
            m = rows[ly] & live
            if m == 0:
                continue
            py = F32(y0 + ly)
            mc = m & comp[ly]
            stopped = np.uint32(0)
            hit = np.uint32(0)
            if n_l + 2 * TILE > l_cap:
                return 0.0, 1
            dense = popcount(mc) >= dense_row
            n_put = 0
            if dense:
                at = max(n_l, 0)  # the log's position, ≥ 0 as LLVM can see
                for lx in range(TILE):
                    pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                    on = ((mc >> np.uint32(lx)) & one) != 0
                    alpha = splat_alpha_lanes(op, pw)
                    ok = on & composited(pw, alpha)
                    t = s1[ly, _T + lx]
                    test_t = transmit(t, alpha)
                    stop = stops(test_t)
                    update = ok & (not stop)
                    w = blend_weight(alpha, t)
                    s1[ly, _CR + lx] = s1[ly, _CR + lx] + cr * w if update else s1[ly, _CR + lx]
                    s1[ly, _CG + lx] = s1[ly, _CG + lx] + cg * w if update else s1[ly, _CG + lx]
                    s1[ly, _CB + lx] = s1[ly, _CB + lx] + cbl * w if update else s1[ly, _CB + lx]
                    s1[ly, _T + lx] = test_t if update else t
                    s1[ly, _AMAX + lx] = max(s1[ly, _AMAX + lx], alpha) if update else s1[ly, _AMAX + lx]
                    log[at + lx] = alpha if update else _ZERO
                    log[at + TILE + lx] = w if update else _ZERO
                    stopped |= np.uint32(ok & stop) << np.uint32(lx)
                    hit |= np.uint32(update) << np.uint32(lx)
                if hit != 0:
                    n_put = 2 * TILE
            else:
                bits = mc
                while bits != 0:
                    lx = lowest_bit(bits)
                    bits &= bits - one
                    pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                    step, alpha, w, t_next = pixel_step(pw, op, gate, s1[ly, _T + lx])
                    if step == SKIP:
                        continue
                    if step == STOP:
                        stopped |= one << np.uint32(lx)
                        continue
                    s1[ly, _CR + lx] = s1[ly, _CR + lx] + cr * w
                    s1[ly, _CG + lx] = s1[ly, _CG + lx] + cg * w
                    s1[ly, _CB + lx] = s1[ly, _CB + lx] + cbl * w
                    s1[ly, _T + lx] = t_next
                    s1[ly, _AMAX + lx] = max(s1[ly, _AMAX + lx], alpha)
                    log[n_l + n_put] = alpha
                    log[n_l + n_put + 1] = w
                    n_put += 2
                    hit |= one << np.uint32(lx)
            if hit != 0:
                vis[n_vis, 0] = j
                vis[n_vis, 1] = hit | (np.uint32(ly) << np.uint32(16)) | (np.uint32(dense) << np.uint32(20))
                vis[n_vis, 2] = n_l
                n_vis += 1
                n_l += n_put
            rest = stopped | (m & (tail[ly] | shad[ly]))
            while rest != 0:
                lx = lowest_bit(rest)
                rest &= rest - one
                bit = one << np.uint32(lx)
                pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                alpha = splat_alpha(op, pw)
                ok = composited(pw, alpha)
                if stopped & bit:
                    stop_pos[ly, lx] = j
                    final[ly, lx, 0] = s1[ly, _CR + lx]
                    final[ly, lx, 1] = s1[ly, _CG + lx]
                    final[ly, lx, 2] = s1[ly, _CB + lx]
                    final_t[ly, lx] = s1[ly, _T + lx]
                    comp[ly] &= ~bit
                    if not exact:
                        continue
                    shad[ly] |= bit
                    shadow_t[ly, lx] = s1[ly, _T + lx]
                    tail_t[ly, lx] = s1[ly, _T + lx]
                    bound[ly, lx] = lifted_stop(s1[ly, _AMAX + lx])
                    tail[ly] |= bit
                    composite = True
                else:
                    on_s = ok & ((shad[ly] & bit) != 0)
                    st = shadow_t[ly, lx]
                    st_next = transmit(st, alpha)
                    shadow_stop = stops(st_next)
                    shadow_on = on_s & (not shadow_stop)
                    sw = float(blend_weight(alpha, st))
                    shadow[ly, lx, 0] = shadow[ly, lx, 0] + float(cr) * sw if shadow_on else shadow[ly, lx, 0]
                    shadow[ly, lx, 1] = shadow[ly, lx, 1] + float(cg) * sw if shadow_on else shadow[ly, lx, 1]
                    shadow[ly, lx, 2] = shadow[ly, lx, 2] + float(cbl) * sw if shadow_on else shadow[ly, lx, 2]
                    shadow_t[ly, lx] = st_next if shadow_on else st
                    shad[ly] &= ~(np.uint32(on_s & shadow_stop) << np.uint32(lx))
                    composite = ok & ((tail[ly] & bit) != 0)
                if not composite:
                    continue
                t = tail_t[ly, lx]
                test_t = transmit(t, alpha)
                w = float(blend_weight(alpha, t))
                tail_u[ly, lx, 0] += float(cr) * w
                tail_u[ly, lx, 1] += float(cg) * w
                tail_u[ly, lx, 2] += float(cbl) * w
                tail_t[ly, lx] = test_t
                if n_tail == cap:
                    return 0.0, 2
                tail_pix[n_tail] = ly * TILE + lx
                tail_val[n_tail, 0] = test_t
                tail_val[n_tail, 1] = tail_u[ly, lx, 0]
                tail_val[n_tail, 2] = tail_u[ly, lx, 1]
                tail_val[n_tail, 3] = tail_u[ly, lx, 2]
                n_tail += 1
                if test_t < bound[ly, lx]:
                    tail[ly] &= ~bit
            n_live -= popcount(live) - popcount(comp[ly] | tail[ly] | shad[ly])
    for ly in range(TILE):
        for lx in range(TILE):
            if stop_pos[ly, lx] == end:
                final[ly, lx, 0] = s1[ly, _CR + lx]
                final[ly, lx, 1] = s1[ly, _CG + lx]
                final[ly, lx, 2] = s1[ly, _CB + lx]
                final_t[ly, lx] = s1[ly, _T + lx]
    # each pixel's tail entries, contiguous and in compositing order (a stable counting sort by pixel, into
    # ``tails``: T after the splat, then the change M of the shown colour if a removal moves the stop there,
    # E_e + T_e·c_bg − c)
    tail_start = np.zeros(TILE_PIXELS + 1, np.int64)
    for e in range(n_tail):
        tail_start[tail_pix[e] + 1] += 1
    for p in range(TILE_PIXELS):
        tail_start[p + 1] += tail_start[p]
    bg_r, bg_g, bg_b = background[0], background[1], background[2]
    fill = tail_start[:TILE_PIXELS].copy()
    for e in range(n_tail):
        p = tail_pix[e]
        q = fill[p]
        dt = tail_val[e, 0] - float(final_t[p // TILE, p % TILE])
        tails[q, 0] = tail_val[e, 0]
        tails[q, 1] = tail_val[e, 1] + dt * bg_r
        tails[q, 2] = tail_val[e, 2] + dt * bg_g
        tails[q, 3] = tail_val[e, 3] + dt * bg_b
        fill[p] += 1

    # pass 2's state per pixel: R = T_K·c_bg (no splat after the last one), the shown colour c, the reference and
    # the T of the first four tail entries; the stop splat's ΔSE, from its shadow
    s2 = np.zeros((TILE, _P2 * TILE), np.float64)
    tailed = np.zeros(TILE, np.uint32)  # per row, the pixels with a tail (none without the exact treatment)
    tile_se = 0.0
    for ly in range(th):
        v = s2[ly]
        for lx in range(tw):
            ft = float(final_t[ly, lx])
            v[_RR + lx] = ft * bg_r
            v[_RG + lx] = ft * bg_g
            v[_RB + lx] = ft * bg_b
            v[_SR + lx] = float(final[ly, lx, 0]) + ft * bg_r
            v[_SG + lx] = float(final[ly, lx, 1]) + ft * bg_g
            v[_SB + lx] = float(final[ly, lx, 2]) + ft * bg_b
            v[_GR + lx] = float(gt[y0 + ly, x0 + lx, 0])
            v[_GG + lx] = float(gt[y0 + ly, x0 + lx, 1])
            v[_GB + lx] = float(gt[y0 + ly, x0 + lx, 2])
            for f, g in ((_SR, _GR), (_SG, _GG), (_SB, _GB)):
                err = clip01(v[f + lx]) - v[g + lx]
                tile_se += err * err
            p = ly * TILE + lx
            n = tail_start[p + 1] - tail_start[p]
            for e, field in enumerate((_FT, _FT1, _FT2, _FT3)):
                if n > e:
                    v[field + lx] = tails[tail_start[p] + e, 0]
            if n > 0:
                tailed[ly] |= one << np.uint32(lx)
            if exact and stop_pos[ly, lx] != end:
                dt = float(shadow_t[ly, lx]) - ft
                d = _channel_dse(v[_SR + lx], shadow[ly, lx, 0] + dt * bg_r, v[_GR + lx])
                d += _channel_dse(v[_SG + lx], shadow[ly, lx, 1] + dt * bg_g, v[_GG + lx])
                d += _channel_dse(v[_SB + lx], shadow[ly, lx, 2] + dt * bg_b, v[_GB + lx])
                dse[stop_pos[ly, lx]] += d

    # pass 2, back to front over pass 1's log: R, the closed colour of what each pixel composites after the
    # current splat, grows by T·α·c per splat. Its names differ from pass 1's float32 ones: reusing them made
    # numba evaluate T·α·c in float32 in the per-pixel walk, so that it no longer matched the 16-lane loop.
    pos = n_vis - 1
    while pos >= 0:
        j = vis[pos, 0]
        k = ranks[j]
        c_r, c_g, c_b = np.float64(pack[k, P_R]), np.float64(pack[k, P_G]), np.float64(pack[k, P_B])
        acc_i = 0.0
        acc_d = 0.0
        acc_n = 0
        while pos >= 0 and vis[pos, 0] == j:
            word = np.uint32(vis[pos, 1])
            a0 = max(vis[pos, 2], 0)  # the log's position, ≥ 0 as LLVM can see
            pos -= 1
            hit = word & np.uint32(0xFFFF)
            ly = (word >> np.uint32(16)) & np.uint32(0xF)
            if (word >> np.uint32(20)) != 0:
                reach = np.uint32(0)
                for lx in range(TILE if (hit & tailed[ly]) != 0 else 0):
                    ok = ((hit >> np.uint32(lx)) & one) != 0
                    moves = float(lifted_stop(log[a0 + lx])) <= s2[ly, _FT + lx]
                    reach |= np.uint32(ok & moves) << np.uint32(lx)
                bits = reach
                while bits != 0:
                    lx = lowest_bit(bits)
                    bits &= bits - one
                    p = ly * TILE + lx
                    threshold = float(lifted_stop(log[a0 + lx]))
                    e = _tail_entry(tails, tail_start[p], tail_start[p + 1], threshold, s2[ly, _FT1 + lx],
                                    s2[ly, _FT2 + lx], s2[ly, _FT3 + lx])
                    s2[ly, _MR + lx] = tails[e, 1]
                    s2[ly, _MG + lx] = tails[e, 2]
                    s2[ly, _MB + lx] = tails[e, 3]
                for lx in range(TILE):
                    ok = ((hit >> np.uint32(lx)) & one) != 0
                    moved = ((reach >> np.uint32(lx)) & one) != 0
                    a_j = np.float64(log[a0 + lx])
                    w_j = np.float64(log[a0 + TILE + lx])
                    m_r, m_g, m_b = s2[ly, _MR + lx], s2[ly, _MG + lx], s2[ly, _MB + lx]
                    d = _removal_dse(a_j, w_j, c_r, c_g, c_b, s2[ly, _RR + lx], s2[ly, _RG + lx], s2[ly, _RB + lx],
                                     m_r if moved else 0.0, m_g if moved else 0.0, m_b if moved else 0.0,
                                     s2[ly, _SR + lx], s2[ly, _SG + lx], s2[ly, _SB + lx],
                                     s2[ly, _GR + lx], s2[ly, _GG + lx], s2[ly, _GB + lx])
                    s2[ly, _D + lx] = d if ok else 0.0
                    s2[ly, _RR + lx] = s2[ly, _RR + lx] + w_j * c_r if ok else s2[ly, _RR + lx]
                    s2[ly, _RG + lx] = s2[ly, _RG + lx] + w_j * c_g if ok else s2[ly, _RG + lx]
                    s2[ly, _RB + lx] = s2[ly, _RB + lx] + w_j * c_b if ok else s2[ly, _RB + lx]
                acc_n += popcount(hit)
                for lx in range(TILE):
                    acc_i += np.float64(log[a0 + TILE + lx])
                    acc_d += s2[ly, _D + lx]
            else:
                a = a0
                bits = hit
                while bits != 0:
                    lx = lowest_bit(bits)
                    bits &= bits - one
                    a_j = np.float64(log[a])
                    w_j = np.float64(log[a + 1])
                    a += 2
                    m_r, m_g, m_b = 0.0, 0.0, 0.0
                    threshold = float(lifted_stop(F32(a_j)))
                    if threshold <= s2[ly, _FT + lx]:
                        p = ly * TILE + lx
                        e = _tail_entry(tails, tail_start[p], tail_start[p + 1], threshold, s2[ly, _FT1 + lx],
                                        s2[ly, _FT2 + lx], s2[ly, _FT3 + lx])
                        m_r, m_g, m_b = tails[e, 1], tails[e, 2], tails[e, 3]
                    acc_d += _removal_dse(a_j, w_j, c_r, c_g, c_b, s2[ly, _RR + lx], s2[ly, _RG + lx], s2[ly, _RB + lx],
                                          m_r, m_g, m_b, s2[ly, _SR + lx], s2[ly, _SG + lx], s2[ly, _SB + lx],
                                          s2[ly, _GR + lx], s2[ly, _GG + lx], s2[ly, _GB + lx])
                    acc_i += w_j
                    acc_n += 1
                    s2[ly, _RR + lx] = s2[ly, _RR + lx] + w_j * c_r
                    s2[ly, _RG + lx] = s2[ly, _RG + lx] + w_j * c_g
                    s2[ly, _RB + lx] = s2[ly, _RB + lx] + w_j * c_b
        contrib[j] += acc_i
        dse[j] += acc_d
        hits[j] += acc_n
    return tile_se, 0


@numba.njit(parallel=True, cache=True)
def _score_kernel(tile_order, offsets, ranks, pack, width, height, tiles_x, gt, background, exact, contrib, dse,
                  hits, tile_se, lanes, dense_row, log_size, tail_size):
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        # pass 1's scratch, kept across the lane's tiles (a fresh log per tile costs page faults) and grown when a
        # tile needs more
        log = np.empty(log_size, np.float32)
        vis = np.empty((1 << 14, 3), np.int64)
        tail_pix = np.empty(tail_size, np.int32)
        tail_val = np.empty((tail_size, 4), np.float64)
        tails = np.empty((tail_size, 4), np.float64)
        for tile in claimed_in(next_item, tile_order):
            rows_splats = TILE * (offsets[tile + 1] - offsets[tile])  # the most ``vis`` entries: a row and splat each
            if vis.shape[0] < rows_splats:
                vis = np.empty((2 * rows_splats, 3), np.int64)
            while True:
                se, short = score_tile(tile, offsets, ranks, pack, width, height, tiles_x, gt, background, exact,
                                       contrib, dse, hits, dense_row, log, vis, tail_pix, tail_val, tails)
                if short == 0:
                    break
                if short == 1:
                    log = np.empty(2 * log.shape[0], np.float32)
                else:
                    tail_pix = np.empty(2 * tail_pix.shape[0], np.int32)
                    tail_val = np.empty((2 * tail_val.shape[0], 4), np.float64)
                    tails = np.empty((2 * tails.shape[0], 4), np.float64)
            tile_se[tile] = se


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
                 background: np.ndarray | None = None, *, dense_row: int = DENSE_ROW,
                 scratch: tuple[int, int] = SCRATCH) -> CameraScore:
    """The modified render pass for one camera against its reference ``image`` (H, W, 3) in [0, 1]. Rows with at
    least ``dense_row`` pixels to visit take the 16-lane loops (1: every row, 17: none); ``scratch`` is the first
    size of each thread's log (floats) and tail (entries), grown as tiles need. The result is the same for all."""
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
                  int(dense_row), max(int(scratch[0]), 2 * TILE), max(int(scratch[1]), 1))
    contribution = np.zeros(scene.num_splats, np.float64)
    delta_se = np.zeros(scene.num_splats, np.float64)
    _reduce_by_splat(bins.ids, contrib_int, contribution)
    _reduce_by_splat(bins.ids, dse_int, delta_se)
    hits = np.bincount(bins.ids, weights=hits_int, minlength=scene.num_splats).astype(np.int64)  # exact below 2^53
    return CameraScore(contribution, delta_se, camera.width * camera.height, float(tile_se.sum()), hits)
