"""The contribution pass: every splat's contribution Σ_x T·α to one camera, in pixels (thesis Eq. 5.2 × W·H).

A render pass without an image: the renderer's compositing (the per-pixel step of :mod:`splatpress.render.pixel`,
thesis Eq. 3.4–3.6), keeping per (tile, splat) intersection the sum of its blend weights T·α. The same values as
the score pass's contributions (:mod:`splatpress.render.removal`), without its reference image and its removal
bookkeeping. SH compaction weights its rows by them (:mod:`splatpress.stages.observations`).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from splatpress.cameras import Camera
from splatpress.kernels.schedule import claimed_in
from splatpress.render.binning import bin_tiles
from splatpress.render.composite import balanced_tile_order, tile_box, tile_splat, tile_table
from splatpress.render.pixel import (
    SKIP,
    STOP,
    gaussian_power,
    pixel_step,
)
from splatpress.render.project import TILE, project
from splatpress.scene import GaussianScene

F32 = np.float32


@numba.njit(cache=True)
def _contribution_tile(tile, offsets, ranks, pack, width, height, tiles_x, contrib) -> None:
    """Composite one tile as the renderer does (:mod:`splatpress.render.pixel`'s step) and write each
    intersection's Σ_x T·α to ``contrib``. The pixels of a row's mask are walked one at a time (the renderer's
    16-lane rows are not used here); the decisions are the same either way."""
    x0, y0, tw, th = tile_box(tile, tiles_x, width, height)
    trans = np.ones((TILE, TILE), np.float32)
    active = np.zeros((TILE, TILE), np.bool_)
    active[:th, :tw] = True
    rows = np.zeros(TILE, np.uint32)
    row_mask = np.uint32((1 << tw) - 1)  # the pixels inside the image
    n_active = tw * th
    for j in range(offsets[tile], offsets[tile + 1]):
        _k, mx, my, ca, cb, cc, op, gate, reached = tile_splat(pack, ranks, j, x0, y0, rows)
        if reached == 0:
            continue
        acc = 0.0
        for ly in range(th):
            m = rows[ly] & row_mask
            if m == 0:
                continue
            py = F32(y0 + ly)
            for lx in range(tw):
                if not (m >> np.uint32(lx)) & np.uint32(1):
                    continue
                if not active[ly, lx]:
                    continue
                pw = gaussian_power(mx, my, ca, cb, cc, F32(x0 + lx), py)
                step, _alpha, w, t_next = pixel_step(pw, op, gate, trans[ly, lx])
                if step == SKIP:
                    continue
                if step == STOP:
                    active[ly, lx] = False
                    n_active -= 1
                    continue
                acc += float(w)
                trans[ly, lx] = t_next
        contrib[j] = acc
        if n_active == 0:  # every pixel has stopped (checked after a splat: a tile starts with pixels)
            break


@numba.njit(parallel=True, cache=True)
def _contribution_kernel(tile_order, offsets, ranks, pack, width, height, tiles_x, contrib, lanes):
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for tile in claimed_in(next_item, tile_order):
            _contribution_tile(tile, offsets, ranks, pack, width, height, tiles_x, contrib)


def camera_contribution(scene: GaussianScene, camera: Camera) -> np.ndarray:
    """Every splat's contribution Σ_x T·α to ``camera`` in pixels (Eq. 5.2 × W·H), (N,) float64.

    The same values as :func:`splatpress.render.removal.score_camera`'s ``contribution`` (same compositing, same float64
    reduction order), without its reference image and its removal bookkeeping."""
    proj = project(scene, camera)
    bins = bin_tiles(proj)
    pack, rows = tile_table(proj, bins)
    contrib_int = np.zeros(bins.num_intersections, np.float64)
    _contribution_kernel(balanced_tile_order(bins), bins.offsets, rows, pack, camera.width, camera.height,
                         bins.tiles_x, contrib_int, numba.get_num_threads())
    # intersection order is a fixed order, so the float64 sum is fixed (bincount adds sequentially)
    return np.bincount(bins.ids, weights=contrib_int, minlength=scene.num_splats)
