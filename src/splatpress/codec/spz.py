"""Niantic's SPZ format, versions 2, 3 and 4, written and read (the format of the reference library
``nianticlabs/spz``, read by Spark, three.js loaders, SuperSplat and PlayCanvas splat-transform).

The file holds, per splat and block by block: positions as 24-bit fixed point with ``fractional_bits``
(three bytes each), opacity as a byte of sigmoid(o), the DC colour as a byte of f_dc·0.15 + 0.5, log-scales as
bytes of (s + 10)·16, the rotation (v2: x, y, z of the quaternion with w ≥ 0 as bytes; v3 and v4: "smallest three",
a 2-bit index of the largest component and three 10-bit signed components in one 32-bit word), and the AC lighting
coefficients as bytes of v·128 + 128 (the reference keeps 5 bits for degree 1 and 4 bits above). Versions 2 and 3
are one gzip stream of a 16-byte header and the six blocks; version 4 is a 32-byte plain header, a table of contents
and one zstd frame per non-empty block. Every rounding is the reference's: float32 arithmetic, halves away from zero.

Two of these are the writer's choice, not the format's, and every reader honours them: the fractional bits of the
positions (in the header) and the bits each SH degree is rounded to (the bytes are read as bytes). The defaults
here are the reference's (12 bits; 5, 4, 4); the encoder's SPZ target chooses its own
(:class:`splatpress.codec.targets.SpzTarget`). The gzip stream is written by libdeflate (the ``deflate`` package)
at its highest level, a plain RFC 1952 stream any gzip reader inflates, a few per cent smaller than zlib's.

Axes: the blocks hold the scene's own coordinates, as the reference library's ``ply_to_spz`` and ``spz_to_ply``,
splat-transform (3.x) and Spark write and read them: a ``.ply`` converted to ``.spz`` and back by any of them
keeps its axes. (The reference's README calls SPZ's axes right-up-back; its converters apply no flip.)

Positions are stored at the reference's 12 fractional bits when every centre fits (|x| < 2048); a larger scene
takes the most bits that fit, which every reader honours, and a scene beyond ±2^23 is refused, never wrapped.

The reader refuses a truncated or forged file with :class:`~splatpress.codec.errors.CorruptFileError`: beyond
65,536 splats a file must hold at least one byte per splat, so its decoded size (at most 64 bytes a splat) is bounded
by its own size, and decompression stops at the size the header implies.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

import deflate
import numpy as np

from splatpress.codec import entropy
from splatpress.codec.errors import CorruptFileError
from splatpress.errors import SplatpressError
from splatpress.scene import GaussianScene

MAGIC = 0x5053474E  # "NGSP" little-endian
VERSIONS = (2, 3, 4)
#: The version written unless asked: the newest that every current viewer reads (Spark reads 1–3).
DEFAULT_VERSION = 3
FRACTIONAL_BITS = 12
COLOR_SCALE = np.float32(0.15)
#: The bits the reference's ``quantizeSH`` keeps of each SH degree's byte (degree 1, 2, 3).
REFERENCE_SH_BITS = (5, 4, 4)
#: libdeflate's highest level, for the file; a fast level for sizes along the way (:func:`encoded_size`).
GZIP_LEVEL = 12
FAST_GZIP_LEVEL = 6
FLAG_ANTIALIASED = 0x1
#: Beyond this many splats a file must hold at least one byte per splat (see the module docstring).
FREE_POINTS = 1 << 16
MAX_POINTS = (1 << 31) - 1
#: zstd windows up to 128 MiB are accepted (the reference writes level 12, whose window grows with the stream).
MAX_WINDOW_LOG = 27
_LEGACY = struct.Struct("<IIIBBBB")
_V4 = struct.Struct("<IIIBBBBI12x")
_F32 = np.float32
_SH_DIM = {0: 0, 1: 3, 2: 8, 3: 15}
_SQRT1_2 = _F32(0.70710678)


@dataclass(frozen=True)
class SpzHeader:
    """What an SPZ file says of itself, and its size."""

    version: int
    num_points: int
    sh_degree: int
    fractional_bits: int
    flags: int
    file_bytes: int

    @property
    def antialiased(self) -> bool:
        return bool(self.flags & FLAG_ANTIALIASED)


def _round(x: np.ndarray) -> np.ndarray:
    """C ``std::round`` of float32 values (halves away from zero), as float64; exact for every float32."""
    x = np.asarray(x, dtype=np.float64)
    return np.copysign(np.floor(np.abs(x) + 0.5), x)


def _to_u8(x: np.ndarray) -> np.ndarray:
    return np.clip(_round(x), 0, 255).astype(np.uint8)


def position_bits(means: np.ndarray, finest: int = FRACTIONAL_BITS) -> int:
    """The fractional bits for ``means``: ``finest`` (default :data:`FRACTIONAL_BITS`) when every coordinate fits
    24 signed bits, else the most that fit; a clear error when not even whole units fit."""
    m = np.asarray(means, dtype=_F32)
    if m.size and not np.all(np.isfinite(m)):
        raise SplatpressError("SPZ: a splat position is not finite")
    peak = float(np.max(np.abs(m))) if m.size else 0.0
    for bits in range(min(finest, 23), -1, -1):
        if _round(np.float64(_F32(peak) * _F32(1 << bits))) <= (1 << 23) - 1:
            return bits
    raise SplatpressError(f"SPZ: a splat position ({peak:g}) is beyond the format's range of ±{(1 << 23) - 1:,} "
                          "at 24-bit fixed point")


def _pack_rotations(quats: np.ndarray, version: int) -> np.ndarray:
    """Quaternions (w, x, y, z) to the rotation block: v2 three bytes, v3/v4 one little-endian 32-bit word."""
    q = quats.astype(_F32)
    q = q / np.sqrt(np.sum(q * q, axis=1, dtype=_F32), dtype=_F32)[:, None]
    xyzw = np.concatenate([q[:, 1:], q[:, :1]], axis=1).astype(_F32)
    if version == 2:
        s = np.where(xyzw[:, 3] < 0, _F32(-127.5), _F32(127.5)).astype(_F32)
        return _to_u8(xyzw[:, :3] * s[:, None] + _F32(127.5)).reshape(-1)
    largest = np.argmax(np.abs(xyzw), axis=1)  # ties: the lowest index, as the reference's strict >
    rows = np.arange(len(q))
    negate = xyzw[rows, largest] < 0
    word = largest.astype(np.uint32)
    for i in range(4):
        others = largest != i
        neg = (xyzw[:, i] < 0) ^ negate
        mag = (_F32(511.0) * (np.abs(xyzw[:, i]) / _SQRT1_2) + _F32(0.5)).astype(np.uint32)  # truncating cast
        field = (neg.astype(np.uint32) << np.uint32(9)) | mag
        word = np.where(others, (word << np.uint32(10)) | field, word)
    return word.astype("<u4").view(np.uint8)


def _unpack_rotations(block: np.ndarray, n: int, version: int) -> np.ndarray:
    """The rotation block to quaternions (w, x, y, z), float32."""
    if version == 2:
        xyz = block.reshape(n, 3).astype(_F32) / _F32(127.5) - _F32(1.0)
        w = np.sqrt(np.maximum(_F32(0.0), _F32(1.0) - np.sum(xyz * xyz, axis=1, dtype=_F32)))
        return np.concatenate([w[:, None], xyz], axis=1).astype(_F32)
    word = block.view("<u4").astype(np.uint32)
    largest = (word >> np.uint32(30)).astype(np.int64)
    xyzw = np.zeros((n, 4), _F32)
    for i in range(3, -1, -1):
        others = largest != i
        mag = (word & np.uint32(511)).astype(_F32)
        sign = ((word >> np.uint32(9)) & np.uint32(1)).astype(bool)
        value = _SQRT1_2 * mag / _F32(511.0)
        xyzw[:, i] = np.where(others, np.where(sign, -value, value), _F32(0.0))
        word = np.where(others, word >> np.uint32(10), word)
    rows = np.arange(n)
    rest = np.sum(xyzw * xyzw, axis=1, dtype=_F32)
    xyzw[rows, largest] = np.sqrt(np.maximum(_F32(0.0), _F32(1.0) - rest))
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1).astype(_F32)


def pixel_bits(distance: float, focal: float, pixel_error: float) -> int:
    """The fewest fractional bits (at most :data:`FRACTIONAL_BITS`) at which the largest rounding error of a
    position, √3/2 of a step, seen from ``distance`` through a pinhole of ``focal`` pixels, is at most
    ``pixel_error`` pixels: the screen-space rule of thesis Eq. 8.1 (a tolerance proportional to the distance to
    the camera) for one step shared by every splat."""
    if not (distance > 0 and focal > 0 and pixel_error > 0) or not math.isfinite(distance * focal):
        return FRACTIONAL_BITS
    need = math.log2(math.sqrt(3.0) / 2.0 * focal / (pixel_error * distance))
    return int(min(FRACTIONAL_BITS, max(0, math.ceil(need))))


def sh_zero_threshold(sh_bits: tuple[int, int, int]) -> float:
    """The largest |v| every degree writes as the zero byte 128 with ``sh_bits``: half a bucket less half a unit of
    the byte (round(128·v) is first taken to an integer), at the finest degree's bucket."""
    bucket = 1 << (8 - max(sh_bits))
    return max(bucket / 2 - 0.5, 0.5) / 128.0


