"""Integer streams: the byte layout of one attribute's quantized values (thesis 8.2).

A stream holds an (n, C) integer array in the octree order. Signed attributes are zigzag-mapped to unsigned
(0, −1, 1, −2, … → 0, 1, 2, 3, …) so that small magnitudes have small high bytes, then stored with the narrowest
width of 1, 2 or 4 bytes. Two layout switches, both measured in ``benchmarks/codec.py``:

- :data:`COMPONENT_MAJOR`: component 0 of every splat, then component 1, … (else splat by splat);
- :data:`BYTE_PLANES`: the lowest byte of every value, then the next byte, … (else little-endian values).
"""

from __future__ import annotations

import numpy as np

COMPONENT_MAJOR = 1
BYTE_PLANES = 2
LAYOUT_BITS = COMPONENT_MAJOR | BYTE_PLANES
WIDTHS = (1, 2, 4)
_DTYPES = {1: np.dtype("<u1"), 2: np.dtype("<u2"), 4: np.dtype("<u4")}


def zigzag(q: np.ndarray) -> np.ndarray:
    """Signed int64 → unsigned: 2q for q ≥ 0, −2q − 1 for q < 0."""
    q = q.astype(np.int64)
    return ((q << 1) ^ (q >> 63)).astype(np.uint64)


def unzigzag(u: np.ndarray) -> np.ndarray:
    """Inverse of :func:`zigzag` for unsigned values below 2^32: int32 for 1- and 2-byte values, else int64."""
    u = u.astype(np.int64 if u.dtype.itemsize >= 4 else np.int32)
    return (u >> 1) ^ -(u & 1)


def width_for(values: np.ndarray) -> int:
    """The narrowest width of :data:`WIDTHS` that holds every (unsigned) value; ValueError past 32 bits."""
    top = int(values.max()) if values.size else 0
    for w in WIDTHS:
        if top < 1 << (8 * w):
            return w
    raise ValueError(f"a quantized value ({top}) needs more than 32 bits; lower the precision factor")


def pack(values: np.ndarray, layout: int, signed: bool) -> tuple[bytes, int]:
    """Serialize an (n, C) integer array; returns the bytes and the width used."""
    v = np.asarray(values)
    v = v.reshape(v.shape[0], int(np.prod(v.shape[1:], dtype=np.int64)))
    u = zigzag(v) if signed else v.astype(np.uint64)
    width = width_for(u)
    if layout & COMPONENT_MAJOR:
        u = u.T
    data = np.ascontiguousarray(u.reshape(-1)).astype(_DTYPES[width])
    if layout & BYTE_PLANES and width > 1:
        data = np.ascontiguousarray(data.view(np.uint8).reshape(-1, width).T)
    return data.tobytes(), width


def raw_length(count: int, components: int, width: int) -> int:
    return count * components * width


def unpack(raw: bytes | memoryview, count: int, components: int, width: int, layout: int,
           signed: bool) -> np.ndarray:
    """Inverse of :func:`pack`: an (count, components) integer array (int32 or int64). ``raw`` must have exactly
    :func:`raw_length` bytes (the caller checks)."""
    buf = np.frombuffer(raw, dtype=np.uint8)
    if layout & BYTE_PLANES and width > 1:
        buf = np.ascontiguousarray(buf.reshape(width, -1).T)
    u = buf.view(_DTYPES[width])
    u = u.reshape(components, count).T if layout & COMPONENT_MAJOR else u.reshape(count, components)
    return unzigzag(u) if signed else u.astype(np.int64)
