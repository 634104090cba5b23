"""Tile binning and depth ordering, as the reference rasterizer orders tile lists (docs/rendering.md).

Every drawn splat is listed in each 16×16 tile of its rectangle that it can reach; within a tile the list is in
ascending view-space depth, ties broken by splat index — the order the reference rasterizer's stable radix sort on
(tile, depth) keys produces. The lists are built by a parallel counting sort over depth-sorted chunks, so the
result does not depend on the number of threads.

"Can reach": the reference lists a splat in every tile of the square of side 2·ceil(3σ_max) around its mean, but
composites it only where α = o·exp(power) ≥ 1/255. On the trained fixtures about half of those tiles hold no such
pixel (the square's corners, the sides of elongated splats, faint splats whose 1/255 ellipse is smaller than 3σ).
:func:`tile_range` first cuts the rectangle to the bounding box of the ellipse where α can reach 1/255; on boxes of
at least 2×2 tiles, :func:`reaches_tile` then drops a tile when the exponent's maximum over the tile's pixel
rectangle (a concave quadratic, so the maximum is at the mean or on an edge) is below the compositor's α ≥ 1/255
gate by more than float32 rounding can move a pixel's exponent. Such a splat is skipped at every pixel of the tile
by the reference as well, so images, transmittances, stop indices, contributions and gradients are unchanged; only
the work goes down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import prange

from splatpress.kernels.schedule import block_count, block_range, claimed
from splatpress.render.project import TILE, Projection


@dataclass
class TileBins:
    """Per-tile splat lists: tile ``t`` draws ``ids[offsets[t]:offsets[t + 1]]`` front to back.

    ``order`` holds the drawn splats in depth order and ``ranks`` the same lists as positions in ``order``
    (``ids == order[ranks]``): kernels that gather splat data into depth order read it with ``ranks``. ``gates``
    is every splat's :func:`alpha_gate`, computed once per frame for the binning and the compositors.
    """

    offsets: np.ndarray  # (tiles + 1,) int64
    ids: np.ndarray  # (intersections,) int32 splat indices
    ranks: np.ndarray  # (intersections,) int32 positions in `order`
    order: np.ndarray  # (drawn,) int32 splat indices in depth order
    tiles_x: int
    tiles_y: int
    gates: np.ndarray  # (N,) float32 alpha_gate of every splat

    @property
    def num_intersections(self) -> int:
        return int(self.ids.shape[0])


_GATE_MARGIN = 1e-3  # exponent slack of the α ≥ 1/255 pre-test; far above float32 rounding, so it is exact


@numba.njit(cache=True)
def alpha_gate(opacity: float) -> np.float32:
    """An exponent below which o·exp(power) < 1/255 for certain (conservative by ``_GATE_MARGIN``): the
    compositors' pre-test and :func:`reaches_tile`'s threshold."""
    if opacity <= 0.0:
        return np.float32(np.inf)
    return np.float32(math.log((1.0 / 255.0) / opacity) - _GATE_MARGIN)


@numba.njit(parallel=True, cache=True)
def alpha_gates(opacities: np.ndarray) -> np.ndarray:
    out = np.empty(opacities.shape[0], np.float32)
    for i in prange(opacities.shape[0]):
        out[i] = alpha_gate(opacities[i])
    return out


#: Relative slack for float32 rounding of a pixel's exponent: the compositor's −½(a·dx² + c·dy²) − b·dx·dy takes
#: about six float32 roundings (≤ 4·10⁻⁷ of a·dx² + c·dy², which bounds every term), so 10⁻⁶ of that bound is ample.
_ROUNDING_SLACK = 1e-6


@numba.njit(cache=True, inline="always")
def _edge_max(fixed, lo, hi, p, q, r):
    """max over t in [lo, hi] of −½(p·fixed² + r·t²) − q·fixed·t (r > 0): at the clamped stationary point."""
    t = min(max(-q * fixed / r, lo), hi)
    return -0.5 * (p * fixed * fixed + r * t * t) - q * fixed * t


@numba.njit(cache=True, inline="always")
def reaches_tile(mx, my, ca, cb, cc, gate, x0, y0, x1, y1):
    """Whether some pixel (px, py) with x0 ≤ px ≤ x1, y0 ≤ py ≤ y1 can have an exponent ≥ ``gate``
    (conservative: False only when none can, after float32 rounding)."""
    a = float(ca)
    b = float(cb)
    c = float(cc)
    if not (a > 0.0 and c > 0.0 and a * c > b * b):
        return True  # not a proper ellipse (never from a projection): keep, the compositor decides
    dxl = float(mx) - x1  # dx = mx − px ranges over [dxl, dxh]
    dxh = float(mx) - x0
    dyl = float(my) - y1
    dyh = float(my) - y0
    if dxl <= 0.0 <= dxh and dyl <= 0.0 <= dyh:
        return True  # the mean is inside: the maximum is 0
    best = max(_edge_max(dxl, dyl, dyh, a, b, c), _edge_max(dxh, dyl, dyh, a, b, c),
               _edge_max(dyl, dxl, dxh, c, b, a), _edge_max(dyh, dxl, dxh, c, b, a))
    dx = max(-dxl, dxh)
    dy = max(-dyl, dyh)
    return best >= float(gate) - _ROUNDING_SLACK * (a * dx * dx + c * dy * dy)


@numba.njit(cache=True, inline="always")
def tile_range(mx, my, ca, cb, cc, gate, rx0, ry0, rx1, ry1):
    """The reference's tile rectangle [rx0, rx1) × [ry0, ry1) cut to the bounding box of the ellipse where the
    exponent can reach ``gate`` (after float32 rounding): half-widths sqrt(−2·g·Σ_xx), sqrt(−2·g·Σ_yy), Σ the
    2D covariance (the conic's inverse), g the gate lowered by the rounding slack of :func:`reaches_tile`."""
    a = float(ca)
    b = float(cb)
    c = float(cc)
    det = a * c - b * b
    g = float(gate)
    if not (a > 0.0 and c > 0.0 and det > 0.0) or not g < 0.0:
        if g >= 0.0 and det > 0.0 and a > 0.0 and c > 0.0:
            return rx0, ry0, rx0, ry0  # exponent ≤ 0 ≤ gate everywhere: the splat is never composited
        return rx0, ry0, rx1, ry1  # not a proper ellipse or no gate: keep the rectangle, the compositor decides
    sxx = c / det
    syy = a / det
    hx2 = -2.0 * g * sxx
    hy2 = -2.0 * g * syy
    g -= 2.0 * _ROUNDING_SLACK * (a * hx2 + c * hy2)  # the slack at the box's edge, with room to spare
    hx = math.sqrt(-2.0 * g * sxx) + 1e-3
    hy = math.sqrt(-2.0 * g * syy) + 1e-3
    tx0 = max(rx0, int(math.floor(max(float(mx) - hx, rx0 * TILE) / TILE)))
    tx1 = min(rx1, int(math.floor(min(float(mx) + hx, rx1 * TILE) / TILE)) + 1)
    ty0 = max(ry0, int(math.floor(max(float(my) - hy, ry0 * TILE) / TILE)))
    ty1 = min(ry1, int(math.floor(min(float(my) + hy, ry1 * TILE) / TILE)) + 1)
    return tx0, ty0, max(tx0, tx1), max(ty0, ty1)


@numba.njit(cache=True, inline="always")
def _reaches(i, tx, ty, means2d, conics, gates, width, height):
    x0 = tx * TILE
    y0 = ty * TILE
    return reaches_tile(means2d[i, 0], means2d[i, 1], conics[i, 0], conics[i, 1], conics[i, 2], gates[i],
                        float(x0), float(y0), float(min(x0 + TILE, width) - 1), float(min(y0 + TILE, height) - 1))


@numba.njit(cache=True, inline="always")
def _splat_tiles(i, rects, means2d, conics, gates, prune):
    if not prune:
        return rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3]
    return tile_range(means2d[i, 0], means2d[i, 1], conics[i, 0], conics[i, 1], conics[i, 2], gates[i],
                      rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3])


