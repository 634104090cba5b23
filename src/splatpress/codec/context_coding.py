"""Context-modelled coding of the integer streams: what each bit is coded given, over :mod:`.rangecoder`.

zstd sees a stream as bytes. These models see it as what it is, so each value is coded given what the decoder
already knows about its neighbours:

**Attribute values** (an (n, C) integer array in the stream's splat order). Value v of component c of splat j is
coded as its magnitude m = |v| (v itself for an unsigned stream), then its sign:

- a flag m ≠ 0, with a model of (c, context);
- for m ≠ 0, e − 1 in a binary tree of ⌈log2 e_max⌉ levels, high bit first, e the bit length of m and
  ``e_max`` = 8 × the stream's width, with models of (c, context, tree node);
- the bits of m below its leading one, highest first: the first two with models of (c, context, e, the bit
  above), the rest with models of (c, e, position) alone;
- for a signed stream, the sign, with a model of (c, the previous splat's sign, the earlier component's sign).

The context of a value is the pair (a, b): a the magnitude level of the same component of the previous splat in
the stream (:func:`_level`: octaves split in halves, 24 levels), b the bit length of component c − 1 of the same
splat (capped; its own level for c = 0). In a stream of more than 3 components (the AC coefficients, 3 colour
channels each) every group of 3 components starts with a flag "some of the 3 is non-zero", with a model of (the
group, whether the previous splat's group was non-zero, whether this splat's previous group was); the values of a
zero group are not coded. Neighbouring splats in the octree order are neighbours in space, whose scales,
rotations and colours are alike: the models learn p(v | the previous splat's v) per component, which zstd's byte
matching gets only for exact repeats.

The octree's occupancy bytes are coded by :mod:`.octree_coding`, over the same range coder.

Both coders are specified by this docstring and :mod:`.rangecoder` to the bit: ``docs/format.md`` spells them out
for other implementations.
"""

from __future__ import annotations

import numba
import numpy as np

from splatpress.codec.rangecoder import (
    decode_bit,
    decoder_start,
    encode_bit,
    encoder_finish,
    encoder_state,
    new_models,
)

A_LEVELS = 24
B_LEVELS = 8
CONTEXTS = A_LEVELS * B_LEVELS
#: Sign contexts: (previous splat's sign, earlier component's sign), each 0 (zero or none), 1 (+) or 2 (−).
SIGN_CONTEXTS = 9
#: Decoder status.
OK, ERR_RANGE, ERR_PAST_END = 0, 1, 2


#: Bit length of every 16-bit value (a table: numba has no count-leading-zeros).
_BITLEN16 = np.array([int(v).bit_length() for v in range(1 << 16)], np.int64)


@numba.njit(cache=True, nogil=True)
def _bitlen(m: int) -> int:
    """Bit length of 0 ≤ m < 2^32."""
    return _BITLEN16[m] if m < 65536 else 16 + _BITLEN16[m >> 16]


@numba.njit(cache=True, nogil=True)
def _level(m: int) -> int:
    """0 for 0, 1 for 1, then two levels per octave (the bit below the leading one), capped at A_LEVELS − 1."""
    if m < 2:
        return m
    bl = _bitlen(m)
    return min(2 * (bl - 1) + ((m >> (bl - 2)) & 1), A_LEVELS - 1)


@numba.njit(cache=True, nogil=True)
def _sign_class(v: int) -> int:
    return 0 if v == 0 else (1 if v > 0 else 2)


def _head_depth(emax: int) -> int:
    """Levels of the tree that codes e − 1 ∈ [0, e_max − 1]."""
    return max(1, (emax - 1).bit_length())


def group_size(components: int) -> int:
    """Components that share a zero flag: the 3 colour channels of an AC coefficient (a stream of more than 3
    components, a multiple of 3), else 1 (no group flags)."""
    return 3 if components > 3 and components % 3 == 0 else 1


def _model_count(components: int, emax: int) -> tuple[int, int, int, int, int]:
    """Offsets of the mantissa, low-bit, sign and group-flag models (the head models start at 0), and the total."""
    e = emax + 1
    mant = components * CONTEXTS * (1 << _head_depth(emax))
    low = mant + components * CONTEXTS * e * 3
    sign = low + components * e * emax
    group = sign + components * SIGN_CONTEXTS
    return mant, low, sign, group, group + 4 * components


