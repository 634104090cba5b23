"""Tile binning and depth ordering (DESIGN §3).

Every drawn splat is listed in each 16×16 tile of its rectangle; within a tile the list is in ascending view-space
depth, ties broken by splat index — the order the reference rasterizer's stable radix sort on (tile, depth) keys
produces. The lists are built by a parallel counting sort over depth-sorted chunks, so the result does not depend
on the number of threads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numba import prange

from splatpress.render.project import Projection


@dataclass
class TileBins:
    """Per-tile splat lists: tile ``t`` draws ``ids[offsets[t]:offsets[t + 1]]`` front to back.

    ``order`` holds the drawn splats in depth order and ``ranks`` the same lists as positions in ``order``
    (``ids == order[ranks]``): kernels that gather splat data into depth order read it with ``ranks``.
    """

    offsets: np.ndarray  # (tiles + 1,) int64
    ids: np.ndarray  # (intersections,) int32 splat indices
    ranks: np.ndarray  # (intersections,) int32 positions in `order`
    order: np.ndarray  # (drawn,) int32 splat indices in depth order
    tiles_x: int
    tiles_y: int

    @property
    def num_intersections(self) -> int:
        return int(self.ids.shape[0])


@numba.njit(parallel=True, cache=True)
def _bin_kernel(order, rects, tiles_x, n_tiles, n_chunks, lanes):
    # chunks are dealt round-robin to the lanes (one per thread): near splats, first in depth order, cover
    # more tiles, so contiguous blocks of chunks would load the first thread most
    n = order.shape[0]
    chunk = (n + n_chunks - 1) // n_chunks
    counts = np.zeros((n_chunks, n_tiles), np.int64)
    for lane in prange(lanes):
        for ci in range(lane, n_chunks, lanes):
            for k in range(ci * chunk, min(n, (ci + 1) * chunk)):
                i = order[k]
                for ty in range(rects[i, 1], rects[i, 3]):
                    for tx in range(rects[i, 0], rects[i, 2]):
                        counts[ci, ty * tiles_x + tx] += 1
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
    for lane in prange(lanes):
        for ci in range(lane, n_chunks, lanes):
            pos = starts[ci]
            for k in range(ci * chunk, min(n, (ci + 1) * chunk)):
                i = order[k]
                for ty in range(rects[i, 1], rects[i, 3]):
                    for tx in range(rects[i, 0], rects[i, 2]):
                        tile = ty * tiles_x + tx
                        ids[pos[tile]] = i
                        ranks[pos[tile]] = k
                        pos[tile] += 1
    return offsets, ids, ranks


def depth_order(proj: Projection) -> np.ndarray:
    """Indices of the drawn splats in ascending depth, ties by index (the order of a stable sort).

    Drawn splats have depth > 0.2, and the bit patterns of positive float32 values order as the values do, so
    sorting the unique 64-bit keys (depth bits, index) gives the stable order with numpy's fast integer sort.
    """
    drawn = np.flatnonzero(proj.radii > 0).astype(np.uint64)
    keys = (proj.depths[drawn.astype(np.int64)].view(np.uint32).astype(np.uint64) << np.uint64(32)) | drawn
    keys.sort()
    return (keys & np.uint64(0xFFFFFFFF)).astype(np.int32)


def bin_tiles(proj: Projection, n_chunks: int = 32) -> TileBins:
    """Build the depth-ordered splat list of every tile (the same lists for any thread count)."""
    order = depth_order(proj)
    tiles_x, tiles_y = proj.tiles_x, proj.tiles_y
    offsets, ids, ranks = _bin_kernel(order, proj.rects, tiles_x, tiles_x * tiles_y, max(1, n_chunks),
                                      numba.get_num_threads())
    return TileBins(offsets, ids, ranks, order, tiles_x, tiles_y)