_MASK_TILES = 64  # boxes of up to this many tiles keep their reached tiles as a bit mask between the two passes
_COUNT_BLOCK = 4096  # splats per claimed block of the counting pass


@numba.njit(parallel=True, cache=True)
def _bin_kernel(order, rects, means2d, conics, gates, width, height, tiles_x, n_tiles, n_chunks, lanes, prune):
    # The counting pass walks the splats in index order, so the projection's arrays are read front to back
    # rather than at random (depth order scatters them, and on a large frame that pass was latency-bound and
    # scaled poorly with threads). Each splat's tile box and, for boxes of up to 64 tiles, the mask of the tiles it
    # reaches are stored at its depth position, so the filling pass reads them in order and tests no tile twice;
    # its tile counts go to its depth chunk in the lane's own table (integer sums: the same totals whichever
    # lane counts which splat). Both passes hand out their work dynamically (:mod:`.schedule`).
    n = order.shape[0]
    n_splats = rects.shape[0]
    chunk = (n + n_chunks - 1) // n_chunks
    depth_pos = np.full(n_splats, -1, np.int64)
    for k in prange(n):
        depth_pos[order[k]] = k
    lane_counts = np.zeros((lanes, n_chunks, n_tiles), np.int64)
    box = np.empty((n, 4), np.int32)
    masks = np.empty(n, np.uint64)
    next_item = np.zeros(1, np.int64)
    for lane in prange(lanes):
        counts = lane_counts[lane]
        for blk in claimed(next_item, block_count(n_splats, _COUNT_BLOCK)):
            for i in block_range(blk, _COUNT_BLOCK, n_splats):
                k = depth_pos[i]
                if k < 0:
                    continue
                ci = k // chunk
                tx0, ty0, tx1, ty1 = _splat_tiles(i, rects, means2d, conics, gates, prune)
                box[k, 0] = tx0
                box[k, 1] = ty0
                box[k, 2] = tx1
                box[k, 3] = ty1
                test = prune and tx1 - tx0 > 1 and ty1 - ty0 > 1
                w = tx1 - tx0
                mask = np.uint64(0)
                for ty in range(ty0, ty1):
                    for tx in range(tx0, tx1):
                        if not test or _reaches(i, tx, ty, means2d, conics, gates, width, height):
                            counts[ci, ty * tiles_x + tx] += 1
                            b = (ty - ty0) * w + (tx - tx0)
                            if b < _MASK_TILES:
                                mask |= np.uint64(1) << np.uint64(b)
                masks[k] = mask
    counts = lane_counts[0]
    for lane in range(1, lanes):
        counts += lane_counts[lane]
    offsets = np.empty(n_tiles + 1, np.int64)
    starts = np.empty((n_chunks, n_tiles), np.int64)
    running = 0
    for tile in range(n_tiles):
        offsets[tile] = running
        for ci in range(n_chunks):
            starts[ci, tile] = running
            running += counts[ci, tile]
    offsets[n_tiles] = running
    ids = np.empty(running, np.int32)
    ranks = np.empty(running, np.int32)
    next_chunk = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for ci in claimed(next_chunk, n_chunks):
            pos = starts[ci]
            for k in block_range(ci, chunk, n):
                i = order[k]
                tx0 = box[k, 0]
                ty0 = box[k, 1]
                tx1 = box[k, 2]
                ty1 = box[k, 3]
                w = tx1 - tx0
                small = w * (ty1 - ty0) <= _MASK_TILES
                test = prune and tx1 - tx0 > 1 and ty1 - ty0 > 1
                mask = masks[k]
                for ty in range(ty0, ty1):
                    for tx in range(tx0, tx1):
                        if small:
                            if not (mask >> np.uint64((ty - ty0) * w + (tx - tx0))) & np.uint64(1):
                                continue
                        elif test and not _reaches(i, tx, ty, means2d, conics, gates, width, height):
                            continue
                        tile = ty * tiles_x + tx
                        ids[pos[tile]] = i
                        ranks[pos[tile]] = k
                        pos[tile] += 1
    return offsets, ids, ranks


