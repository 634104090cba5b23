"""Colour compensation: the conjugate-gradient solve equals a dense least-squares solve built from the plain
renderer one splat at a time, finds colours the references were rendered with, leaves an exact scene alone, and is
deterministic for any thread count."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from splatpress.cameras import Camera
from splatpress.render import render
from splatpress.render.backward import colour_gradient
from splatpress.render.colour_pass import colour_pass
from splatpress.render.project import project
from splatpress.render.train_forward import forward
from splatpress.scene import GaussianScene
from splatpress.sh import C0
from splatpress.stages.colour_fit import fit_colours, with_colour_change
from splatpress.stages.colour_logs import LogArena
from splatpress.stages.scale_fit import reference_error
from tests.thread_counts import numba_threads


def _unclamped(scene: GaussianScene, seed: int) -> GaussianScene:
    """Degree 0, base colours in [0.2, 0.7]: colours never reach the clamp at 0, images stay under 1."""
    rng = np.random.default_rng(seed)
    dc = ((rng.uniform(0.2, 0.7, size=(scene.num_splats, 3)) - 0.5) / C0)[:, None, :]
    return replace(scene, sh=dc.astype(np.float32))


@pytest.fixture(scope="module")
def small(scene_factory: Callable[..., GaussianScene], camera_factory) -> tuple[GaussianScene, list[Camera]]:
    scene = _unclamped(scene_factory(31, n=80, degree=0), 1)
    return scene, list(camera_factory(20, 14, count=3).values())


def _views(scene: GaussianScene, cameras: list[Camera],
           background: np.ndarray | None = None) -> list[tuple[Camera, np.ndarray]]:
    return [(c, np.clip(render(scene, c, background).rgb, 0.0, 1.0)) for c in cameras]


def _weight_matrix(scene: GaussianScene, camera: Camera) -> np.ndarray:
    """W (pixels, splats): column k is the plain renderer's image of the scene with colour 1 on splat k only."""
    columns = []
    off = np.full((scene.num_splats, 1, 3), -0.5 / C0)
    for k in range(scene.num_splats):
        sh = off.copy()
        sh[k] = 0.5 / C0
        columns.append(render(replace(scene, sh=sh.astype(np.float32)), camera).rgb[..., 0].ravel())
    return np.stack(columns, axis=1).astype(np.float64)


def test_forward_colours_and_colour_gradient_are_the_weight_matrix_and_its_transpose(small) -> None:
    scene, cameras = small
    rng = np.random.default_rng(2)
    cam = cameras[1]
    w = _weight_matrix(scene, cam)
    x = rng.normal(0.0, 0.3, size=(scene.num_splats, 3))
    state = forward(scene, cam, colors=x)
    np.testing.assert_allclose(state.rgb.reshape(-1, 3), w @ x, atol=2e-6)
    u = rng.normal(size=state.rgb.shape)
    np.testing.assert_allclose(colour_gradient(state, u), w.T @ u.reshape(-1, 3), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="colors"):
        forward(scene, cam, colors=x[:-1])


@pytest.mark.parametrize("white", [False, True])
def test_the_colour_pass_is_the_weight_matrix_transposed(small, white: bool) -> None:
    """The fit's one pass per view against the dense weight matrix of the plain renderer: Wᵀ(ref − clip(C)), the
    columns' sums and the squared error for a reference; WᵀW·x for colours x on black; and against the training
    forward and colour backward, the other way to the same products."""
    scene, cameras = small
    rng = np.random.default_rng(6)
    background = np.ones(3, np.float32) if white else None
    cam = cameras[2]
    w = _weight_matrix(scene, cam)
    ref = rng.uniform(0.0, 1.0, size=(cam.height, cam.width, 3)).astype(np.float32)
    shown = np.clip(render(scene, cam, background).rgb, 0.0, 1.0).astype(np.float64)
    residual = (ref - shown).reshape(-1, 3)
    got = colour_pass(scene, cam, background=background, image=ref)
    np.testing.assert_allclose(got.transpose, w.T @ residual, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got.weight, w.sum(axis=0), rtol=1e-5, atol=1e-6)
    assert got.squared_error == pytest.approx(float((residual ** 2).sum()), rel=1e-6)
    x = rng.normal(0.0, 0.3, size=(scene.num_splats, 3))
    normal = colour_pass(scene, cam, colours=x)
    np.testing.assert_allclose(normal.transpose, w.T @ (w @ x), rtol=1e-5, atol=1e-5)
    state = forward(scene, cam, colors=x)
    np.testing.assert_allclose(normal.transpose, colour_gradient(state, state.rgb), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="colours"):
        colour_pass(scene, cam, colours=x[:-1])
    with pytest.raises(ValueError, match="reference image"):
        colour_pass(scene, cam, image=ref[:-1])


