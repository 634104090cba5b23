"""Uniform quantization of the non-positional attributes (thesis 8.1, Eq. 8.2; serialization tricks of 8.2).

q(x) = ⌊½ + x·PF⌋ (Eq. 8.2) and x̂ = (q + b)/PF, with the boost b used for the opacity only (8.2.3). Per attribute:

- scale: the raw log-scales s (scale = exp(s));
- opacity: α = sigmoid(o), reconstructed as (q + b)/PF clipped to [0, 1], written back as a logit;
- rotation: the normalised quaternion made canonical (w ≥ 0, since q and −q are the same rotation), then x, y, z
  quantized and w dropped; the decoder restores w = √(1 − x² − y² − z²), so no sign is stored (8.2.2);
- DC and AC lighting coefficients in the header's colour space (RGB or YCoCg); the DC integers are sent as
  differences along the octree order (8.2.1), undone here by a cumulative sum.

:func:`dequantize` is the decoder's arithmetic; ``decode(encode(s))`` equals ``dequantize(quantize(s))`` bit for bit.

With precision classes (:mod:`.precision`), a splat of class s stores q = ⌊½ + x·PF·2^−s⌋ for the attributes the
parameters name, and the decoder multiplies it back by 2^s before the de-quantization above; ``shifts`` holds s per
splat (in the quantized order), None for every splat in class 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from splatpress.codec.params import CodecParams
from splatpress.scene import GaussianScene
from splatpress.sh import rgb_to_ycocg, ycocg_to_rgb

ATTRIBUTES = ("scale", "opacity", "rotation", "dc", "ac")

# Opacity reconstructions are kept this far inside (0, 1) so that the logit is finite (|o| ≤ 16.6).
_ALPHA_EPS = 2.0**-24


@dataclass
class QuantizedAttributes:
    """The integers of Eq. 8.2 in the octree order: ``scale`` (N, 3), ``opacity`` (N,), ``rotation`` (N, 3),
    ``dc`` (N, 3) (absolute values, not differences), ``ac`` (N, M−1, 3); all int64."""

    scale: np.ndarray
    opacity: np.ndarray
    rotation: np.ndarray
    dc: np.ndarray
    ac: np.ndarray


def quantize_values(x: np.ndarray, pf: float) -> np.ndarray:
    """q(x) = ⌊½ + x·PF⌋ (Eq. 8.2), computed in float64, as int64."""
    return np.floor(0.5 + np.asarray(x, dtype=np.float64) * pf).astype(np.int64)


def dequantize_values(q: np.ndarray, pf: float, boost: float = 0.0) -> np.ndarray:
    """x̂ = (q + b)/PF (8.1, and 8.2.3 for the boost b), float64."""
    return (q.astype(np.float64) + boost) / pf


def canonical_quaternions(quats: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) with w ≥ 0, float64 (zero-length inputs become the identity)."""
    q = np.asarray(quats, dtype=np.float64)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(norm > 0, q / np.where(norm > 0, norm, 1.0), np.array([1.0, 0.0, 0.0, 0.0]))
    return np.where(q[:, :1] < 0, -q, q)


def to_colour_space(sh: np.ndarray, colour_space: str) -> np.ndarray:
    sh = np.asarray(sh, dtype=np.float64)
    return rgb_to_ycocg(sh) if colour_space == "ycocg" else sh


def from_colour_space(sh: np.ndarray, colour_space: str) -> np.ndarray:
    return ycocg_to_rgb(sh) if colour_space == "ycocg" else sh


#: Splats quantized or de-quantized at a time: the float64 intermediates (the lighting coefficients in the colour
#: space, their products with PF) of a block, never of the whole scene; every step is per splat, so the integers
#: and floats are the same as in one go.
BLOCK = 1 << 16


def quantize_shifted(x: np.ndarray, pf: float, shift: np.ndarray) -> np.ndarray:
    """q = ⌊½ + x·PF·2^−s⌋ per row (``shift`` s per row of ``x``), float64 with an exact power-of-two scaling."""
    s = np.asarray(shift, np.int64).reshape((-1,) + (1,) * (np.ndim(x) - 1))
    return np.floor(0.5 + np.ldexp(np.asarray(x, dtype=np.float64) * pf, -s)).astype(np.int64)


def unshift(q: np.ndarray, shift: np.ndarray | None) -> np.ndarray:
    """The integer of Eq. 8.2's grid, q·2^s per row (int64)."""
    if shift is None:
        return q
    s = np.asarray(shift, np.int64).reshape((-1,) + (1,) * (q.ndim - 1))
    return np.left_shift(q.astype(np.int64), s)


def _at_class(name: str, x: np.ndarray, pf: float, params: CodecParams, shift: np.ndarray | None) -> np.ndarray:
    if shift is None or name not in params.precision_attributes:
        return quantize_values(x, pf)
    return quantize_shifted(x, pf, shift)