def balanced_tile_order(bins: TileBins) -> np.ndarray:
    """Tiles in descending list length (stable): dealt round-robin to the threads, or scheduled dynamically, the
    heaviest work starts first and the threads finish together."""
    return np.argsort(-np.diff(bins.offsets), kind="stable").astype(np.int64)


@numba.njit(parallel=True, cache=True)
def _depth_keys(depth_bits, radii):
    """Per splat, (depth bits << 32) | index; splats not drawn get the largest depth word, so they sort last."""
    n = depth_bits.shape[0]
    keys = np.empty(n, np.uint64)
    for i in prange(n):
        word = np.uint64(0xFFFFFFFF)
        if radii[i] > 0:
            word = np.uint64(depth_bits[i])
        keys[i] = (word << np.uint64(32)) | np.uint64(i)
    return keys


@numba.njit(parallel=True, cache=True)
def _low_words(keys, count):
    out = np.empty(count, np.int32)
    for k in prange(count):
        out[k] = np.int32(keys[k] & np.uint64(0xFFFFFFFF))
    return out


def depth_order(proj: Projection) -> np.ndarray:
    """Indices of the drawn splats in ascending depth, ties by index (the order of a stable sort).

    Drawn splats have depth > 0.2, and the bit patterns of positive float32 values order as the values do, so
    sorting the unique 64-bit keys (depth bits, index) gives the stable order with numpy's fast integer sort.
    The keys are built in parallel; the sort itself is numpy's (serial).
    """
    keys = _depth_keys(proj.depths.view(np.uint32), proj.radii)
    keys.sort()
    return _low_words(keys, int(np.count_nonzero(proj.radii > 0)))


def bin_tiles(proj: Projection, n_chunks: int = 32, prune: bool = True) -> TileBins:
    """Build the depth-ordered splat list of every tile (the same lists for any thread count). ``prune=False``
    keeps the tiles a splat cannot reach (the reference's lists; for comparison)."""
    order = depth_order(proj)
    tiles_x, tiles_y = proj.tiles_x, proj.tiles_y
    gates = alpha_gates(proj.opacities)
    offsets, ids, ranks = _bin_kernel(order, proj.rects, proj.means2d, proj.conics, gates, proj.width, proj.height,
                                      tiles_x, tiles_x * tiles_y, max(1, n_chunks), numba.get_num_threads(), prune)
    return TileBins(offsets, ids, ranks, order, tiles_x, tiles_y, gates)
