"""The per-pixel compositing step every pass inlines (``splatpress.render.pixel``) against the reference 3DGS
rasterizer's rule (Kerbl et al. 2023, ``renderCUDA``; thesis Eq. 3.4–3.6): power = −½(a·dx² + c·dy²) − b·dx·dy,
skip if power > 0; α = min(0.99, o·exp(power)), skip if α < 1/255; stop before a splat that would bring
T·(1 − α) below 1e-4. The literal values below are the reference's, written here independently of the module."""

from __future__ import annotations

import math

import numpy as np

from splatpress.render import pixel

F32 = np.float32


def test_thresholds_are_design_section_3():
    assert pixel.ALPHA_MAX.dtype == np.float32 and pixel.ALPHA_MAX == F32(0.99)
    assert pixel.ALPHA_MIN.dtype == np.float32 and pixel.ALPHA_MIN == F32(1.0 / 255.0)
    assert pixel.T_STOP.dtype == np.float32 and pixel.T_STOP == F32(1e-4)


def test_power_is_the_conic_quadratic():
    ca, cb, cc = F32(0.7), F32(-0.2), F32(1.3)
    mx, my, px, py = F32(10.25), F32(4.5), F32(12.0), F32(3.0)
    dx, dy = 10.25 - 12.0, 4.5 - 3.0
    expected = -0.5 * (0.7 * dx * dx + 1.3 * dy * dy) - (-0.2) * dx * dy
    got = pixel.gaussian_power(mx, my, ca, cb, cc, px, py)
    assert math.isclose(float(got), expected, rel_tol=1e-6)
    assert got == pixel.power_at(ca, cb, cc, F32(mx - px), F32(my - py))


def test_alpha_clamps_at_099_and_skips_below_1_over_255():
    assert pixel.splat_alpha(F32(1.0), F32(0.0)) == F32(0.99)  # o·G = 1 is clamped
    assert pixel.splat_alpha_lanes(F32(1.0), F32(0.0)) == F32(0.99)
    assert pixel.alpha_clamped(F32(0.99)) and not pixel.alpha_clamped(F32(0.98))
    half = pixel.splat_alpha(F32(0.8), F32(math.log(0.5)))
    assert math.isclose(float(half), 0.4, rel_tol=1e-6)
    assert pixel.splat_alpha(F32(0.8), F32(-1.5)) == pixel.splat_alpha_lanes(F32(0.8), F32(-1.5))
    just_below = np.nextafter(F32(1.0 / 255.0), F32(0.0))
    assert not pixel.composited(F32(-1.0), just_below)
    assert pixel.composited(F32(-1.0), F32(1.0 / 255.0))
    assert not pixel.composited(F32(1e-7), F32(0.5))  # power > 0: skipped whatever α
    assert pixel.composited(F32(0.0), F32(0.5))


def test_stop_before_the_splat_that_takes_t_below_1e_4():
    alpha = F32(0.99)
    for t, stop in ((F32(0.02), False), (F32(0.005), True)):  # T·(1 − α) = 2e-4, 5e-5
        t_next = pixel.transmit(t, alpha)
        assert t_next == F32(t * (F32(1.0) - alpha))
        assert pixel.stops(t_next) == stop
    assert pixel.stops(np.nextafter(F32(1e-4), F32(0.0)))
    assert not pixel.stops(F32(1e-4))
    assert pixel.blend_weight(alpha, F32(0.3)) == F32(alpha * F32(0.3))


def test_lifted_stop_is_the_stop_after_dividing_by_one_minus_alpha():
    # removing a splat of α divides the later T by (1 − α): T/(1 − α) < 1e-4 ⇔ T < 1e-4·(1 − α)
    assert pixel.lifted_stop(F32(0.5)) == F32(F32(1e-4) * F32(0.5))
    assert pixel.lifted_stop(F32(0.0)) == F32(1e-4)
