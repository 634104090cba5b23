"""The renderer's backward pass against two independent references (Kerbl et al. 2023, App. A; DESIGN §3).

For L = Σ w·image with fixed random weights w, ∂L/∂(means, log-scales, quaternions, opacity logits, SH) from
:func:`splatpress.render.backward.backward` must match, with relative error ‖g − g_ref‖/‖g_ref‖ ≤ 1e-3 per
parameter group,

1. PyTorch autograd through the dense brute-force float64 twin of ``torch_twin.py``, and
2. central finite differences of the float64 numpy twin of ``twins.py`` along a random direction per group
   (step 1e-8; the step is halved once to prove no compositing decision flipped inside the difference).

The scenes are built so that every non-smooth rule of the forward is exercised: opaque stacked splats (the 0.99
clamp and the T·(1 − α) < 1e-4 stop), the α < 1/255 skip at every splat's edge, colours clamped at 0, splats
beyond the Jacobian clamp, SH degrees 1 and 3, a background colour and an off-centre principal point.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import tests.twins.torch_render as torch_twin
from splatpress.render import render
from splatpress.render.backward import backward
from splatpress.render.train_forward import forward
from splatpress.scene import GaussianScene
from tests.conftest import make_cameras, make_scene
from tests.thread_counts import numba_threads
from tests.twins.numpy_render import twin_composite, twin_project

GROUPS = ("means", "log_scales", "quats", "opacity_logits", "sh")
REL_TOL = 1e-3


def gradient_scene(seed: int, degree: int) -> GaussianScene:
    """A 260-splat scene with stress cases added to :func:`conftest.make_scene`'s random ones."""
    base = make_scene(seed, 240, degree)
    rng = np.random.default_rng(seed + 100)
    m = (degree + 1) ** 2
    extra_means, extra_scales, extra_logits, extra_sh = [], [], [], []
    # opaque stack at the centre: α hits the 0.99 clamp, and pixels stop (T < 1e-4) after a few layers
    for k in range(6):
        extra_means.append(rng.normal(0.0, 0.05, 3))
        extra_scales.append(np.log([0.18, 0.15, 0.12]) + rng.normal(0, 0.1, 3))
        extra_logits.append(6.0 + k * 0.3)
        sh = rng.normal(0.0, 0.3, (m, 3))
        extra_sh.append(sh)
    # colours below zero (the clamp at 0)
    for _ in range(6):
        extra_means.append(rng.normal(0.0, 0.4, 3))
        extra_scales.append(np.log([0.1, 0.1, 0.1]))
        extra_logits.append(1.0)
        sh = rng.normal(0.0, 0.1, (m, 3))
        sh[0] = [-3.0, 1.0, -2.5]
        extra_sh.append(sh)
    # large splats around the scene, some off screen with centres beyond the Jacobian clamp
    for _ in range(8):
        d = rng.normal(size=3)
        extra_means.append(2.2 * d / np.linalg.norm(d))
        extra_scales.append(np.log([0.6, 0.4, 0.5]))
        extra_logits.append(0.5)
        extra_sh.append(rng.normal(0.0, 0.3, (m, 3)))
    n = len(extra_means)
    quats = rng.normal(size=(n, 4))
    return GaussianScene(
        np.concatenate([base.means, np.array(extra_means)]),
        np.concatenate([base.log_scales, np.array(extra_scales)]),
        np.concatenate([base.quats, quats]),
        np.concatenate([base.opacity_logits, np.array(extra_logits)]),
        np.concatenate([base.sh, np.array(extra_sh)]),
    )


CASES = {
    "deg3-orbit": (21, 3, "orbit_001", None),
    "deg3-offcentre-bg": (22, 3, "offcentre", (0.2, 0.5, 0.9)),
    "deg1-closeup": (23, 1, "closeup", None),
    "deg3-orbit-bg": (24, 3, "orbit_003", (1.0, 0.3, 0.0)),
}


def _setup(key: str):
    seed, degree, cam_name, bg = CASES[key]
    scene = gradient_scene(seed, degree)
    camera = make_cameras(64, 48)[cam_name]
    background = None if bg is None else np.asarray(bg, np.float32)
    weights = np.random.default_rng(seed).normal(size=(camera.height, camera.width, 3)).astype(np.float32)
    return scene, camera, background, weights


def _numba_grads(scene, camera, background, weights):
    state = forward(scene, camera, background)
    g = backward(state, scene, weights)
    return state, {name: getattr(g, name).astype(np.float64) for name in GROUPS}


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


@pytest.fixture(scope="module")
def torch_results():
    """Per case: numba gradients, autograd gradients through the torch twin, and coverage counts."""
    out = {}
    for key in CASES:
        scene, camera, background, weights = _setup(key)
        state, g_numba = _numba_grads(scene, camera, background, weights)
        twin = twin_project(scene, camera)
        params = {name: torch.tensor(getattr(scene, name).astype(np.float64), requires_grad=True)
                  for name in GROUPS}
        stats: dict[str, int] = {}
        img = torch_twin.render(params, camera, twin, background, stats)
        loss = (img * torch.tensor(weights.astype(np.float64))).sum()
        loss.backward()
        g_torch = {name: params[name].grad.numpy() for name in GROUPS}
        out[key] = SimpleNamespace(scene=scene, camera=camera, background=background, weights=weights,
                                   state=state, g_numba=g_numba, g_torch=g_torch, image=img.detach().numpy(),
                                   twin=twin, stats=stats)
    return out


