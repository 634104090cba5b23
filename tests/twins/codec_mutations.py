"""Mutators for fuzzing the codec's decoder: truncations, bit flips, forged counts, lengths and frames.

Exercises: :func:`splatpress.codec.decode`, :func:`splatpress.codec.decode_cameras` and
:func:`splatpress.codec.read_header` (the container reader of :mod:`splatpress.codec.container`): every forged file
must give :class:`~splatpress.codec.CorruptFileError`, in bounded time and memory.

Shared by ``tests/test_codec_fuzz.py`` (a short run in the suite) and ``python -m benchmarks.fuzz_codec`` (the long
run).
Half of the structural mutations recompute the file's CRC, as a forger would, so that they reach the parsers
behind the checksum.
"""

from __future__ import annotations

import struct
import time
import tracemalloc
import zlib
from dataclasses import dataclass

import numpy as np
import zstandard

from splatpress import codec
from splatpress.codec import container, entropy, quantize
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.params import CodecParams
from splatpress.scene import GaussianScene

# (offset, struct format) of the version and every header field after the CRC
HEADER_FIELDS = [(8, "<H"), (16, "<I"), (20, "<I"), (24, "<I"), (28, "<B"), (29, "<B"), (30, "<B"), (31, "<B"),
                 (32, "<B"), (33, "<B"), (34, "<B"), (35, "<B"), *[(36 + 8 * i, "<d") for i in range(12)],
                 (132, "<I"), (136, "<B"), (137, "<B"), (138, "<H")]
INT_VALUES = [0, 1, 2, 3, 7, 8, 31, 32, 33, 255, 256, 65535, 65536, 1 << 20, 1 << 24, 1 << 30, (1 << 30) + 1,
              (1 << 31) - 1, 1 << 31, (1 << 32) - 1]
FLOAT_VALUES = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-300, 1e300, 2.0**24, 2.0**24 - 1, 5e-324, -1e-3, float("inf"),
                float("-inf"), float("nan"), 3.4e38, 1e39]


