"""Gaussian scenes: the splat parameters as the reference 3DGS trainer stores them (thesis chapter 3, Eq. 4.1).

A scene stores the raw, pre-activation parameters exactly as the reference 3DGS trainer does:

- ``means`` (N, 3): centres μ;
- ``log_scales`` (N, 3): s, with scale = exp(s);
- ``quats`` (N, 4): q = (w, x, y, z), not necessarily normalised; rotation = normalize(q);
- ``opacity_logits`` (N,): o, with opacity = sigmoid(o);
- ``sh`` (N, M, 3): lighting coefficients L, M = (degree + 1)², coefficient index l(l+1)+m (Eq. 3.8), RGB last;
  ``sh[:, 0]`` is the DC term.

The ``point_cloud.ply`` file format is :mod:`splatpress.io.ply`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class GaussianScene:
    """A 3DGS scene in raw (pre-activation) parameters, all float32."""

    means: np.ndarray
    log_scales: np.ndarray
    quats: np.ndarray
    opacity_logits: np.ndarray
    sh: np.ndarray

    def __post_init__(self) -> None:
        self.means = np.ascontiguousarray(self.means, dtype=np.float32)
        self.log_scales = np.ascontiguousarray(self.log_scales, dtype=np.float32)
        self.quats = np.ascontiguousarray(self.quats, dtype=np.float32)
        self.opacity_logits = np.ascontiguousarray(self.opacity_logits, dtype=np.float32).reshape(-1)
        self.sh = np.ascontiguousarray(self.sh, dtype=np.float32)
        n = self.means.shape[0]
        shapes = {
            "means": (self.means.shape, (n, 3)),
            "log_scales": (self.log_scales.shape, (n, 3)),
            "quats": (self.quats.shape, (n, 4)),
            "opacity_logits": (self.opacity_logits.shape, (n,)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise ValueError(f"{name} has shape {got}, expected {want}")
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3:
            raise ValueError(f"sh has shape {self.sh.shape}, expected ({n}, M, 3)")
        m = self.sh.shape[1]
        if m not in (1, 4, 9, 16):
            raise ValueError(f"sh has {m} coefficients per channel; expected 1, 4, 9 or 16")

    @property
    def num_splats(self) -> int:
        return int(self.means.shape[0])

    def __len__(self) -> int:
        return self.num_splats

    @property
    def sh_degree(self) -> int:
        return int(round(math.sqrt(self.sh.shape[1]))) - 1

    @property
    def opacities(self) -> np.ndarray:
        """sigmoid(o), float32."""
        return (1.0 / (1.0 + np.exp(-self.opacity_logits.astype(np.float64)))).astype(np.float32)

    @property
    def scales(self) -> np.ndarray:
        """exp(s), float32."""
        return np.exp(self.log_scales.astype(np.float64)).astype(np.float32)

    def subset(self, index: np.ndarray) -> GaussianScene:
        """The scene restricted to ``index`` (a boolean mask or integer indices), in that order."""
        return GaussianScene(
            self.means[index],
            self.log_scales[index],
            self.quats[index],
            self.opacity_logits[index],
            self.sh[index],
        )

    def copy(self) -> GaussianScene:
        return GaussianScene(
            self.means.copy(), self.log_scales.copy(), self.quats.copy(), self.opacity_logits.copy(), self.sh.copy()
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box of the centres."""
        return self.means.min(axis=0), self.means.max(axis=0)


def rotation_matrices(quats: np.ndarray) -> np.ndarray:
    """R(q), shape (…, 3, 3), of quaternions q = (w, x, y, z), shape (…, 4), normalised first, as the reference
    3DGS builds the rotation of Σ = R·S·Sᵀ·Rᵀ (Eq. 4.1). The trainer's splits and the codec's rewrite of a
    rotation both use it."""
    q = np.asarray(quats, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