def test_the_colour_pass_grows_its_log_without_changing_a_bit(scene_factory, camera_factory) -> None:
    """A log too short for a tile is grown and the tile run again: the same bytes as a log that never grows."""
    import splatpress.render.colour_pass as cp

    scene = scene_factory(34, n=3000, degree=1)
    cam = next(iter(camera_factory(64, 48).values()))
    ref = np.full((cam.height, cam.width, 3), 0.5, np.float32)
    big = colour_pass(scene, cam, image=ref)
    old = cp.LOG_ENTRIES
    try:
        cp.LOG_ENTRIES = cp.TILE_PIXELS  # the least a tile can start with: every tile of this scene grows it
        small_log = colour_pass(scene, cam, image=ref)
    finally:
        cp.LOG_ENTRIES = old
    assert np.array_equal(big.transpose, small_log.transpose) and np.array_equal(big.weight, small_log.weight)
    assert big.squared_error == small_log.squared_error and big.weight.sum() > 0


def _buffers(entries: int) -> tuple[np.ndarray, np.ndarray]:
    return np.empty(entries, np.uint8), np.empty(entries, np.float32)


def test_a_kept_log_is_the_pass_bit_for_bit(scene_factory, camera_factory) -> None:
    """The log the right-hand side's pass keeps gives, for new colours, the normal product the colour pass
    computes by rendering them (bit for bit), and the renderer's own image of the scene on any background."""
    scene = scene_factory(35, n=2500, degree=2)
    rng = np.random.default_rng(9)
    for cam in list(camera_factory(64, 48, count=3).values()):
        ref = rng.uniform(0.0, 1.0, size=(cam.height, cam.width, 3)).astype(np.float32)
        kept = colour_pass(scene, cam, image=ref, log_into=_buffers(2_000_000))
        plain = colour_pass(scene, cam, image=ref)
        assert kept.log is not None and plain.log is None and kept.log.entries > 0
        assert np.array_equal(kept.transpose, plain.transpose) and kept.squared_error == plain.squared_error
        x = rng.normal(0.0, 0.3, size=(scene.num_splats, 3))
        rendered = colour_pass(scene, cam, colours=x)
        walked = kept.log.normal_pass(x)
        assert np.array_equal(walked.transpose, rendered.transpose)
        assert np.array_equal(walked.weight, rendered.weight) and walked.squared_error == rendered.squared_error
        assert np.abs(walked.transpose).sum() > 0
        for background in (None, np.ones(3, np.float32), np.array([0.2, 0.5, 0.9], np.float32)):
            image = kept.log.image(project(scene, cam).colors, background)
            assert np.array_equal(image, render(scene, cam, background).rgb)
        with pytest.raises(ValueError, match="colours"):
            kept.log.normal_pass(x[:-1])


def test_a_log_that_does_not_fit_is_not_kept(scene_factory, camera_factory) -> None:
    scene = scene_factory(36, n=2000, degree=1)
    cam = next(iter(camera_factory(64, 48).values()))
    whole = colour_pass(scene, cam, log_into=_buffers(4_000_000))
    assert whole.log is not None
    short = colour_pass(scene, cam, log_into=_buffers(whole.log.entries - 1))
    exact = colour_pass(scene, cam, log_into=_buffers(whole.log.entries))
    assert short.log is None and exact.log is not None and exact.log.entries == whole.log.entries
    assert np.array_equal(short.transpose, whole.transpose)
    with pytest.raises(ValueError, match="log_into"):
        colour_pass(scene, cam, log_into=(np.empty(10, np.uint8), np.empty(9, np.float32)))


@pytest.mark.parametrize("budget", [0, "some", "all"])
def test_the_fit_is_the_same_whatever_the_logs_budget(scene_factory, camera_factory, monkeypatch,
                                                       budget) -> None:
    """No logs, the logs of some views (the others rendered for every product) or of all: the same colours and
    the same report, to the bit; the arena keeps no more than its budget, and is empty after the fit."""
    import splatpress.stages.colour_fit as cf

    class Counting(LogArena):
        def __init__(self, size: int) -> None:
            super().__init__(size)
            self.kept: set[int] = set()
            self.most = 0

        def keep(self, token, view, log) -> None:
            super().keep(token, view, log)
            self.kept |= set(self.logs)
            self.most = max(self.most, self.used_bytes)

    scene = scene_factory(37, n=1500, degree=1)
    cameras = list(camera_factory(48, 36).values())
    views = _views(with_colour_change(scene, np.full((scene.num_splats, 3), 0.03)), cameras)
    monkeypatch.setattr(cf, "_ARENA", LogArena(0))
    plain, plain_fit = fit_colours(scene, views, progress=False)
    one_view = colour_pass(scene, cameras[0], log_into=_buffers(4_000_000)).log
    size = {0: 0, "some": 3 * (5 * one_view.entries + 8 * one_view.ids.shape[0]), "all": 1 << 28}[budget]
    arena = Counting(size)
    monkeypatch.setattr(cf, "_ARENA", arena)
    kept, kept_fit = fit_colours(scene, views, progress=False)
    assert kept_fit == plain_fit and plain_fit.accepted
    np.testing.assert_array_equal(kept.sh, plain.sh)
    assert arena.most <= size and not arena.lent and not arena.logs and arena.used_bytes == 0
    expected = {0: 0, "all": len(views)}.get(budget)
    if expected is None:
        assert 0 < len(arena.kept) < len(views)
    else:
        assert len(arena.kept) == expected


