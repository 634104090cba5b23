"""The CPU rasterizer: projection, tile binning and compositing with the reference 3DGS semantics.

Layer 3, above the numba building blocks of :mod:`splatpress.kernels`, below the stages. :func:`render` here is
the face (a scene and a camera to an image); the conventions are in docs/rendering.md. The passes:

- ``pixel.py``: the compositing rule, written once: α, the skip, the stop and the blend as inline helpers that
  every pass below calls (thesis Eq. 3.4–3.6).
- ``project.py``: 3D Gaussians to screen-space conics, colours and depths (thesis Eq. 3.2–3.4); its
  ``projection_chain`` is the one the backward pass differentiates.
- ``binning.py``: splats to 16×16 tiles, depth-sorted per tile.
- ``composite.py``: the image, front-to-back alpha compositing per tile (thesis Eq. 3.4–3.6).
- ``train_forward.py``: the training forward pass: the image, and per pixel T_N and the last contributor.
- ``backward.py``: its exact gradients through the compositing (thesis Eq. 3.4–3.6), and the base-colour gradient of
  the colour fit.
- ``project_backward.py``: the gradients through the projection, covariance and SH colour (thesis Eq. 3.2, 4.1,
  3.7–3.8).
- ``removal.py``: the thesis's modified rasterizer: each splat's contribution and the exact change in squared
  error if it were removed, for one camera (culling's scores; summed over views in :mod:`splatpress.stages.scores`).
- ``contribution.py``: each splat's contribution Σ T·α to one camera, without a reference image (thesis Eq. 5.2;
  the row weights of SH compaction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from splatpress.cameras import Camera
from splatpress.render.binning import TileBins, bin_tiles, depth_order
from splatpress.render.composite import composite
from splatpress.render.project import TILE, Projection, project
from splatpress.scene import GaussianScene


@dataclass
class RenderResult:
    """A rendered frame: ``rgb`` (H, W, 3), ``alpha`` = 1 − final transmittance, optional ``depth`` (Σ T·α·z)."""

    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray | None
    evaluations: int
    intersections: int


def render(
    scene: GaussianScene, camera: Camera, background: np.ndarray | None = None, return_depth: bool = False,
) -> RenderResult:
    """Render ``scene`` from ``camera`` (black background unless ``background`` is given)."""
    proj = project(scene, camera)
    bins = bin_tiles(proj)
    rgb, alpha, depth, evals = composite(proj, bins, background, return_depth)
    return RenderResult(rgb, alpha, depth, evals, bins.num_intersections)


__all__ = [
    "TILE",
    "Projection",
    "RenderResult",
    "TileBins",
    "bin_tiles",
    "composite",
    "depth_order",
    "project",
    "render",
]
