"""Front-to-back alpha compositing per tile (thesis Eq. 3.4–3.6; DESIGN §3).

For pixel x and the depth-ordered splats of its tile: power = −½(a·dx² + c·dy²) − b·dx·dy, skip if power > 0;
α = min(0.99, o·exp(power)), skip if α < 1/255; stop before a splat that would bring T·(1 − α) below 1e-4;
otherwise c(x) += T·α·c_k and T ← T·(1 − α). Arithmetic is float32, in the reference's operation order.

The kernel processes the 256 pixels of a tile together: a branch-free pass evaluates the Gaussian's exponent at
every pixel (it vectorises), and only pixels whose exponent can give α ≥ 1/255 (a conservative bound from the
splat's opacity) take the exact scalar path. Tiles are independent, so any thread count gives the same image.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from splatpress.render.binning import TileBins
from splatpress.render.project import TILE, Projection

F32 = np.float32
_HALF = F32(0.5)
_ONE = F32(1.0)
_ZERO = F32(0.0)
_ALPHA_MAX = F32(0.99)
_ALPHA_MIN = F32(1.0 / 255.0)
_T_STOP = F32(1e-4)
_GATE_MARGIN = 1e-3  # exponent slack of the α ≥ 1/255 pre-test; far above float32 rounding, so it is exact
TILE_PIXELS = TILE * TILE


@numba.njit(cache=True)
def alpha_gate(opacity: float) -> np.float32:
    """An exponent below which o·exp(power) < 1/255 for certain (conservative by ``_GATE_MARGIN``)."""
    if opacity <= 0.0:
        return F32(np.inf)
    return F32(math.log((1.0 / 255.0) / opacity) - _GATE_MARGIN)


@numba.njit(cache=True)
def tile_pixel_grid(tile: int, tiles_x: int, width: int, height: int, pxs, pys, inside) -> int:
    """Pixel coordinates of a tile's 256 slots; slots outside the image are marked not inside. Returns the count."""
    tx = tile % tiles_x
    ty = tile // tiles_x
    x0 = tx * TILE
    y0 = ty * TILE
    count = 0
    for p in range(TILE_PIXELS):
        lx = p % TILE
        ly = p // TILE
        pxs[p] = F32(x0 + lx)
        pys[p] = F32(y0 + ly)
        ok = (x0 + lx < width) and (y0 + ly < height)
        inside[p] = ok
        count += ok
    return count


@numba.njit(parallel=True, cache=True)
def _composite_kernel(
    tile_order, offsets, ids, means2d, conics, opacities, colors, depths, width, height, tiles_x, background,
    want_depth, out_rgb, out_alpha, out_depth, evals_per_tile,
):
    for k in prange(tile_order.shape[0]):
        tile = tile_order[k]
        pxs = np.empty(TILE_PIXELS, np.float32)
        pys = np.empty(TILE_PIXELS, np.float32)
        inside = np.empty(TILE_PIXELS, np.bool_)
        power = np.empty(TILE_PIXELS, np.float32)
        trans = np.ones(TILE_PIXELS, np.float32)
        acc = np.zeros((TILE_PIXELS, 3), np.float32)
        dacc = np.zeros(TILE_PIXELS, np.float32)
        rows = np.zeros(TILE, np.int32)
        npix = tile_pixel_grid(tile, tiles_x, width, height, pxs, pys, inside)
        active = inside.copy()
        n_active = npix
        evals = 0
        for j in range(offsets[tile], offsets[tile + 1]):
            if n_active == 0:
                break
            i = ids[j]
            mx = means2d[i, 0]
            my = means2d[i, 1]
            ca = conics[i, 0]
            cb = conics[i, 1]
            cc = conics[i, 2]
            op = opacities[i]
            gate = alpha_gate(op)
            # pass 1, branch-free and vectorised: the exponent at every pixel, and which rows can reach α ≥ 1/255
            any_hit = 0
            for ly in range(TILE):
                dy = my - pys[ly * TILE]
                row_hits = 0
                for lx in range(TILE):
                    p = ly * TILE + lx
                    dx = mx - pxs[p]
                    pw = -_HALF * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
                    power[p] = pw
                    row_hits += pw >= gate
                rows[ly] = row_hits
                any_hit += row_hits
            evals += npix
            if any_hit == 0:
                continue
            cr = colors[i, 0]
            cg = colors[i, 1]
            cbl = colors[i, 2]
            z = depths[i]
            # pass 2, exact and scalar, only on rows the splat can reach
            for ly in range(TILE):
                if rows[ly] == 0:
                    continue
                for p in range(ly * TILE, ly * TILE + TILE):
                    pw = power[p]
                    if pw < gate or pw > _ZERO or not active[p]:
                        continue
                    alpha = min(_ALPHA_MAX, op * np.float32(math.exp(pw)))
                    if alpha < _ALPHA_MIN:
                        continue
                    t = trans[p]
                    test_t = t * (_ONE - alpha)
                    if test_t < _T_STOP:
                        active[p] = False
                        n_active -= 1
                        continue
                    w = alpha * t
                    acc[p, 0] += cr * w
                    acc[p, 1] += cg * w
                    acc[p, 2] += cbl * w
                    if want_depth:
                        dacc[p] += z * w
                    trans[p] = test_t
        evals_per_tile[tile] = evals
        x0 = (tile % tiles_x) * TILE
        y0 = (tile // tiles_x) * TILE
        for p in range(TILE_PIXELS):
            if not inside[p]:
                continue
            x = x0 + p % TILE
            y = y0 + p // TILE
            t = trans[p]
            out_rgb[y, x, 0] = acc[p, 0] + t * background[0]
            out_rgb[y, x, 1] = acc[p, 1] + t * background[1]
            out_rgb[y, x, 2] = acc[p, 2] + t * background[2]
            out_alpha[y, x] = _ONE - t
            if want_depth:
                out_depth[y, x] = dacc[p]


def balanced_tile_order(bins: TileBins) -> np.ndarray:
    """Tiles in descending list length (stable), so dynamic scheduling starts with the heaviest work."""
    lengths = np.diff(bins.offsets)
    return np.argsort(-lengths, kind="stable").astype(np.int64)


def composite(
    proj: Projection, bins: TileBins, background: np.ndarray | None = None, want_depth: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, int]:
    """Composite all tiles. Returns rgb (H, W, 3), alpha (H, W), depth or None, and the number of
    splat-pixel evaluations made (every Gaussian evaluated at a pixel, composited or skipped)."""
    h, w = proj.height, proj.width
    bg = np.zeros(3, np.float32) if background is None else np.asarray(background, np.float32).reshape(3)
    rgb = np.empty((h, w, 3), np.float32)
    alpha = np.empty((h, w), np.float32)
    depth = np.empty((h, w), np.float32) if want_depth else np.empty((1, 1), np.float32)
    n_tiles = bins.tiles_x * bins.tiles_y
    evals = np.zeros(n_tiles, np.int64)
    with numba.parallel_chunksize(1):
        _composite_kernel(
            balanced_tile_order(bins), bins.offsets, bins.ids, proj.means2d, proj.conics, proj.opacities,
            proj.colors, proj.depths, w, h, bins.tiles_x, bg, want_depth, rgb, alpha, depth, evals,
        )
    return rgb, alpha, (depth if want_depth else None), int(evals.sum())
