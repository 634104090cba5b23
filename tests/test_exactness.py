"""The README's exactness claims, each tested at the exactness it claims (README "Conventions", "Score pass").

- The renderer, the score pass and the training forward composite the same image bit for bit: every compositor
  takes α = min(0.99, o·exp32(power)), so they make the same skip and stop decisions and the same float32 sums.
- :func:`splatpress.kernels.simd.exp32` is within 1.005 ulp of the exact exponential over a dense sweep of float32
  arguments (every 7th bit pattern) of the range the compositors need, and beyond it to its clamp at −87; above
  0 it gives 1, below −87 exp32(−87), and it never returns a subnormal or zero.
- :func:`splatpress.sh.sh_basis` is the renderer's SH (``computeColorFromSH`` in the forward, its transpose in the
  backward) on random directions for degrees 0–3, and equals the real spherical harmonics written out here from
  their closed forms (normalisation constants from √((2l+1)/4π·(l−|m|)!/(l+|m|)!), the reference rasterizer's
  signs), which are also orthonormal on the sphere by quadrature.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from splatpress import sh
from splatpress.kernels.simd import exp32
from splatpress.render import render
from splatpress.render.project import project, sh_color
from splatpress.render.project_backward import sh_backward
from splatpress.render.removal import score_camera
from splatpress.render.train_forward import forward
from tests.conftest import make_cameras, make_scene

# ------------------------------------------------------------------------------- bit-identical passes


@pytest.fixture(scope="module")
def frames():
    """Scenes with every SH degree and cameras of every kind (orbit, off-centre principal point, close-up)."""
    cams = make_cameras(96, 72)
    out = []
    for seed, degree in ((41, 3), (42, 1), (43, 0)):
        scene = make_scene(seed, 3000, degree)
        for name in ("orbit_000", "orbit_003", "offcentre", "closeup"):
            out.append((scene, cams[name]))
    return out


def test_training_forward_is_the_renderer_bit_for_bit(frames) -> None:
    for scene, cam in frames:
        ref = render(scene, cam)
        state = forward(scene, cam)
        assert np.array_equal(state.rgb.view(np.uint32), ref.rgb.view(np.uint32)), cam.name
        assert np.array_equal((np.float32(1.0) - state.final_t).view(np.uint32), ref.alpha.view(np.uint32))
        # and with a background, C + T·bg in float32 in both
        bg = np.array([0.2, 0.5, 0.9], np.float32)
        assert np.array_equal(forward(scene, cam, bg).rgb, render(scene, cam, background=bg).rgb), cam.name


@pytest.mark.parametrize("dense_row", [1, 17])
def test_score_pass_composites_the_renderer_bit_for_bit(frames, dense_row: int) -> None:
    """The score pass's squared error against the renderer's clamped image is exactly 0: a pixel one float32 ulp
    away would add its square (checked: one ulp moved in one pixel makes it non-zero). ``dense_row`` 1 sends every
    row through the 16-lane loop, 17 none."""
    for scene, cam in frames:
        shown = np.clip(render(scene, cam).rgb, 0.0, 1.0)
        assert (shown > 0.0).any()
        assert score_camera(scene, cam, shown, dense_row=dense_row).squared_error == 0.0, cam.name
    scene, cam = frames[0]
    shown = np.clip(render(scene, cam).rgb, 0.0, 1.0)
    y, x = np.argwhere(shown[..., 1] > 0.1)[0]
    shown[y, x, 1] = np.nextafter(shown[y, x, 1], np.float32(2.0))
    assert score_camera(scene, cam, shown, dense_row=dense_row).squared_error > 0.0


# ------------------------------------------------------------------------------------------------ exp32

_ULP_BOUND = 1.005
_EXP_MIN = math.log(1.0 / 255.0) - 1e-3  # the compositors need exp on [ln(1/255) − 10⁻³, 0]


@numba.njit(cache=True)
def _worst_ulp(xs):
    """max over xs of |exp32(x) − e^x| in float32 ulps of e^x (e^x in float64: 2⁻²⁹ of a float32 ulp), and where."""
    worst = 0.0
    at = 0.0
    for i in range(xs.shape[0]):
        x = xs[i]
        got = float(exp32(x))
        exact = math.exp(float(x))
        binade = math.frexp(exact)[1] - 1  # exact = m·2^binade, 1 ≤ m < 2
        err = abs(got - exact) / math.ldexp(1.0, binade - 23)
        if err > worst:
            worst = err
            at = float(x)
    return worst, at


def _bits(v: float) -> int:
    return int(np.array([v], np.float32).view(np.uint32)[0])


def _sweep(lo: float, hi: float, stride: int) -> tuple[float, float, int]:
    """Every ``stride``-th float32 bit pattern between the negative numbers ``lo`` and ``hi``, both included."""
    a, b = sorted((_bits(lo), _bits(hi)))
    worst, count = (0.0, 0.0), 0
    chunk = stride << 22  # a multiple of the stride: the sweep goes on across chunks at the same phase
    for start in range(a, b + 1, chunk):
        xs = np.arange(start, min(start + chunk, b + 1), stride, dtype=np.uint32).view(np.float32)
        worst = max(worst, _worst_ulp(xs))
        count += xs.size
    ends = np.array([lo, hi], np.float32)
    worst = max(worst, _worst_ulp(ends))
    return worst[0], worst[1], count


def test_exp32_within_its_ulp_bound_over_a_dense_sweep() -> None:
    # the compositors' range, every 7th float32 down to 2⁻²⁰ (17 million arguments), and each float32 near its ends
    worst, at, count = _sweep(-(2.0**-20), _EXP_MIN, 7)
    assert count > 1.5e7
    assert worst <= _ULP_BOUND, (worst, at)
    for centre in (_EXP_MIN, math.log(1.0 / 255.0), -1.0, -0.5):  # around the skip threshold and binade changes
        w = _sweep(math.nextafter(centre, 0.0) * (1 - 1e-4), centre * (1 + 1e-4), 1)
        assert w[0] <= _ULP_BOUND, (centre, w)
    # beyond it to the clamp, and small arguments down to the subnormals, more thinly
    thin = ((_EXP_MIN, -87.0, 61), (-(2.0**-20), -(2.0**-126), 4099), (-(2.0**-126), -(2.0**-149), 4099))
    for lo, hi, stride in thin:
        w = _sweep(lo, hi, stride)
        assert w[0] <= _ULP_BOUND, (lo, hi, w)


@numba.njit(cache=True)
def _exp32_of(xs):
    out = np.empty_like(xs)
    for i in range(xs.shape[0]):
        out[i] = exp32(xs[i])
    return out


def test_exp32_at_its_edges() -> None:
    f32 = np.float32
    tiny = np.array([0.0, -0.0, 2.0**-149, -(2.0**-149), -(2.0**-126), -(2.0**-25), -(2.0**-24)], f32)
    got = _exp32_of(tiny)
    # e^x rounds to 1 for |x| ≤ 2⁻²⁵; at −2⁻²⁴ the exact value lies just above 1 − 2⁻²⁴, its float32 neighbour
    assert got[:6].tolist() == [1.0] * 6
    assert got[6] in (f32(1.0), np.nextafter(f32(1.0), f32(0.0)))
    # above 0: 1 (the compositors skip power > 0 anyway)
    assert _exp32_of(np.array([2.0**-149, 1e-3, 1.0, 88.0, 1e30, np.inf], f32)).tolist() == [1.0] * 6
    # below the clamp at −87: exp32(−87), a normal float32 within the bound of e^−87; never subnormal or zero
    floor = _exp32_of(np.array([-87.0], f32))[0]
    assert abs(float(floor) - math.exp(-87.0)) <= _ULP_BOUND * math.ldexp(1.0, math.frexp(math.exp(-87.0))[1] - 24)
    low = _exp32_of(np.array([np.nextafter(f32(-87.0), f32(-100.0)), -88.0, -104.0, -150.0, -1e30, -np.inf], f32))
    assert np.all(low == floor) and floor >= np.finfo(f32).tiny
    everywhere = _exp32_of(np.arange(_bits(-0.0), _bits(-200.0), 9973, dtype=np.uint32).view(f32))
    assert np.all(everywhere >= np.finfo(f32).tiny) and np.all(everywhere <= 1.0)


# ----------------------------------------------------------------------------------------- sh_basis

@numba.njit(cache=True)
def _renderer_sh(coeffs, dirs):
    """The renderer's computeColorFromSH (forward) and its SH gradient (backward, ∂L/∂c = 1) per row."""
    n, m = coeffs.shape[0], coeffs.shape[1]
    colours = np.empty((n, 3), np.float32)
    g_sh = np.zeros((n, m, 3), np.float32)
    g_dir = np.empty((n, 3))
    for i in range(n):
        x, y, z = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        sh_color(coeffs, i, m, x, y, z, colours)
        gx, gy, gz = sh_backward(coeffs, i, m, x, y, z, 1.0, 1.0, 1.0, g_sh)
        g_dir[i, 0] = gx
        g_dir[i, 1] = gy
        g_dir[i, 2] = gz
    return colours, g_sh, g_dir


