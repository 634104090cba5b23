"""The score pass against brute force: remove each splat, re-render, measure (thesis Eq. 5.2, 6.2–6.5)."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from splatpress.app.example import example_cameras, example_scene
from splatpress.cameras import look_at
from splatpress.render import render
from splatpress.render.removal import score_camera
from splatpress.scene import GaussianScene
from splatpress.stages.scores import score_views
from tests.conftest import require_shared
from tests.twins.removal import dense_delta_se, dense_hits


def brute_force_delta_se(scene: GaussianScene, camera, gt: np.ndarray, background=None) -> np.ndarray:
    """ΔSE_j by definition: the squared error (clamped render, float64) without splat j minus with it."""
    gt64 = gt.astype(np.float64)

    def se(s: GaussianScene) -> float:
        return float(((np.clip(render(s, camera, background).rgb.astype(np.float64), 0, 1) - gt64) ** 2).sum())

    base = se(scene)
    out = np.zeros(scene.num_splats)
    keep = np.ones(scene.num_splats, bool)
    for j in range(scene.num_splats):
        keep[j] = False
        out[j] = se(scene.subset(keep)) - base
        keep[j] = True
    return out


def agreement(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float, int]:
    """Fractions within 1 % and 5 % over splats whose |ΔSE| exceeds 1e-6 of the largest, and their count."""
    big = np.abs(truth) > 1e-6 * np.abs(truth).max()
    rel = np.abs(estimate[big] - truth[big]) / np.abs(truth[big])
    return float((rel < 0.01).mean()), float((rel < 0.05).mean()), int(big.sum())


def opaque_shell(n: int, seed: int) -> GaussianScene:
    """Overlapping, nearly opaque splats (opacities 0.88–0.99) on a sphere: pixels stop early, so removals move it."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    m = 16
    sh = rng.normal(0, 0.1, (n, m, 3))
    sh[:, 0] = rng.normal(0, 0.8, (n, 3))
    op = rng.uniform(0.88, 0.99, n)
    return GaussianScene(v, np.log(rng.uniform(0.04, 0.09, (n, 3))), rng.normal(size=(n, 4)),
                         np.log(op / (1 - op)), sh)


def score_cases() -> list:
    """Two scenes, each with a camera and a reference image that differs from the render (so ΔSE has both signs)."""
    cam_a = example_cameras(4, 64, 48)[1]
    surface = example_scene(1200, seed=1)
    gt_a = np.clip(render(example_scene(1200, seed=2), cam_a).rgb, 0, 1)
    shell = opaque_shell(1500, seed=4)
    cam_b = look_at(np.array([0.0, -3.2, 0.6]), np.zeros(3), np.array([0.0, 0.0, 1.0]), 56, 44, math.radians(50))
    rng = np.random.default_rng(5)
    gt_b = np.clip(render(shell, cam_b).rgb + rng.normal(0, 0.05, (44, 56, 3)), 0, 1).astype(np.float32)
    return [("surface", surface, cam_a, gt_a), ("opaque shell", shell, cam_b, gt_b)]


@pytest.fixture(scope="module")
def cases():
    return score_cases()


@pytest.fixture(scope="module")
def dense(cases):
    return {name: dense_delta_se(scene, cam, gt) for name, scene, cam, gt in cases}


def test_exact_delta_se_matches_brute_force_rendering(cases) -> None:
    """End to end: remove each splat, re-render with the renderer, measure. The float32 re-render's own rounding
    (~1e-7 per pixel) is the noise floor here; the dense reference below has none."""
    name, scene, cam, gt = cases[0]
    within1, within5, count = agreement(score_camera(scene, cam, gt).delta_se, brute_force_delta_se(scene, cam, gt))
    assert count > 300
    assert within1 >= 0.99, within1
    assert within5 == 1.0, within5