def seed_scene(n: int, degree: int, seed: int) -> GaussianScene:
    rng = np.random.default_rng(seed)
    m = (degree + 1) ** 2
    means = rng.normal(size=(n, 3))
    if n > 4:
        means[: n // 8] = means[0]  # some coincident splats
    sh = rng.normal(0, 0.3, size=(n, m, 3))
    if seed % 2:
        sh[:, 1:] *= rng.random((n, m - 1, 3)) < 0.1  # mostly zero AC, as after compaction (sparse streams)
    return GaussianScene(means, rng.normal(-3, 1, size=(n, 3)), rng.normal(size=(n, 4)), rng.normal(0, 2, size=n), sh)


def seed_cameras(count: int) -> list:
    from splatpress.app.example import example_cameras

    return example_cameras(count, 64, 48)


def seed_files() -> list[bytes]:
    """Valid files of every shape the format has: SH degrees 0–3, both framings, all layouts (and the encoder's
    choice per stream), 0 to 600 splats, with and without cameras; version 1, version 2 with 2 to 4
    precision classes on some or all of the attributes (importance drawn at random, some splats unseen), and
    version 3 (context-coded streams: every stream, or the encoder's choice), with and without classes. The
    entries before the version 3 ones are zstd-only, as they were before version 3 existed."""
    out = []
    shapes = [(0, 3), (1, 0), (2, 1), (40, 2), (300, 3), (600, 3), (150, 0)]
    for i, (n, degree) in enumerate(shapes):
        scene = seed_scene(n, degree, i)
        for frame_mode in (container.SINGLE_FRAME, container.PER_STREAM):
            carry = seed_cameras(1 + i) if (i + frame_mode) % 2 else None
            out.append(codec.encode_scene(scene, None, None, layout=(2 * i + frame_mode) % 16, frame_mode=frame_mode,
                                          carry_cameras=carry, coder="zstd").data)
        out.append(codec.encode_scene(scene, None, None, carry_cameras=seed_cameras(2) if i % 2 else None,
                                      coder="zstd").data)
    for i, (n, degree) in enumerate(shapes[2:]):
        scene = seed_scene(n, degree, 10 + i)
        weights = np.random.default_rng(i).lognormal(0, 2, n) * (np.arange(n) % 7 != 0)
        named = CodecParams().precision_attributes if i % 2 else tuple(quantize.ATTRIBUTES)
        params = CodecParams(precision_classes=2 + i % 3, precision_attributes=named, full_precision_fraction=0.8)
        for frame_mode in (container.SINGLE_FRAME, container.PER_STREAM):
            out.append(codec.encode_scene(scene, None, params, layout=None if frame_mode else 3 * i % 8,
                                          frame_mode=frame_mode, importance=weights,
                                          carry_cameras=seed_cameras(1) if i % 2 else None, coder="zstd").data)
    for i, (n, degree) in enumerate(shapes[1:]):
        scene = seed_scene(n, degree, 20 + i)
        weights = np.random.default_rng(20 + i).lognormal(0, 2, n) if i % 2 else None
        out.append(codec.encode_scene(scene, None, None, importance=weights, coder="context",
                                      carry_cameras=seed_cameras(1) if i % 3 == 0 else None).data)
        out.append(codec.encode_scene(scene, None, None, importance=weights).data)
    return out


def _table(data: bytes | bytearray) -> int:
    """Where the frame table starts: after the fixed header and two bytes per stream (the count at byte 136)."""
    return container._FIXED.size + 2 * (data[136] if len(data) > 136 else len(container.STREAMS))


def refix_crc(data: bytes | bytearray) -> bytes:
    data = bytes(data)
    if len(data) < 16:
        return data
    return data[:12] + struct.pack("<I", zlib.crc32(data[16:])) + data[16:]


def _frames(data: bytes) -> tuple[int, list[int]] | None:
    try:
        h = codec.read_header(data)
    except CorruptFileError:
        return None
    return h.header_size, h.frame_lengths


def _replace_frame(data: bytes, index: int, new: bytes) -> bytes:
    parsed = _frames(data)
    if parsed is None:
        return data
    start, lengths = parsed
    index %= len(lengths)
    offsets = np.cumsum([start, *lengths]).tolist()
    table = _table(data)
    out = bytearray(data[: offsets[index]] + new + data[offsets[index + 1]:])
    struct.pack_into("<Q", out, table + 8 * index, len(new))
    return bytes(out)


def _stream_bytes(data: bytes, index: int) -> bytes | None:
    try:
        h = codec.read_header(data)
        return bytes(container.read_streams(data, h)[index]) if h.frame_mode == container.PER_STREAM else None
    except CorruptFileError:
        return None


def mutate(data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """One mutation of a valid file: (kind, mutated bytes)."""
    kind = int(rng.integers(12))
    b = bytearray(data)
    fix = bool(rng.integers(2))
    if kind == 0:
        return "truncate", bytes(b[: int(rng.integers(len(b) + 1))])
    if kind == 1:
        for _ in range(int(rng.integers(1, 17))):
            pos = int(rng.integers(len(b)))
            b[pos] ^= 1 << int(rng.integers(8))
        return "bitflip" + ("+crc" if fix else ""), refix_crc(b) if fix else bytes(b)
    if kind == 2:
        pos = int(rng.integers(len(b)))
        span = int(rng.integers(1, 33))
        b[pos:pos + span] = rng.integers(0, 256, size=len(b[pos:pos + span]), dtype=np.uint8).tobytes()
        return "overwrite" + ("+crc" if fix else ""), refix_crc(b) if fix else bytes(b)
    if kind == 3:
        offset, fmt = HEADER_FIELDS[int(rng.integers(len(HEADER_FIELDS)))]
        if fmt == "<d":
            value = FLOAT_VALUES[int(rng.integers(len(FLOAT_VALUES)))]
        else:
            top = 1 << (8 * struct.calcsize(fmt))
            value = INT_VALUES[int(rng.integers(len(INT_VALUES)))] % top
        if offset + struct.calcsize(fmt) <= len(b):
            struct.pack_into(fmt, b, offset, value)
        return "forge-header", refix_crc(b)
    if kind == 4:
        pos = container._FIXED.size + int(rng.integers(_table(b) - container._FIXED.size))
        if pos < len(b):
            b[pos] = int(rng.choice([0, 1, 2, 3, 4, 5, 8, 255]))
        return "forge-stream-table", refix_crc(b)
    if kind == 5:
        parsed = _frames(data)
        if parsed is not None:
            _, lengths = parsed
            table = _table(b)
            i = int(rng.integers(len(lengths)))
            choices = [0, 1, lengths[i] - 1, lengths[i] + 1, 1 << 40, (1 << 64) - 1]
            struct.pack_into("<Q", b, table + 8 * i, max(0, choices[int(rng.integers(len(choices)))]))
        return "forge-frame-length", refix_crc(b)
    if kind == 6:
        # a valid zstd frame of random content, of the right or a wrong length, in place of one stream
        parsed = _frames(data)
        if parsed is None:
            return "replace-frame", bytes(b)
        h = codec.read_header(data)
        raw_lengths = h.raw_lengths() if h.frame_mode == container.PER_STREAM else [sum(h.raw_lengths())]
        i = int(rng.integers(len(raw_lengths)))
        size = max(0, raw_lengths[i] + int(rng.choice([0, 0, 0, -1, 1, 7])))
        alphabet = int(rng.choice([2, 3, 9, 256]))
        raw = rng.integers(0, alphabet, size=size, dtype=np.uint8).tobytes()
        return "replace-frame", refix_crc(_replace_frame(data, i, entropy.compress(raw)))
    if kind == 7:
        pos = int(rng.integers(len(b) + 1))
        if rng.integers(2):
            b[pos:pos] = rng.integers(0, 256, size=int(rng.integers(1, 9)), dtype=np.uint8).tobytes()
        else:
            del b[pos:pos + int(rng.integers(1, 9))]
        return "insert-delete" + ("+crc" if fix else ""), refix_crc(b) if fix else bytes(b)
    if kind == 8:
        # bit flips inside the frames only, checksum fixed: the zstd decoder and the stream checks
        parsed = _frames(data)
        if parsed is not None and len(b) > parsed[0]:
            for _ in range(int(rng.integers(1, 5))):
                pos = int(rng.integers(parsed[0], len(b)))
                b[pos] ^= 1 << int(rng.integers(8))
        return "frame-bitflip", refix_crc(b)
    if kind in (9, 10):
        # octree (9) or leaf-count (10) stream: decoded, mutated, re-compressed, so the tree decoder sees it
        index = kind - 9
        raw = _stream_bytes(data, index)
        if raw is None or not raw:  # one frame for all streams, or an empty tree: flip bits in the frame instead
            parsed = _frames(data)
            if parsed is not None and len(b) > parsed[0]:
                pos = int(rng.integers(parsed[0], len(b)))
                b[pos] ^= 1 << int(rng.integers(8))
            return "frame-bitflip", refix_crc(b)
        r = bytearray(raw)
        op = int(rng.integers(4))
        if op == 0:
            r[int(rng.integers(len(r)))] = int(rng.integers(256))
        elif op == 1:
            r = r[:-1] if rng.integers(2) else r + bytes([int(rng.integers(256))])
        elif op == 2:
            r = bytearray(rng.permutation(np.frombuffer(bytes(r), dtype=np.uint8)).tobytes())
        else:
            pos = int(rng.integers(len(r)))
            r[pos:] = bytes([int(rng.choice([1, 255]))]) * (len(r) - pos)
        return ("octree" if index == 0 else "leaf-counts"), refix_crc(_replace_frame(data, index, entropy.compress(
            bytes(r))))
    # kind 11: a zstd frame with a forged header (huge content size or window) in place of a stream
    parsed = _frames(data)
    if parsed is None:
        return "zstd-header", bytes(b)
    params = zstandard.ZstdCompressionParameters.from_level(3, window_log=int(rng.choice([10, 24, 27, 30])),
                                                            write_content_size=1)
    raw = bytes(int(rng.integers(1, 4096)))
    frame = bytearray(zstandard.ZstdCompressor(compression_params=params).compress(raw))
    if rng.integers(2) and len(frame) > 8:
        frame[5:9] = struct.pack("<I", 0xFFFFFFF0)  # content size field of a frame with a 4-byte size
    return "zstd-header", refix_crc(_replace_frame(data, int(rng.integers(7)), bytes(frame)))


@dataclass
class Outcome:
    kind: str
    size: int
    seconds: float
    cpu_seconds: float
    peak_bytes: int
    accepted: bool
    failure: str | None


def check(kind: str, data: bytes, measure_memory: bool = False) -> Outcome:
    """Decode ``data``: it must decode to a finite scene or raise :class:`CorruptFileError` with a one-line
    message; anything else is a failure."""
    if measure_memory:
        tracemalloc.start()
    start = time.perf_counter()
    cpu = time.process_time()
    failure = None
    accepted = False
    try:
        scene = codec.decode(data, "fuzz")
        cameras = codec.decode_cameras(data, "fuzz")
        accepted = True
        for name in ("means", "log_scales", "quats", "opacity_logits", "sh"):
            if not np.isfinite(getattr(scene, name)).all():
                failure = f"accepted a file with non-finite {name}"
        for camera in cameras or []:
            if not np.isfinite(np.concatenate([camera.R.ravel(), camera.t])).all():
                failure = "accepted a file with non-finite cameras"
    except CorruptFileError as exc:
        message = str(exc)
        if not message or "\n" in message:
            failure = f"message is not one line: {message!r}"
    except Exception as exc:  # the point of the test: nothing else may escape
        failure = f"{type(exc).__name__}: {exc}"
    seconds = time.perf_counter() - start
    cpu = time.process_time() - cpu
    peak = 0
    if measure_memory:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return Outcome(kind, len(data), seconds, cpu, peak, accepted, failure)
