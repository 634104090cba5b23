"""The culling controller: the thesis's mapping and budget on hand-made cases, and a real culling run."""

from __future__ import annotations

import numpy as np
import pytest

from splatpress.app.example import example_cameras, example_scene
from splatpress.app.references import cameras_around, self_reference
from splatpress.render import render
from splatpress.render.removal import score_camera
from splatpress.scene import GaussianScene
from splatpress.stages.cull import cull
from splatpress.stages.cull_folds import checked_groups, fold_rows, view_folds
from splatpress.stages.cull_select import cull_budget, mapping, select_design1, select_design2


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
    # x = ΔMSE/ΔMSE_MAX = (0.6, −0.2, 2, 0.02, −0.8, 0.4); m(x) = x for x ≥ 0 and for x < 0 (a = 0.3)
    # 0.09/1.4·(√(1 + 2.8·|x|/0.09) − 1): m(−0.2) = 0.0643·(√7.222 − 1) = 0.1085, m(−0.8) = 0.0643·(√25.89 − 1) = 0.2628
    assert mapping(np.array([-0.2, -0.8]))[0] == pytest.approx(0.09 / 1.4 * (np.sqrt(1 + 0.56 / 0.09) - 1))
    assert mapping(np.array([-0.2, -0.8]))[1] == pytest.approx(0.09 / 1.4 * (np.sqrt(1 + 2.24 / 0.09) - 1))
    # order by m: 3 (0.02), 1 (0.1085), 4 (0.2628), 5 (0.4), 0 (0.6); contributions 0.05, 0.2, 0.15 sum to
    # 0.05, 0.25, 0.40: the third reaches the budget 0.35 and is the last taken
    assert s.tolist() == [3, 1, 4]
    assert select_design1(dmse, contrib, 5e-10, iterations_left=2, shrink=0.5).tolist() == [3, 1]  # 0.175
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


FAINT_LOGIT = -7.0  # sigmoid(−7) = 9.1·10⁻⁴ < 1/255: α < 1/255 at every pixel, so the compositor never draws it


def _scene_with_hidden_splats(n_visible: int, n_hidden: int, n_faint: int, seed: int) -> GaussianScene:
    """The example's surfaces, then splats buried inside its sphere (seen only through the gaps between its
    surface splats), then splats too faint to be composited anywhere (α < 1/255 everywhere), in that order."""
    vis = example_scene(n_visible, seed=seed)
    rng = np.random.default_rng(seed)
    inner = rng.normal(size=(n_hidden, 3))
    inner = 0.5 * inner / np.linalg.norm(inner, axis=1, keepdims=True)
    hidden = GaussianScene(inner, np.full((n_hidden, 3), np.log(0.03)), rng.normal(size=(n_hidden, 4)),
                           np.full(n_hidden, 2.0), rng.normal(0, 0.5, (n_hidden, 16, 3)))
    faint = GaussianScene(rng.uniform(-1.5, 1.5, (n_faint, 3)), np.full((n_faint, 3), np.log(0.05)),
                          rng.normal(size=(n_faint, 4)), np.full(n_faint, FAINT_LOGIT),
                          rng.normal(0, 0.5, (n_faint, 16, 3)))
    return GaussianScene(*(np.concatenate([getattr(vis, k), getattr(hidden, k), getattr(faint, k)]) for k in
                           ("means", "log_scales", "quats", "opacity_logits", "sh")))


def test_cull_removes_what_no_view_needs() -> None:
    scene = _scene_with_hidden_splats(6000, 2000, 500, seed=7)
    cams = example_cameras(8, 96, 72)
    views = self_reference(scene, cams, progress=False)
    # by construction the faint splats contribute nothing in any view (so their ΔSE is 0, the smallest m(x)),
    # while the buried ones do show through the sphere
    contribution = sum(score_camera(scene, cam, image).contribution for cam, image in views)
    assert np.all(contribution[8000:] == 0.0) and np.all(contribution[:8000] > 0.0)
    culled, report = cull(scene, views, iterations=6, progress=False)
    assert report.initial_splats == 8500 and report.final_splats == culled.num_splats
    assert culled.num_splats < 8000 - 1500  # the faint splats go, and buried and visible redundancy with them
    assert len(report.iterations) == 6
    assert all(it.real_dmse is not None for it in report.iterations)
    # self-referenced: the start matches its reference to float rounding, and what culling costs stays small
    assert report.initial_psnr > 100.0
    assert report.final_psnr > 40.0
    # the removed rows are gone and the kept rows keep their order and values
    rows = np.dtype((np.void, 12))
    kept = np.isin(scene.means.view(rows).ravel(), culled.means.view(rows).ravel())
    assert not kept[8000:].any()  # every faint splat went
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


