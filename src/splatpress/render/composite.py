"""Front-to-back alpha compositing per tile (thesis Eq. 3.4–3.6; conventions in docs/rendering.md).

For pixel x and the depth-ordered splats of its tile: power = −½(a·dx² + c·dy²) − b·dx·dy, skip if power > 0;
α = min(0.99, o·exp(power)), skip if α < 1/255; stop before a splat that would bring T·(1 − α) below 1e-4;
otherwise c(x) += T·α·c_k and T ← T·(1 − α). Arithmetic is float32, in the reference's operation order; the
step itself, shared by every pass, is :mod:`splatpress.render.pixel`.

The kernel processes the 256 pixels of a tile together: a branch-free pass evaluates the Gaussian's exponent at
every pixel (it vectorises) and keeps, per row, the bit mask of the pixels whose exponent can give α ≥ 1/255 (a
conservative bound from the splat's opacity); only those pixels, and only while they still composite (a mask of
the pixels not yet stopped), are composited, with the exponent recomputed in the same operation order. A row with
at least :data:`DENSE_ROW` such pixels is done 16 pixels at a time without branches (:func:`_dense_row`, it
vectorises); sparser rows walk the set bits of the mask, which avoids the branches that mispredict. Both paths make
the same float32 operations and decisions, so the image does not depend on which one a row takes. Tiles are
independent, so any thread count gives the same image.
"""

from __future__ import annotations

import threading

import numba
import numpy as np
from numba import prange

from splatpress.kernels.schedule import block_count, block_range, claimed, claimed_in
from splatpress.kernels.simd import lowest_bit, popcount
from splatpress.render.binning import TileBins, balanced_tile_order
from splatpress.render.pixel import (
    SKIP,
    STOP,
    blend_weight,
    composited,
    gaussian_power,
    pixel_step,
    splat_alpha_lanes,
    stops,
    transmit,
)
from splatpress.render.project import TILE, Projection

F32 = np.float32
_ONE = F32(1.0)
# columns of the packed, depth-ordered splat table the compositor reads
P_MX, P_MY, P_CA, P_CB, P_CC, P_OP, P_GATE, P_R, P_G, P_B, P_Z = range(11)
PACK_COLUMNS = 16  # a 64-byte row
_PACK_BLOCK = 4096  # rows per claimed block


def pack_splats(order, means2d, conics, opacities, gates, colors, depths) -> np.ndarray:
    """One row of screen-space data per entry of ``order``: the drawn splats in depth order, or every tile-list
    entry (then each tile reads one contiguous block). ``gates``: :attr:`TileBins.gates`."""
    pack = np.zeros((order.shape[0], PACK_COLUMNS), np.float32)
    pack_into(pack, order, means2d, conics, opacities, gates, colors, depths, numba.get_num_threads())
    return pack


@numba.njit(parallel=True, cache=True)
def pack_into(pack, order, means2d, conics, opacities, gates, colors, depths, lanes):
    """:func:`pack_splats` into the first ``len(order)`` rows of ``pack`` (columns past ``P_Z`` untouched), on
    ``lanes`` threads."""
    n = order.shape[0]
    next_block = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for b in claimed(next_block, block_count(n, _PACK_BLOCK)):
            for k in block_range(b, _PACK_BLOCK, n):
                i = order[k]
                pack[k, P_MX] = means2d[i, 0]
                pack[k, P_MY] = means2d[i, 1]
                pack[k, P_CA] = conics[i, 0]
                pack[k, P_CB] = conics[i, 1]
                pack[k, P_CC] = conics[i, 2]
                pack[k, P_OP] = opacities[i]
                pack[k, P_GATE] = gates[i]
                pack[k, P_R] = colors[i, 0]
                pack[k, P_G] = colors[i, 1]
                pack[k, P_B] = colors[i, 2]
                pack[k, P_Z] = depths[i]


#: Tile-list tables up to this size are kept per thread between frames (:func:`_scratch_table`).
SCRATCH_MAX_BYTES = 1 << 29
_scratch = threading.local()


