"""The culling controller: the thesis's mapping and budget on hand-made cases, and a real culling run."""

from __future__ import annotations

import numpy as np
import pytest

from splatpress.cull import cull, cull_budget, mapping, select_design1, select_design2
from splatpress.example import example_cameras, example_scene
from splatpress.reference import cameras_around, self_reference
from splatpress.render import render
from splatpress.scene import GaussianScene


def test_mapping_eq_6_13() -> None:
    a = 0.3
    x = np.array([0.0, 0.5, 2.0])
    np.testing.assert_array_equal(mapping(x, a), x)
    # x < 0 by the formula, computed by hand for x = -1: a²/(2(1-a)) (sqrt(1 + 4(1-a)/a²) - 1)
    hand = 0.09 / 1.4 * (np.sqrt(1 + 2.8 / 0.09) - 1)
    assert mapping(np.array([-1.0]), a)[0] == pytest.approx(hand)
    # near zero m(x) ≈ |x| on both sides, so small |x| go first whatever the sign
    assert mapping(np.array([-1e-6]), a)[0] == pytest.approx(1e-6, rel=1e-3)
    # far below zero it grows only like sqrt(|x|): strongly negative ΔMSE is preferred over equal positive ΔMSE
    assert mapping(np.array([-100.0]), a)[0] < 10.0


def test_design1_budget_and_order() -> None:
    dmse = np.array([3e-10, -1e-10, 1e-9, 1e-11, -4e-10, 2e-10])
    contrib = np.array([0.1, 0.2, 0.3, 0.05, 0.15, 0.2])
    candidates = np.flatnonzero(dmse < 5e-10)  # all but index 2
    assert cull_budget(contrib, candidates, 2) == pytest.approx((0.1 + 0.2 + 0.05 + 0.15 + 0.2) / 2)
    s = select_design1(dmse, contrib, 5e-10, iterations_left=2)
    keys = mapping(dmse / 5e-10)
    # order by m: index 3 (0.02), 1 (m(-0.2)), 5 (0.4), ...; stop once the summed contribution reaches 0.35
    expected_order = [int(i) for i in candidates[np.argsort(keys[candidates], kind="stable")]]
    spent, take = 0.0, []
    for i in expected_order:
        take.append(i)
        spent += contrib[i]
        if spent >= 0.35 - 1e-12:
            break
    assert s.tolist() == take
    assert 2 not in select_design1(dmse, contrib, 5e-10, iterations_left=1)
    assert sorted(select_design1(dmse, contrib, 5e-10, iterations_left=1).tolist()) == candidates.tolist()


def test_design2_takes_one_splat_per_cluster() -> None:
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])
    means = np.concatenate([c + rng.normal(0, 0.01, (8, 3)) for c in centres])
    variances = np.full((32, 3), 0.1)
    chosen = select_design2(np.zeros(32), 1.0, means, variances, strictness=3.0)
    clusters = chosen // 8
    assert len(set(clusters.tolist())) == len(clusters)  # never two from one cluster
    assert len(chosen) == 4
    assert select_design2(np.full(32, 2.0), 1.0, means, variances).size == 0  # no candidates


def _scene_with_hidden_splats(n_visible: int, n_hidden: int, seed: int) -> GaussianScene:
    """The example's surfaces plus splats buried inside the opaque sphere, which no camera can see."""
    vis = example_scene(n_visible, seed=seed)
    rng = np.random.default_rng(seed)
    inner = rng.normal(size=(n_hidden, 3))
    inner = 0.5 * inner / np.linalg.norm(inner, axis=1, keepdims=True)
    hidden = GaussianScene(inner, np.full((n_hidden, 3), np.log(0.03)), rng.normal(size=(n_hidden, 4)),
                           np.full(n_hidden, 2.0), rng.normal(0, 0.5, (n_hidden, 16, 3)))
    return GaussianScene(*(np.concatenate([getattr(vis, k), getattr(hidden, k)]) for k in
                           ("means", "log_scales", "quats", "opacity_logits", "sh")))


def test_cull_removes_what_no_view_needs() -> None:
    scene = _scene_with_hidden_splats(6000, 2000, seed=7)
    cams = example_cameras(8, 96, 72)
    views = self_reference(scene, cams, progress=False)
    culled, report = cull(scene, views, iterations=6, progress=False)
    assert report.initial_splats == 8000 and report.final_splats == culled.num_splats
    assert culled.num_splats < 8000 - 1500  # the hidden splats go, and some visible redundancy with them
    assert len(report.iterations) == 6
    assert all(it.real_dmse is not None for it in report.iterations)
    # self-referenced: the start matches its reference to float rounding, and what culling costs stays small
    assert report.initial_psnr > 100.0
    assert report.final_psnr > 40.0
    # the removed rows are gone and the kept rows keep their order and values
    rows = np.dtype((np.void, 12))
    kept = np.isin(scene.means.view(rows).ravel(), culled.means.view(rows).ravel())
    np.testing.assert_array_equal(scene.means[kept], culled.means)
    test_cam = example_cameras(12, 96, 72)[5]
    err = np.abs(render(culled, test_cam).rgb - render(scene, test_cam).rgb).mean()
    assert err < 0.01


def test_cameras_around_frame_the_scene() -> None:
    scene = example_scene(3000)
    cams = cameras_around(scene, count=12, width=64, height=48)
    assert len(cams) == 12
    for cam in cams:
        cov = render(scene, cam).alpha.mean()
        assert 0.05 < cov < 0.98