def _two_white_splats() -> tuple[GaussianScene, list]:
    """Thesis 6.3's example: two coincident white splats make a spot brighter than the reference; removing either
    alone brings it closer (ΔSE < 0 for both), removing both reveals the black background."""
    from splatpress.cameras import look_at

    cam = look_at(np.array([0.0, -3.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]), 32, 32, np.radians(40))
    white = (1.0 - 0.5) / 0.28209479177387814
    sh = np.zeros((2, 1, 3))
    sh[:, 0] = white
    op = 0.6
    # splats far wider than the view, so α ≈ 0.6 everywhere: one splat shows ≈ 0.6, both ≈ 0.84
    scene = GaussianScene(np.zeros((2, 3)), np.full((2, 3), np.log(5.0)), np.tile([1.0, 0, 0, 0], (2, 1)),
                          np.full(2, np.log(op / (1 - op))), sh)
    gt = np.full((32, 32, 3), 0.66, np.float32)
    return scene, [(cam, gt)]


def test_verification_puts_back_a_batch_the_approximation_got_wrong() -> None:
    scene, views = _two_white_splats()
    from splatpress.stages.scores import score_views

    assert (score_views(scene, views, progress=False).delta_se < 0).all()
    blind, blind_report = cull(scene, views, iterations=1, dmse_max=1e-6, verify=False, objective="pooled",
                               progress=False)
    assert blind.num_splats == 0 and blind_report.final_psnr < blind_report.initial_psnr - 3.0
    kept, report = cull(scene, views, iterations=1, dmse_max=1e-6, objective="pooled", progress=False)
    assert kept.num_splats == 2 and report.rejected == 1
    assert report.final_psnr == report.initial_psnr


def test_verified_culling_keeps_its_promise() -> None:
    """With verification, the reference MSE rises by at most (splats removed)·ΔMSE_MAX, even against references
    the scene does not match (so that many ΔSE are negative and the culling approximation is strained)."""
    scene = example_scene(3000, seed=11)
    cams = example_cameras(6, 64, 48)
    other = example_scene(3000, seed=12)
    views = [(c, np.clip(render(other, c).rgb, 0, 1)) for c in cams]
    dmse_max = 2e-7
    culled, report = cull(scene, views, iterations=4, dmse_max=dmse_max, objective="pooled", progress=False)
    removed = scene.num_splats - culled.num_splats
    assert removed > 300
    mse0 = 10.0 ** (-report.initial_psnr / 10.0)
    mse1 = 10.0 ** (-report.final_psnr / 10.0)
    assert mse1 - mse0 <= removed * dmse_max * (1 + 1e-9)
    accepted = [it for it in report.iterations if not it.rejected]
    assert sum(it.removed for it in accepted) == removed
    assert all(it.real_dmse <= it.allowance for it in accepted)
    assert report.rejected >= 1 and all(it.real_dmse > it.allowance for it in report.iterations if it.rejected)
    # the thesis's controller, unverified, keeps a batch that broke the promise on this case
    _, blind = cull(scene, views, iterations=4, dmse_max=dmse_max, verify=False, objective="pooled", progress=False)
    assert blind.rejected == 0 and any(it.real_dmse > it.allowance for it in blind.iterations)


