"""Positions as the leaves of an octree (thesis 8.1, Eq. 8.1; serialization 8.2).

Long (over 400 lines) because the builder, the two serializations and the checked decoder of one tree belong
together: a change to the node order must change all of them at once.

Every splat j gets a tolerance γ_j = PF·l_j^min (Eq. 8.1). The root is the axis-aligned cube (``origin``, ``side``)
around the centres; a node is split while some splat inside it lies at γ_j or farther from the node's centre (as
decoded, in float32), so each splat ends in a leaf whose centre is within γ_j of it. The tree is serialized depth
first, one byte per node: the node's child occupancy (bit i set: a child in octant i, i = x + 2y + 4z), or 0 for a
leaf; or the same bytes level by level (:func:`to_level_order`), which zstd usually codes smaller on trained scenes.
The depth-first leaf order is the splat order of every other stream either way.

Coincident and near-coincident splats, by rule:

- a leaf may hold several splats: it stops splitting as soon as *all* its splats are within their γ_j, and the
  number of splats of each leaf is sent in a stream of its own (count − 1, almost always 0);
- γ_j is never below :func:`gamma_floor`, 2⁻²²·(the largest coordinate magnitude of the root cube), about four
  float32 ulps, so a split always ends by depth 24 (exactly coincident splats, splats a float32 ulp apart, a
  splat at a camera centre with l_j^min = 0); :data:`MAX_DEPTH` = 32 is the format's hard limit, which the decoder
  enforces.

Without cameras, l_j^min is replaced by max(R, |μ_j − m|): m is the per-axis median of the centres and R the 90th
percentile of their distances to m, the scale at which a viewer sees the scene's bulk; splats outside the bulk
(floaters, background) get a tolerance growing with their distance from it, as a camera inside the bulk would see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

MAX_DEPTH = 32
"""Deepest level of the octree the format allows (cell indices are below 2^32 per axis)."""

_FLOOR = 2.0**-22

# Decoder status codes.
OK = 0
ERR_TRUNCATED = 1
ERR_TOO_DEEP = 2
ERR_TOO_MANY_LEAVES = 3
ERR_TRAILING = 4
ERR_TOO_FEW_LEAVES = 5

DECODE_ERRORS = {
    ERR_TRUNCATED: "the octree ends in the middle of a node",
    ERR_TOO_DEEP: f"the octree is deeper than {MAX_DEPTH} levels",
    ERR_TOO_MANY_LEAVES: "the octree has more leaves than the header says",
    ERR_TRAILING: "bytes follow the last octree node",
    ERR_TOO_FEW_LEAVES: "the octree has fewer leaves than the header says",
}


@dataclass
class Octree:
    """An encoded octree: ``order`` (the splats in depth-first leaf order), the occupancy bytes, and the number
    of splats of each leaf."""

    order: np.ndarray
    occupancy: np.ndarray
    leaf_counts: np.ndarray
    origin: np.ndarray
    side: float

    @property
    def num_leaves(self) -> int:
        return int(self.leaf_counts.shape[0])


def nearest_camera_distance(means: np.ndarray, camera_centres: np.ndarray, chunk: int = 1 << 16) -> np.ndarray:
    """l_j^min of Eq. 8.1: the distance of every centre to its nearest camera centre, float64."""
    centres = np.asarray(camera_centres, dtype=np.float64).reshape(-1, 3)
    means = np.asarray(means, dtype=np.float64)
    out = np.empty(means.shape[0])
    for start in range(0, means.shape[0], chunk):
        block = means[start:start + chunk]
        d2 = ((block[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)
        out[start:start + chunk] = np.sqrt(d2.min(axis=1))
    return out


def extent_distance(means: np.ndarray, percentile: float) -> tuple[np.ndarray, float]:
    """The camera-free stand-in for l_j^min: max(R, |μ_j − m|) (see the module docstring); also returns R."""
    means = np.asarray(means, dtype=np.float64)
    if means.shape[0] == 0:
        return np.empty(0), 0.0
    m = np.median(means, axis=0)
    dist = np.linalg.norm(means - m, axis=1)
    radius = float(np.percentile(dist, percentile))
    return np.maximum(dist, radius), radius


def root_cube(means: np.ndarray) -> tuple[np.ndarray, float]:
    """The octree's root: the cube with corner at the per-axis minimum of the centres and the largest extent as
    side (a tiny positive side when all centres coincide)."""
    if means.shape[0] == 0:
        return np.zeros(3), 1.0
    lo = means.min(axis=0).astype(np.float64)
    hi = means.max(axis=0).astype(np.float64)
    side = float((hi - lo).max())
    magnitude = float(max(np.abs(lo).max(), np.abs(hi).max()))
    side = max(side, _FLOOR * magnitude, 1e-30)
    return lo, side


def gamma_floor(origin: np.ndarray, side: float) -> float:
    """The least tolerance the octree is asked for: 2⁻²² times the largest coordinate magnitude of the root cube
    (and of its side), about four float32 ulps of the coordinates, so splitting always ends by depth 24."""
    magnitude = max(float(np.abs(origin).max()), float(np.abs(np.asarray(origin) + side).max()), side)
    return _FLOOR * magnitude


def leaf_centres(cells: np.ndarray, depths: np.ndarray, origin: np.ndarray, side: float) -> np.ndarray:
    """Decoded positions of leaves: origin + (cell + ½)·side·2^−depth, in float64, rounded once to float32.

    The encoder's split test uses the same arithmetic, so decoded positions are exactly what the encoder checked.
    """
    half = side * np.ldexp(1.0, -(depths.astype(np.int64) + 1))
    centre = origin[None, :] + (2.0 * cells.astype(np.float64) + 1.0) * half[:, None]
    return centre.astype(np.float32)


def _spread16(v: np.ndarray) -> np.ndarray:
    """Spread the low 16 bits of ``v`` to every third bit (bit i → bit 3i)."""
    v = v & np.uint64(0xFFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x0C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x249249249249)
    return v


def morton_order(cells: np.ndarray) -> np.ndarray:
    """Stable order of 32-bit cells (N, 3) along the depth-first octree walk (octant index x + 2y + 4z)."""
    c = cells.astype(np.uint64)
    hi = np.zeros(c.shape[0], dtype=np.uint64)
    lo = np.zeros(c.shape[0], dtype=np.uint64)
    for axis in range(3):
        hi |= _spread16(c[:, axis] >> np.uint64(16)) << np.uint64(axis)
        lo |= _spread16(c[:, axis]) << np.uint64(axis)
    return np.lexsort((np.arange(c.shape[0]), lo, hi))


@numba.njit(cache=True, nogil=True)
def _build_kernel(cells: np.ndarray, means: np.ndarray, gamma2: np.ndarray, origin: np.ndarray, side: float,
                  max_depth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Depth-first split of the sorted splats (Eq. 8.1); returns occupancy bytes, leaf counts, depths, cells."""
    n = cells.shape[0]
    occ = np.empty(max(64, 4 * n), dtype=np.uint8)
    counts = np.empty(max(1, n), dtype=np.int64)
    depths = np.empty(max(1, n), dtype=np.int64)
    leaf_cells = np.empty((max(1, n), 3), dtype=np.int64)
    n_occ = 0
    n_leaf = 0
    if n == 0:
        return occ[:0], counts[:0], depths[:0], leaf_cells[:0]
    cap = 8 * (max_depth + 1) + 8
    st_depth = np.empty(cap, dtype=np.int64)
    st_start = np.empty(cap, dtype=np.int64)
    st_end = np.empty(cap, dtype=np.int64)
    top = 0
    st_depth[0] = 0
    st_start[0] = 0
    st_end[0] = n
    top = 1
    cell = np.empty(3, dtype=np.int64)
    run_start = np.empty(8, dtype=np.int64)
    run_end = np.empty(8, dtype=np.int64)
    while top > 0:
        top -= 1
        d = st_depth[top]
        a = st_start[top]
        b = st_end[top]
        shift = 32 - d
        for axis in range(3):
            cell[axis] = cells[a, axis] >> shift
        half = side * 2.0 ** (-(d + 1))
        leaf = True
        if d < max_depth:
            for j in range(a, b):
                dist2 = 0.0
                for axis in range(3):
                    c = np.float32(origin[axis] + (2.0 * cell[axis] + 1.0) * half)
                    diff = np.float64(c) - np.float64(means[j, axis])
                    dist2 += diff * diff
                if not dist2 < gamma2[j]:
                    leaf = False
                    break
        if n_occ >= occ.shape[0]:
            grown = np.empty(2 * occ.shape[0], dtype=np.uint8)
            grown[:n_occ] = occ[:n_occ]
            occ = grown
        if leaf:
            occ[n_occ] = 0
            n_occ += 1
            counts[n_leaf] = b - a
            depths[n_leaf] = d
            for axis in range(3):
                leaf_cells[n_leaf, axis] = cell[axis]
            n_leaf += 1
            continue
        # children: contiguous runs of the octant digit at depth d + 1
        bit = 31 - d
        mask = 0
        j = a
        while j < b:
            digit = ((cells[j, 0] >> bit) & 1) | (((cells[j, 1] >> bit) & 1) << 1) | (((cells[j, 2] >> bit) & 1) << 2)
            k = j + 1
            while k < b:
                dk = ((cells[k, 0] >> bit) & 1) | (((cells[k, 1] >> bit) & 1) << 1) | (((cells[k, 2] >> bit) & 1) << 2)
                if dk != digit:
                    break
                k += 1
            mask |= 1 << digit
            run_start[digit] = j
            run_end[digit] = k
            j = k
        occ[n_occ] = mask
        n_occ += 1
        for digit in range(7, -1, -1):  # pushed in reverse so that octant 0 is visited first
            if mask & (1 << digit):
                st_depth[top] = d + 1
                st_start[top] = run_start[digit]
                st_end[top] = run_end[digit]
                top += 1
    return occ[:n_occ], counts[:n_leaf], depths[:n_leaf], leaf_cells[:n_leaf]


