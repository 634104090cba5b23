"""Each splat's observations: which cameras see it, with the row weights of SH compaction (thesis Eq. 7.12–7.13).

One contribution pass per camera (:func:`splatpress.render.contribution.camera_contribution`, Eq. 5.2) gives the
(camera, splat) pairs with a non-zero contribution and their weights, which the solver of
:mod:`splatpress.stages.sh_fit` uses as its rows (Eq. 7.8: one row per camera that sees the splat).

Weights. The thesis multiplies the rows of Y and C by I_k(s_i) (Eq. 7.12–7.13) and argues that a splat drawn 10×
more in one camera should be "punished 10 times as harshly" there. We follow the argument: the squared-error term of
row i is weighted by w_i ∝ I_k(s_i) (rows of Y and C scaled by √w_i). That is also what a colour change costs in
the image: changing splat k's colour by δ in camera i changes its pixels by T·α·δ, a squared error
Σ_x (T·α)²·δ² ≤ I_k(s_i)·δ², linear in the contribution (equal for an opaque splat). Squaring the contribution
(the literal substitution) would weight a splat twice as large in the image 4× as much; measured on the trained
fixtures, it reaches nearly the same sparsity at the same PSNR cost (``benchmarks/sh_compaction.py
--weight-power 2``), so the choice rests on the argument.

The scale of the weights fixes what λ means. Contributions in pixel units (Σ_x T·α) grow with the image size and
summed over cameras with the camera count, so the same λ would regularise a scene differently at ``-r 1`` and
``-r 2``, or with 50 or 200 photos. We normalise to a quantity that does not depend on either:

    w_i = P_ref · (Σ_x T·α in camera i) / (W_i·H_i) / N_cameras,

the fraction of image i the splat draws, averaged over all N cameras (those that do not see it add zero), in units
of a reference image of P_ref = :data:`REFERENCE_PIXELS` pixels. Σ_i w_i·δ_i² is then P_ref times the splat's
share of the mean (over cameras) per-pixel squared error that a colour error δ would cause — the quantity PSNR
averages — and λ = 1 trades one unit of squared AC coefficient against 1/P_ref of mean per-pixel squared error,
at any resolution and camera count. P_ref was calibrated on the trained fixtures (``benchmarks/sh_compaction.py
--sweep``) so that the defaults λ = 1.0, α = 0.9 cost little test-view PSNR while most of the AC coefficients
quantize to zero (docs/compaction.md).

Memory: the observations are kept sparse (one int32 splat index and one float32 weight per (camera, splat) pair
that contributes), never a dense per-camera basis array. A scene of millions of splats seen by hundreds of cameras
still has billions of pairs, so :func:`observe_blocks` cuts the splats into consecutive blocks whose pairs fit
:data:`OBSERVATION_BUDGET_BYTES` and observes one block at a time, at one more contribution pass per camera for
each further block. The solver treats every splat alone, so the fit is the same bytes however the splats are cut.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from splatpress.cameras import Camera, View
from splatpress.render.contribution import camera_contribution
from splatpress.scene import GaussianScene
from splatpress.stages.view_map import ViewMap

F32 = np.float32

#: The most bytes one block's observations may take while they are collected (:func:`observe_blocks`): a pair's
#: int32 index and float32 weight, twice (the per-camera arrays, then the joined ones).
OBSERVATION_BUDGET_BYTES = 2 * 2**30
PAIR_BYTES = 2 * (4 + 4)

#: P_ref of the weight normalisation (module docstring): the image size, in pixels, in whose units a splat's mean
#: per-camera image fraction is expressed — a 4096×3072 (12.6-megapixel) photo. Calibrated with
#: ``benchmarks/sh_compaction.py --sweep`` on the trained fixtures (the figures: docs/results.md).
REFERENCE_PIXELS = 4096 * 3072


@dataclass
class Observations:
    """The (camera, splat) pairs with a non-zero contribution and their row weights (normalised, see the module).

    Stored by camera: camera c sees splats ``index[ptr[c]:ptr[c + 1]]`` (ascending) with weights
    ``weight[ptr[c]:ptr[c + 1]]``; ``centres[c]`` is its centre."""

    centres: np.ndarray  # (C, 3) float64
    ptr: np.ndarray  # (C + 1,) int64
    index: np.ndarray  # (nnz,) int32
    weight: np.ndarray  # (nnz,) float32
    num_splats: int

    @property
    def num_cameras(self) -> int:
        return int(self.centres.shape[0])

    @property
    def num_pairs(self) -> int:
        return int(self.index.shape[0])

    def total_weight(self) -> np.ndarray:
        """Σ_i w_i per splat, (N,) float64: zero for a splat no camera sees."""
        return np.bincount(self.index, weights=self.weight.astype(np.float64), minlength=self.num_splats)


def contribution_weights(contribution: np.ndarray, pixels: int, num_cameras: int,
                         reference_pixels: float = REFERENCE_PIXELS) -> np.ndarray:
    """The row weights of one camera: P_ref · contribution / pixels / N_cameras (module docstring), float64."""
    return np.asarray(contribution, np.float64) * (reference_pixels / (float(pixels) * max(num_cameras, 1)))


class ObservationBuilder:
    """Collects one camera's contributions at a time (in any order) into :class:`Observations`."""

    def __init__(self, num_splats: int, cameras: Sequence[Camera], reference_pixels: float = REFERENCE_PIXELS):
        self.num_splats = int(num_splats)
        self.cameras = list(cameras)
        self.reference_pixels = float(reference_pixels)
        self._index: list[np.ndarray | None] = [None] * len(self.cameras)
        self._weight: list[np.ndarray | None] = [None] * len(self.cameras)

    def add(self, camera_index: int, contribution: np.ndarray) -> None:
        """Record camera ``camera_index``'s per-splat contributions Σ_x T·α in pixels, (N,)."""
        contribution = np.asarray(contribution)
        if contribution.shape != (self.num_splats,):
            raise ValueError(f"contribution has shape {contribution.shape}, expected ({self.num_splats},)")
        cam = self.cameras[camera_index]
        nz = np.flatnonzero(contribution > 0.0)
        self._index[camera_index] = nz.astype(np.int32)
        self._weight[camera_index] = contribution_weights(contribution[nz], cam.width * cam.height,
                                                          len(self.cameras), self.reference_pixels).astype(F32)

    def build(self) -> Observations:
        missing = [i for i, v in enumerate(self._index) if v is None]
        if missing:
            raise ValueError(f"no contributions recorded for camera(s) {missing[:5]}")
        counts = np.array([v.shape[0] for v in self._index], np.int64)  # type: ignore[union-attr]
        ptr = np.zeros(len(self.cameras) + 1, np.int64)
        np.cumsum(counts, out=ptr[1:])
        empty_i, empty_w = np.zeros(0, np.int32), np.zeros(0, F32)
        index = np.concatenate(self._index) if self._index else empty_i  # type: ignore[arg-type]
        weight = np.concatenate(self._weight) if self._weight else empty_w  # type: ignore[arg-type]
        self._index = [None] * len(self.cameras)
        self._weight = [None] * len(self.cameras)
        centres = (np.stack([c.center for c in self.cameras]).astype(np.float64) if self.cameras
                   else np.zeros((0, 3)))
        return Observations(centres, ptr, index, weight, self.num_splats)


