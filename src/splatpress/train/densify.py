"""Adaptive density control of 3DGS (Kerbl et al. 2023, §5.2): clone, split, prune and opacity reset.

The rules of the reference ``GaussianModel.densify_and_prune``:

- statistics: per splat, the norm of its view-space positional gradient ‖∂L/∂μ'_ndc‖ summed over the views that
  drew it (radius > 0) and the number of those views; ∂L/∂μ'_ndc = ∂L/∂μ'_px · (W/2, H/2), the reference's NDC
  screen coordinates;
- every splat whose mean gradient is ≥ τ_pos (0.0002) is densified: **cloned** (an identical copy) if its largest
  scale is ≤ ``percent_dense`` (0.01) × the scene extent, else **split** into two splats sampled from N(μ, Σ) with
  scales divided by φ = 1.6 (0.8·2), the original removed;
- **pruned**: opacity < 0.005 and, once the first opacity reset has passed, splats larger than 0.1 × the scene
  extent in world space. The reference also names a screen-space rule (radius > 20 px), but it resets the radii it
  tests just before testing them, so that rule never fires in its published runs; it is offered here as an option,
  off by default;
- **opacity reset**: opacity ← min(opacity, 0.01), with fresh optimiser moments for the opacities.

New splats get zero optimiser moments; the statistics restart after every densification.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from splatpress.scene import rotation_matrices
from splatpress.train.optim import Adam

PARAM_NAMES = ("means", "log_scales", "quats", "opacity_logits", "sh")


def inverse_sigmoid(x: float | np.ndarray) -> np.ndarray:
    """log(x/(1 − x))."""
    x = np.asarray(x, np.float64)
    return np.log(x / (1.0 - x))


@dataclass
class DensifyStats:
    """Per-splat accumulators between two densifications."""

    grad_accum: np.ndarray  # (N,) float64, Σ ‖∂L/∂μ'_ndc‖ over the views that drew the splat
    denom: np.ndarray  # (N,) int64, number of those views
    max_radii: np.ndarray  # (N,) int32, largest screen radius seen

    @classmethod
    def zeros(cls, n: int) -> DensifyStats:
        return cls(np.zeros(n), np.zeros(n, np.int64), np.zeros(n, np.int32))

    def add(self, means2d_grad: np.ndarray, radii: np.ndarray, width: int, height: int) -> None:
        """Accumulate one view: ``means2d_grad`` is ∂L/∂μ' in pixels (N, 2)."""
        visible = radii > 0
        g = means2d_grad[visible].astype(np.float64) * np.array([0.5 * width, 0.5 * height])
        self.grad_accum[visible] += np.sqrt((g * g).sum(axis=1))
        self.denom[visible] += 1
        np.maximum(self.max_radii, radii, out=self.max_radii)

    def mean_grad(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            g = self.grad_accum / self.denom
        return np.where(self.denom > 0, g, 0.0)


@dataclass
class DensifyReport:
    cloned: int
    split: int
    pruned: int
    total: int


def _take(params: dict[str, np.ndarray], index: np.ndarray) -> dict[str, np.ndarray]:
    return {name: np.ascontiguousarray(params[name][index]) for name in PARAM_NAMES}


def densify_and_prune(
    params: dict[str, np.ndarray], adam: Adam, stats: DensifyStats, grad_threshold: float, min_opacity: float,
    extent: float, percent_dense: float, prune_world_size: bool, rng: np.random.Generator,
    max_screen_size: float | None = None,
) -> tuple[dict[str, np.ndarray], DensifyReport]:
    """Clone, split and prune (reference ``densify_and_prune``); returns the new parameters and the counts.

    ``adam`` is updated to the new rows. The order of the result is the reference's: the kept originals, the
    clones, then the two halves of every split splat.
    """
    n = params["means"].shape[0]
    grads = stats.mean_grad()
    max_scale = np.exp(params["log_scales"].astype(np.float64)).max(axis=1)
    dense = grads >= grad_threshold
    clone = dense & (max_scale <= percent_dense * extent)
    split = dense & (max_scale > percent_dense * extent)

    # clone: identical copies
    clone_idx = np.flatnonzero(clone)
    # split: 2 samples from N(μ, Σ) each, scales / (0.8·2)
    split_idx = np.flatnonzero(split)
    scales = np.exp(params["log_scales"][split_idx].astype(np.float64))
    rot = rotation_matrices(params["quats"][split_idx])
    samples = rng.normal(size=(2, split_idx.size, 3)) * scales[None]
    new_means = (np.einsum("nij,knj->kni", rot, samples) + params["means"][split_idx].astype(np.float64)[None])
    new_log_scales = np.log(scales / (0.8 * 2))

    pieces = [params, _take(params, clone_idx)]
    for k in range(2):
        half = _take(params, split_idx)
        half["means"] = new_means[k].astype(np.float32)
        half["log_scales"] = new_log_scales.astype(np.float32)
        pieces.append(half)
    grown = {name: np.ascontiguousarray(np.concatenate([p[name] for p in pieces])) for name in PARAM_NAMES}
    adam.append(grown["means"].shape[0] - n)

    keep = np.ones(grown["means"].shape[0], bool)
    keep[split_idx] = False  # the split originals
    opacity = 1.0 / (1.0 + np.exp(-grown["opacity_logits"].astype(np.float64)))
    prune = opacity < min_opacity
    if prune_world_size:
        prune |= np.exp(grown["log_scales"].astype(np.float64)).max(axis=1) > 0.1 * extent
    if max_screen_size is not None:
        radii = np.concatenate([stats.max_radii, stats.max_radii[clone_idx], stats.max_radii[split_idx],
                                stats.max_radii[split_idx]])
        prune |= radii > max_screen_size
    pruned = int((keep & prune).sum())
    keep &= ~prune
    out = _take(grown, keep)
    adam.keep(keep)
    return out, DensifyReport(int(clone_idx.size), int(split_idx.size), pruned, int(keep.sum()))


def reset_opacity(params: dict[str, np.ndarray], adam: Adam, ceiling: float = 0.01) -> None:
    """opacity ← min(opacity, ``ceiling``), with fresh moments for the opacities (reference ``reset_opacity``)."""
    limit = np.float32(inverse_sigmoid(ceiling))
    np.minimum(params["opacity_logits"], limit, out=params["opacity_logits"])
    adam.reset("opacity_logits")


def morton_order(means: np.ndarray, bits: int = 10) -> np.ndarray:
    """A permutation that sorts splats along a Z-order curve of their centres (stable), so splats near in space
    are near in memory: the tile lists then read splat data with far fewer cache misses."""
    lo = means.min(axis=0)
    span = np.maximum(means.max(axis=0) - lo, 1e-12)
    q = np.clip(((means - lo) / span * ((1 << bits) - 1)).astype(np.int64), 0, (1 << bits) - 1).astype(np.uint64)
    code = np.zeros(means.shape[0], np.uint64)
    for bit in range(bits):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(code, kind="stable")
