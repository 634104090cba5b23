"""The CPU rasterizer: projection, tile binning and compositing with the reference 3DGS semantics.

Thesis Eq. 3.2–3.6; the conventions are in docs/rendering.md.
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
