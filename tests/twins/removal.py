"""A dense reference for splat removal, written apart from the score kernel.

Mirrors: :func:`splatpress.render.removal.score_camera` (each splat's ΔSE and its hits), the thesis's modified
rasterizer.

For every pixel it lists the splats that pass the α tests (in the renderer's depth order, restricted to the
splats binned to the pixel's tile), then re-composites the pixel once per removed splat with the reference's
rules: α and the transmittance in float32 exactly as the renderer computes them, colours accumulated in float64.
Summing the clamped squared-error change over the pixels a splat touches gives ΔSE_j by definition (Eq. 6.2–6.3),
without the float32 rounding of a full re-render.
"""

from __future__ import annotations

import numpy as np

from splatpress.render import project
from splatpress.render.binning import bin_tiles

ALPHA_MAX = np.float32(0.99)
ALPHA_MIN = np.float32(1.0 / 255.0)
T_STOP = np.float32(1e-4)


def composite_sequences(alphas: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """Colours of a batch of pixel sequences (B, L) with the stop rule; padded entries have α = 0 (skipped)."""
    b, length = alphas.shape
    trans = np.ones(b, np.float32)
    out = np.zeros((b, 3), np.float64)
    live = np.ones(b, bool)
    for k in range(length):
        a = alphas[:, k]
        valid = live & (a > 0)
        test = trans * (np.float32(1.0) - a)
        stop = valid & (test < T_STOP)
        add = valid & ~stop
        w = np.where(add, a * trans, np.float32(0.0)).astype(np.float64)
        out += w[:, None] * colors[:, k]
        trans = np.where(add, test, trans)
        live &= ~stop
    return out


def dense_delta_se(scene, camera, gt: np.ndarray) -> np.ndarray:
    """ΔSE_j for every splat, from per-pixel re-compositing without each splat in turn."""
    proj = project(scene, camera)
    bins = bin_tiles(proj)
    w, h = camera.width, camera.height
    gt64 = gt.astype(np.float64)
    out = np.zeros(scene.num_splats)
    for y in range(h):
        for x in range(w):
            tile = (y // 16) * bins.tiles_x + x // 16
            ids = bins.ids[bins.offsets[tile]:bins.offsets[tile + 1]]
            if ids.size == 0:
                continue
            dx = proj.means2d[ids, 0] - np.float32(x)
            dy = proj.means2d[ids, 1] - np.float32(y)
            ca, cb, cc = proj.conics[ids, 0], proj.conics[ids, 1], proj.conics[ids, 2]
            power = np.float32(-0.5) * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
            alpha = np.minimum(ALPHA_MAX, proj.opacities[ids] * np.exp(np.minimum(power, np.float32(0))))
            ok = (power <= 0) & (alpha >= ALPHA_MIN)
            seq, a = ids[ok], alpha[ok].astype(np.float32)
            if seq.size == 0:
                continue
            c = proj.colors[seq].astype(np.float64)
            n = seq.size
            # row 0: nothing removed; row m + 1: element m removed (its α set to 0, i.e. skipped)
            batch = np.tile(a, (n + 1, 1))
            batch[np.arange(1, n + 1), np.arange(n)] = np.float32(0.0)
            colors = np.broadcast_to(c, (n + 1, n, 3))
            shown = np.clip(composite_sequences(batch, colors), 0.0, 1.0)
            se = ((shown - gt64[y, x]) ** 2).sum(axis=1)
            np.add.at(out, seq, se[1:] - se[0])
    return out


def dense_hits(scene, camera) -> np.ndarray:
    """The pixels each splat is composited in (passes the α tests and comes before the pixel's stop)."""
    proj = project(scene, camera)
    bins = bin_tiles(proj)
    out = np.zeros(scene.num_splats, np.int64)
    for y in range(camera.height):
        for x in range(camera.width):
            tile = (y // 16) * bins.tiles_x + x // 16
            trans = np.float32(1.0)
            for k in bins.ids[bins.offsets[tile]:bins.offsets[tile + 1]]:
                dx = proj.means2d[k, 0] - np.float32(x)
                dy = proj.means2d[k, 1] - np.float32(y)
                ca, cb, cc = proj.conics[k]
                power = np.float32(-0.5) * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
                if power > 0:
                    continue
                alpha = min(ALPHA_MAX, proj.opacities[k] * np.exp(power))
                if alpha < ALPHA_MIN:
                    continue
                test = trans * (np.float32(1.0) - alpha)
                if test < T_STOP:
                    break
                out[k] += 1
                trans = test
    return out
