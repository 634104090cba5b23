"""Initial splats and the scene extent, as the reference 3DGS trainer sets them up (Kerbl et al. 2023, §5.1).

- From points (COLMAP's sparse cloud): one splat per point, colour from the point's RGB (DC term (rgb − ½)/C0,
  higher bands zero), isotropic scale √(mean squared distance to the 3 nearest other points) (the reference's
  ``distCUDA2``, clamped at 1e-7), identity rotation, opacity 0.1.
- Without points (``transforms.json``): random points inside the scene bounds, grey-ish random colours
  (DC = U(0, 1)/255, as the reference's synthetic-scene initialisation), then the same scale/rotation/opacity rule.
  The bounds are a cube around the point the cameras look at (the least-squares intersection of their optical
  axes) with half-width the median camera distance to it; only points that at least one training camera sees
  are kept.
- Scene extent (the reference ``getNerfppNorm``): 1.1 × the largest distance of a training camera centre from
  the centroid of the centres. It scales the position learning rate and the densification thresholds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from splatpress.cameras import Camera
from splatpress.sh import C0

INIT_OPACITY = 0.1


def scene_extent(cameras: Sequence[Camera]) -> float:
    """1.1 × max ‖c_i − mean(c)‖ over the camera centres (reference ``getNerfppNorm``)."""
    centres = np.array([c.center for c in cameras])
    return float(1.1 * np.linalg.norm(centres - centres.mean(axis=0), axis=1).max())


def look_at_point(cameras: Sequence[Camera]) -> np.ndarray:
    """The point nearest to all optical axes in the least-squares sense; the centroid of the centres if the axes
    are (nearly) parallel."""
    centres = np.array([c.center for c in cameras])
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for cam, centre in zip(cameras, centres, strict=True):
        d = cam.R[2] / np.linalg.norm(cam.R[2])  # the camera's forward axis in world coordinates
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ centre
    if np.linalg.cond(a) > 1e6:
        return centres.mean(axis=0)
    return np.linalg.solve(a, b)


def _seen_by_any(points: np.ndarray, cameras: Sequence[Camera]) -> np.ndarray:
    seen = np.zeros(points.shape[0], bool)
    for cam in cameras:
        p = points @ cam.R.T + cam.t
        z = p[:, 2]
        ok = z > 0.2
        u = cam.fx * p[:, 0] / np.where(ok, z, 1.0) + cam.cx
        v = cam.fy * p[:, 1] / np.where(ok, z, 1.0) + cam.cy
        seen |= ok & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    return seen


def random_points(cameras: Sequence[Camera], count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points uniform in the scene bounds (see the module docstring) and their colours in [0, 1]."""
    centre = look_at_point(cameras)
    half = float(np.median([np.linalg.norm(c.center - centre) for c in cameras]))
    chunks = []
    have = 0
    for _ in range(100):
        cand = centre + rng.uniform(-half, half, size=(2 * count, 3))
        cand = cand[_seen_by_any(cand, cameras)]
        chunks.append(cand)
        have += cand.shape[0]
        if have >= count:
            break
    points = np.concatenate(chunks)[:count]
    colours = 0.5 + C0 * rng.random((points.shape[0], 3)) / 255.0  # SH DC ~ U(0, 1)/255 as the reference
    return points, colours


def splats_from_points(points: np.ndarray, colours: np.ndarray, sh_degree: int = 3) -> dict[str, np.ndarray]:
    """Raw parameters of one splat per point (colours in [0, 1])."""
    n = points.shape[0]
    k = min(4, n)
    dist, _ = cKDTree(points).query(points, k=k)
    d2 = (dist[:, 1:] ** 2).mean(axis=1) if k > 1 else np.ones(n)
    log_scale = np.log(np.sqrt(np.maximum(d2, 1e-7)))
    m = (sh_degree + 1) ** 2
    sh = np.zeros((n, m, 3), np.float32)
    sh[:, 0] = (np.asarray(colours, np.float64) - 0.5) / C0
    quats = np.zeros((n, 4), np.float32)
    quats[:, 0] = 1.0
    return {
        "means": np.ascontiguousarray(points, np.float32),
        "log_scales": np.repeat(log_scale[:, None], 3, axis=1).astype(np.float32),
        "quats": quats,
        "opacity_logits": np.full(n, np.log(INIT_OPACITY / (1.0 - INIT_OPACITY)), np.float32),
        "sh": sh,
    }
