"""Context-modelled coding of the octree's occupancy bytes (depth first), over :mod:`.rangecoder`.

Each node is coded given (its depth, capped at 15; its parent's child count) as in the G-PCC occupancy coder,
where deep levels are denser than shallow ones: a flag "one child" (most nodes of a tree whose leaves hold single
splats), then that child's octant in 3 bits, high bit first, each given the bits so far; else a flag "leaf", and
for two children or more the byte's 8 bits, octant 0 first, each given the bits so far.

Specified by this docstring and :mod:`.rangecoder` to the bit, as :mod:`.context_coding` specifies the values'
models; ``docs/format.md`` spells both out for other implementations.
"""

from __future__ import annotations

import numba
import numpy as np

from splatpress.codec.context_coding import ERR_PAST_END, OK
from splatpress.codec.octree import MAX_DEPTH, _popcount
from splatpress.codec.rangecoder import decode_bit, decoder_start, encode_bit, encoder_finish, encoder_state, new_models

#: Depths with models of their own; deeper nodes share the last.
OCTREE_DEPTHS = 16


@numba.njit(cache=True, nogil=True)
def _octree_walk(d: int, byte: int, remaining: np.ndarray, parent: np.ndarray) -> int:
    """The depth of the node after one at depth ``d`` with occupancy ``byte`` in the depth-first order."""
    if byte != 0 and d < MAX_DEPTH:
        pc = _popcount(byte)
        remaining[d + 1] = pc
        parent[d + 1] = pc
        d += 1
    else:
        while d > 0 and remaining[d] == 0:
            d -= 1
    if d > 0:
        remaining[d] -= 1
    return d


@numba.njit(cache=True, nogil=True)
def _octree_context(d: int, parent: np.ndarray) -> int:
    return (min(d, OCTREE_DEPTHS - 1) * 9 + (parent[d] if d > 0 else 0)) * 512


@numba.njit(cache=True, nogil=True)
def _encode_octree(occ: np.ndarray, models: np.ndarray, out: np.ndarray) -> int:
    remaining = np.zeros(MAX_DEPTH + 2, np.int64)
    parent = np.zeros(MAX_DEPTH + 2, np.int64)
    st = encoder_state()
    d = 0
    for k in range(occ.shape[0]):
        byte = np.int64(occ[k])
        base = _octree_context(d, parent)
        pc = _popcount(byte)
        encode_bit(st, out, models, base, 1 if pc == 1 else 0)
        if pc == 1:
            idx = 0
            while ((byte >> idx) & 1) == 0:
                idx += 1
            t = 1
            for level in range(2, -1, -1):
                bit = (idx >> level) & 1
                encode_bit(st, out, models, base + 16 + t, bit)
                t = 2 * t + bit
        else:
            encode_bit(st, out, models, base + 1, 1 if pc == 0 else 0)
            if pc != 0:
                t = 1
                for i in range(8):
                    bit = (byte >> i) & 1
                    encode_bit(st, out, models, base + 256 + t, bit)
                    t = 2 * t + bit
        d = _octree_walk(d, byte, remaining, parent)
    return encoder_finish(st, out)


@numba.njit(cache=True, nogil=True)
def _decode_octree(frame: np.ndarray, nodes: int, models: np.ndarray) -> tuple[int, np.ndarray]:
    occ = np.zeros(nodes, np.uint8)
    remaining = np.zeros(MAX_DEPTH + 2, np.int64)
    parent = np.zeros(MAX_DEPTH + 2, np.int64)
    code, rng, pos = decoder_start(frame)
    d = 0
    for k in range(nodes):
        if pos > frame.shape[0] + 8:
            return ERR_PAST_END, occ
        base = _octree_context(d, parent)
        single, code, rng, pos = decode_bit(frame, code, rng, pos, models, base)
        byte = 0
        if single == 1:
            t = 1
            for _ in range(3):
                bit, code, rng, pos = decode_bit(frame, code, rng, pos, models, base + 16 + t)
                t = 2 * t + bit
            byte = 1 << (t - 8)
        else:
            leaf, code, rng, pos = decode_bit(frame, code, rng, pos, models, base + 1)
            if leaf == 0:
                t = 1
                for i in range(8):
                    bit, code, rng, pos = decode_bit(frame, code, rng, pos, models, base + 256 + t)
                    t = 2 * t + bit
                    byte |= bit << i
        occ[k] = byte
        d = _octree_walk(d, byte, remaining, parent)
    if pos > frame.shape[0]:
        return ERR_PAST_END, occ
    return OK, occ


def _octree_models() -> np.ndarray:
    return new_models(OCTREE_DEPTHS * 9 * 512)


def encode_octree(occupancy: np.ndarray) -> bytes | None:
    """The context-coded frame of the depth-first occupancy bytes; None when longer than the bytes themselves."""
    occ = np.ascontiguousarray(occupancy, dtype=np.uint8).reshape(-1)
    if occ.size == 0:
        return None
    models = _octree_models()
    cap = occ.shape[0] + 64
    out = np.empty(cap, np.uint8)
    length = _encode_octree(occ, models, out)
    return None if length > cap else out[:length].tobytes()


def decode_octree(frame: bytes | memoryview, nodes: int) -> np.ndarray:
    """Inverse of :func:`encode_octree`: ``nodes`` occupancy bytes (uint8). ValueError for a frame read past its
    end; the tree's structure is checked by the octree decoder."""
    models = _octree_models()
    status, occ = _decode_octree(np.frombuffer(frame, dtype=np.uint8), nodes, models)
    if status != OK:
        raise ValueError("the coded occupancy ends before the last node (truncated)")
    return occ
