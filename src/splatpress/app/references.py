"""Reference images for the score pass: the source photos, or — self-referenced — the input scene's own renders.

Most shared scenes are a bare ``.ply``. Without photos, the uncompressed scene's renders are the ground truth:
culling and compaction then keep the renders as close as possible to the original, from the cameras of the model's
``cameras.json`` when it has one, else from cameras placed around the scene by :func:`cameras_around`.
"""

from __future__ import annotations

import math

import numpy as np
from tqdm import tqdm

from splatpress.cameras import Camera, look_at
from splatpress.render import render
from splatpress.scene import GaussianScene

AROUND_COUNT = 48
AROUND_SIZE = (640, 480)
AROUND_FOV = math.radians(60.0)


def cameras_around(scene: GaussianScene, count: int = AROUND_COUNT, width: int = AROUND_SIZE[0],
                   height: int = AROUND_SIZE[1], fov_x: float = AROUND_FOV) -> list[Camera]:
    """``count`` cameras on a Fibonacci sphere around the scene, looking at its centre.

    Centre: the per-axis median of the splat centres (robust to far-away background splats). Radius: the distance
    at which a sphere holding 90 % of the centres fills the narrower field of view, so the bulk of the scene is in
    frame from every side. Up is +z for the look-at frame (any direction works; it only rolls the image).
    """
    centre = np.median(scene.means.astype(np.float64), axis=0)
    extent = float(np.percentile(np.linalg.norm(scene.means - centre, axis=1), 90))
    fov_y = 2.0 * math.atan(math.tan(fov_x / 2.0) * height / width)
    radius = max(extent, 1e-6) / math.sin(min(fov_x, fov_y) / 2.0)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    cams = []
    for i in range(count):
        z = 1.0 - 2.0 * (i + 0.5) / count
        r = math.sqrt(max(0.0, 1.0 - z * z))
        direction = np.array([r * math.cos(golden * i), r * math.sin(golden * i), z])
        up = np.array([0.0, 0.0, 1.0]) if abs(z) < 0.99 else np.array([0.0, 1.0, 0.0])
        cams.append(look_at(centre + radius * direction, centre, up, width, height, fov_x, name=f"around_{i:03d}",
                            uid=i))
    return cams


def self_reference(scene: GaussianScene, cameras: list[Camera],
                   progress: bool = True) -> list[tuple[Camera, np.ndarray]]:
    """(camera, render of ``scene``) pairs: the scene itself as ground truth."""
    return [(cam, np.clip(render(scene, cam).rgb, 0.0, 1.0))
            for cam in tqdm(cameras, desc="reference renders", unit="view", disable=not progress, leave=False)]
