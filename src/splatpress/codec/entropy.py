"""Lossless compression of the serialized streams with zstd at level 22 (thesis 8.3), and its bounded inverse.

Compression is single-threaded with fixed parameters, so equal input gives equal bytes. The window is capped at
2^20 bytes (1 MiB; level 22 alone would ask for up to 128 MiB): measured in ``benchmarks/codec.py``, a larger window
gains little on these streams and makes level 22 much slower on multi-megabyte streams, and the decoder
refuses larger windows, which bounds what a forged frame header can make it allocate. Decompression is streamed in
pieces of at most 1 MiB and stops as soon as the output passes the length the header's counts imply, so memory
follows the real data, never a claimed size.
"""

from __future__ import annotations

import io

import zstandard

LEVEL = 22
WINDOW_LOG = 20
_CHUNK = 1 << 20
_READ = 1 << 16


class FrameError(ValueError):
    """A zstd frame is corrupt, ends early, is followed by other bytes, or decodes to the wrong length."""


def compress(raw: bytes, level: int = LEVEL) -> bytes:
    """One zstd frame of ``raw`` at ``level`` (22 unless asked; window at most 2^20), without checksum (the
    container has one)."""
    fixed = {"write_checksum": 0, "write_content_size": 1, "threads": 0}
    params = zstandard.ZstdCompressionParameters.from_level(level, source_size=len(raw), **fixed)
    if params.window_log > WINDOW_LOG:
        params = zstandard.ZstdCompressionParameters.from_level(level, source_size=len(raw), window_log=WINDOW_LOG,
                                                                 **fixed)
    return zstandard.ZstdCompressor(compression_params=params).compress(raw)


def decompress(frame: bytes | memoryview, expected: int, max_window_log: int = WINDOW_LOG) -> bytearray:
    """Decode one zstd frame that must produce exactly ``expected`` bytes; :class:`FrameError` otherwise. Frames
    whose window exceeds 2^``max_window_log`` are refused (ours never do; other writers' files may ask for more).

    Output is read in pieces of at most 1 MiB, so a frame claiming more than it holds allocates nothing extra, and
    reading stops once the output passes ``expected``. Bytes after the frame are read as a further frame, so they
    either fail to decode or lengthen the output: both are refused.
    """
    dctx = zstandard.ZstdDecompressor(max_window_size=1 << max_window_log)
    reader = dctx.stream_reader(io.BytesIO(frame), read_size=_READ, read_across_frames=True)
    out = bytearray()
    try:
        while True:
            piece = reader.read(min(_CHUNK, expected + 1 - len(out)))
            if not piece:
                break
            out += piece
            if len(out) > expected:
                raise FrameError(f"decodes to more than the {expected:,} bytes the header implies")
    except zstandard.ZstdError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "invalid data"
        raise FrameError(f"is not valid zstd data ({first})") from None
    if len(out) != expected:
        raise FrameError(f"decodes to {len(out):,} bytes, the header implies {expected:,} (truncated or corrupt)")
    return out
