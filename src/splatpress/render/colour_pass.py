"""The colour fit's pass: one camera's image as a linear map of the splats' colours, and its transpose, in one kernel.

With the geometry fixed, pixel p of a render is C(p) = Σ_k w_k(p)·c_k + T_N(p)·bg with w_k = T_k·α_k (thesis
Eq. 3.4–3.6): linear in the colours c, W·c + T_N·bg. The colour fit (:mod:`splatpress.stages.colour_fit`) needs,
per view, Wᵀg for an image g made from the render itself: the residual g = ref − clip(C) of the render with the
splats' own colours (the right-hand side), or g = W·x, the render of colours x on black (the normal product
WᵀW·x). The training forward and backward (:mod:`splatpress.render.train_forward`,
:mod:`splatpress.render.backward`) give both, at the cost of a forward's stored state and a backward that
computes every screen-space gradient to keep the colours'. This pass needs neither: it composites each tile
with the renderer's per-pixel step once (:mod:`splatpress.render.pixel`, so the same float32 decisions and weights
as the render, over the same α ≥ 1/255 ellipse spans as the training forward), logging each blend's pixel and
weight; the image gives g at every pixel of the tile, and a walk over the log adds w_k(p)·g(p) and w_k(p) into
each (tile, splat) intersection. Each
intersection is written by one tile only and the per-splat reduction runs in intersection order in float64, so
the result is the same for every thread count.

W depends on the geometry alone, so a fit that multiplies by it again and again can ask the pass to keep its log
(:class:`ColourLog`: each blend's pixel in its tile and its weight, in blend order, and each pixel's T_N); later
products replay the log — the same float32 sums per pixel in the same order, then the same walk — and the image
for any colours is drawn from it, both bit for bit what the pass and the renderer give.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numba
import numpy as np
from numba import prange

from splatpress.cameras import Camera
from splatpress.kernels.schedule import claim_span, claimed_in
from splatpress.render.binning import balanced_tile_order, bin_tiles
from splatpress.render.pixel import SKIP, STOP, clip01, pixel_step, power_at
from splatpress.render.project import TILE, project
from splatpress.render.train_forward import (
    RECORD_COLUMNS,
    ellipse_spans,
    gather_records,
    record_colour,
    record_geometry,
    tile_pixels,
)
from splatpress.scene import GaussianScene

TILE_PIXELS = TILE * TILE


@numba.njit(cache=True, inline="always")
def _walk(pixels, weights, lo, hi, g, out_g, out_w, j):
    """Intersection ``j``'s Σ w·g (float64, per channel) and Σ w over log entries ``lo … hi − 1``, in log order,
    into ``out_g[j]`` and ``out_w[j]``: the one walk of the pass and of its replay."""
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    aw = 0.0
    for e in range(lo, hi):
        p = pixels[e]
        wf = np.float64(weights[e])
        a0 += wf * g[p, 0]
        a1 += wf * g[p, 1]
        a2 += wf * g[p, 2]
        aw += wf
    out_g[j, 0] = a0
    out_g[j, 1] = a1
    out_g[j, 2] = a2
    out_w[j] = aw


@numba.njit(cache=True)
def _colour_tile(tile, offsets, rec, width, height, tiles_x, background, image, residual, out_g, out_w, counts,
                 out_t, xlo, xhi, log_p, log_w) -> tuple[float, bool, int]:
    """One tile: pass 1 composites as the training forward does (its float32 image C), logging each blend's pixel
    (in the tile) and weight w; g(p) is ref − clip(C) with ``residual`` (``image`` the reference), else C; pass 2
    walks the log, adding w·g (float64) and w into ``out_g`` and ``out_w`` at each intersection, and its entry
    count into ``counts``. Returns Σ g² over the tile (with ``residual``, the render's squared error), False and
    the log's length, or, before writing anything, True when the log is too short (the caller grows it and runs
    the tile again)."""
    pxs, pys, inside, x0, y0 = tile_pixels(tile, tiles_x, width, height)
    trans = np.ones(TILE_PIXELS, np.float32)
    acc = np.zeros((TILE_PIXELS, 3), np.float32)
    active = inside.copy()
    n_active = 0
    for p in range(TILE_PIXELS):
        n_active += inside[p]
    start = offsets[tile]
    end = offsets[tile + 1]
    starts = np.empty(end - start + 1, np.int64)  # each intersection's first log entry
    n_log = 0
    cap = log_p.shape[0]
    stop_at = start  # one past the last intersection pass 1 visited
    for j in range(start, end):
        if n_active == 0:
            break
        starts[j - start] = n_log
        stop_at = j + 1
        mx, my, ca, cb, cc, op, gate = record_geometry(rec, j)
        row_lo, row_hi = ellipse_spans(mx, my, ca, cb, cc, gate, x0, y0, width, height, xlo, xhi)
        if row_lo >= row_hi:
            continue
        if n_log + TILE_PIXELS > cap:
            return 0.0, True, 0
        cr, cg, cbl = record_colour(rec, j)
        for ly in range(row_lo, row_hi):
            if xlo[ly] > xhi[ly]:
                continue
            dy = my - pys[ly * TILE]
            for p in range(ly * TILE + xlo[ly], ly * TILE + xhi[ly] + 1):
                if not active[p]:
                    continue
                pw = power_at(ca, cb, cc, mx - pxs[p], dy)
                step, _alpha, w, t_next = pixel_step(pw, op, gate, trans[p])
                if step == SKIP:
                    continue
                if step == STOP:
                    active[p] = False
                    n_active -= 1
                    continue
                acc[p, 0] += cr * w
                acc[p, 1] += cg * w
                acc[p, 2] += cbl * w
                trans[p] = t_next
                log_p[n_log] = p
                log_w[n_log] = w
                n_log += 1
    starts[stop_at - start] = n_log
    g = np.zeros((TILE_PIXELS, 3), np.float64)
    se = 0.0
    for p in range(TILE_PIXELS):
        if not inside[p]:
            continue
        x = x0 + p % TILE
        y = y0 + p // TILE
        t = trans[p]
        out_t[y, x] = t
        for c in range(3):
            shown = np.float64(acc[p, c] + t * background[c])
            v = np.float64(image[y, x, c]) - clip01(shown) if residual else shown
            g[p, c] = v
            se += v * v
    for j in range(start, stop_at):
        _walk(log_p, log_w, starts[j - start], starts[j - start + 1], g, out_g, out_w, j)
        counts[j] = starts[j - start + 1] - starts[j - start]
    return se, False, n_log


#: The first size of each thread's log (entries): a tile of a trained scene at a megapixel fits.
LOG_ENTRIES = 1 << 18


@numba.njit(parallel=True, cache=True)
def _colour_kernel(tile_order, offsets, rec, width, height, tiles_x, background, image, residual, out_g, out_w,
                   counts, out_t, tile_se, lanes, log_size, kept_pixels, kept_weights, kept_at, kept_used):
    """Every tile of :func:`_colour_tile`; each tile's log is also copied to ``kept_pixels`` / ``kept_weights`` at
    the slots it claims from ``kept_used`` (its start in ``kept_at``, −1 where the buffers were full), unless
    they have no room at all."""
    next_item = np.zeros(1, np.int64)
    capacity = kept_pixels.shape[0]
    for _lane in prange(lanes):
        xlo = np.empty(TILE, np.int64)
        xhi = np.empty(TILE, np.int64)
        log_p = np.empty(log_size, np.uint8)  # kept across the lane's tiles, grown when a tile needs more
        log_w = np.empty(log_size, np.float32)
        for tile in claimed_in(next_item, tile_order):
            while True:
                se, short, n_log = _colour_tile(tile, offsets, rec, width, height, tiles_x, background, image,
                                                residual, out_g, out_w, counts, out_t, xlo, xhi, log_p, log_w)
                if not short:
                    break
                log_p = np.empty(2 * log_p.shape[0], np.uint8)
                log_w = np.empty(2 * log_w.shape[0], np.float32)
            tile_se[tile] = se
            if capacity > 0:
                at = claim_span(kept_used, n_log)
                if at + n_log <= capacity:
                    kept_pixels[at:at + n_log] = log_p[:n_log]
                    kept_weights[at:at + n_log] = log_w[:n_log]
                    kept_at[tile] = at
                else:
                    kept_at[tile] = -1


@numba.njit(cache=True, inline="always")
def _replay_colours(tile, offsets, ids, counts, at, pixels, weights, colours):
    """A tile's Σ_k w_k(p)·c_k from its kept log: the float32 sums of :func:`_colour_tile` (and of the
    renderer), in the same order per pixel, since the log is in blend order."""
    acc = np.zeros((TILE_PIXELS, 3), np.float32)
    e = at[tile]
    for j in range(offsets[tile], offsets[tile + 1]):
        n = counts[j]
        if n == 0:
            continue
        s = ids[j]
        cr = colours[s, 0]
        cg = colours[s, 1]
        cbl = colours[s, 2]
        for k in range(e, e + n):
            p = pixels[k]
            w = weights[k]
            acc[p, 0] += cr * w
            acc[p, 1] += cg * w
            acc[p, 2] += cbl * w
        e += n
    return acc


@numba.njit(cache=True)
def _replay_tile(tile, offsets, ids, counts, at, pixels, weights, colours, tiles_x, width, height, out_g, out_w):
    """:func:`_colour_tile` on black without a reference, from the tile's kept log."""
    _pxs, _pys, inside, _x0, _y0 = tile_pixels(tile, tiles_x, width, height)
    acc = _replay_colours(tile, offsets, ids, counts, at, pixels, weights, colours)
    g = np.zeros((TILE_PIXELS, 3), np.float64)
    se = 0.0
    black = np.float32(0.0)
    for p in range(TILE_PIXELS):
        if not inside[p]:
            continue
        for c in range(3):
            v = np.float64(acc[p, c] + black)
            g[p, c] = v
            se += v * v
    e = at[tile]
    for j in range(offsets[tile], offsets[tile + 1]):
        _walk(pixels, weights, e, e + counts[j], g, out_g, out_w, j)
        e += counts[j]
    return se