def test_view_objective_predicts_the_mean_per_view_psnr() -> None:
    """objective_dmse("views") is, to first order, M·Δ(mean_v ln MSE_v): checked by removing single splats and
    re-rendering, on views matched very differently well (so that the pooled ΔMSE would rank them otherwise)."""
    from splatpress.stages.scores import score_views

    scene = example_scene(1500, seed=21)
    cams = example_cameras(4, 48, 36)
    rng = np.random.default_rng(3)
    noise = (0.01, 0.2, 0.03, 0.1)  # per-view reference noise: PSNR from ~40 to ~14 dB
    views = [(c, np.clip(render(scene, c).rgb + rng.normal(0, n, (36, 48, 3)), 0, 1).astype(np.float32))
             for c, n in zip(cams, noise, strict=True)]
    scores = score_views(scene, views, progress=False)
    est = scores.objective_dmse("views")
    m0 = scores.geo_mse

    def mean_log_mse(s: GaussianScene) -> float:
        return float(np.mean([np.log(((np.clip(render(s, c).rgb.astype(np.float64), 0, 1) - img) ** 2).mean())
                              for c, img in views]))

    q0 = mean_log_mse(scene)
    assert np.exp(q0) == pytest.approx(m0, rel=1e-5)
    # splats that matter, but each little enough for the first order to hold (culling's candidates are smaller)
    small = np.flatnonzero((np.abs(est) < 0.01 * m0) & (np.abs(est) > 0.001 * m0))
    assert small.size >= 12
    order = small[np.argsort(-np.abs(est[small]))[:12]]
    keep = np.ones(scene.num_splats, bool)
    for j in order:
        keep[j] = False
        real = m0 * (mean_log_mse(scene.subset(keep)) - q0)
        keep[j] = True
        assert real == pytest.approx(est[j], rel=0.02)
    # the pooled ΔMSE is a different ranking on such views
    pooled = scores.objective_dmse("pooled")
    assert not np.array_equal(np.argsort(pooled)[:50], np.argsort(est)[:50])


def test_a_run_hands_its_last_pass_to_the_next() -> None:
    """``on_end`` gives the last pass's sums of the returned scene, equal to a fresh pass over it; a run
    started from them (``scores``) culls as one that scores its start itself."""
    from splatpress.stages.scores import score_views

    scene = example_scene(3000, seed=11)
    views = self_reference(scene, example_cameras(5, 48, 40), progress=False)
    ended = []
    first, _ = cull(scene, views, iterations=3, dmse_max=1e-6, progress=False, on_end=ended.append)
    assert first.num_splats < scene.num_splats and len(ended[0]) == 1
    fresh, handed = score_views(first, views, progress=False), ended[0][0].finish()
    for name in ("contribution", "delta_se", "delta_rel", "hits", "view_mse"):
        np.testing.assert_array_equal(getattr(handed, name), getattr(fresh, name))
    assert handed.squared_error == fresh.squared_error
    again, log = cull(first, views, iterations=2, dmse_max=4e-6, progress=False, scores=ended[0])
    plain, plain_log = cull(first, views, iterations=2, dmse_max=4e-6, progress=False)
    np.testing.assert_array_equal(again.means, plain.means)
    assert log.to_json() == plain_log.to_json()
    with pytest.raises(ValueError, match="scores of"):
        cull(scene, views, iterations=1, progress=False, scores=ended[0])


def test_view_folds_take_every_kth_group() -> None:
    assert view_folds(19, 1) == [[0, 1, 2]]
    assert view_folds(19, 2) == [[0, 2], [1]]
    assert view_folds(19, 5) == [[0], [1], [2]]  # at most one fold per group
    assert view_folds(80, 4) == [[0, 4, 8], [1, 5, 9], [2, 6], [3, 7]]


def _noisy_folded_case() -> tuple[GaussianScene, list]:
    """The example scene with noisy base colours, and its own renders from 32 cameras (4 groups of 8) as the
    references: a case culling removes from in a few passes."""
    scene = example_scene(3000, seed=4)
    views = self_reference(scene, example_cameras(32, 48, 40), progress=False)
    noisy = scene.copy()
    noisy.sh[:, 0] += np.random.default_rng(1).normal(0, 0.05, noisy.sh[:, 0].shape).astype(np.float32)
    return noisy, views


def _recorded_renders(monkeypatch) -> list[int]:
    """The camera numbers of every plain render culling makes from now on (through ``view_errors``), in order."""
    import splatpress.stages.scores as scores_module

    renders: list[int] = []
    real_errors = scores_module.view_errors
    monkeypatch.setattr(scores_module, "view_errors",
                        lambda s, vs, bg=None: renders.extend(int(c.name.split("_")[-1]) for c, _ in vs) or
                        real_errors(s, vs, bg))
    return renders


