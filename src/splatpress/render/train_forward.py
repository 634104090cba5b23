"""The training forward pass: the renderer's image and what its backward needs (Kerbl et al. 2023, §5 and App. A).

The image is the renderer's (docs/rendering.md; :func:`splatpress.render.project`, tile binning, then a compositor
with the arithmetic of :mod:`splatpress.render.composite`, operation for operation): thesis Eq. 3.4–3.6,
C = Σ_k T_k α_k c_k + T_N·bg with T_{k+1} = T_k (1 − α_k). It keeps what the backward
(:mod:`splatpress.render.backward`) needs, as the reference rasterizer does: per pixel the final transmittance T_N
and the list index of the last splat that contributed (``n_contrib``), and each intersection's splat packed in list
order (:data:`RECORD_COLUMNS`), which both passes read. Both visit only the pixels inside a splat's α ≥ 1/255
ellipse (:func:`ellipse_spans`, from the conic of Eq. 3.3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba
import numpy as np
from numba import prange

from splatpress.cameras import Camera
from splatpress.kernels.schedule import claimed, claimed_in
from splatpress.render.binning import TileBins, balanced_tile_order, bin_tiles
from splatpress.render.pixel import (
    SKIP,
    STOP,
    pixel_step,
    power_at,
)
from splatpress.render.project import TILE, Projection, project
from splatpress.scene import GaussianScene

F32 = np.float32
TILE_PIXELS = TILE * TILE


@dataclass
class ForwardState:
    """A training forward pass: the image and what its backward needs."""

    proj: Projection
    bins: TileBins
    tile_order: np.ndarray  # tiles in the order the kernels visit them
    records: np.ndarray  # (intersections, RECORD_COLUMNS) float32: each intersection's splat, in list order
    rgb: np.ndarray  # (H, W, 3) float32, C + T_N·bg
    final_t: np.ndarray  # (H, W) float32, T_N
    n_contrib: np.ndarray  # (H, W) int32: list index (within the tile) of the last contributor, −1 if none
    background: np.ndarray  # (3,) float32
    camera: Camera
    sh_degree: int


@numba.njit(cache=True, inline="always")
def tile_pixels(tile, tiles_x, width, height):
    """``(pxs, pys, inside, x0, y0)``: the pixel coordinates of a tile's 256 slots (row-major), whether each is
    inside the image, and the tile's corner."""
    pxs = np.empty(TILE_PIXELS, np.float32)
    pys = np.empty(TILE_PIXELS, np.float32)
    inside = np.empty(TILE_PIXELS, np.bool_)
    x0 = (tile % tiles_x) * TILE
    y0 = (tile // tiles_x) * TILE
    for p in range(TILE_PIXELS):
        lx = p % TILE
        ly = p // TILE
        pxs[p] = F32(x0 + lx)
        pys[p] = F32(y0 + ly)
        inside[p] = (x0 + lx < width) and (y0 + ly < height)
    return pxs, pys, inside, x0, y0


_RHO_SLACK = 1e-3  # added to the ellipse's level: float32 rounding of power is < 1e-5 here, so no pixel is missed
_PIXEL_SLACK = 1e-3  # pixels of slack on each side of an analytic row span


@numba.njit(cache=True, inline="always")
def ellipse_spans(mx, my, ca, cb, cc, gate, x0, y0, width, height, xlo, xhi):
    """The pixels of a tile where power ≥ ``gate`` is possible: rows ``row_lo ≤ r < row_hi`` (returned) of the
    tile, each with the column span [xlo[r], xhi[r]] in tile coordinates (empty if xlo[r] > xhi[r]).

    power ≥ gate ⇔ Q(d) = a·dx² + 2b·dx·dy + c·dy² ≤ ρ = −2·gate (the conic is positive definite, Eq. 3.3), an
    ellipse with half-extents √(ρ·c/det) across and √(ρ·a/det) down; for a row at offset dy the span is the root
    interval dx = (−b·dy ± √((b·dy)² − a(c·dy² − ρ)))/a. The level is widened by a small slack, so the spans are a
    superset of the pixels the exact per-pixel test accepts: compositing over them gives the result of visiting
    every pixel of the tile.
    """
    if gate >= 0.0:  # α = o·exp(power) ≥ 1/255 needs power ≥ gate > 0, but power ≤ 0
        return 0, 0
    xe = min(x0 + TILE, width) - 1
    ye = min(y0 + TILE, height) - 1
    a = float(ca)
    b = float(cb)
    c = float(cc)
    detq = a * c - b * b
    rho = -2.0 * float(gate) * (1.0 + 1e-6) + _RHO_SLACK
    if not (detq > 0.0 and a > 0.0):  # not positive definite (never for a dilated covariance): every pixel
        for r in range(ye - y0 + 1):
            xlo[r] = 0
            xhi[r] = xe - x0
        return 0, ye - y0 + 1
    fmx = float(mx)
    fmy = float(my)
    hx = math.sqrt(rho * c / detq) + _PIXEL_SLACK
    if fmx + hx < x0 or fmx - hx > xe:
        return 0, 0
    hy = math.sqrt(rho * a / detq) + _PIXEL_SLACK
    ylo = max(y0, int(math.ceil(fmy - hy)))
    yhi = min(ye, int(math.floor(fmy + hy)))
    if ylo > yhi:
        return 0, 0
    for y in range(ylo, yhi + 1):
        r = y - y0
        dy = fmy - y
        disc = b * b * dy * dy - a * (c * dy * dy - rho)
        if disc < 0.0:
            xlo[r] = 1
            xhi[r] = 0
            continue
        sq = math.sqrt(disc)
        # x = mx − dx with dx in [(−b·dy − √disc)/a, (−b·dy + √disc)/a]
        xlo[r] = max(x0, int(math.ceil(fmx - (-b * dy + sq) / a - _PIXEL_SLACK))) - x0
        xhi[r] = min(xe, int(math.floor(fmx - (-b * dy - sq) / a + _PIXEL_SLACK))) - x0
    return ylo - y0, yhi - y0 + 1


#: Columns of a packed intersection record: μ'x, μ'y, conic a, b, c, opacity, r, g, b, α-gate exponent.
RECORD_COLUMNS = 10


@numba.njit(cache=True, inline="always")
def record_geometry(rec, j):
    """Intersection ``j``'s splat, as the compositing loops read it: 2D mean (x, y), conic (a, b, c), opacity and
    α gate; its colour is :func:`record_colour`."""
    return rec[j, 0], rec[j, 1], rec[j, 2], rec[j, 3], rec[j, 4], rec[j, 5], rec[j, 9]


@numba.njit(cache=True, inline="always")
def record_colour(rec, j):
    """Intersection ``j``'s splat colour (r, g, b)."""
    return rec[j, 6], rec[j, 7], rec[j, 8]


@numba.njit(parallel=True, cache=True)
def gather_records(offsets, ids, means2d, conics, opacities, gates, colors, out, lanes):
    """out[j] = the splat record of intersection j: the compositing loops then read memory in order instead
    of jumping between splats (the lists are in depth order, the splats in storage order)."""
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for tile in claimed(next_item, offsets.shape[0] - 1):
            for j in range(offsets[tile], offsets[tile + 1]):
                i = ids[j]
                out[j, 0] = means2d[i, 0]
                out[j, 1] = means2d[i, 1]
                out[j, 2] = conics[i, 0]
                out[j, 3] = conics[i, 1]
                out[j, 4] = conics[i, 2]
                out[j, 5] = opacities[i]
                out[j, 6] = colors[i, 0]
                out[j, 7] = colors[i, 1]
                out[j, 8] = colors[i, 2]
                out[j, 9] = gates[i]


@numba.njit(parallel=True, cache=True)
def _forward_kernel(tile_order, offsets, rec, width, height, tiles_x, background, out_rgb, out_t, out_last,
                    lanes):
    """The compositor of :mod:`splatpress.render.composite` (the per-pixel step of :mod:`splatpress.render.pixel`,
    so the same float32 operations and decisions), plus T_N and the index of the last contributor of every
    pixel. Its own loop, not :func:`~splatpress.render.composite.composite_tile`, because it records those two and
    visits only the pixels inside a splat's α ≥ 1/255 ellipse (:func:`ellipse_spans`), as the backward does."""
    next_item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for tile in claimed_in(next_item, tile_order):
            pxs, pys, inside, x0, y0 = tile_pixels(tile, tiles_x, width, height)
            trans = np.ones(TILE_PIXELS, np.float32)
            acc = np.zeros((TILE_PIXELS, 3), np.float32)
            last = np.full(TILE_PIXELS, -1, np.int32)
            xlo = np.empty(TILE, np.int64)
            xhi = np.empty(TILE, np.int64)
            active = inside.copy()
            n_active = 0
            for p in range(TILE_PIXELS):
                n_active += inside[p]
            start = offsets[tile]
            for j in range(start, offsets[tile + 1]):
                if n_active == 0:
                    break
                mx, my, ca, cb, cc, op, gate = record_geometry(rec, j)
                row_lo, row_hi = ellipse_spans(mx, my, ca, cb, cc, gate, x0, y0, width, height, xlo, xhi)
                if row_lo >= row_hi:
                    continue
                cr, cg, cbl = record_colour(rec, j)
                local = np.int32(j - start)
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
                        last[p] = local
            for p in range(TILE_PIXELS):
                if not inside[p]:
                    continue
                x = x0 + p % TILE
                y = y0 + p // TILE
                t = trans[p]
                out_rgb[y, x, 0] = acc[p, 0] + t * background[0]
                out_rgb[y, x, 1] = acc[p, 1] + t * background[1]
                out_rgb[y, x, 2] = acc[p, 2] + t * background[2]
                out_t[y, x] = t
                out_last[y, x] = last[p]


def _scene_view(scene: GaussianScene, sh_degree: int | None) -> tuple[GaussianScene, int]:
    """The scene with only the SH bands up to ``sh_degree`` (the active degree while training)."""
    degree = scene.sh_degree if sh_degree is None else min(int(sh_degree), scene.sh_degree)
    m = (degree + 1) ** 2
    if m == scene.sh.shape[1]:
        return scene, degree
    return GaussianScene(scene.means, scene.log_scales, scene.quats, scene.opacity_logits,
                         np.ascontiguousarray(scene.sh[:, :m])), degree


def forward(
    scene: GaussianScene, camera: Camera, background: np.ndarray | None = None, sh_degree: int | None = None,
    colors: np.ndarray | None = None,
) -> ForwardState:
    """Render ``scene`` for training: the image of :func:`splatpress.render.render`, and per pixel T_N and the
    list index of the last contributor. ``sh_degree`` limits the SH bands used (the reference's active degree).

    ``colors`` (N, 3), when given, replaces the splats' SH colours (any sign, no clamp): the image is then
    Σ_k T_k α_k colors_k + T_N·bg, linear in ``colors`` for the scene's geometry."""
    view, degree = _scene_view(scene, sh_degree)
    proj = project(view, camera)
    if colors is not None:
        colors = np.ascontiguousarray(colors, dtype=np.float32)
        if colors.shape != (scene.num_splats, 3):
            raise ValueError(f"colors has shape {colors.shape}, expected {(scene.num_splats, 3)}")
        proj = replace(proj, colors=colors)
    bins = bin_tiles(proj)
    h, w = proj.height, proj.width
    bg = np.zeros(3, np.float32) if background is None else np.asarray(background, np.float32).reshape(3)
    rgb = np.empty((h, w, 3), np.float32)
    final_t = np.empty((h, w), np.float32)
    n_contrib = np.empty((h, w), np.int32)
    order = balanced_tile_order(bins)
    records = np.empty((bins.num_intersections, RECORD_COLUMNS), np.float32)
    lanes = numba.get_num_threads()
    gather_records(bins.offsets, bins.ids, proj.means2d, proj.conics, proj.opacities, bins.gates, proj.colors,
                   records, lanes)
    _forward_kernel(order, bins.offsets, records, w, h, bins.tiles_x, bg, rgb, final_t, n_contrib, lanes)
    return ForwardState(proj, bins, order, records, rgb, final_t, n_contrib, bg, camera, degree)
