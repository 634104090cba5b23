"""The compositing rule of the reference 3DGS rasterizer (Kerbl et al. 2023, ``renderCUDA``), written once
(thesis Eq. 3.4–3.6).

Per pixel x, front to back over the depth-ordered splats of its tile:

    power = −½(a·dx² + c·dy²) − b·dx·dy,  (dx, dy) = μ' − x             :func:`gaussian_power`
    α = min(0.99, o·exp(power))                                           :func:`splat_alpha`
    skip the splat where power > 0 or α < 1/255                           :func:`composited`
    T' = T·(1 − α); stop before the splat where T' < 1e-4                 :func:`transmit`, :func:`stops`
    otherwise c(x) += T·α·c_k and T ← T'                                  :func:`blend_weight`

in float32 and in the reference's operation order. Every pass inlines these helpers (``inline="always"``: numba
splices them into the caller's IR before type inference, so the caller's loops compile, and vectorise, as if
the lines were written there): the renderer (:mod:`splatpress.render.composite`), the training forward
(:mod:`splatpress.render.train_forward`) and backward (:mod:`splatpress.render.backward`), the score pass
(:mod:`splatpress.render.removal`) and the contribution pass (:mod:`splatpress.render.contribution`). They
therefore make the same decisions bit for bit, so contributions, ΔSE and gradients are those of the rendered image.

The scalar loops take the whole step at once (:func:`pixel_step`); the 16-lane loops, which need it as masks, and
the backward pass, which keeps α's factors for their derivatives, call the rules one by one.

What the passes keep apart is what they do with the step: the accumulators they blend into, how they walk the
pixels (16 lanes with masks, or one set bit at a time), and what they do at the stop (the score pass goes on past
it, :func:`lifted_stop`). Each says why beside its loop.
"""

from __future__ import annotations

import numba
import numpy as np

from splatpress.kernels.simd import exp32, exp32_call

F32 = np.float32
#: α is clamped to at most 0.99 (reference ``min(0.99f, con_o.w * exp(power))``): no splat is fully opaque.
ALPHA_MAX = F32(0.99)
#: A splat with α below 1/255 is skipped at that pixel (it could not change an 8-bit colour).
ALPHA_MIN = F32(1.0 / 255.0)
#: Compositing stops before the splat that would bring the transmittance T below 1e-4.
T_STOP = F32(1e-4)
_HALF = F32(0.5)
_ONE = F32(1.0)
_ZERO = F32(0.0)
#: Outcomes of :func:`pixel_step`.
SKIP = 0
STOP = 1
BLEND = 2


@numba.njit(cache=True, inline="always")
def power_at(ca, cb, cc, dx, dy):
    """The Gaussian's exponent −½(a·dx² + c·dy²) − b·dx·dy for the offset (dx, dy) = μ' − x of the pixel from the
    2D mean, conic (a, b, c), in the reference's float32 operation order."""
    return -_HALF * (ca * dx * dx + cc * dy * dy) - cb * dx * dy


@numba.njit(cache=True, inline="always")
def gaussian_power(mx, my, ca, cb, cc, px, py):
    """:func:`power_at` at pixel (px, py) for the 2D mean (mx, my)."""
    return power_at(ca, cb, cc, mx - px, my - py)


@numba.njit(cache=True, inline="always")
def clamp_alpha(raw):
    """α = min(0.99, o·G) from raw = o·G (the backward pass keeps G and raw for their derivatives)."""
    return min(ALPHA_MAX, raw)


@numba.njit(cache=True, inline="always")
def alpha_clamped(raw) -> bool:
    """Whether o·G is at or above the 0.99 clamp: there α does not depend on o or G."""
    return raw >= ALPHA_MAX


@numba.njit(cache=True, inline="always")
def splat_alpha(op, pw):
    """α = min(0.99, o·exp(power)) for branchy scalar loops: the exponential is a call (:func:`exp32_call`)."""
    return clamp_alpha(op * exp32_call(pw))


@numba.njit(cache=True, inline="always")
def splat_alpha_lanes(op, pw):
    """:func:`splat_alpha` for the branch-free 16-lane loops: the exponential inlined (:func:`exp32`), so that
    LLVM vectorises it. The same operations, so the same value."""
    return clamp_alpha(op * exp32(pw))


@numba.njit(cache=True, inline="always")
def composited(pw, alpha) -> bool:
    """The skip rule: the splat is composited at the pixel unless power > 0 or α < 1/255. Written with ``|`` (no
    branch), so it serves the 16-lane loops as a mask and the scalar loops as a test."""
    return not ((pw > _ZERO) | (alpha < ALPHA_MIN))


@numba.njit(cache=True, inline="always")
def transmit(t, alpha):
    """The transmittance after compositing a splat of ``alpha`` at transmittance ``t``: T·(1 − α)."""
    return t * (_ONE - alpha)


@numba.njit(cache=True, inline="always")
def stops(t_next) -> bool:
    """The stop rule: the pixel stops before the splat that would leave it at transmittance ``t_next`` < 1e-4
    (that splat is not composited)."""
    return t_next < T_STOP


@numba.njit(cache=True, inline="always")
def blend_weight(alpha, t):
    """The weight T·α of a composited splat: its colour's share of the pixel (and its contribution, Eq. 5.2)."""
    return alpha * t


@numba.njit(cache=True, inline="always")
def clip01(v: float) -> float:
    """A shown colour channel as it is displayed and scored: clamped to [0, 1]."""
    return min(1.0, max(0.0, v))


@numba.njit(cache=True, inline="always")
def lifted_stop(alpha):
    """The stop once a splat of ``alpha`` is removed, as a bound on the transmittances T it left in place:
    removing it divides every later T by (1 − α), so a later splat stops where T < 1e-4·(1 − α)."""
    return T_STOP * (_ONE - alpha)


@numba.njit(cache=True, inline="always")
def pixel_step(pw, op, gate, t):
    """The step of a splat of opacity ``op`` at a pixel of transmittance ``t`` where its exponent is ``pw``:
    ``(outcome, α, T·α, T')`` with outcome :data:`SKIP` (not composited: T unchanged), :data:`STOP` (the pixel stops
    before it) or :data:`BLEND` (composite with weight T·α, then T ← T'). For the scalar loops (the exponential is
    a call, :func:`splat_alpha`).

    ``gate`` is the splat's power bound (:func:`splatpress.render.binning.alpha_gate`): below it α < 1/255 for
    sure, so the exponential is skipped. Pixels taken from a row mask of ``power ≥ gate`` pass it already."""
    if pw < gate:
        return SKIP, _ZERO, _ZERO, t
    alpha = splat_alpha(op, pw)
    if not composited(pw, alpha):
        return SKIP, alpha, _ZERO, t
    t_next = transmit(t, alpha)
    if stops(t_next):
        return STOP, alpha, _ZERO, t_next
    return BLEND, alpha, blend_weight(alpha, t), t_next
