"""Importance-aware precision: a few precision classes per splat, set by how much each splat shows.

Eq. 8.2 gives every splat the same step 1/PF. A splat that covers a handful of pixels faintly costs as many bits as
one that fills the screen, although the error its rounding adds to the images is far smaller. Class ``s`` of a
splat quantizes its attribute with the step 2^s/PF:

    q = ⌊½ + x·PF·2^−s⌋,   x̂ = (q·2^s)/PF,

so the decoder recovers the integer of Eq. 8.2's grid as q·2^s and de-quantizes it as before.

The classes follow the high-rate rule for a weighted squared error (Gersho and Gray, "Vector Quantization and
Signal Compression", bit allocation): a uniform quantizer of step Δ adds an error of Δ²/12 per value, which
reaches the images weighted by how much of them the splat makes, w_j; spending bits where −dD/dR is equal for
every splat gives Δ_j ∝ w_j^−½, i.e. one class (a doubled step) per factor of 4 in importance. The importance is
the splat's contribution Σ T·α over the reference cameras (thesis Eq. 5.2), the measure culling already ranks
splats by. The splats whose importance reaches a fraction f of the mean splat's keep the full precision (class 0);
below them

    s_j = min(K − 1, ⌈½·log2(w_ref / w_j)⌉),   w_ref = f·(1/N)·Σ_i w_i,

and a splat no camera sees takes the coarsest class. The rule sets the steps relative to each other; where class 0
begins is the codec's free parameter here (:class:`~splatpress.codec.params.CodecParams`), chosen on the fixtures'
test views with ``benchmarks/bit_allocation.py`` and ``benchmarks/precision.py``. It is anchored to the mean, not
to a share of the splats: Σ_i w_i is about the pixels the views cover, whatever the splat count, so the anchor is
about an absolute share of the images.
A share of the splats would move with the count: an unculled scene holds many splats that hardly show, its median
splat shows far less than a culled scene's, and a quantile rule kept many of those at full precision.

The file stores the class of each splat (a byte each, one zstd frame) and lays out each coarsened attribute's
stream class by class (every class-0 splat in octree order, then class 1, …): the integers of one class share a
scale, so zstd sees each class's distribution apart instead of a mixture of rescaled copies.
"""

from __future__ import annotations

import numba
import numpy as np

#: At most this many classes: a class shifts its integers by at most 3 bits.
MAX_CLASSES = 4


def precision_classes(importance: np.ndarray, full_fraction: float, classes: int) -> np.ndarray:
    """Each splat's class (uint8, 0 … ``classes`` − 1) from its importance w_j ≥ 0 (module docstring).

    ``full_fraction``: f, a splat whose importance is at least f times the mean importance keeps class 0. One
    class, or no splats: every splat in class 0.
    """
    w = np.asarray(importance, dtype=np.float64)
    if not 1 <= classes <= MAX_CLASSES:
        raise ValueError(f"precision classes must lie in 1..{MAX_CLASSES}, got {classes}")
    if not (np.isfinite(full_fraction) and full_fraction > 0.0):
        raise ValueError(f"the full-precision fraction of the mean importance must be positive, got {full_fraction}")
    out = np.zeros(w.shape[0], np.uint8)
    if classes == 1 or w.size == 0:
        return out
    ref = full_fraction * float(np.mean(w))
    seen = w > 0.0
    if not ref > 0.0:
        out[~seen] = classes - 1
        return out
    with np.errstate(divide="ignore"):
        s = np.ceil(0.5 * np.log2(ref / np.where(seen, w, 1.0)))
    s = np.clip(s, 0, classes - 1)
    s[~seen] = classes - 1
    return s.astype(np.uint8)


def class_major(classes: np.ndarray) -> np.ndarray:
    """The permutation that lays rows out class by class, each class in its original order (a stable sort)."""
    return np.argsort(np.asarray(classes), kind="stable")


@numba.njit(cache=True, nogil=True)
def _restore_kernel(stored, perm, classes, out) -> bool:
    for r in range(stored.shape[0]):
        j = perm[r]
        shift = classes[j]
        for c in range(stored.shape[1]):
            v = np.int64(stored[r, c]) << shift
            if v < -2147483648 or v > 2147483647:
                return False
            out[j, c] = v
    return True


def restore_rows(stored: np.ndarray, perm: np.ndarray, classes: np.ndarray) -> np.ndarray | None:
    """The decoder's inverse of the class-by-class layout: row r of ``stored`` (N, C) belongs to splat
    ``perm[r]``, whose integer times 2^class is its value on Eq. 8.2's grid. Returns those values in splat order
    (int32, the format's range), or None when one leaves [−2^31, 2^31). One pass, whatever the classes."""
    values = np.ascontiguousarray(stored.reshape(stored.shape[0], -1))
    out = np.empty(values.shape, np.int32)
    ok = _restore_kernel(values, perm.astype(np.int64), classes.astype(np.int64), out)
    return out.reshape(stored.shape) if ok else None