@numba.njit(parallel=True, cache=True)
def _replay_kernel(tile_order, offsets, ids, counts, at, pixels, weights, colours, tiles_x, width, height, out_g,
                   out_w, tile_se, lanes):
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for tile in claimed_in(next_item, tile_order):
            tile_se[tile] = _replay_tile(tile, offsets, ids, counts, at, pixels, weights, colours, tiles_x, width,
                                         height, out_g, out_w)


@numba.njit(parallel=True, cache=True)
def _image_kernel(tile_order, offsets, ids, counts, at, pixels, weights, colours, tiles_x, width, height,
                  transmittance, background, out_rgb, lanes):
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for tile in claimed_in(next_item, tile_order):
            _pxs, _pys, inside, x0, y0 = tile_pixels(tile, tiles_x, width, height)
            acc = _replay_colours(tile, offsets, ids, counts, at, pixels, weights, colours)
            for p in range(TILE_PIXELS):
                if not inside[p]:
                    continue
                x = x0 + p % TILE
                y = y0 + p // TILE
                t = transmittance[y, x]
                for c in range(3):
                    out_rgb[y, x, c] = acc[p, c] + t * background[c]


@dataclass
class ColourPass:
    """One camera's pass: Wᵀg (N, 3), the weights' sum Σ_p w_k(p) (N,) — the contribution of Eq. 5.2 in pixels —
    and Σ_p g(p)² (with a reference, the render's squared error against it), all float64; and, when the pass was
    asked to keep it and it fitted, the view's :class:`ColourLog`."""

    transpose: np.ndarray
    weight: np.ndarray
    squared_error: float
    log: ColourLog | None = None