def importance(scene: GaussianScene, cameras: Sequence[Camera], progress: bool = True,
               desc: str = "importance") -> np.ndarray:
    """Each splat's contribution Σ T·α over ``cameras`` (Eq. 5.2, in pixels), float64, summed camera by camera in
    the cameras' order: the importance that sets a splat's precision class (:mod:`splatpress.codec.precision`)."""
    total = np.zeros(scene.num_splats)
    for cam in tqdm(cameras, desc=desc, unit="view", disable=not progress, leave=False):
        total += camera_contribution(scene, cam)
    return total


def _importance_task(scene: GaussianScene, views: Sequence[View], first: int) -> np.ndarray:
    """A :mod:`~splatpress.stages.view_map` task: the group's cameras' contributions, summed in their order."""
    total = np.zeros(scene.num_splats)
    for cam, _ in views:
        total += camera_contribution(scene, cam)
    return total


def view_importance(scene: GaussianScene, view_map: ViewMap, progress: bool = True) -> np.ndarray:
    """:func:`importance` over the cameras of ``view_map``'s views, run where they are (on a cluster's workers,
    or here), the groups' sums added in the map's fixed tree: the same bytes wherever it runs."""
    with tqdm(total=len(view_map.views), desc="importance", unit="view", disable=not progress, leave=False) as bar:
        return view_map.map_reduce(_importance_task, view_map.hold(scene), seen=bar.update)