@pytest.mark.parametrize("folds", [2, 4])
def test_folded_culling_scores_one_fold_per_pass(monkeypatch, folds: int) -> None:
    """With k folds the first pass scores every view and each later one the fold whose turn it is; with the whole
    fold verifying, before each batch the next fold's views are rendered once (the verification's before), and the
    last pass, which only measures the last batch, renders its fold instead of scoring it; nothing else is
    rendered or scored."""
    import splatpress.stages.scores as scores_module

    noisy, views = _noisy_folded_case()
    scored: list[int] = []
    real_score = scores_module.score_camera
    monkeypatch.setattr(scores_module, "score_camera",
                        lambda s, cam, *a, **k: scored.append(int(cam.name.split("_")[-1])) or
                        real_score(s, cam, *a, **k))
    renders = _recorded_renders(monkeypatch)
    iterations = 6
    culled, log = cull(noisy, views, iterations=iterations, dmse_max=2e-6, progress=False, folds=folds,
                       verify_share=1.0)
    assert culled.num_splats < noisy.num_splats and len(log.iterations) == iterations
    fold_views = [[i for g in fold for i in range(8 * g, 8 * g + 8)] for fold in view_folds(32, folds)]
    expected = [i for fold in fold_views for i in fold]  # the first pass: every fold, one after the other
    assert sorted(expected) == list(range(32))
    for it in range(1, iterations):
        expected += fold_views[it % folds]
    assert scored == expected
    assert renders == [i for it in range(iterations) for i in fold_views[(it + 1) % folds]] + \
        fold_views[iterations % folds]
    # and every batch was verified on its fold
    assert all(entry.real_dmse is not None for entry in log.iterations)


def test_verified_share_takes_every_kth_group_of_the_fold() -> None:
    assert checked_groups([1, 3, 5, 7], 1.0) == [1, 3, 5, 7]
    assert checked_groups([1, 3, 5, 7], 0.5) == [1, 5]
    assert checked_groups([1, 3, 5, 7], 0.3) == [1]  # every 4th
    assert checked_groups([2], 0.1) == [2]  # never none
    with pytest.raises(ValueError, match="verified share"):
        checked_groups([0, 1], 0.0)
    # a pass over groups 1 and 3 of 28 views (groups of 8: 8–15, 24–27) lists group 3's views at rows 8–11
    assert fold_rows([1, 3], [3], 28).tolist() == [8, 9, 10, 11]
    assert fold_rows([1, 3], [1, 3], 28).tolist() == list(range(12))


def _geo_mse(scene: GaussianScene, views: list, ids: list[int]) -> float:
    """The geometric mean of the MSEs of plain renders of ``views[ids]`` (the per-view objective's M)."""
    import math

    from splatpress.stages.scores import view_errors

    return math.exp(np.mean([math.log(se / n) for se, n in view_errors(scene, [views[i] for i in ids])]))


def _objective_change(before: GaussianScene, now: GaussianScene, views: list, ids: list[int]) -> float:
    """The per-view objective's change M·Δ(mean ln MSE) over ``views[ids]`` from plain renders of both scenes."""
    import math

    m0, m1 = _geo_mse(before, views, ids), _geo_mse(now, views, ids)
    return m0 * math.log(m1 / m0)


def _folded_run(monkeypatch, iterations: int, share: float):
    """Culling of the noisy folded case with 2 folds at ``share``: the case's references, the plain renders the
    run made, the scenes after each kept batch, and the run's log."""
    noisy, views = _noisy_folded_case()
    renders = _recorded_renders(monkeypatch)
    after: list[GaussianScene] = []
    _, log = cull(noisy, views, iterations=iterations, dmse_max=2e-6, progress=False, folds=2, verify_share=share,
                  on_iteration=lambda _it, s: after.append(s))
    return noisy, views, renders, after, log