@dataclass
class ColourLog:
    """One view's weight matrix W as the colour pass composited it: every blend's pixel and weight w_k(p), in
    blend order per tile, and each intersection's entry count. With the geometry fixed, W does not depend on the
    colours, so :meth:`normal_pass` gives what :func:`colour_pass` with ``colours`` on black gives, bit for bit,
    without projecting, binning or evaluating a Gaussian: each conjugate-gradient product of the colour fit
    after the first is a walk over this log (two sparse products), not a render."""

    offsets: np.ndarray  # (tiles + 1,) int64, the bins' intersections per tile
    ids: np.ndarray  # (intersections,) int32 splat of each intersection
    counts: np.ndarray  # (intersections,) int32 log entries of each
    at: np.ndarray  # (tiles,) int64 first entry of each tile
    pixels: np.ndarray  # (entries,) uint8 pixel in the tile, row-major
    weights: np.ndarray  # (entries,) float32 w = T·α
    transmittance: np.ndarray  # (H, W) float32 T_N
    tile_order: np.ndarray
    width: int
    height: int
    tiles_x: int
    num_splats: int

    @property
    def entries(self) -> int:
        """The blends it holds."""
        return int(self.pixels.shape[0])

    def normal_pass(self, colours: np.ndarray) -> ColourPass:
        """Wᵀ(W·colours) and Σ_p (W·colours)(p)² for ``colours`` (N, 3), as :func:`colour_pass` on black."""
        colours = _checked_colours(colours, self.num_splats)
        n_int = self.ids.shape[0]
        out_g = np.zeros((n_int, 3), np.float64)
        out_w = np.zeros(n_int, np.float64)
        tile_se = np.zeros(self.at.shape[0], np.float64)
        _replay_kernel(self.tile_order, self.offsets, self.ids, self.counts, self.at, self.pixels, self.weights,
                       colours, self.tiles_x, self.width, self.height, out_g, out_w, tile_se,
                       numba.get_num_threads())
        return _per_splat(self.ids, out_g, out_w, tile_se, self.num_splats)

    def image(self, colours: np.ndarray, background: np.ndarray | None = None) -> np.ndarray:
        """The render (H, W, 3) float32 with ``colours`` (N, 3) on ``background`` (None: black), unclamped:
        Σ_k w_k·c_k + T_N·bg per pixel, the renderer's image for these colours bit for bit."""
        colours = _checked_colours(colours, self.num_splats)
        bg = np.zeros(3, np.float32) if background is None else np.asarray(background, np.float32).reshape(3)
        rgb = np.zeros((self.height, self.width, 3), np.float32)
        _image_kernel(self.tile_order, self.offsets, self.ids, self.counts, self.at, self.pixels, self.weights,
                      colours, self.tiles_x, self.width, self.height, self.transmittance, bg, rgb,
                      numba.get_num_threads())
        return rgb