def _random_dirs(rng: np.random.Generator, n: int) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_sh_basis_is_the_renderers_sh(degree: int) -> None:
    rng = np.random.default_rng(degree)
    m = (degree + 1) ** 2
    n = 4000
    dirs = _random_dirs(rng, n)
    coeffs = rng.normal(0.0, 0.5, (n, m, 3)).astype(np.float32)
    colours, g_sh, g_dir = _renderer_sh(coeffs, dirs)
    basis = sh.sh_basis(dirs, degree)
    assert basis.shape == (n, m)
    want = np.maximum(np.einsum("nk,nkc->nc", basis, coeffs.astype(np.float64)) + 0.5, 0.0)
    assert (want == 0.0).any() and (want > 0.0).any()  # the clamp at 0 is exercised
    np.testing.assert_allclose(colours, want, rtol=6e-8, atol=1e-12)  # the float32 rounding of the colour
    np.testing.assert_allclose(g_sh, np.repeat(basis[:, :, None], 3, axis=2), rtol=6e-8, atol=1e-12)
    # ∂(SH(d)·L)/∂d summed over the channels, the basis's polynomials differentiated by central differences
    h = 1e-6
    fd = np.empty((n, 3))
    total = coeffs.astype(np.float64).sum(axis=2)
    for a in range(3):
        step = np.zeros(3)
        step[a] = h
        fd[:, a] = ((sh.sh_basis(dirs + step, degree) - sh.sh_basis(dirs - step, degree)) * total).sum(1) / (2 * h)
    np.testing.assert_allclose(g_dir, fd, rtol=0, atol=1e-7 * max(1.0, np.abs(fd).max()))