def observe(scene: GaussianScene, cameras: Sequence[Camera], progress: bool = True, desc: str = "contributions",
            reference_pixels: float = REFERENCE_PIXELS,
            on_camera: Callable[[int, np.ndarray], None] | None = None) -> Observations:
    """Run the contribution pass for every camera (one render each) and collect the observations: the one block
    of :func:`observe_blocks` with no budget."""
    ((_, observations),) = observe_blocks(scene, cameras, progress, desc, math.inf, reference_pixels, on_camera)
    return observations


#: Observations of consecutive blocks of the splats: each block's range and its observations (indices from the
#: block's start), as :func:`observe_blocks` yields them; the solver takes these or one :class:`Observations`.
ObservationBlocks = Iterable[tuple[range, Observations]]


def splat_blocks(num_splats: int, pairs: float, budget_bytes: float = OBSERVATION_BUDGET_BYTES) -> list[range]:
    """Consecutive blocks of the splats, each as long as keeps its share of ``pairs`` (the expected (camera,
    splat) pairs of all of them, spread evenly) within ``budget_bytes``, and never shorter than one splat."""
    if num_splats <= 0:
        return [range(0)]
    if pairs * PAIR_BYTES <= budget_bytes:
        return [range(num_splats)]
    size = max(1, math.floor(budget_bytes * num_splats / (pairs * PAIR_BYTES)))
    return [range(k, min(k + size, num_splats)) for k in range(0, num_splats, size)]


def observe_blocks(scene: GaussianScene, cameras: Sequence[Camera], progress: bool = True,
                   desc: str = "contributions", budget_bytes: float = OBSERVATION_BUDGET_BYTES,
                   reference_pixels: float = REFERENCE_PIXELS,
                   on_camera: Callable[[int, np.ndarray], None] | None = None
                   ) -> Iterator[tuple[range, Observations]]:
    """The observations of ``scene``'s splats, a block at a time (module docstring, "Memory"): each block's range
    and the observations of its splats (indices from the block's start). The first camera's pass sizes the
    blocks: its pairs times the cameras; one block costs one contribution pass per camera. ``on_camera(i, c)``
    sees each pass's whole contribution array."""
    first = camera_contribution(scene, cameras[0]) if cameras else None
    pairs = float(np.count_nonzero(first)) * len(cameras) if first is not None else 0.0
    blocks = splat_blocks(scene.num_splats, pairs, budget_bytes)
    for b, block in enumerate(blocks):
        builder = ObservationBuilder(len(block), cameras, reference_pixels)
        label = desc if len(blocks) == 1 else f"{desc} {b + 1}/{len(blocks)}"
        for i, cam in enumerate(tqdm(cameras, desc=label, unit="view", disable=not progress, leave=False)):
            if i == 0 and first is not None:
                contribution, first = first, None
            else:
                contribution = camera_contribution(scene, cam)
            builder.add(i, contribution[block.start:block.stop])
            if on_camera is not None:
                on_camera(i, contribution)
        yield block, builder.build()