@pytest.mark.parametrize("key", list(CASES))
def test_forward_matches_renderer_and_twin(torch_results, key: str) -> None:
    """The training forward pass renders the image of :func:`splatpress.render.render` bit for bit (both take α
    from the same float32 exp, README "Conventions"), and that of both twins to their float64 precision."""
    r = torch_results[key]
    ref = render(r.scene, r.camera, background=r.background)
    assert np.array_equal(r.state.rgb.view(np.uint32), ref.rgb.view(np.uint32))
    assert np.array_equal((np.float32(1.0) - r.state.final_t).view(np.uint32), ref.alpha.view(np.uint32))
    np.testing.assert_allclose(r.state.rgb, r.image, atol=1e-5, rtol=0)
    twin = twin_composite(r.twin, r.camera.width, r.camera.height, r.background)
    np.testing.assert_allclose(r.image, twin.rgb, atol=1e-12, rtol=0)
    np.testing.assert_allclose(1.0 - r.state.final_t, twin.alpha, atol=1e-5, rtol=0)


def test_scenes_exercise_every_rule(torch_results) -> None:
    """Coverage: together the cases hit the 0.99 clamp, the stop, the 1/255 skip, colours clamped at 0 and the
    Jacobian clamp, so the gradient checks below cover every branch of the backward."""
    totals: dict[str, int] = {}
    for r in torch_results.values():
        for name, count in r.stats.items():
            totals[name] = totals.get(name, 0) + count
    print("\nrule counts over the cases:", totals)
    assert all(count > 0 for count in totals.values()), totals


@pytest.mark.parametrize("key", list(CASES))
def test_gradients_match_torch_autograd(torch_results, key: str) -> None:
    r = torch_results[key]
    errors = {name: _rel(r.g_numba[name], r.g_torch[name]) for name in GROUPS}
    print(f"\n{key}: relative error vs autograd " + ", ".join(f"{k} {v:.2e}" for k, v in errors.items()))
    for name, err in errors.items():
        assert np.linalg.norm(r.g_torch[name]) > 0, name
        assert err <= REL_TOL, (name, err)


def _twin_loss(arrays: dict[str, np.ndarray], camera, background, weights) -> float:
    scene = SimpleNamespace(**arrays)
    proj = twin_project(scene, camera)
    return float((twin_composite(proj, camera.width, camera.height, background).rgb * weights).sum())


@pytest.mark.parametrize("key", ["deg3-orbit", "deg3-offcentre-bg", "deg1-closeup"])
def test_gradients_match_finite_differences(torch_results, key: str) -> None:
    """Directional central differences of the float64 numpy twin: (L(θ + εv) − L(θ − εv))/2ε = ∇L·v."""
    r = torch_results[key]
    base = {name: getattr(r.scene, name).astype(np.float64) for name in GROUPS}
    rng = np.random.default_rng(7)
    errors = {}
    for name in GROUPS:
        v = rng.normal(size=base[name].shape)
        estimates = []
        for eps in (1e-8, 5e-9):
            plus = dict(base, **{name: base[name] + eps * v})
            minus = dict(base, **{name: base[name] - eps * v})
            estimates.append((_twin_loss(plus, r.camera, r.background, r.weights)
                              - _twin_loss(minus, r.camera, r.background, r.weights)) / (2 * eps))
        fd = estimates[0]
        assert math.isclose(estimates[0], estimates[1], rel_tol=1e-4, abs_tol=1e-6), (name, estimates)
        analytic = float((r.g_numba[name] * v).sum())
        errors[name] = abs(analytic - fd) / max(abs(fd), 1e-300)
        # the autograd twin agrees with the differences too, so both references are checked against each other
        assert abs(float((r.g_torch[name] * v).sum()) - fd) <= 1e-4 * max(abs(fd), 1e-12), name
    print(f"\n{key}: relative error vs finite differences " + ", ".join(f"{k} {v:.2e}" for k, v in errors.items()))
    for name, err in errors.items():
        assert err <= REL_TOL, (name, err)


def test_backward_is_deterministic_across_thread_counts() -> None:
    """1 thread, then 2 (forced, :mod:`thread_counts`), then 1 again: the same image and gradients, bit for bit."""
    camera = make_cameras(200, 150)["orbit_002"]
    scene = make_scene(31, 4000, 3)
    weights = np.random.default_rng(0).normal(size=(150, 200, 3)).astype(np.float32)
    results = []
    for threads in (1, 2, 1):
        with numba_threads(threads):
            state = forward(scene, camera)
            g = backward(state, scene, weights)
        results.append((state.rgb, *(getattr(g, name) for name in GROUPS), g.means2d))
    for other in results[1:]:
        for a, b in zip(results[0], other, strict=True):
            assert np.array_equal(a, b)


def test_sh_degree_limit_zeroes_higher_bands() -> None:
    """A pass at a lower active degree renders and differentiates only the bands up to it."""
    scene, camera, background, weights = _setup("deg3-orbit")
    state = forward(scene, camera, sh_degree=1)
    g = backward(state, scene, weights)
    low = GaussianScene(scene.means, scene.log_scales, scene.quats, scene.opacity_logits, scene.sh[:, :4])
    np.testing.assert_array_equal(state.rgb, forward(low, camera).rgb)
    assert np.all(g.sh[:, 4:] == 0.0)
    np.testing.assert_allclose(g.sh[:, :4], backward(forward(low, camera), low, weights).sh, rtol=0, atol=0)