def _scratch_table(rows: int) -> np.ndarray:
    """A (rows, PACK_COLUMNS) float32 table reused by the calling thread from frame to frame. A fresh allocation
    this large is mapped anew and zero-filled page by page on first touch, every frame, a cost that grows with the
    table and that a reused table does not pay. Tables past :data:`SCRATCH_MAX_BYTES` are not kept."""
    if rows * PACK_COLUMNS * 4 > SCRATCH_MAX_BYTES:
        return np.empty((rows, PACK_COLUMNS), np.float32)
    table = getattr(_scratch, "table", None)
    if table is None or table.shape[0] < rows:
        table = np.empty((min(rows + rows // 4, SCRATCH_MAX_BYTES // (PACK_COLUMNS * 4)), PACK_COLUMNS), np.float32)
        _scratch.table = table
    return table[:rows]


# Above this size the depth-ordered splat table no longer stays in a core's cache, and copying it into tile-list
# order (a streaming read per tile) beats gathering scattered rows tile by tile (it scales better from 1 to 2 threads on
# large frames), while a small scene with many large splats does better without the copy.
GATHER_MIN_BYTES = 1 << 21


def tile_table(proj: Projection, bins: TileBins) -> tuple[np.ndarray, np.ndarray]:
    """The packed splat table a compositor reads, and the row of it for each tile-list entry: the drawn splats in
    depth order (rows ``bins.ranks``), or, past :data:`GATHER_MIN_BYTES`, one row per tile-list entry packed
    straight from the projection (rows 0, 1, 2, …; then each tile streams one contiguous block). The second
    form lives in the calling thread's scratch table: use it before the thread composites the next frame."""
    if bins.order.shape[0] * PACK_COLUMNS * 4 > GATHER_MIN_BYTES:
        pack = _scratch_table(bins.num_intersections)
        pack_into(pack, bins.ids, proj.means2d, proj.conics, proj.opacities, bins.gates, proj.colors, proj.depths,
                  numba.get_num_threads())
        return pack, np.arange(bins.num_intersections, dtype=np.int32)
    pack = pack_splats(bins.order, proj.means2d, proj.conics, proj.opacities, bins.gates, proj.colors, proj.depths)
    return pack, bins.ranks


@numba.njit(cache=True, inline="always")
def splat_geometry(pack, k):
    """Row ``k`` of the packed table: the 2D mean (x, y), the conic (a, b, c), the opacity and the α gate."""
    return pack[k, P_MX], pack[k, P_MY], pack[k, P_CA], pack[k, P_CB], pack[k, P_CC], pack[k, P_OP], pack[k, P_GATE]


@numba.njit(cache=True, inline="always")
def tile_box(tile, tiles_x, width, height):
    """``(x0, y0, tw, th)``: the corner of ``tile`` and its width and height inside the image."""
    x0 = (tile % tiles_x) * TILE
    y0 = (tile // tiles_x) * TILE
    return x0, y0, min(TILE, width - x0), min(TILE, height - y0)


@numba.njit(cache=True, inline="always")
def tile_splat(pack, ranks, j, x0, y0, rows):
    """The splat at position ``j`` of a tile's list: ``(k, mx, my, ca, cb, cc, op, gate, reached)`` with k its
    packed row, its geometry (:func:`splat_geometry`), and its per-row masks written to ``rows``
    (:func:`row_masks`), whose OR is ``reached`` (0: it reaches no pixel of the tile)."""
    k = ranks[j]
    mx, my, ca, cb, cc, op, gate = splat_geometry(pack, k)
    return k, mx, my, ca, cb, cc, op, gate, row_masks(mx, my, ca, cb, cc, gate, x0, y0, rows)


@numba.njit(cache=True)
def row_masks(mx, my, ca, cb, cc, gate, x0, y0, rows) -> int:
    """Pass 1, branch-free so it vectorises: per tile row, the bit mask of the pixels (bit ``lx``) whose exponent
    is ≥ ``gate``; returns the OR of the masks (0: the splat reaches no pixel of the tile)."""
    any_hit = np.uint32(0)
    for ly in range(TILE):
        py = F32(y0 + ly)
        bits = np.uint32(0)
        for lx in range(TILE):
            bits |= np.uint32(gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py) >= gate) << np.uint32(lx)
        rows[ly] = bits
        any_hit |= bits
    return any_hit


#: Rows with at least this many pixels to composite take :func:`_dense_row` (swept on the generated 500k-splat
#: frame and the trained scene: 6 beat 1, 4, 9, 12 and the scalar path alone on both).
DENSE_ROW = 6


@numba.njit(cache=True, inline="always")
def _dense_row(mx, my, ca, cb, cc, op, cr, cg, cbl, z, x0, py, mask, trans, acc_r, acc_g, acc_b, dacc):
    """One splat over the 16 pixels of a tile row, without branches: the pixels of ``mask`` (exponent ≥ the gate,
    from the pre-pass, and still compositing) are updated exactly as by the scalar path (the same float32
    operations, :func:`exp32`'s α, the same skip and stop decisions); the others are left as they are. Returns the
    mask of the pixels that stop."""
    stopped = np.uint32(0)
    for lx in range(TILE):
        pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
        alpha = splat_alpha_lanes(op, pw)
        t = trans[lx]
        test_t = transmit(t, alpha)
        ok = (((mask >> np.uint32(lx)) & np.uint32(1)) != 0) & composited(pw, alpha)
        stop = stops(test_t)
        stopped |= np.uint32(ok & stop) << np.uint32(lx)
        update = ok & (not stop)
        w = blend_weight(alpha, t)
        acc_r[lx] = acc_r[lx] + cr * w if update else acc_r[lx]
        acc_g[lx] = acc_g[lx] + cg * w if update else acc_g[lx]
        acc_b[lx] = acc_b[lx] + cbl * w if update else acc_b[lx]
        dacc[lx] = dacc[lx] + z * w if update else dacc[lx]  # kept whether or not depth is asked for: no branch
        trans[lx] = test_t if update else t
    return stopped


@numba.njit(cache=True)
def composite_tile(
    tile, offsets, ranks, pack, width, height, tiles_x, background, want_depth, out_rgb, out_alpha, out_depth,
    dense_row,
) -> int:
    """Composite one tile into the output images; returns the splat-pixel evaluations made. Rows with at least
    ``dense_row`` pixels to composite take :func:`_dense_row`."""
    x0, y0, tw, th = tile_box(tile, tiles_x, width, height)
    trans = np.ones((TILE, TILE), np.float32)
    acc_r = np.zeros((TILE, TILE), np.float32)
    acc_g = np.zeros((TILE, TILE), np.float32)
    acc_b = np.zeros((TILE, TILE), np.float32)
    dacc = np.zeros((TILE, TILE), np.float32)
    live = np.zeros(TILE, np.uint32)  # per row, a bit per pixel still compositing (T not yet stopped)
    for ly in range(th):
        live[ly] = np.uint32((1 << tw) - 1)
    rows = np.zeros(TILE, np.uint32)
    n_active = tw * th
    evals = 0
    for j in range(offsets[tile], offsets[tile + 1]):
        if n_active == 0:
            break
        k, mx, my, ca, cb, cc, op, gate, reached = tile_splat(pack, ranks, j, x0, y0, rows)
        evals += tw * th
        if reached == 0:
            continue
        cr = pack[k, P_R]
        cg = pack[k, P_G]
        cbl = pack[k, P_B]
        z = pack[k, P_Z]
        # pass 2, exact and scalar, only on the pixels the splat can reach that are still compositing: the set
        # bits of the row's mask, lowest first (the same pixel order as a loop over the row)
        for ly in range(th):
            m = rows[ly] & live[ly]
            if m == 0:
                continue
            py = F32(y0 + ly)
            if popcount(m) >= dense_row:
                # many pixels: all 16 at once, branch-free (it vectorises), the same operations and decisions
                stopped = _dense_row(mx, my, ca, cb, cc, op, cr, cg, cbl, z, x0, py, m, trans[ly], acc_r[ly],
                                     acc_g[ly], acc_b[ly], dacc[ly])
                live[ly] &= ~stopped
                n_active -= popcount(stopped)
                continue
            while m != 0:
                lx = lowest_bit(m)
                m &= m - np.uint32(1)
                pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                step, _alpha, w, t_next = pixel_step(pw, op, gate, trans[ly, lx])
                if step == SKIP:
                    continue
                if step == STOP:
                    live[ly] &= ~(np.uint32(1) << np.uint32(lx))
                    n_active -= 1
                    continue
                acc_r[ly, lx] += cr * w
                acc_g[ly, lx] += cg * w
                acc_b[ly, lx] += cbl * w
                if want_depth:
                    dacc[ly, lx] += z * w
                trans[ly, lx] = t_next
    for ly in range(th):
        for lx in range(tw):
            t = trans[ly, lx]
            y = y0 + ly
            x = x0 + lx
            out_rgb[y, x, 0] = acc_r[ly, lx] + t * background[0]
            out_rgb[y, x, 1] = acc_g[ly, lx] + t * background[1]
            out_rgb[y, x, 2] = acc_b[ly, lx] + t * background[2]
            out_alpha[y, x] = _ONE - t
            if want_depth:
                out_depth[y, x] = dacc[ly, lx]
    return evals


@numba.njit(parallel=True, cache=True)
def _composite_kernel(
    tile_order, offsets, ranks, pack, width, height, tiles_x, background, want_depth, out_rgb, out_alpha, out_depth,
    evals_per_tile, lanes, dense_row,
):
    # One lane per thread; each claims the next tile of the heaviest-first order when done with its last, so the
    # threads finish together (prange alone hands each thread one contiguous block: all heavy tiles to the first).
    counter = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for tile in claimed_in(counter, tile_order):
            evals_per_tile[tile] = composite_tile(
                tile, offsets, ranks, pack, width, height, tiles_x, background, want_depth, out_rgb, out_alpha,
                out_depth, dense_row,
            )


def composite(
    proj: Projection, bins: TileBins, background: np.ndarray | None = None, want_depth: bool = False,
    *, dense_row: int = DENSE_ROW,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, int]:
    """Composite all tiles. Returns rgb (H, W, 3), alpha (H, W), depth or None, and the number of
    splat-pixel evaluations made (every Gaussian evaluated at a pixel, composited or skipped). Rows with at
    least ``dense_row`` pixels to composite take the vector path (17: never; 1: always); the image is the same."""
    h, w = proj.height, proj.width
    bg = np.zeros(3, np.float32) if background is None else np.asarray(background, np.float32).reshape(3)
    rgb = np.empty((h, w, 3), np.float32)
    alpha = np.empty((h, w), np.float32)
    depth = np.empty((h, w), np.float32) if want_depth else np.empty((1, 1), np.float32)
    n_tiles = bins.tiles_x * bins.tiles_y
    evals = np.zeros(n_tiles, np.int64)
    pack, rows = tile_table(proj, bins)
    _composite_kernel(
        balanced_tile_order(bins), bins.offsets, rows, pack, w, h, bins.tiles_x, bg, want_depth, rgb, alpha,
        depth, evals, numba.get_num_threads(), int(dense_row),
    )
    return rgb, alpha, (depth if want_depth else None), int(evals.sum())