def geometry_integers(log_scales: np.ndarray, quats: np.ndarray, params: CodecParams,
                      shift: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The scale (N, 3) and rotation (N, 3) integers of Eq. 8.2 for these log-scales and quaternions (the
    quaternion made canonical, its w dropped), at each row's class in ``shift`` where the parameters name the
    attribute: what :func:`quantize` stores, and what the encoder's choice of rotation writing compares."""
    return (_at_class("scale", log_scales, params.scale_pf, params, shift),
            _at_class("rotation", canonical_quaternions(quats)[:, 1:], params.rotation_pf, params, shift))


def quantize(scene: GaussianScene, params: CodecParams, order: np.ndarray | None = None,
             shifts: np.ndarray | None = None) -> QuantizedAttributes:
    """Quantize every non-positional attribute of ``scene`` (taken in ``order``) with Eq. 8.2; the attributes of
    ``params.precision_attributes`` at each splat's class in ``shifts`` (aligned with ``order``), if given."""
    n = scene.num_splats
    rows = np.arange(n) if order is None else np.asarray(order)
    m = scene.sh.shape[1]
    q = QuantizedAttributes(scale=np.empty((n, 3), np.int64), opacity=np.empty(n, np.int64),
                            rotation=np.empty((n, 3), np.int64), dc=np.empty((n, 3), np.int64),
                            ac=np.empty((n, m - 1, 3), np.int64))
    for start in range(0, n, BLOCK):
        at = rows[start:start + BLOCK]
        out = slice(start, start + at.shape[0])
        alpha = 1.0 / (1.0 + np.exp(-scene.opacity_logits[at].astype(np.float64)))
        sh = to_colour_space(scene.sh[at], params.colour_space)
        s = None if shifts is None else np.asarray(shifts)[out]
        q.scale[out], q.rotation[out] = geometry_integers(scene.log_scales[at], scene.quats[at], params, s)
        q.opacity[out] = _at_class("opacity", alpha, params.opacity_pf, params, s)
        q.dc[out] = _at_class("dc", sh[:, 0], params.dc_pf, params, s)
        q.ac[out] = _at_class("ac", sh[:, 1:], params.ac_pf, params, s)
    return q


def dequantize(positions: np.ndarray, q: QuantizedAttributes, params: CodecParams,
               shifts: np.ndarray | None = None) -> GaussianScene:
    """The decoder's reconstruction of a scene from octree positions and the integers of Eq. 8.2 (stored at each
    splat's class in ``shifts`` for the attributes of ``params.precision_attributes``)."""
    named = params.precision_attributes if shifts is not None else ()
    floats = {a: attribute_floats(a, getattr(q, a), params, shifts if a in named else None) for a in ATTRIBUTES}
    sh = floats["ac"]
    sh[:, 0] = floats["dc"][:, 0]
    return GaussianScene(positions, floats["scale"], floats["rotation"], floats["opacity"], sh)


def attribute_floats(attr: str, q: np.ndarray, params: CodecParams, shifts: np.ndarray | None = None) -> np.ndarray:
    """One attribute of :func:`dequantize` from its integers (at each splat's class in ``shifts``, if given), in
    the scene's float32: the log-scales, the opacity logits, the quaternions (w, x, y, z), or for ``dc`` its
    (n, 1, 3) row and for ``ac`` the (n, M, 3) lighting coefficients with row 0 left for the DC's
    (:func:`lighting`). Each attribute depends on its own integers alone, so the decoder makes them on as many
    threads. Float64 arithmetic rounded once into float32, as GaussianScene would round it."""
    n = q.shape[0]
    shapes = {"scale": (n, 3), "opacity": (n,), "rotation": (n, 4), "dc": (n, 1, 3),
              "ac": (n, (q.shape[1] if q.ndim > 1 else 0) + 1, 3)}
    out = np.empty(shapes[attr], np.float32)
    for start in range(0, n, BLOCK):
        b = slice(start, min(start + BLOCK, n))
        # back on Eq. 8.2's grid a block at a time (the whole at once would copy the attribute twice over)
        qb = q[b] if shifts is None else unshift(q[b], shifts[b])
        if attr == "scale":
            out[b] = dequantize_values(qb, params.scale_pf)
        elif attr == "opacity":
            alpha = np.clip(dequantize_values(qb, params.opacity_pf, params.opacity_boost), _ALPHA_EPS,
                            1.0 - _ALPHA_EPS)
            out[b] = np.log(alpha) - np.log1p(-alpha)
        elif attr == "rotation":
            xyz = dequantize_values(qb, params.rotation_pf)
            n2 = (xyz * xyz).sum(axis=1, keepdims=True)
            over = n2 > 1.0
            xyz = np.where(over, xyz / np.sqrt(np.where(over, n2, 1.0)), xyz)
            out[b, 0] = np.sqrt(np.maximum(0.0, 1.0 - (xyz * xyz).sum(axis=1)))
            out[b, 1:] = xyz
        elif attr == "dc":  # one integer type and layout each, so the kernels compile once whatever the stream
            dc_lighting_into(out[b], np.ascontiguousarray(qb, np.int64), params.dc_pf, params.colour_space)
        else:  # on Eq. 8.2's grid every value lies in the int32 range (the format's)
            ac_lighting_into(out[b], np.ascontiguousarray(qb, np.int32), params.ac_pf, params.colour_space)
    return out


def lighting(dc: np.ndarray, ac: np.ndarray, dc_pf: float, ac_pf: float, colour_space: str) -> np.ndarray:
    """The (n, M, 3) float32 lighting coefficients, in RGB, from the DC (n, 3) and AC (n, M − 1, 3) integers:
    the DC as q / PF in float64 rounded to float32, the AC (most of the data) in float32, float32(q) / float32(PF),
    then YCoCg → RGB in float32 (:func:`splatpress.sh.ycocg_to_rgb`'s operations, in its order). One pass in
    a compiled loop: numpy's version of the same steps made four temporaries of the whole array."""
    out = np.empty((ac.shape[0], ac.shape[1] + 1, 3), np.float32)
    dc_lighting_into(out, dc, dc_pf, colour_space)
    ac_lighting_into(out, ac, ac_pf, colour_space)
    return out


def dc_lighting_into(out: np.ndarray, dc: np.ndarray, dc_pf: float, colour_space: str) -> None:
    """:func:`lighting`'s coefficient 0 (the DC) into ``out[:, 0]``: the DC and AC rows depend on their own
    integers alone, so the decoder fills them on two threads."""
    _dc_lighting(out, dc, float(dc_pf), colour_space == "ycocg")


def ac_lighting_into(out: np.ndarray, ac: np.ndarray, ac_pf: float, colour_space: str) -> None:
    """:func:`lighting`'s coefficients 1 … M − 1 (the AC) into ``out[:, 1:]``."""
    _ac_lighting(out, ac, np.float32(ac_pf), colour_space == "ycocg")


@numba.njit(cache=True, nogil=True, inline="always")
def _to_rgb(out: np.ndarray, j: int, i: int, a: np.float32, b: np.float32, c: np.float32, ycocg: bool) -> None:
    if ycocg:  # (y, co, cg) → (y − cg + co, y + cg, y − cg − co)
        tmp = a - c
        out[j, i, 0] = tmp + b
        out[j, i, 1] = a + c
        out[j, i, 2] = tmp - b
    else:
        out[j, i, 0] = a
        out[j, i, 1] = b
        out[j, i, 2] = c


@numba.njit(cache=True, nogil=True, error_model="numpy")  # x / 0 is ±inf or NaN, as in numpy: never an exception
def _dc_lighting(out: np.ndarray, dc: np.ndarray, dc_pf: float, ycocg: bool) -> None:
    for j in range(dc.shape[0]):
        _to_rgb(out, j, 0, np.float32(np.float64(dc[j, 0]) / dc_pf), np.float32(np.float64(dc[j, 1]) / dc_pf),
                np.float32(np.float64(dc[j, 2]) / dc_pf), ycocg)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ac_lighting(out: np.ndarray, ac: np.ndarray, ac_pf: np.float32, ycocg: bool) -> None:
    for j in range(ac.shape[0]):
        for i in range(ac.shape[1]):
            _to_rgb(out, j, i + 1, np.float32(ac[j, i, 0]) / ac_pf, np.float32(ac[j, i, 1]) / ac_pf,
                    np.float32(ac[j, i, 2]) / ac_pf, ycocg)


def dc_differences(dc: np.ndarray) -> np.ndarray:
    """Differential coding of the DC integers along the octree order (8.2.1): d_j = q_j − q_{j−1}, q_{−1} = 0."""
    out = dc.copy()
    out[1:] -= dc[:-1]
    return out


def dc_from_differences(diff: np.ndarray) -> np.ndarray:
    """Inverse of :func:`dc_differences`."""
    return np.cumsum(diff, axis=0, dtype=np.int64)


def round_trip(scene: GaussianScene, params: CodecParams, classes: tuple[str, ...],
               shifts: np.ndarray | None = None) -> GaussianScene:
    """A copy of ``scene`` with the attribute classes in ``classes`` (of ``ATTRIBUTES``) quantized and de-quantized
    as the codec will (Eq. 8.2, at each splat's precision class in ``shifts``, scene order), in place and in the
    scene's order; positions are never touched here (the octree quantizes them once, at serialization).
    Quantizing the result again at the same classes gives the same integers."""
    unknown = set(classes) - set(ATTRIBUTES)
    if unknown:
        raise ValueError(f"unknown attribute classes {sorted(unknown)}; expected some of {ATTRIBUTES}")
    d = dequantize(scene.means, quantize(scene, params, shifts=shifts), params, shifts)
    out = scene.copy()
    if "scale" in classes:
        out.log_scales = d.log_scales.astype(np.float32)
    if "opacity" in classes:
        out.opacity_logits = d.opacity_logits.astype(np.float32)
    if "rotation" in classes:
        out.quats = d.quats.astype(np.float32)
    if "dc" in classes:
        out.sh[:, 0] = d.sh[:, 0]
    if "ac" in classes:
        out.sh[:, 1:] = d.sh[:, 1:]
    return out