def build_octree(means: np.ndarray, gamma: np.ndarray) -> Octree:
    """Encode positions (N, 3) float32 with tolerances γ (N,) as an octree (Eq. 8.1).

    The effective tolerance is max(γ_j, :func:`gamma_floor`). Returns the splat order, the occupancy bytes and the
    per-leaf splat counts; every splat's decoded position (:func:`decode_positions`) is within its tolerance.
    """
    means = np.ascontiguousarray(means, dtype=np.float32)
    origin, side = root_cube(means)
    floor = gamma_floor(origin, side)
    g = np.maximum(np.asarray(gamma, dtype=np.float64), floor)
    t = (means.astype(np.float64) - origin[None, :]) / side
    cells = np.clip(np.floor(t * 2.0**32), 0, 2.0**32 - 1).astype(np.int64)
    order = morton_order(cells)
    occ, counts, _, _ = _build_kernel(cells[order], means[order], (g * g)[order], origin, side, MAX_DEPTH)
    return Octree(order, occ.copy(), counts.copy(), origin, side)


def effective_gamma(means: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """The tolerance :func:`build_octree` guarantees: max(γ_j, floor)."""
    origin, side = root_cube(np.ascontiguousarray(means, dtype=np.float32))
    return np.maximum(np.asarray(gamma, dtype=np.float64), gamma_floor(origin, side))


@numba.njit(cache=True, nogil=True)
def _decode_kernel(occ: np.ndarray, num_leaves: int, max_depth: int) -> tuple[int, np.ndarray, np.ndarray]:
    """Walk the depth-first occupancy bytes; every step consumes one byte, so the walk ends within len(occ) steps.

    Returns (status, depths, cells) with one row per leaf.
    """
    depths = np.zeros(num_leaves, dtype=np.int64)
    cells = np.zeros((num_leaves, 3), dtype=np.int64)
    n = occ.shape[0]
    if n == 0:
        return (OK if num_leaves == 0 else ERR_TOO_FEW_LEAVES), depths, cells
    mask = np.zeros(max_depth + 1, dtype=np.int64)
    px = np.zeros(max_depth + 1, dtype=np.int64)
    py = np.zeros(max_depth + 1, dtype=np.int64)
    pz = np.zeros(max_depth + 1, dtype=np.int64)
    pos = 0
    leaf = 0
    depth = 0
    x = 0
    y = 0
    z = 0
    while True:
        if pos >= n:
            return ERR_TRUNCATED, depths, cells
        b = np.int64(occ[pos])
        pos += 1
        if b != 0:
            if depth >= max_depth:
                return ERR_TOO_DEEP, depths, cells
            px[depth] = x
            py[depth] = y
            pz[depth] = z
            k = 0
            while not (b >> k) & 1:
                k += 1
            mask[depth] = b & (b - 1)
            x = 2 * x + (k & 1)
            y = 2 * y + ((k >> 1) & 1)
            z = 2 * z + ((k >> 2) & 1)
            depth += 1
            continue
        if leaf >= num_leaves:
            return ERR_TOO_MANY_LEAVES, depths, cells
        depths[leaf] = depth
        cells[leaf, 0] = x
        cells[leaf, 1] = y
        cells[leaf, 2] = z
        leaf += 1
        # climb to the next unvisited sibling
        while depth > 0 and mask[depth - 1] == 0:
            depth -= 1
        if depth == 0:
            break
        m = mask[depth - 1]
        k = 0
        while not (m >> k) & 1:
            k += 1
        mask[depth - 1] = m & (m - 1)
        x = 2 * px[depth - 1] + (k & 1)
        y = 2 * py[depth - 1] + ((k >> 1) & 1)
        z = 2 * pz[depth - 1] + ((k >> 2) & 1)
    if pos != n:
        return ERR_TRAILING, depths, cells
    if leaf != num_leaves:
        return ERR_TOO_FEW_LEAVES, depths, cells
    return OK, depths, cells


@numba.njit(cache=True, nogil=True)
def _popcount(b: np.int64) -> np.int64:
    c = 0
    while b:
        b &= b - 1
        c += 1
    return c


@numba.njit(cache=True, nogil=True)
def _node_depths(occ: np.ndarray) -> np.ndarray:
    """The depth of every node of a valid depth-first occupancy stream (the encoder's own)."""
    depths = np.empty(occ.shape[0], dtype=np.int64)
    remaining = np.zeros(MAX_DEPTH + 2, dtype=np.int64)  # children still to visit below the node at each depth
    depth = 0
    for pos in range(occ.shape[0]):
        depths[pos] = depth
        if occ[pos] != 0:
            remaining[depth] = _popcount(np.int64(occ[pos]))
            depth += 1
            continue
        while depth > 0:  # a subtree ended: the next node is the nearest unvisited sibling
            remaining[depth - 1] -= 1
            if remaining[depth - 1] > 0:
                break
            depth -= 1
    return depths


def to_level_order(occupancy: np.ndarray) -> np.ndarray:
    """The same nodes level by level (root, its children, their children, …; left to right within a level) — a
    stable sort of the depth-first stream by depth, since depth-first order keeps each level's left-to-right order.
    Nodes of one level share their statistics (full near the root, single children deep down), which zstd codes
    better than the interleaved depth-first bytes."""
    occ = np.ascontiguousarray(occupancy, dtype=np.uint8)
    return occ[np.argsort(_node_depths(occ), kind="stable")]


@numba.njit(cache=True, nogil=True)
def _from_level_order_kernel(lev: np.ndarray, max_depth: int) -> tuple[int, np.ndarray]:
    n = lev.shape[0]
    out = np.zeros(n, dtype=np.uint8)
    if n == 0:
        return OK, out
    starts = np.zeros(max_depth + 2, dtype=np.int64)  # first node of each level
    pos = 0
    count = 1
    levels = 0
    while count > 0:
        if levels > max_depth:
            return ERR_TOO_DEEP, out
        if pos + count > n:
            return ERR_TRUNCATED, out
        starts[levels] = pos
        below = 0
        for p in range(pos, pos + count):
            below += _popcount(np.int64(lev[p]))
        pos += count
        levels += 1
        count = below
    if pos != n:
        return ERR_TRAILING, out
    starts[levels] = n
    before = np.zeros(n + 1, dtype=np.int64)  # children of the nodes before p in the stream
    for p in range(n):
        before[p + 1] = before[p] + _popcount(np.int64(lev[p]))
    # depth-first walk: per level on the stack, the next child to emit and how many are left
    nxt = np.zeros(max_depth + 2, dtype=np.int64)
    left = np.zeros(max_depth + 2, dtype=np.int64)
    out[0] = lev[0]
    k = 1
    top = -1
    if lev[0] != 0:
        top = 0
        nxt[0] = starts[1]
        left[0] = _popcount(np.int64(lev[0]))
    while top >= 0:
        if left[top] == 0:
            top -= 1
            continue
        node = nxt[top]
        nxt[top] += 1
        left[top] -= 1
        out[k] = lev[node]
        k += 1
        if lev[node] != 0:  # node is on level top + 1; its children open the stack's next level
            nxt[top + 1] = starts[top + 2] + before[node] - before[starts[top + 1]]
            left[top + 1] = _popcount(np.int64(lev[node]))
            top += 1
    return OK, out


def from_level_order(occupancy: np.ndarray) -> tuple[int, np.ndarray]:
    """Inverse of :func:`to_level_order` for any byte string: (status, depth-first stream). The levels' sizes
    follow from the bytes (a level holds as many nodes as the one above has set bits), so a stream that ends inside
    a level, goes on past the last level or is deeper than :data:`MAX_DEPTH` is refused with its error code; the
    walk emits every node once, in O(len) time and memory."""
    return _from_level_order_kernel(np.ascontiguousarray(occupancy, dtype=np.uint8), MAX_DEPTH)


def decode_leaves(occupancy: np.ndarray, num_leaves: int) -> tuple[int, np.ndarray, np.ndarray]:
    """(status, depths, cells) of the leaves of a serialized octree; status is :data:`OK` or an error code of
    :data:`DECODE_ERRORS`. Allocates O(num_leaves), which the caller bounds by the real stream sizes."""
    return _decode_kernel(np.ascontiguousarray(occupancy, dtype=np.uint8), int(num_leaves), MAX_DEPTH)


def decode_positions(occupancy: np.ndarray, leaf_counts: np.ndarray, origin: np.ndarray, side: float) -> np.ndarray:
    """Positions (N, 3) float32 in octree order, for a tree known to be valid (the encoder's own)."""
    status, depths, cells = decode_leaves(occupancy, leaf_counts.shape[0])
    if status != OK:
        raise ValueError(DECODE_ERRORS[status])
    return np.repeat(leaf_centres(cells, depths, origin, side), leaf_counts, axis=0)
