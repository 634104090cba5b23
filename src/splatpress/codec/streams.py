"""Integer streams: the byte layout of one attribute's quantized values (thesis 8.2).

A stream holds an (n, C) integer array in the octree order. Signed attributes are zigzag-mapped to unsigned
(0, −1, 1, −2, … → 0, 1, 2, 3, …) so that small magnitudes have small high bytes, then stored with the narrowest
width of 1, 2 or 4 bytes. Three layout switches, measured in ``benchmarks/codec.py``:

- :data:`COMPONENT_MAJOR`: component 0 of every splat, then component 1, … (else splat by splat);
- :data:`BYTE_PLANES`: the lowest byte of every value, then the next byte, … (else little-endian values);
- :data:`SPARSE`: a bit mask of the non-zero values (in the order above, most significant bit first, padded with
  zero bits to a byte), then only the non-zero values, then zero bytes up to :func:`raw_length`. Energy compaction
  leaves most lighting coefficients at zero: zstd codes the mask and the values apart better than the mixed bytes,
  and the zero tail costs it a few bytes. The raw length stays a function of the counts alone.

The octree's bytes have one switch of their own, :data:`LEVEL_ORDER`: the nodes level by level instead of depth
first (:func:`splatpress.codec.octree.to_level_order`); the splat order stays the depth-first leaf order.

A stream of a version 3 file may instead be :data:`CONTEXT_CODED` (that bit alone): its frame is not zstd but the
context-modelled code of its values (:mod:`.context_coding`; the octree's in depth-first order).

The encoder picks, per stream, the layout whose zstd frame is smallest (:func:`candidate_layouts`), then the
context code where its frame is smaller still.
"""

from __future__ import annotations

import numpy as np

COMPONENT_MAJOR = 1
BYTE_PLANES = 2
SPARSE = 4
LAYOUT_BITS = COMPONENT_MAJOR | BYTE_PLANES | SPARSE
LEVEL_ORDER = 8
OCTREE_LAYOUT_BITS = LEVEL_ORDER
CONTEXT_CODED = 16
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


def _values_bytes(values: np.ndarray, width: int, layout: int) -> bytes:
    data = values.astype(_DTYPES[width])
    if layout & BYTE_PLANES and width > 1:
        data = np.ascontiguousarray(data.view(np.uint8).reshape(-1, width).T)
    return data.tobytes()


#: Rows zigzagged at a time by :func:`pack`: the 64-bit intermediates of a block, never of the whole stream.
PACK_BLOCK = 1 << 16


def _narrowed(v: np.ndarray, signed: bool) -> tuple[np.ndarray, int]:
    """``v`` (n, C) as unsigned values (zigzagged if ``signed``) of the narrowest width that holds them, converted
    a block of rows at a time; the width from the extremes, which zigzag maps to its largest values."""
    if v.size == 0:
        return np.zeros(v.shape, _DTYPES[1]), 1
    lo, hi = int(v.min()), int(v.max())
    if not signed and lo < 0:
        raise ValueError(f"a quantized value ({lo}) is negative in an unsigned stream")
    top = max(2 * hi, -2 * lo - 1) if signed else hi
    width = width_for(np.array([max(top, 0)], np.uint64))
    out = np.empty(v.shape, _DTYPES[width])
    for start in range(0, v.shape[0], PACK_BLOCK):
        block = v[start:start + PACK_BLOCK]
        out[start:start + PACK_BLOCK] = zigzag(block) if signed else block
    return out, width


def pack(values: np.ndarray, layout: int, signed: bool) -> tuple[bytes, int]:
    """Serialize an (n, C) integer array; returns the bytes and the width used."""
    v = np.asarray(values)
    v = v.reshape(v.shape[0], int(np.prod(v.shape[1:], dtype=np.int64)))
    u, width = _narrowed(v, signed)
    if layout & COMPONENT_MAJOR:
        u = u.T
    flat = np.ascontiguousarray(u).reshape(-1)
    if not layout & SPARSE:
        return _values_bytes(flat, width, layout), width
    mask = flat != 0
    head = np.packbits(mask).tobytes() + _values_bytes(flat[mask], width, layout)
    return head + bytes(raw_length(v.shape[0], v.shape[1], width, layout) - len(head)), width


def raw_length(count: int, components: int, width: int, layout: int = 0) -> int:
    """Bytes of a stream's serialized values: a function of the counts and the layout alone."""
    values = count * components
    return values * width + ((values + 7) // 8 if layout & SPARSE else 0)


def candidate_layouts(stream: str, width: int) -> list[int]:
    """The layouts the encoder tries for a stream (the octree's bytes depth first or level by level; the byte-plane
    switch only matters for values wider than a byte)."""
    if stream == "octree":
        return [0, LEVEL_ORDER]
    planes = BYTE_PLANES if width > 1 else 0
    return [planes | major | sparse for sparse in (0, SPARSE) for major in (0, COMPONENT_MAJOR)]


def unpack(raw: bytes | memoryview, count: int, components: int, width: int, layout: int,
           signed: bool) -> np.ndarray:
    """Inverse of :func:`pack`: an (count, components) integer array (int32 or int64). ``raw`` must have exactly
    :func:`raw_length` bytes (the caller checks). ValueError for a sparse stream that is not as :func:`pack`
    writes it (bits set past the mask's end, a zero value marked non-zero, non-zero bytes after the values)."""
    buf = np.frombuffer(raw, dtype=np.uint8)
    values = count * components
    if layout & SPARSE:
        mask_bytes = (values + 7) // 8
        bits = np.unpackbits(buf[:mask_bytes])
        if bits[values:].any():
            raise ValueError("sparse mask has bits set past its end")
        mask = bits[:values].astype(bool)
        k = int(np.count_nonzero(mask))  # k <= values, so the k values lie within the stream's raw length
        body = buf[mask_bytes:mask_bytes + k * width]
        if buf[mask_bytes + k * width:].any():
            raise ValueError("sparse stream has non-zero bytes after its values")
        if layout & BYTE_PLANES and width > 1:
            body = np.ascontiguousarray(body.reshape(width, -1).T)
        nonzero = body.view(_DTYPES[width]).reshape(-1)
        if not nonzero.all():
            raise ValueError("sparse stream marks a zero value as non-zero")
        flat = np.zeros(values, _DTYPES[width])
        flat[mask] = nonzero
        u = flat
    else:
        if layout & BYTE_PLANES and width > 1:
            buf = np.ascontiguousarray(buf.reshape(width, -1).T)
        u = buf.view(_DTYPES[width])
    u = u.reshape(components, count).T if layout & COMPONENT_MAJOR else u.reshape(count, components)
    return unzigzag(u) if signed else u.astype(np.int64)
