"""Small pieces that let the compositing loops vectorise: an exponential LLVM can vectorise, and bit scans.

Every compositor (the renderer, the score pass, the contribution pass, the training forward and backward) takes
α = min(0.99, o·exp(power)) from :func:`exp32`, so they all make the same decisions bit for bit, in their scalar
loops and in the renderer's 16-pixel vector loop alike: ΔSE and contributions are exact for the renderer's image,
and the colour fits fit the renderer's image. (In the training kernels' scalar loops libm's ``expf`` would be
somewhat faster; they take :func:`exp32` all the same, for the same decisions.)

:func:`exp32` is the classic Cody–Waite reduction exp(x) = 2ⁿ·exp(r), |r| ≤ ln2/2, with the degree-6 minimax
polynomial of the Cephes library's ``expf`` (S. L. Moshier, *Methods and Programs for Mathematical Functions*),
in float32 without branches. libm's ``expf`` is a call LLVM cannot vectorise: a row of 16 pixels cost 16 calls.
Scalar loops call :func:`exp32_call`, vector loops inline :func:`exp32`.
Measured over 2·10⁷ points of [−6, 0] (the compositors only need [ln(1/255) − 10⁻³, 0]): at most 1.005 ulp from
the exact value (libm: 0.50; CUDA's fast-math ``__expf`` is specified to 2 + ⌊1.16·|x|⌋ ulp).
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

F32 = np.float32
_LOG2E = F32(1.44269504088896341)
_LN2_HI = F32(0.693359375)  # ln 2 split so that n·_LN2_HI is exact for |n| < 2^11
_LN2_LO = F32(-2.12194440e-4)
_P0 = F32(1.9875691500e-4)
_P1 = F32(1.3981999507e-3)
_P2 = F32(8.3334519073e-3)
_P3 = F32(4.1665795894e-2)
_P4 = F32(1.6666665459e-1)
_P5 = F32(5.0000001201e-1)
_ONE = F32(1.0)
_ZERO = F32(0.0)
_LOWEST = F32(-87.0)  # 2^n stays a normal float32
_ROUNDER = F32(12582912.0)  # 1.5·2²³
_ROUNDER_BITS = 0x4B400000


@intrinsic
def _float32_from_bits(typingctx, bits):
    """The float32 whose IEEE bit pattern is the low 32 bits of an integer."""
    if not isinstance(bits, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        value = args[0]
        if signature.args[0].bitwidth > 32:
            value = builder.trunc(value, ir.IntType(32))
        elif signature.args[0].bitwidth < 32:
            value = builder.zext(value, ir.IntType(32))
        return builder.bitcast(value, ir.FloatType())

    return types.float32(bits), codegen


@intrinsic
def _bits_of_float32(typingctx, value):
    """The IEEE bit pattern of a float32, as an int32."""
    if value != types.float32:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(32))

    return types.int32(value), codegen


@numba.njit(cache=True, inline="always")
def exp32(x):
    """exp(x) in float32 for x ≤ 0 (arguments above 0 give 1, below −87 give exp(−87)); ≤ 1.005 ulp on [−6, 0].

    n = round(x·log2 e) by adding 1.5·2²³ (the sum's last bit is then the integer), so no float↔int conversion."""
    x = min(max(x, _LOWEST), _ZERO)
    shifted = x * _LOG2E + _ROUNDER
    n = shifted - _ROUNDER
    r = x - n * _LN2_HI
    r = r - n * _LN2_LO
    rr = r * r
    # Estrin's scheme: the same polynomial as Horner's rule in a shorter chain of dependent operations
    p = (_P5 + _P4 * r) + rr * (_P3 + _P2 * r) + (rr * rr) * (_P1 + _P0 * r)
    p = p * rr + r + _ONE
    return p * _float32_from_bits((_bits_of_float32(shifted) - _ROUNDER_BITS + 127) << 23)


@numba.njit(cache=True)
def exp32_call(x):
    """:func:`exp32` as a function call, for branchy scalar loops: inlined there, its arithmetic is scheduled
    ahead of the loop's branches, which made the renderer's scalar path slower than with a call. The same
    operations, so the same values."""
    return exp32(x)


@intrinsic
def lowest_bit(typingctx, value):
    """The index of the lowest set bit of a non-zero integer (LLVM ``cttz``: one instruction)."""
    if not isinstance(value, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        index = builder.cttz(args[0], ir.Constant(ir.IntType(1), 1))
        return context.cast(builder, index, signature.args[0], types.int64)

    return types.int64(value), codegen


@intrinsic
def popcount(typingctx, value):
    """The number of set bits of an integer (LLVM ``ctpop``)."""
    if not isinstance(value, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return context.cast(builder, builder.ctpop(args[0]), signature.args[0], types.int64)

    return types.int64(value), codegen
