"""A twin of splatpress.codec.context_coding's encoders, written apart from the kernels: Python integers, models
in dictionaries keyed by what they model (never by a flat index), the binarization spelled out value by value
from the module docstring. Equal bytes from the twin and the kernels mean the kernels index the models the
docstring describes and run the range coder it specifies."""

from __future__ import annotations

import numpy as np

ONE, HALF, LIMIT = 1 << 16, 1 << 15, 30


class Models:
    """Adaptive bit models, created at ½ on first use, keyed by any tuple."""

    def __init__(self) -> None:
        self.p: dict[tuple, int] = {}
        self.n: dict[tuple, int] = {}

    def prob(self, key: tuple) -> int:
        return self.p.setdefault(key, HALF)

    def update(self, key: tuple, bit: int) -> None:
        p, n = self.prob(key), self.n.get(key, 0)
        rate = ONE // (n + 2)
        self.p[key] = p + ((ONE - p) * rate >> 16) if bit == 0 else p - (p * rate >> 16)
        self.n[key] = min(n + 1, LIMIT)


class RangeEncoder:
    """LZMA's range encoder (low, range, cache, pending bytes) with 16-bit probabilities."""

    def __init__(self) -> None:
        self.low, self.range, self.cache, self.pending = 0, (1 << 32) - 1, 0, 1
        self.out = bytearray()
        self.models = Models()

    def _shift_low(self) -> None:
        if self.low < 0xFF000000 or self.low >= 1 << 32:
            carry = self.low >> 32
            byte = self.cache
            while self.pending:
                self.out.append((byte + carry) & 0xFF)
                byte = 0xFF
                self.pending -= 1
            self.cache = (self.low >> 24) & 0xFF
        self.pending += 1
        self.low = (self.low & 0xFFFFFF) << 8

    def bit(self, key: tuple, bit: int) -> None:
        bound = (self.range >> 16) * self.models.prob(key)
        if bit:
            self.low += bound
            self.range -= bound
        else:
            self.range = bound
        self.models.update(key, bit)
        while self.range < 1 << 24:
            self.range <<= 8
            self._shift_low()

    def finish(self) -> bytes:
        for _ in range(5):
            self._shift_low()
        return bytes(self.out)


def _level(m: int) -> int:
    if m < 2:
        return m
    bl = m.bit_length()
    return min(2 * (bl - 1) + ((m >> (bl - 2)) & 1), 23)


def _sign(v: int) -> int:
    return 0 if v == 0 else (1 if v > 0 else 2)


def encode_values(values: np.ndarray, width: int, signed: bool) -> bytes:
    v = [[int(x) for x in row] for row in np.asarray(values).reshape(values.shape[0], -1)]
    emax = 8 * width
    depth = max(1, (emax - 1).bit_length())
    enc = RangeEncoder()
    group = 3 if len(v[0]) > 3 and len(v[0]) % 3 == 0 else 1
    for j, row in enumerate(v):
        for c, x in enumerate(row):
            if group > 1:
                g = c // group
                members = range(g * group, (g + 1) * group)
                if c % group == 0:
                    above = int(j > 0 and any(v[j - 1][k] for k in members))
                    left = int(g > 0 and any(row[k - group] for k in members))
                    enc.bit(("group", g, above, left), int(any(row[k] for k in members)))
                if not any(row[k] for k in members):
                    continue
            a = _level(abs(v[j - 1][c])) if j else 0
            b = 1 + min(abs(row[c - 1]).bit_length(), 6) if c else 0
            m = abs(x)
            enc.bit(("zero", c, a, b), int(m != 0))
            if not m:
                continue
            e = m.bit_length()
            node = 1
            for level in reversed(range(depth)):
                bit = ((e - 1) >> level) & 1
                enc.bit(("length", c, a, b, node), bit)
                node = 2 * node + bit
            bits = [(m >> k) & 1 for k in range(e - 2, -1, -1)]  # below the leading one, highest first
            for t, bit in enumerate(bits):
                if t == 0:
                    enc.bit(("top", c, a, b, e), bit)
                elif t == 1:
                    enc.bit(("second", c, a, b, e, bits[0]), bit)
                else:
                    enc.bit(("low", c, e, e - 2 - t), bit)
            if signed:
                sa = _sign(v[j - 1][c]) if j else 0
                sb = _sign(row[c - 1]) if c else 0
                enc.bit(("sign", c, sa, sb), int(x < 0))
    return enc.finish()


def encode_octree(occupancy: np.ndarray) -> bytes:
    """Depth-first occupancy bytes, given (depth capped at 15, parent's child count): a flag "one child"; then
    that child's octant in 3 bits, high first; else a flag "leaf", and for two children or more the byte's 8 bits,
    octant 0 first, each given the bits so far. Depths from an explicit stack of the children still to visit."""
    enc = RangeEncoder()
    stack: list[list[int]] = []  # per open level: [children left, the parent's child count]
    for byte in (int(b) for b in occupancy):
        ctx = (min(len(stack), 15), stack[-1][1] if stack else 0)
        children = bin(byte).count("1")
        enc.bit(("one child", *ctx), int(children == 1))
        if children == 1:
            octant = byte.bit_length() - 1
            prefix = ()
            for bit in ((octant >> 2) & 1, (octant >> 1) & 1, octant & 1):
                enc.bit(("octant", *ctx, prefix), bit)
                prefix += (bit,)
        else:
            enc.bit(("leaf", *ctx), int(children == 0))
            prefix = ()
            for i in range(8 if children else 0):
                bit = (byte >> i) & 1
                enc.bit(("occupancy", *ctx, prefix), bit)
                prefix += (bit,)
        if stack:
            stack[-1][0] -= 1
        if byte:
            count = bin(byte).count("1")
            stack.append([count, count])
        while stack and stack[-1][0] == 0:
            stack.pop()
    return enc.finish()