@pytest.mark.parametrize(("objective", "white"), [("views", False), ("pooled", False), ("views", True)])
def test_the_solve_is_the_dense_ridge_solution(small, objective: str, white: bool) -> None:
    """On a white background the image is W·c + T_N (affine in c): the same solve, with the residual taken on
    white and W the colours' linear part (rendered on black, one splat at a time)."""
    scene, cameras = small
    rng = np.random.default_rng(3)
    truth = with_colour_change(scene, rng.normal(0.0, 0.05, size=(scene.num_splats, 3)))
    background = np.ones(3, np.float32) if white else None
    views = _views(truth, cameras, background)
    ridge = 0.05
    hessian = np.zeros((scene.num_splats, scene.num_splats))
    rhs = np.zeros((scene.num_splats, 3))
    seen = np.zeros(scene.num_splats)
    for cam, ref in views:
        w = _weight_matrix(scene, cam)
        residual = (ref - np.clip(render(scene, cam, background).rgb, 0.0, 1.0)).reshape(-1, 3).astype(np.float64)
        omega = 1.0 if objective == "pooled" else 1.0 / float((residual ** 2).sum())
        hessian += omega * w.T @ w
        rhs += omega * w.T @ residual
        seen += omega * w.sum(axis=0)
    drawn = seen > 0  # splats no view sees keep their colours
    assert 20 < drawn.sum() < scene.num_splats
    expected = np.zeros_like(rhs)
    expected[drawn] = np.linalg.solve((hessian + ridge * np.diag(seen))[np.ix_(drawn, drawn)], rhs[drawn])
    fitted, fit = fit_colours(scene, views, objective, ridge=ridge, iterations=400, tolerance=1e-9,
                              progress=False, background=background)
    assert fit.accepted and fit.residual <= 1e-9
    delta = (fitted.sh[:, 0].astype(np.float64) - scene.sh[:, 0]) * C0
    np.testing.assert_allclose(delta, expected, atol=2e-5)
    assert fit.error_after == pytest.approx(reference_error(fitted, views, objective, background), rel=1e-12)
    assert fit.error_before == pytest.approx(reference_error(scene, views, objective, background), rel=1e-9)
    assert fit.gain_db > 0


def test_finds_the_colours_the_references_were_rendered_with(scene_factory, camera_factory) -> None:
    scene = _unclamped(scene_factory(32, n=600, degree=0), 4)
    cameras = list(camera_factory(40, 30).values())
    rng = np.random.default_rng(5)
    views = _views(with_colour_change(scene, rng.normal(0.0, 0.05, size=(scene.num_splats, 3))), cameras)
    _, fit = fit_colours(scene, views, ridge=1e-6, iterations=60, tolerance=1e-6, progress=False)
    assert fit.accepted and fit.error_after < 1e-3 * fit.error_before
    # with the default ridge and iterations, most of the error goes too
    _, default = fit_colours(scene, views, progress=False)
    assert default.accepted and default.error_after < 0.2 * default.error_before


def test_an_exact_scene_is_left_alone(small) -> None:
    scene, cameras = small
    fitted, fit = fit_colours(scene, _views(scene, cameras), progress=False)
    assert fitted is scene and not fit.accepted and fit.iterations == 0 and fit.gain_db == 0.0


def test_deterministic_for_any_thread_count(scene_factory, camera_factory) -> None:
    scene = scene_factory(33, n=1500, degree=1)
    cameras = list(camera_factory(48, 36).values())
    views = _views(with_colour_change(scene, np.full((scene.num_splats, 3), 0.03)), cameras)
    # 1 thread against 2 (forced, :mod:`thread_counts`)
    with numba_threads(1):
        one, fit_one = fit_colours(scene, views, progress=False)
    with numba_threads(2):
        two, fit_two = fit_colours(scene, views, progress=False)
    assert fit_one == fit_two and fit_one.accepted
    np.testing.assert_array_equal(one.sh, two.sh)


def test_a_view_that_already_matches_gets_a_finite_weight(small) -> None:
    scene, cameras = small
    truth = with_colour_change(scene, np.full((scene.num_splats, 3), 0.04))
    views = _views(truth, cameras[:-1]) + _views(scene, cameras[-1:])  # the last view: error exactly 0
    fitted, fit = fit_colours(scene, views, progress=False)
    assert np.isfinite(fitted.sh).all() and np.isfinite(fit.error_after) and fit.iterations > 0