def test_a_verified_share_checks_each_batch_on_those_views_alone(monkeypatch) -> None:
    """With 2 folds and half of each fold verifying, only the checked groups' views are rendered before a batch,
    and each batch's measured cost is the per-view objective's change over those views, recomputed here from
    plain renders of the scenes before and after it."""
    iterations = 5
    noisy, views, renders, after, log = _folded_run(monkeypatch, iterations, 0.5)
    folds = view_folds(32, 2)  # [[0, 2], [1, 3]]: half of each is its first group
    checked = [[i for i in range(8 * f[0], 8 * f[0] + 8)] for f in folds]
    last_fold = [i for g in folds[iterations % 2] for i in range(8 * g, 8 * g + 8)]  # the last pass: its fold
    assert renders == [i for it in range(iterations) for i in checked[(it + 1) % 2]] + last_fold
    kept = [it for it, entry in enumerate(log.iterations) if not entry.rejected]
    assert len(after) == len(kept) >= 3

    before = noisy  # a put-back batch leaves the scene as it was
    for it, scene_after in zip(kept, after, strict=True):
        m0 = _geo_mse(before, views, checked[(it + 1) % 2])
        expect = _objective_change(before, scene_after, views, checked[(it + 1) % 2])
        assert log.iterations[it].real_dmse == pytest.approx(expect, abs=1e-6 * m0)
        before = scene_after


def test_unrendered_checks_measure_each_fold_since_its_last_pass(monkeypatch) -> None:
    """With 2 folds and ``verify_share`` 0 nothing is rendered before a batch. Each batch's cost is first estimated
    as its fold's per-view objective change since the fold was last measured, less the costs measured for the
    batches accepted in between; where that exceeds the allowance, the fold is rendered without the batch and its
    own cost decides. The only other render is the last pass's fold (and a fold whose single batch is put back).
    Costs and renders are recomputed here from plain renders of the scenes along the run."""
    iterations = 8
    noisy, views, renders, after, log = _folded_run(monkeypatch, iterations, 0.0)
    assert len(log.iterations) == iterations
    fold_views = [[i for g in fold for i in range(8 * g, 8 * g + 8)] for fold in view_folds(32, 2)]
    entries = log.iterations
    assert len(after) == sum(not e.rejected for e in entries)
    assert any(e.rendered for e in entries) and any(e.checked == 2 for e in entries) and log.rejected >= 1
    expected: list[int] = []
    for it, entry in enumerate(entries):
        if it + 1 == iterations:
            expected += fold_views[iterations % 2]
        if entry.rendered or entry.rejected:
            expected += fold_views[(it + 1) % 2]
    assert renders == expected

    measured_at = [noisy, noisy]  # each fold's last measurement: the scene then
    since: list[list[float]] = [[], []]  # the costs measured since, of the batches accepted on the other fold
    current, kept = noisy, iter(after)
    for it, entry in enumerate(entries):
        f = (it + 1) % 2
        if entry.rejected:
            assert entry.real_dmse > entry.allowance and (entry.rendered or entry.checked == 1)
            measured_at[f], since[f] = current, []
            continue
        scene_after = next(kept)
        if entry.rendered:  # the batch's own cost on its fold
            assert entry.checked == 1 and len(since[f]) >= 1
            expect = _objective_change(current, scene_after, views, fold_views[f])
        else:
            assert entry.checked == len(since[f]) + 1
            expect = _objective_change(measured_at[f], scene_after, views, fold_views[f]) - sum(since[f])
        assert entry.real_dmse == pytest.approx(expect, abs=1e-6 * _geo_mse(current, views, fold_views[f]))
        assert entry.real_dmse <= entry.allowance
        since[1 - f].append(entry.real_dmse)
        measured_at[f], since[f], current = scene_after, [], scene_after


def test_unrendered_checks_of_a_run_handed_sums_render_every_fold_once(monkeypatch) -> None:
    """A run that starts from another's sums (``scores``), some of its folds older than the scene, renders each
    fold once at its start for its first checks, and culls on."""
    noisy, views = _noisy_folded_case()
    ended: list = []
    first, _ = cull(noisy, views, iterations=2, dmse_max=2e-6, progress=False, folds=2, verify_share=0.0,
                    on_end=ended.append)
    renders = _recorded_renders(monkeypatch)
    again, log = cull(first, views, iterations=4, dmse_max=8e-6, progress=False, folds=2, verify_share=0.0,
                      scores=ended[0])
    assert renders[:32] == [i for fold in view_folds(32, 2) for g in fold for i in range(8 * g, 8 * g + 8)]
    assert again.num_splats < first.num_splats and all(e.real_dmse is not None for e in log.iterations)