def _check_sh_bits(sh_bits: tuple[int, int, int]) -> None:
    if len(sh_bits) != 3 or not all(1 <= int(b) <= 8 for b in sh_bits):
        raise SplatpressError(f"SPZ SH bits must be three numbers of 1..8 (degrees 1, 2, 3), not {sh_bits}")


def _quantize_sh(ac: np.ndarray, sh_bits: tuple[int, int, int] = REFERENCE_SH_BITS) -> np.ndarray:
    """AC coefficients (N, M−1, 3) to bytes, coefficient-major and RGB inside (the scene's own order), each degree
    rounded to its bits of ``sh_bits`` (the reference's ``quantizeSH`` at (5, 4, 4))."""
    q = (_round(ac.astype(_F32) * _F32(128.0)) + 128).astype(np.int64)
    degree = np.repeat([0, 1, 2], [3, 5, 7])[: ac.shape[1]]
    bucket = (1 << (8 - np.asarray(sh_bits, np.int64)))[degree]
    b = bucket[None, :, None]
    q = np.trunc((q + b // 2) / b).astype(np.int64) * b  # C integer division (truncates toward zero)
    return np.clip(q, 0, 255).astype(np.uint8).reshape(len(ac), -1)


def sh_bits_used(sh_block: bytes, n: int, degree: int) -> tuple[int | None, ...]:
    """The bits each SH degree of a file's AC block was rounded to, read from its bytes: per degree, the fewest
    bits b whose bucket 2^(8−b) divides every byte but the clamped 255; None for a degree whose bytes are all the
    zero byte 128 (nothing to tell)."""
    if degree == 0:
        return ()
    values = np.frombuffer(sh_block, np.uint8).reshape(n, (degree + 1) ** 2 - 1, 3).astype(np.int64)
    out: list[int | None] = []
    for lo, hi in ((0, 3), (3, 8), (8, 15))[:degree]:
        v = values[:, lo:hi].ravel()
        if np.all(v == 128):
            out.append(None)
            continue
        v = v[v != 255]
        bits = 8
        while bits > 1 and np.all(v % (1 << (9 - bits)) == 0):
            bits -= 1
        out.append(bits)
    return tuple(out)


def _blocks(scene: GaussianScene, version: int, bits: int,
            sh_bits: tuple[int, int, int] = REFERENCE_SH_BITS) -> list[bytes]:
    n = scene.num_splats
    fixed = _round(scene.means.astype(_F32) * _F32(1 << bits)).astype(np.int64).reshape(-1)
    positions = ((fixed[:, None] >> np.arange(0, 24, 8)) & 0xFF).astype(np.uint8)
    opacity = _F32(1.0) / (_F32(1.0) + np.exp(-scene.opacity_logits.astype(_F32)))
    alphas = _to_u8(opacity * _F32(255.0))
    colors = _to_u8(scene.sh[:, 0, :].astype(_F32) * (COLOR_SCALE * _F32(255.0)) + _F32(0.5 * 255.0))
    scales = _to_u8((scene.log_scales.astype(_F32) + _F32(10.0)) * _F32(16.0))
    rotations = _pack_rotations(scene.quats, version)
    sh = _quantize_sh(scene.sh[:, 1:, :], sh_bits) if scene.sh_degree > 0 else np.zeros((n, 0), np.uint8)
    return [a.tobytes() for a in (positions, alphas, colors, scales, rotations, sh)]


def encode_spz(scene: GaussianScene, version: int = DEFAULT_VERSION, antialiased: bool = False,
               fractional_bits: int = FRACTIONAL_BITS, sh_bits: tuple[int, int, int] = REFERENCE_SH_BITS,
               level: int = GZIP_LEVEL) -> bytes:
    """The SPZ file of ``scene`` (see the module docstring): positions at ``fractional_bits`` (fewer when a centre
    would not fit), each SH degree at its bits of ``sh_bits``, versions 2–3 gzipped at libdeflate's ``level``.
    Deterministic: equal scenes give equal bytes (the gzip header carries no time stamp)."""
    if version not in VERSIONS:
        raise SplatpressError(f"SPZ version {version} is not one of {', '.join(map(str, VERSIONS))}")
    _check_sh_bits(sh_bits)
    n = scene.num_splats
    if n == 0:
        raise SplatpressError("SPZ: the scene has no splats (the format needs at least one)")
    bits = position_bits(scene.means, fractional_bits)
    flags = FLAG_ANTIALIASED if antialiased else 0
    blocks = _blocks(scene, version, bits, sh_bits)
    if version < 4:
        raw = _LEGACY.pack(MAGIC, version, n, scene.sh_degree, bits, flags, 0) + b"".join(blocks)
        return deflate.gzip_compress(raw, level)
    streams = [entropy.compress(b, level=19) for b in blocks if b]
    sizes = [len(b) for b in blocks if b]
    header = _V4.pack(MAGIC, 4, n, scene.sh_degree, bits, flags, len(streams), _V4.size)
    toc = b"".join(struct.pack("<QQ", len(s), u) for s, u in zip(streams, sizes, strict=True))
    return header + toc + b"".join(streams)


def _expected_sizes(n: int, degree: int, version: int) -> list[int]:
    return [9 * n, n, 3 * n, 3 * n, (3 if version == 2 else 4) * n, 3 * _SH_DIM[degree] * n]


def _check_header(name: str, version: int, n: int, degree: int, bits: int, file_bytes: int) -> None:
    def fail(problem: str) -> CorruptFileError:
        return CorruptFileError(f"{name}: {problem}")
    if version not in VERSIONS:
        raise fail(f"SPZ version {version} is not supported (only {', '.join(map(str, VERSIONS))})")
    if degree not in _SH_DIM:
        raise fail(f"SH degree {degree} is not 0–3")
    if not 1 <= n <= MAX_POINTS:
        raise fail(f"a point count of {n:,} is not 1..{MAX_POINTS:,}")
    if n > FREE_POINTS and n > file_bytes:
        raise fail(f"claims {n:,} splats in {file_bytes:,} bytes (truncated or forged)")
    if bits > 23:
        raise fail(f"{bits} fractional bits is more than a 24-bit position holds")


def _gunzip(name: str, data: bytes, first: int, limit) -> bytes:
    """The first ``first`` bytes of the gzip stream, then up to ``limit(head)`` bytes in all; never more."""
    inflater = zlib.decompressobj(16 + zlib.MAX_WBITS)
    out = bytearray()
    try:
        out += inflater.decompress(data, first)
        if len(out) < first:
            raise CorruptFileError(f"{name}: not an SPZ file (the gzip stream ends before its header)")
        total = limit(bytes(out))
        while len(out) < total:
            piece = inflater.decompress(inflater.unconsumed_tail, min(1 << 24, total - len(out)))
            if not piece:
                break
            out += piece
    except zlib.error as exc:
        raise CorruptFileError(f"{name}: not a valid gzip stream ({exc})") from None
    if len(out) < total:
        raise CorruptFileError(f"{name}: truncated (the gzip stream holds {len(out):,} of the {total:,} bytes "
                               "its header implies)")
    return bytes(out)


def read_header(data: bytes, name: str = "<bytes>") -> tuple[SpzHeader, list[bytes]]:
    """Parse ``data`` as SPZ: its header and its six blocks (raw bytes, empty when absent), every size checked."""
    if len(data) >= 4 and struct.unpack_from("<I", data)[0] == MAGIC:
        if len(data) < _V4.size:
            raise CorruptFileError(f"{name}: truncated SPZ header ({len(data)} bytes)")
        magic, version, n, degree, bits, flags, n_streams, toc_at = _V4.unpack_from(data)
        if version != 4:
            raise CorruptFileError(f"{name}: an uncompressed SPZ header must be version 4, not {version}")
        _check_header(name, version, n, degree, bits, len(data))
        expected = _expected_sizes(n, degree, version)
        present = [s for s in expected if s]
        if n_streams != len(present):
            raise CorruptFileError(f"{name}: {n_streams} streams, expected {len(present)}")
        if toc_at < _V4.size or toc_at + 16 * n_streams > len(data):
            raise CorruptFileError(f"{name}: the table of contents lies outside the file")
        at = toc_at + 16 * n_streams
        blocks: list[bytes] = []
        for k, size in enumerate(present):
            comp, raw = struct.unpack_from("<QQ", data, toc_at + 16 * k)
            if raw != size:
                raise CorruptFileError(f"{name}: stream {k} holds {raw:,} bytes, expected {size:,}")
            if comp > len(data) - at:
                raise CorruptFileError(f"{name}: truncated (stream {k} runs past the end of the file)")
            try:
                blocks.append(bytes(entropy.decompress(data[at:at + comp], size, max_window_log=MAX_WINDOW_LOG)))
            except entropy.FrameError as exc:
                raise CorruptFileError(f"{name}: stream {k} {exc}") from None
            at += comp
        if at != len(data):
            raise CorruptFileError(f"{name}: {len(data) - at:,} bytes after the last stream")
        it = iter(blocks)
        blocks = [next(it) if s else b"" for s in expected]
        return SpzHeader(version, n, degree, bits, flags, len(data)), blocks
    if data[:2] != b"\x1f\x8b":
        raise CorruptFileError(f"{name}: not an SPZ file (neither gzip nor an NGSP header)")

    def total(head: bytes) -> int:
        magic, version, n, degree, bits, _flags, _reserved = _LEGACY.unpack(head)
        if magic != MAGIC:
            raise CorruptFileError(f"{name}: not an SPZ file (no NGSP magic inside the gzip stream)")
        if version == 4:
            raise CorruptFileError(f"{name}: a gzip-wrapped SPZ version 4 (an interim layout) is not supported")
        _check_header(name, version, n, degree, bits, len(data))
        return _LEGACY.size + sum(_expected_sizes(n, degree, version))

    raw = _gunzip(name, data, _LEGACY.size, total)
    _magic, version, n, degree, bits, flags, _reserved = _LEGACY.unpack_from(raw)
    blocks, at = [], _LEGACY.size
    for size in _expected_sizes(n, degree, version):
        blocks.append(raw[at:at + size])
        at += size
    return SpzHeader(version, n, degree, bits, flags, len(data)), blocks


def decode_spz(data: bytes, name: str = "<bytes>") -> tuple[GaussianScene, SpzHeader]:
    """The scene an SPZ file holds, as the reference's ``unpackGaussians`` reads it, and its header. Opacity bytes
    0 and 255 are read as 10⁻⁶ and 1 − 10⁻⁶ (as splat-transform does), so every logit is finite."""
    header, blocks = read_header(data, name)
    return _unpack(header.num_points, header.sh_degree, header.fractional_bits, header.version, blocks), header


def _unpack(n: int, degree: int, bits: int, version: int, blocks: list[bytes]) -> GaussianScene:
    pos, alpha, color, scale, rot, sh = blocks
    b = np.frombuffer(pos, np.uint8).reshape(n, 3, 3).astype(np.int32)
    fixed = b[..., 0] | (b[..., 1] << 8) | (b[..., 2] << 16)
    fixed = np.where(fixed >= 1 << 23, fixed - (1 << 24), fixed)
    means = (fixed.astype(_F32) / _F32(1 << bits)).astype(_F32)
    a = np.clip(np.frombuffer(alpha, np.uint8).astype(_F32) / _F32(255.0), _F32(1e-6), _F32(1.0 - 1e-6))
    logits = np.log(a / (_F32(1.0) - a)).astype(_F32)
    dc = (np.frombuffer(color, np.uint8).reshape(n, 3).astype(_F32) / _F32(255.0) - _F32(0.5)) / COLOR_SCALE
    log_scales = np.frombuffer(scale, np.uint8).reshape(n, 3).astype(_F32) / _F32(16.0) - _F32(10.0)
    quats = _unpack_rotations(np.frombuffer(rot, np.uint8), n, version)
    m = (degree + 1) ** 2
    coeffs = np.zeros((n, m, 3), _F32)
    coeffs[:, 0, :] = dc
    if degree > 0:
        coeffs[:, 1:, :] = ((np.frombuffer(sh, np.uint8).astype(_F32) - _F32(128.0)) / _F32(128.0)).reshape(n, m - 1, 3)
    return GaussianScene(means, log_scales, quats, logits, coeffs)


def encoded_size(scene: GaussianScene, version: int = DEFAULT_VERSION, fractional_bits: int = FRACTIONAL_BITS,
                 sh_bits: tuple[int, int, int] = REFERENCE_SH_BITS) -> int:
    """The bytes of :func:`encode_spz` at :data:`FAST_GZIP_LEVEL` for versions 2–3 (the written file, at
    :data:`GZIP_LEVEL`, is a little smaller): the size of a scene along the way, at a fraction of the time."""
    return len(encode_spz(scene, version, fractional_bits=fractional_bits, sh_bits=sh_bits, level=FAST_GZIP_LEVEL))


def spz_round_trip(scene: GaussianScene, version: int = DEFAULT_VERSION,
                   sh_bits: tuple[int, int, int] = REFERENCE_SH_BITS) -> GaussianScene:
    """``scene`` as a viewer shows it after writing it to SPZ: every attribute quantized and read back (the
    blocks unpacked as :func:`decode_spz` does, without compressing them)."""
    _check_sh_bits(sh_bits)
    bits = position_bits(scene.means)
    return _unpack(scene.num_splats, scene.sh_degree, bits, version, _blocks(scene, version, bits, sh_bits))
