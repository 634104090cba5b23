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
from splatpress.kernels.schedule import claim
from splatpress.render.binning import bin_tiles
from splatpress.render.composite import balanced_tile_order, row_masks, splat_geometry, tile_table
from splatpress.render.pixel import blend_weight, composited, gaussian_power, splat_alpha, stops, transmit
from splatpress.render.project import TILE, project
from splatpress.scene import GaussianScene

F32 = np.float32


@numba.njit(cache=True)
def _contribution_tile(tile, offsets, ranks, pack, width, height, tiles_x, contrib) -> None:
    """Composite one tile as the renderer does (:mod:`splatpress.render.pixel`'s step) and write each
    intersection's Σ_x T·α to ``contrib``. The pixels of a row's mask are walked one at a time (the renderer's
    16-lane rows are not used here); the decisions are the same either way."""
    x0 = (tile % tiles_x) * TILE
    y0 = (tile // tiles_x) * TILE
    tw = min(TILE, width - x0)
    th = min(TILE, height - y0)
    trans = np.ones((TILE, TILE), np.float32)
    active = np.zeros((TILE, TILE), np.bool_)
    active[:th, :tw] = True
    rows = np.zeros(TILE, np.uint32)
    row_mask = np.uint32((1 << tw) - 1)  # the pixels inside the image
    n_active = tw * th
    for j in range(offsets[tile], offsets[tile + 1]):
        if n_active == 0:
            break
        k = ranks[j]
        mx, my, ca, cb, cc, op, gate = splat_geometry(pack, k)
        if row_masks(mx, my, ca, cb, cc, gate, x0, y0, rows) == 0:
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
                if pw < gate:
                    continue
                alpha = splat_alpha(op, pw)
                if not composited(pw, alpha):
                    continue
                t = trans[ly, lx]
                test_t = transmit(t, alpha)
                if stops(test_t):
                    active[ly, lx] = False
                    n_active -= 1
                    continue
                acc += float(blend_weight(alpha, t))
                trans[ly, lx] = test_t
        contrib[j] = acc


@numba.njit(parallel=True, cache=True)
def _contribution_kernel(tile_order, offsets, ranks, pack, width, height, tiles_x, contrib, lanes):
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            k = claim(next_item)
            if k >= tile_order.shape[0]:
                break
            _contribution_tile(tile_order[k], offsets, ranks, pack, width, height, tiles_x, contrib)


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