def test_delta_se_with_a_background_matches_brute_force_rendering(cases) -> None:
    """A coloured background enters the removal through T at the stop, the moved stop and the stop splat's
    shadow; re-rendering with the same background is the reference (both scenes; the thesis's formula too on the
    surface, where the stop moves less)."""
    background = np.array([0.2, 0.5, 0.9])
    for name, scene, cam, gt in cases:
        brute = brute_force_delta_se(scene, cam, gt, background)
        within1, within5, count = agreement(score_camera(scene, cam, gt, background=background).delta_se, brute)
        assert count > 300, name
        # 98.8 % on the shell: the float32 re-render's own rounding, as without a background
        assert within1 >= 0.98 and within5 == 1.0, (name, within1, within5)
        if name == "surface":
            thesis = agreement(score_camera(scene, cam, gt, exact=False, background=background).delta_se, brute)
            assert thesis[0] >= 0.6, thesis


def test_exact_delta_se_matches_dense_removal(cases, dense) -> None:
    for name, scene, cam, gt in cases:
        within1, within5, count = agreement(score_camera(scene, cam, gt).delta_se, dense[name])
        assert count > 300, name
        assert within1 >= 0.99, (name, within1)
        assert within5 == 1.0, (name, within5)


def test_thesis_formula_is_worse_where_the_stop_moves(cases, dense) -> None:
    """On the opaque shell the thesis's K' = K assumption fails for a visible share of splats."""
    name, scene, cam, gt = cases[1]
    thesis = agreement(score_camera(scene, cam, gt, exact=False).delta_se, dense[name])
    exact = agreement(score_camera(scene, cam, gt).delta_se, dense[name])
    assert thesis[0] < 0.9 and exact[0] >= 0.99


def test_contributions_sum_to_the_rendered_alpha(cases) -> None:
    """Σ_k T_k α_k = 1 − T_final per pixel (Eq. 3.5–3.6), so summed contributions equal the summed alpha."""
    for _, scene, cam, gt in cases:
        cs = score_camera(scene, cam, gt)
        alpha = render(scene, cam).alpha.astype(np.float64).sum()
        assert cs.contribution.sum() == pytest.approx(alpha, rel=1e-5)
        assert (cs.contribution >= 0).all()


def test_hit_counts_match_the_dense_twin(cases) -> None:
    """The pixels a splat is composited in (LightGaussian's hit count), against per-pixel compositing."""
    for _, scene, cam, gt in cases:
        cs = score_camera(scene, cam, gt)
        want = dense_hits(scene, cam)
        assert want.sum() > 0
        np.testing.assert_array_equal(cs.hits, want)
    both = score_views(scene, [(cam, gt), (cam, gt)], progress=False)
    np.testing.assert_array_equal(both.hits, 2 * want)


def test_removing_an_invisible_splat_changes_nothing(cases) -> None:
    _, scene, cam, gt = cases[0]
    far = scene.copy()
    far.means[0] = cam.center - 5.0 * cam.R[2]  # behind the camera
    cs = score_camera(far, cam, gt)
    assert cs.contribution[0] == 0.0 and cs.delta_se[0] == 0.0


def test_deterministic_across_runs_and_threads(cases) -> None:
    _, scene, cam, gt = cases[1]
    before = numba.get_num_threads()
    try:
        runs = []
        for threads in (1, 2, 2):
            numba.set_num_threads(threads)
            cs = score_camera(scene, cam, gt)
            runs.append((cs.contribution.tobytes(), cs.delta_se.tobytes()))
    finally:
        numba.set_num_threads(before)
    assert runs[0] == runs[1] == runs[2]


def test_score_views_normalises_as_eq_5_3(cases) -> None:
    name, scene, cam, gt = cases[0]
    one = score_camera(scene, cam, gt)
    both = score_views(scene, [(cam, gt), (cam, gt)], progress=False)
    np.testing.assert_allclose(both.contribution, one.contribution / one.pixels)
    np.testing.assert_allclose(both.delta_se, 2 * one.delta_se)
    assert both.values == 2 * 3 * one.pixels


def test_squared_error_matches_the_render(cases) -> None:
    for _, scene, cam, gt in cases:
        se = float(((np.clip(render(scene, cam).rgb.astype(np.float64), 0, 1) - gt.astype(np.float64)) ** 2).sum())
        assert score_camera(scene, cam, gt).squared_error == pytest.approx(se, rel=1e-6)