def _checked_colours(colours: np.ndarray, n: int) -> np.ndarray:
    colours = np.ascontiguousarray(colours, dtype=np.float32)
    if colours.shape != (n, 3):
        raise ValueError(f"colours has shape {colours.shape}, expected {(n, 3)}")
    return colours


def _per_splat(ids: np.ndarray, out_g: np.ndarray, out_w: np.ndarray, tile_se: np.ndarray, n: int) -> ColourPass:
    # intersection order is a fixed order, so each float64 sum is fixed (bincount adds sequentially)
    transpose = np.stack([np.bincount(ids, weights=out_g[:, c], minlength=n) for c in range(3)], axis=1)
    return ColourPass(transpose, np.bincount(ids, weights=out_w, minlength=n), float(tile_se.sum()))


def colour_pass(scene: GaussianScene, camera: Camera, colours: np.ndarray | None = None,
                background: np.ndarray | None = None, image: np.ndarray | None = None,
                log_into: tuple[np.ndarray, np.ndarray] | None = None) -> ColourPass:
    """Wᵀg for the render of ``scene`` from ``camera`` with ``colours`` (N, 3; any sign, no clamp) or, None, the
    splats' own SH colours, composited on ``background`` (None: black): g = ``image`` − clip(C) given a reference
    ``image`` (H, W, 3) in [0, 1], else g = C itself (on black, W·colours).

    ``log_into``, a uint8 and a float32 array of one length, asks the pass to keep its log there: ``log`` is then
    a :class:`ColourLog` whose blends are the buffers' first entries, or None when they were too short. The
    result is the same either way."""
    proj = project(scene, camera)
    if colours is not None:
        proj = replace(proj, colors=_checked_colours(colours, scene.num_splats))
    if image is not None:
        image = np.ascontiguousarray(image, dtype=np.float32)
        if image.shape != (camera.height, camera.width, 3):
            raise ValueError(f"reference image has shape {image.shape}, camera {camera.name} is "
                             f"{camera.width}x{camera.height}")
    if log_into is None:
        kept_pixels, kept_weights = np.empty(0, np.uint8), np.empty(0, np.float32)
    else:
        kept_pixels, kept_weights = log_into
        if (kept_pixels.dtype != np.uint8 or kept_weights.dtype != np.float32 or kept_pixels.ndim != 1
                or kept_pixels.shape != kept_weights.shape):
            raise ValueError("log_into must be a uint8 and a float32 array of one length")
    bins = bin_tiles(proj)
    bg = np.zeros(3, np.float32) if background is None else np.asarray(background, np.float32).reshape(3)
    lanes = numba.get_num_threads()
    records = np.empty((bins.num_intersections, RECORD_COLUMNS), np.float32)
    gather_records(bins.offsets, bins.ids, proj.means2d, proj.conics, proj.opacities, bins.gates, proj.colors,
                   records, lanes)
    n_int = bins.num_intersections
    n_tiles = bins.tiles_x * bins.tiles_y
    out_g = np.zeros((n_int, 3), np.float64)
    out_w = np.zeros(n_int, np.float64)
    counts = np.zeros(n_int, np.int32)
    tile_se = np.zeros(n_tiles, np.float64)
    out_t = np.ones((proj.height, proj.width), np.float32)  # pixels no tile reaches see only the background
    kept_at = np.zeros(n_tiles, np.int64)
    kept_used = np.zeros(1, np.int64)
    order = balanced_tile_order(bins)
    _colour_kernel(order, bins.offsets, records, proj.width, proj.height, bins.tiles_x, bg,
                   np.zeros((1, 1, 3), np.float32) if image is None else image, image is not None, out_g, out_w,
                   counts, out_t, tile_se, lanes, LOG_ENTRIES, kept_pixels, kept_weights, kept_at, kept_used)
    result = _per_splat(bins.ids, out_g, out_w, tile_se, scene.num_splats)
    used = int(kept_used[0])
    if kept_pixels.shape[0] > 0 and used <= kept_pixels.shape[0]:
        result.log = ColourLog(bins.offsets, bins.ids, counts, kept_at, kept_pixels[:used], kept_weights[:used],
                               out_t, order, proj.width, proj.height, bins.tiles_x, scene.num_splats)
    return result