def test_sh_basis_is_the_renderers_sh_through_projection() -> None:
    """End to end: the colours :func:`project` stores are sh_basis at d = normalize(μ − camera centre)."""
    scene = make_scene(44, 3000, 3)
    cam = make_cameras(96, 72)["offcentre"]
    proj = project(scene, cam)
    drawn = proj.radii > 0
    assert drawn.sum() > 500
    d = scene.means.astype(np.float64) - cam.center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    want = np.maximum(np.einsum("nk,nkc->nc", sh.sh_basis(d, 3), scene.sh.astype(np.float64)) + 0.5, 0.0)
    np.testing.assert_allclose(proj.colors[drawn], want[drawn], rtol=0, atol=2e-6)


def _closed_form_sh(d: np.ndarray) -> np.ndarray:
    """The 16 real spherical harmonics of degree ≤ 3 at unit directions, from their textbook closed forms.

    K_l^m = √((2l+1)/(4π)·(l−|m|)!/(l+|m|)!), times √2 for m ≠ 0, times the associated Legendre polynomial; the
    order is m = −l … l and the signs are those of the reference rasterizer: (−1)^m, the Condon–Shortley phase.
    P_l^|m| is written without that phase, in cos θ = z and sin θ times cos mφ / sin mφ as polynomials in x, y;
    the terms are in 3z² − 1 and 5z² − 1 (the unit sphere), not as :mod:`splatpress.sh` writes them."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    pi = math.pi

    def k(l: int, m: int) -> float:
        return math.sqrt((2 * l + 1) / (4 * pi) * math.factorial(l - abs(m)) / math.factorial(l + abs(m)))

    s2 = math.sqrt(2.0)
    cols = [
        np.full(x.shape, k(0, 0)),
        -s2 * k(1, 1) * y, k(1, 0) * z, -s2 * k(1, 1) * x,
        s2 * k(2, 2) * 3 * 2 * x * y,                    # P_2^2 = 3 sin²θ, sin 2φ sin²θ = 2xy
        -s2 * k(2, 1) * 3 * z * y,                       # P_2^1 = 3 cos θ sin θ
        k(2, 0) * 0.5 * (3 * z * z - 1),
        -s2 * k(2, 1) * 3 * z * x,
        s2 * k(2, 2) * 3 * (x * x - y * y),
        -s2 * k(3, 3) * 15 * y * (3 * x * x - y * y),    # P_3^3 = 15 sin³θ, sin 3φ sin³θ = y(3x² − y²)
        s2 * k(3, 2) * 15 * z * 2 * x * y,               # P_3^2 = 15 cos θ sin²θ
        -s2 * k(3, 1) * 1.5 * (5 * z * z - 1) * y,       # P_3^1 = 3/2 (5cos²θ − 1) sin θ
        k(3, 0) * 0.5 * (5 * z ** 3 - 3 * z),
        -s2 * k(3, 1) * 1.5 * (5 * z * z - 1) * x,
        s2 * k(3, 2) * 15 * z * (x * x - y * y),
        -s2 * k(3, 3) * 15 * x * (x * x - 3 * y * y),
    ]
    return np.stack(cols, axis=1)


def test_sh_basis_is_the_closed_form_real_sh() -> None:
    dirs = _random_dirs(np.random.default_rng(5), 5000)
    want = _closed_form_sh(dirs)
    for degree in range(4):
        m = (degree + 1) ** 2
        np.testing.assert_allclose(sh.sh_basis(dirs, degree), want[:, :m], rtol=0, atol=1e-14)
    # the constants of the reference (as DESIGN lists them) are these normalisations
    assert sh.C0 == pytest.approx(1 / (2 * math.sqrt(math.pi)), rel=1e-15)
    assert sh.C1 == pytest.approx(math.sqrt(3 / (4 * math.pi)), rel=1e-15)


def test_sh_basis_is_orthonormal_on_the_sphere() -> None:
    """∫ Y_i Y_j dΩ = δ_ij by Gauss–Legendre in cos θ times the trapezoid rule in φ (exact for these degrees)."""
    nodes, weights = np.polynomial.legendre.leggauss(8)
    phi = np.arange(16) * (2 * math.pi / 16)
    ct, ph = np.meshgrid(nodes, phi, indexing="ij")
    st = np.sqrt(1 - ct ** 2)
    dirs = np.stack([st * np.cos(ph), st * np.sin(ph), ct], axis=-1).reshape(-1, 3)
    w = (weights[:, None] * np.full(phi.shape, 2 * math.pi / 16)[None]).reshape(-1)
    Y = sh.sh_basis(dirs, 3)
    np.testing.assert_allclose((Y.T * w) @ Y, np.eye(16), atol=1e-12)
