"""The 24 ways of writing one Gaussian: its axes permuted and turned by a rotation of the cube.

A splat's covariance is Σ = R·diag(s²)·Rᵀ (thesis Eq. 3.2), R the rotation of its unit quaternion q and s its three
scales. For any rotation G that maps the coordinate axes onto themselves (a signed permutation matrix of
determinant 1: the 24 rotations of the cube, the octahedral group),

    (R·G)·diag(s'²)·(R·G)ᵀ = R·diag(s²)·Rᵀ   with  s'_j = s_i,  i the row of column j's non-zero in G,

since G·diag(s'²)·Gᵀ = diag(s²). So the quaternion q ⊗ g (g the quaternion of G) with the scales permuted the same
way is the same Gaussian; its colour is unchanged, as the lighting coefficients are in world directions. A trained
scene's rotations spread over all of SO(3) (or stay near the identity they start from); each splat has one of the
24 writings in the fundamental zone of the group, the one nearest the identity (largest |w|), where the
quaternion's x, y, z, the integers the codec stores (Eq. 8.2 after w is dropped), are smallest. The zone is a
24th of the rotations, so for rotations spread evenly the stored x, y, z need about log2(24) ≈ 4.6 bits fewer per
splat at the same step; the quantization error of a splat's Gaussian is the same whichever writing is stored.

Smaller values are not always fewer bits: the context coder codes each value given the previous splat's in the
octree order, and where neighbours are written alike (a surface of aligned discs, each with its smallest scale
on the same axis) the rewrite can give two alike splats different writings, and so break the likeness the models
feed on. So by default (``CodecParams.fundamental_zone = "auto"``) the encoder measures, on the input, which
writing codes its rotation and scale streams smaller; where the rewrite wins, the encoder rewrites the scene once,
before anything is quantized (:meth:`SplatpressTarget.prepare`): the quantizer itself stays a fixed map, so that
quantizing a quantized scene again gives the same integers. The decoder is unchanged: a file written this way is
an ordinary file of its version.
"""

from __future__ import annotations

import numpy as np

from splatpress.codec.quantize import canonical_quaternions
from splatpress.scene import GaussianScene, rotation_matrices


def _cube_quaternions() -> np.ndarray:
    """The 24 rotations of the cube as unit quaternions (w, x, y, z), w ≥ 0, the identity first: the three
    half-turns about the axes, the six quarter-turns about them, the six half-turns about the edge diagonals and
    the eight third-turns about the body diagonals."""
    h = np.sqrt(0.5)
    out = [(1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)]
    for axis in (1, 2, 3):
        for sign in (1.0, -1.0):
            q = [h, 0.0, 0.0, 0.0]
            q[axis] = sign * h
            out.append(tuple(q))
    for a, b in ((1, 2), (1, 3), (2, 3)):
        for sign in (1.0, -1.0):
            q = [0.0, 0.0, 0.0, 0.0]
            q[a], q[b] = h, sign * h
            out.append(tuple(q))
    for sx in (0.5, -0.5):
        for sy in (0.5, -0.5):
            for sz in (0.5, -0.5):
                out.append((0.5, sx, sy, sz))
    return np.array(out, np.float64)


CUBE = _cube_quaternions()


def quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊗ b for (…, 4) arrays (w, x, y, z): the rotation R(a)·R(b)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


#: For each rotation of :data:`CUBE`, the scale each new axis takes: s'_j = s[AXES[g, j]].
AXES = np.argmax(np.abs(rotation_matrices(CUBE)), axis=1)

#: Splats rewritten at a time (the 24 candidates of a block are held in float64).
BLOCK = 1 << 15


def nearest_identity(quats: np.ndarray, log_scales: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each splat's writing with the largest |w| of the 24 (module docstring), as float32 quaternions with w ≥ 0
    and log-scales permuted to match (exact: the scales are only moved). Ties go to the earlier rotation of
    :data:`CUBE`, the identity first, so a splat already in the zone keeps its writing."""
    q = canonical_quaternions(quats)
    out_q = np.empty(q.shape, np.float32)
    out_s = np.empty(np.shape(log_scales), np.float32)
    for start in range(0, q.shape[0], BLOCK):
        b = slice(start, start + BLOCK)
        candidates = quaternion_product(q[b, None, :], CUBE[None, :, :])
        best = np.argmax(np.abs(candidates[..., 0]), axis=1)
        chosen = candidates[np.arange(best.size), best]
        out_q[b] = np.where(chosen[:, :1] < 0, -chosen, chosen)
        out_s[b] = np.take_along_axis(np.asarray(log_scales[b], np.float32), AXES[best], axis=1)
    return out_q, out_s


def rewritten(scene: GaussianScene, quats: np.ndarray, log_scales: np.ndarray) -> GaussianScene:
    """A copy of ``scene`` with its Gaussians in another writing: these quaternions and log-scales."""
    out = scene.copy()
    out.quats, out.log_scales = quats, log_scales
    return out


def in_fundamental_zone(scene: GaussianScene) -> GaussianScene:
    """A copy of ``scene`` with every splat written nearest the identity (:func:`nearest_identity`)."""
    return rewritten(scene, *nearest_identity(scene.quats, scene.log_scales))
