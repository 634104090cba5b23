"""An adaptive binary range coder: the arithmetic coder under the context models of :mod:`.context_coding`.

The coder is the carry-less-by-cache range coder of LZMA (Igor Pavlov's public-domain LZMA SDK, ``RangeEnc`` /
``RangeDec``), chosen because its byte format is short to specify and has been ported to every language, so the
web decoder can follow it exactly; its probabilities are 16 bits wide instead of LZMA's 11, and each model adapts
at a rate that starts fast and settles:

- a model is a pair (p, n): p the probability of a 0 bit in units of 2⁻¹⁶ (1 ≤ p ≤ 65,535, starting at 32,768),
  n the bits it has seen, saturating at :data:`ADAPT_LIMIT`;
- coding a bit splits the range at ``bound = (range >> 16) · p`` (0: the low part, 1: the high part);
- the model then moves toward the bit by ``(target − p) · RATES[n] >> 16`` with ``RATES[n] = ⌊65,536 / (n + 2)⌋``:
  for its first bits that is the Krichevsky–Trofimov estimate (counts + ½), so a rarely used context pays little for
  learning, and beyond :data:`ADAPT_LIMIT` bits an exponential window of about that many bits follows drift.

Encoder state: ``low`` (33 bits), ``range`` (32 bits, starts at 2³² − 1), a cached byte and the count of pending
0xFF bytes; after each bit, while ``range < 2²⁴`` the range shifts left by 8 and the top byte of ``low`` goes out
through the cache (``shift_low``), which resolves carries. The encoder ends with five ``shift_low``. The decoder
reads five bytes into ``code`` (the first is always 0), compares ``code`` with ``bound`` for each bit, and shifts
in one byte per 8 bits of range; bytes past the end of the frame read as 0, and the caller refuses a frame the
decoder read past. Every operation is on integers below 2⁴⁰: equal input gives equal bytes on every platform.
"""

from __future__ import annotations

import numba
import numpy as np

PROB_BITS = 16
ONE = 1 << PROB_BITS
HALF = ONE >> 1
TOP = 1 << 24
MASK32 = (1 << 32) - 1
#: Bits after which a model's rate stops slowing: an exponential window of about this many bits.
ADAPT_LIMIT = 30
RATES = np.array([ONE // (n + 2) for n in range(ADAPT_LIMIT + 1)], np.int64)

# Encoder state slots (an int64 array, so that the njit helpers share it).
_LOW, _RANGE, _CACHE, _PENDING, _POS = 0, 1, 2, 3, 4


#: A model's state in one integer, p << 8 | n: one load and one store per coded bit, and half the cache lines.
_COUNT_BITS = 8
_COUNT_MASK = (1 << _COUNT_BITS) - 1


def new_models(count: int) -> np.ndarray:
    """``count`` fresh models (p = ½, n = 0), each a state p << 8 | n."""
    return np.full(count, HALF << _COUNT_BITS, np.int64)


@numba.njit(cache=True, nogil=True)
def encoder_state() -> np.ndarray:
    st = np.zeros(5, np.int64)
    st[_RANGE] = MASK32
    st[_PENDING] = 1
    return st


@numba.njit(cache=True, nogil=True)
def _shift_low(st: np.ndarray, out: np.ndarray) -> None:
    low = st[_LOW]
    if (low & MASK32) < 0xFF000000 or (low >> 32) != 0:
        carry = low >> 32
        temp = st[_CACHE]
        while True:
            pos = st[_POS]
            if pos < out.shape[0]:
                out[pos] = (temp + carry) & 0xFF
            st[_POS] = pos + 1
            temp = 0xFF
            st[_PENDING] -= 1
            if st[_PENDING] == 0:
                break
        st[_CACHE] = (low >> 24) & 0xFF
    st[_PENDING] += 1
    st[_LOW] = (low & 0x00FFFFFF) << 8


@numba.njit(cache=True, nogil=True, inline="always")
def _adapted(state: int, bit: int) -> int:
    """The state p << 8 | n after coding ``bit``, without a branch on it (the decoder's bits are coin flips a
    branch predictor cannot learn): p moves by ``up`` for a 0, by −``down`` for a 1."""
    p = state >> _COUNT_BITS
    n = state & _COUNT_MASK
    rate = RATES[n]
    up = ((ONE - p) * rate) >> PROB_BITS
    down = (p * rate) >> PROB_BITS
    return ((p + up - ((up + down) & -bit)) << _COUNT_BITS) | (n + (n < ADAPT_LIMIT))


@numba.njit(cache=True, nogil=True)
def encode_bit(st: np.ndarray, out: np.ndarray, models: np.ndarray, m: int, bit: int) -> None:
    """Code ``bit`` with model ``m`` and adapt the model."""
    rng = st[_RANGE]
    state = models[m]
    bound = (rng >> PROB_BITS) * (state >> _COUNT_BITS)
    if bit == 0:
        st[_RANGE] = bound
    else:
        st[_LOW] += bound
        st[_RANGE] = rng - bound
    models[m] = _adapted(state, bit)
    while st[_RANGE] < TOP:
        st[_RANGE] <<= 8
        _shift_low(st, out)


@numba.njit(cache=True, nogil=True)
def encoder_finish(st: np.ndarray, out: np.ndarray) -> int:
    """Flush; the number of bytes the frame needs (more than ``out`` holds: the caller's buffer was too small)."""
    for _ in range(5):
        _shift_low(st, out)
    return st[_POS]


@numba.njit(cache=True, nogil=True, inline="always")
def decoder_start(frame: np.ndarray) -> tuple[int, int, int]:
    """(code, range, bytes read) after the decoder's first five bytes."""
    code = 0
    for k in range(5):
        code = ((code << 8) | (np.int64(frame[k]) if k < frame.shape[0] else 0)) & MASK32
    return code, MASK32, 5


@numba.njit(cache=True, nogil=True, inline="always")
def decode_bit(frame: np.ndarray, code: int, rng: int, pos: int, models: np.ndarray,
               m: int) -> tuple[int, int, int, int]:
    """The next bit coded with model ``m`` and the decoder's new (code, range, bytes read); adapts the model as
    the encoder did. The state travels in scalars, not an array, so that it stays in registers."""
    state = models[m]
    bound = (rng >> PROB_BITS) * (state >> _COUNT_BITS)
    bit = np.int64(code >= bound)
    mask = -bit
    code -= bound & mask
    rng = bound + ((rng - 2 * bound) & mask)
    models[m] = _adapted(state, bit)
    while rng < TOP:
        rng <<= 8
        code = ((code << 8) | (np.int64(frame[pos]) if pos < frame.shape[0] else 0)) & MASK32
        pos += 1
    return bit, code, rng, pos