def trained_view():
    """The real trained scene seen from an orbit camera at 160×120 (the test fails where the data is missing)."""
    from pathlib import Path

    from splatpress.cameras import orbit_cameras
    from splatpress.io.ply import read_ply

    ply = Path(__file__).resolve().parents[2] / "shared" / "data" / "trained_ply_unpaired" / "point_cloud.ply"
    require_shared("trained_ply_unpaired/point_cloud.ply")
    scene = read_ply(ply)
    centre = np.median(scene.means, axis=0)
    cam = orbit_cameras(centre, 2.0 * float(np.percentile(np.linalg.norm(scene.means - centre, axis=1), 90)),
                        3, 160, 120, np.radians(60), np.radians(20))[1]
    return scene, cam


@pytest.mark.parametrize("name", ["surface", "opaque shell", "trained"])
@pytest.mark.parametrize("exact", [True, False])
def test_vector_rows_equal_scalar_rows(cases, name: str, exact: bool) -> None:
    """The score pass's 16-lane row loops and its per-pixel walk give the same bytes: rows take the vector loops
    always (1), from 6 pixels on (the default) and never (17)."""
    if name == "trained":
        scene, cam = trained_view()
        rng = np.random.default_rng(7)
        gt = np.clip(render(scene, cam).rgb + rng.normal(0, 0.05, (cam.height, cam.width, 3)), 0, 1)
    else:
        _, scene, cam, gt = next(c for c in cases if c[0] == name)
    background = np.array([0.2, 0.5, 0.9])
    runs = [score_camera(scene, cam, gt, exact, background, dense_row=d) for d in (1, 6, 17)]
    for other in runs[1:]:
        assert other.contribution.tobytes() == runs[0].contribution.tobytes()
        assert other.delta_se.tobytes() == runs[0].delta_se.tobytes()
        assert other.hits.tobytes() == runs[0].hits.tobytes()
        assert other.squared_error == runs[0].squared_error
    assert runs[0].hits.sum() > 10 * cam.width * cam.height // 16 and np.abs(runs[0].delta_se).max() > 0


@pytest.mark.parametrize("scratch", [(32, 1), (1 << 10, 3)])
def test_scratch_too_small_gives_the_same_scores(cases, scratch: tuple[int, int]) -> None:
    """A tile whose log or tail outgrows the thread's scratch is scored again with a larger one: starting from a
    log of 32 floats or a tail of one entry gives the same bytes as the default sizes."""
    _, scene, cam, gt = next(c for c in cases if c[0] == "opaque shell")
    background = np.array([0.2, 0.5, 0.9])
    default = score_camera(scene, cam, gt, True, background)
    small = score_camera(scene, cam, gt, True, background, scratch=scratch)
    assert small.delta_se.tobytes() == default.delta_se.tobytes()
    assert small.contribution.tobytes() == default.contribution.tobytes()
    assert small.hits.tobytes() == default.hits.tobytes()
    assert small.squared_error == default.squared_error
    assert np.abs(default.delta_se).max() > 0


def test_gathered_tile_table_is_identical(cases, monkeypatch: pytest.MonkeyPatch) -> None:
    """Past GATHER_MIN_BYTES the score and contribution passes read a table packed in tile-list order (as the
    renderer does); they give the same bytes as from the depth-ordered table."""
    import sys

    from splatpress.render.contribution import camera_contribution

    composite_module = sys.modules["splatpress.render.composite"]
    _, scene, cam, gt = next(c for c in cases if c[0] == "opaque shell")
    direct = score_camera(scene, cam, gt)
    direct_contribution = camera_contribution(scene, cam)
    monkeypatch.setattr(composite_module, "GATHER_MIN_BYTES", 0)
    gathered = score_camera(scene, cam, gt)
    assert gathered.delta_se.tobytes() == direct.delta_se.tobytes()
    assert gathered.contribution.tobytes() == direct.contribution.tobytes()
    assert gathered.hits.tobytes() == direct.hits.tobytes()
    assert camera_contribution(scene, cam).tobytes() == direct_contribution.tobytes()
    assert direct.hits.sum() > 0