@numba.njit(cache=True, nogil=True)
def _context(v: np.ndarray, j: int, c: int) -> int:
    a = _level(abs(np.int64(v[j - 1, c]))) if j > 0 else 0
    b = 0 if c == 0 else 1 + min(_bitlen(abs(np.int64(v[j, c - 1]))), B_LEVELS - 2)
    return a * B_LEVELS + b


@numba.njit(cache=True, nogil=True)
def _sign_context(v: np.ndarray, j: int, c: int) -> int:
    sa = _sign_class(v[j - 1, c]) if j > 0 else 0
    sb = _sign_class(v[j, c - 1]) if c > 0 else 0
    return sa * 3 + sb


@numba.njit(cache=True, nogil=True)
def _group_context(v: np.ndarray, j: int, c: int, group: int) -> int:
    """2·(the previous splat's group c is non-zero) + (this splat's previous group is non-zero)."""
    above = 0
    left = 0
    for k in range(group):
        if j > 0 and v[j - 1, c + k] != 0:
            above = 1
        if c > 0 and v[j, c - group + k] != 0:
            left = 1
    return 2 * above + left


@numba.njit(cache=True, nogil=True)
def _encode_values(v: np.ndarray, emax: int, depth: int, signed: bool, offsets: np.ndarray, models: np.ndarray,
                   out: np.ndarray, group: int) -> int:
    n, comps = v.shape
    mant0, low0, sign0, group0 = offsets[0], offsets[1], offsets[2], offsets[3]
    e1 = emax + 1
    st = encoder_state()
    for j in range(n):
        gz = False
        for c in range(comps):
            if group > 1 and c % group == 0:
                nz = 0
                for k in range(group):
                    nz |= v[j, c + k] != 0
                encode_bit(st, out, models, group0 + (c // group) * 4 + _group_context(v, j, c, group), nz)
                gz = nz == 0
            if group > 1 and gz:
                continue
            x = v[j, c]
            m = abs(x)
            ctx = c * CONTEXTS + _context(v, j, c)
            head = ctx << depth
            encode_bit(st, out, models, head, 1 if m != 0 else 0)
            if m == 0:
                continue
            e = _bitlen(m)
            node = 1
            for level in range(depth - 1, -1, -1):
                bit = ((e - 1) >> level) & 1
                encode_bit(st, out, models, head + node, bit)
                node = 2 * node + bit
            if e >= 2:
                mb = mant0 + (ctx * e1 + e) * 3
                top = (m >> (e - 2)) & 1
                encode_bit(st, out, models, mb, top)
                if e >= 3:
                    encode_bit(st, out, models, mb + 1 + top, (m >> (e - 3)) & 1)
                lb = low0 + (c * e1 + e) * emax
                for k in range(e - 4, -1, -1):
                    encode_bit(st, out, models, lb + k, (m >> k) & 1)
            if signed:
                encode_bit(st, out, models, sign0 + c * SIGN_CONTEXTS + _sign_context(v, j, c),
                           1 if x < 0 else 0)
    return encoder_finish(st, out)


@numba.njit(cache=True, nogil=True)
def _decode_values(frame: np.ndarray, v: np.ndarray, emax: int, depth: int, signed: bool, offsets: np.ndarray,
                   models: np.ndarray, group: int) -> tuple[int, np.ndarray]:
    """The models' contexts of :func:`_context`, :func:`_sign_context` and :func:`_group_context`, carried from
    the values as they decode instead of read back: the previous splat's level, sign and group flag per
    component, and this splat's previous component's bit length and sign."""
    n, comps = v.shape
    mant0, low0, sign0, group0 = offsets[0], offsets[1], offsets[2], offsets[3]
    e1 = emax + 1
    code, rng, pos = decoder_start(frame)
    top_value = np.int64(1) << emax  # zigzag(v) must stay below 2^(8·width)
    above_level = np.zeros(comps, np.int64)  # level of component c of the previous splat
    above_sign = np.zeros(comps, np.int64)  # its sign class
    above_group = np.zeros(max(comps // group, 1), np.int64)  # whether the previous splat's group was non-zero
    for j in range(n):
        if pos > frame.shape[0] + 8:  # past the end: stop now, not after every value of a forged count
            return ERR_PAST_END, v
        gz = False
        left_group = 0
        left_bits = 0  # 0 for c = 0, else 1 + the earlier component's bit length, capped
        left_sign = 0
        for c in range(comps):
            if group > 1 and c % group == 0:
                g = c // group
                gm = group0 + g * 4 + 2 * above_group[g] + left_group
                gnz, code, rng, pos = decode_bit(frame, code, rng, pos, models, gm)
                above_group[g] = gnz
                left_group = gnz
                gz = gnz == 0
            if gz:  # a zero group's values are 0 and not coded
                above_level[c] = 0
                above_sign[c] = 0
                left_bits = 1
                left_sign = 0
                continue
            ctx = c * CONTEXTS + above_level[c] * B_LEVELS + left_bits
            head = ctx << depth
            nz, code, rng, pos = decode_bit(frame, code, rng, pos, models, head)
            if nz == 0:
                above_level[c] = 0
                above_sign[c] = 0
                left_bits = 1
                left_sign = 0
                continue
            node = 1
            for _ in range(depth):
                bit, code, rng, pos = decode_bit(frame, code, rng, pos, models, head + node)
                node = 2 * node + bit
            e = node - (1 << depth) + 1
            if e > emax:
                return ERR_RANGE, v
            m = np.int64(1)
            level = 1
            if e >= 2:
                mb = mant0 + (ctx * e1 + e) * 3
                top, code, rng, pos = decode_bit(frame, code, rng, pos, models, mb)
                m = (m << 1) | top
                level = min(2 * (e - 1) + top, A_LEVELS - 1)
                if e >= 3:
                    bit, code, rng, pos = decode_bit(frame, code, rng, pos, models, mb + 1 + top)
                    m = (m << 1) | bit
                lb = low0 + (c * e1 + e) * emax
                for k in range(e - 4, -1, -1):
                    bit, code, rng, pos = decode_bit(frame, code, rng, pos, models, lb + k)
                    m = (m << 1) | bit
            x = m
            sign = 1
            if signed:
                neg, code, rng, pos = decode_bit(frame, code, rng, pos, models,
                                                 sign0 + c * SIGN_CONTEXTS + above_sign[c] * 3 + left_sign)
                if neg == 1:
                    x = -m
                    sign = 2
                zz = 2 * x if x >= 0 else -2 * x - 1
                if zz >= top_value:
                    return ERR_RANGE, v
            v[j, c] = x
            above_level[c] = level
            above_sign[c] = sign
            left_bits = 1 + min(e, B_LEVELS - 2)
            left_sign = sign
    if pos > frame.shape[0]:
        return ERR_PAST_END, v
    return OK, v


def encode_values(values: np.ndarray, width: int, signed: bool) -> bytes | None:
    """The context-coded frame of an (n, C) integer stream whose values (zigzagged if ``signed``) fit ``width``
    bytes; None when it would take more bytes than the raw values (zstd then wins anyway) or has none."""
    values = np.asarray(values)
    comps = int(np.prod(values.shape[1:], dtype=np.int64))
    if values.size == 0:
        return None
    v = np.ascontiguousarray(values.reshape(values.shape[0], comps), dtype=np.int64)
    n = v.shape[0]
    emax = 8 * width
    *offsets, total = _model_count(comps, emax)
    group = group_size(comps)
    models = new_models(total)
    cap = n * comps * width + 64
    out = np.empty(cap, np.uint8)
    length = _encode_values(v, emax, _head_depth(emax), signed, np.array(offsets, np.int64), models, out, group)
    return None if length > cap else out[:length].tobytes()


def decode_values(frame: bytes | memoryview, count: int, components: int, width: int, signed: bool) -> np.ndarray:
    """Inverse of :func:`encode_values`: an (count, components) int32 array (int64 for an unsigned stream of
    4-byte values). ValueError for a frame the encoder cannot have written (a value outside the stream's width,
    or the frame read past its end)."""
    emax = 8 * width
    *offsets, total = _model_count(components, emax)
    models = new_models(total)
    buf = np.frombuffer(frame, dtype=np.uint8)
    # int32 holds every value of a signed stream (|v| ≤ 2^31) and of an unsigned one narrower than 4 bytes; the
    # array is zeroed lazily by the system, so a forged count costs memory only as far as the frame decodes
    v = np.zeros((count, components), np.int32 if signed or width < 4 else np.int64)
    status, v = _decode_values(buf, v, emax, _head_depth(emax), signed, np.array(offsets, np.int64), models,
                               group_size(components))
    if status == ERR_RANGE:
        raise ValueError(f"a value does not fit the stream's {width}-byte width")
    if status == ERR_PAST_END:
        raise ValueError("the coded values end before the last value (truncated)")
    return v