@pytest.mark.parametrize("folds", [1, 2])
def test_the_last_pass_measures_by_render_what_a_score_pass_measures(folds: int) -> None:
    """A run whose last passes' sums no one takes (no ``on_end``) measures its last batch and its final PSNR with
    plain renders of the fold: the same scene, and the same costs and PSNR to float rounding, as the score pass
    that a run handing its sums on makes there."""
    noisy, views = _noisy_folded_case()
    settings = dict(iterations=4, dmse_max=2e-6, progress=False, folds=folds)
    rendered, by_render = cull(noisy, views, **settings)
    scored, by_score = cull(noisy, views, **settings, on_end=lambda _slots: None)
    assert rendered.num_splats == scored.num_splats < noisy.num_splats
    np.testing.assert_array_equal(rendered.means, scored.means)
    last_r, last_s = by_render.iterations[-1], by_score.iterations[-1]
    assert last_r.real_dmse == pytest.approx(last_s.real_dmse, rel=1e-6, abs=1e-12)
    assert by_render.final_psnr == pytest.approx(by_score.final_psnr, abs=1e-6)


def test_folded_culling_keeps_to_the_full_passes_trade() -> None:
    """On the example, culling with 4 folds lands on the trade between splats left and reference PSNR (measured
    afresh on every view) that culling scoring every view at every pass makes at its ΔMSE_MAX: at the splats it
    keeps, no more than 0.3 dB under the full passes' line through their neighbouring points."""
    from splatpress.stages.scores import score_views

    scene = example_scene(4000, seed=6)
    views = self_reference(scene, example_cameras(32, 64, 48), progress=False)
    noisy = scene.copy()
    noisy.sh[:, 0] += np.random.default_rng(2).normal(0, 0.1, noisy.sh[:, 0].shape).astype(np.float32)

    def point(dmse_max: float, folds: int) -> tuple[int, float]:
        culled, _ = cull(noisy, views, iterations=8, dmse_max=dmse_max, progress=False, folds=folds)
        return culled.num_splats, score_views(culled, views, progress=False).psnr()

    full = sorted(point(d, 1) for d in (1e-7, 2e-7, 4e-7))
    assert full[0][0] < 0.7 * noisy.num_splats and full[0][1] < full[-1][1]
    for d in (1e-7, 2e-7):
        splats, psnr = point(d, 4)
        assert full[0][0] <= splats <= full[-1][0]
        line = np.interp(splats, [n for n, _ in full], [q for _, q in full])
        assert psnr > line - 0.3, (d, splats, psnr, line)


def test_on_scores_sees_each_pass_and_reselects_from_other_scores() -> None:
    """``on_scores`` (the fold-estimate benchmark's hook): with one fold the scores a batch is chosen from are a
    full pass, so a full pass of the same scene, scored apart, equals them bit for bit and ``select`` picks the
    same batch; with two folds the first pass is a full one (up to the order of the sums) and the later passes'
    scores differ from a full pass."""
    from splatpress.stages.scores import LocalPasses

    scene = example_scene(2500, seed=8)
    views = self_reference(scene, example_cameras(24, 48, 40), progress=False)
    noisy = scene.copy()
    noisy.sh[:, 0] += np.random.default_rng(3).normal(0, 0.05, noisy.sh[:, 0].shape).astype(np.float32)
    for folds in (1, 2):
        full = LocalPasses(views, progress=False)
        full.start(noisy, True, None)
        seen: list[tuple[int, bool, bool]] = []

        def hook(it, work, enabled, scores, chosen, select, full=full, folds=folds, seen=seen):
            truth = full.partial(work, np.arange(work.num_splats), enabled, "full").finish()
            exact = np.array_equal(truth.objective_dmse(), scores.objective_dmse())
            close = np.allclose(truth.objective_dmse(), scores.objective_dmse(), rtol=1e-9, atol=0.0)
            same_scores = exact if folds == 1 else close  # the folds' sums add in another order
            assert np.array_equal(select(scores), chosen)  # the hook's selection is the run's
            seen.append((it, same_scores, np.array_equal(select(truth), chosen)))

        cull(noisy, views, iterations=4, dmse_max=2e-6, progress=False, folds=folds, on_scores=hook)
        assert [it for it, _, _ in seen] == list(range(len(seen))) and len(seen) >= 3
        if folds == 1:
            assert all(same and batch for _, same, batch in seen)
        else:
            assert seen[0][1] and not all(same for _, same, _ in seen[1:])
