"""Culling's score passes on a Dask cluster: the same sums, and so the same file, as in one process.

The group sums are checked against a plain sum over the views' passes, the fixed tree on a case where every
order gives a different answer, the masks a pass sends against the scene the culling run holds, and a real
``LocalCluster`` of two worker processes against the single process: the scores, a culling run and a whole
``splatpress compress`` from the command line (whose worker processes re-import the main module).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from splatpress.app.example import example_cameras, example_scene, make_example
from splatpress.app.references import self_reference
from splatpress.cli import main
from splatpress.render.removal import score_camera
from splatpress.scene import GaussianScene
from splatpress.stages.compensation import compensate_culled
from splatpress.stages.cull import DISABLED_LOGIT, cull
from splatpress.stages.scores import GROUP_VIEWS, LocalPasses, TreeSum, score_views, tree_sum, view_groups
from splatpress.stages.view_map import LocalMap

pytest.importorskip("distributed")

from splatpress.cluster import PassMasks, cluster_map  # noqa: E402

FIELDS = ("means", "log_scales", "quats", "opacity_logits", "sh")


def _noisy_views(n_views: int = 19, splats: int = 3000) -> tuple[GaussianScene, list]:
    """The example scene's renders as references, and the scene with its base colours moved (so culling has
    error to weigh); 19 views make groups of 8, 8 and 3."""
    scene = example_scene(splats, seed=3)
    views = self_reference(scene, example_cameras(n_views, 80, 60), progress=False)
    noisy = scene.copy()
    noisy.sh[:, 0] += np.random.default_rng(0).normal(0, 0.05, noisy.sh[:, 0].shape).astype(np.float32)
    return noisy, views


def test_tree_sum_order_is_fixed() -> None:
    assert tree_sum(list("abcde"), lambda a, b: f"({a}{b})") == "(((ab)(cd))e)"
    assert tree_sum(["x"], lambda a, b: a + b) == "x"
    assert [list(g) for g in view_groups(19, 8)] == [list(range(8)), list(range(8, 16)), [16, 17, 18]]


def test_streamed_tree_sum_has_the_same_order_and_holds_few_parts() -> None:
    """TreeSum, fed one part at a time, brackets every count as tree_sum does, holding at most log2(n) + 1 sums."""
    def add(a: str, b: str) -> str:
        return f"({a}{b})"

    for n in range(1, 300):
        names = [f"v{i}." for i in range(n)]
        stream = TreeSum(add)
        held = 0
        for name in names:
            stream.push(name)
            held = max(held, len(stream._stack))
        assert stream.total() == tree_sum(names, add), n
        assert held <= n.bit_length(), n
    with pytest.raises(ValueError):
        TreeSum(add).total()


def test_group_sums_match_a_plain_sum_over_views() -> None:
    scene, views = _noisy_views()
    got = score_views(scene, views, progress=False)
    passes = [score_camera(scene, cam, image) for cam, image in views]
    np.testing.assert_allclose(got.delta_se, sum(p.delta_se for p in passes), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got.contribution, sum(p.contribution / p.pixels for p in passes) / len(views),
                               rtol=1e-12, atol=1e-18)
    np.testing.assert_array_equal(got.hits, sum(p.hits for p in passes))
    np.testing.assert_allclose(got.view_mse, [p.squared_error / (3 * p.pixels) for p in passes], rtol=1e-15)
    assert got.values == sum(3 * p.pixels for p in passes)


def test_pass_masks_rebuild_the_scene_the_run_holds() -> None:
    scene = example_scene(1000, seed=1)
    rng = np.random.default_rng(2)
    rows = np.sort(rng.choice(1000, 700, replace=False))
    enabled = rng.random(700) > 0.2
    work = scene.subset(rows)
    work.opacity_logits[~enabled] = DISABLED_LOGIT
    masks = PassMasks.pack(1000, rows, enabled)
    rebuilt = masks.scene(scene)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(rebuilt, name), getattr(work, name), name)
    assert masks.nbytes == 125 + 88  # a bit per splat each


@pytest.fixture(scope="module")
def local_cluster():
    scene, views = _noisy_views()
    with cluster_map(views, workers=2) as views_at:
        yield scene, views, views_at


def test_cluster_scores_equal_one_process(local_cluster) -> None:
    scene, views, views_at = local_cluster
    assert views_at.workers == 2
    passes = views_at.score_passes(progress=False)
    rows = np.arange(scene.num_splats)
    enabled = np.ones(scene.num_splats, bool)
    enabled[::7] = False
    work = scene.copy()
    work.opacity_logits[~enabled] = DISABLED_LOGIT
    passes.start(scene, True, None)
    remote = passes.score(work, rows, enabled, "score")
    local = LocalPasses(views, progress=False)
    local.start(scene, True, None)
    here = local.score(work, rows, enabled, "score")
    for name in ("contribution", "delta_se", "delta_rel", "hits", "view_mse"):
        np.testing.assert_array_equal(getattr(remote, name), getattr(here, name), name)
    assert (remote.values, remote.squared_error) == (here.values, here.squared_error)
    traffic = views_at.traffic[-1]
    assert traffic.task == "score_group_task"
    assert traffic.groups == -(-len(views) // GROUP_VIEWS) == 3
    assert traffic.results >= 3 * scene.num_splats * 32  # four float64 or int64 sums per splat and group
    assert traffic.sent < 2 * 2 * (scene.num_splats // 8 + 64)  # two bit masks to each worker
    # what the cluster projection of benchmarks/scale.py counts on: the partial sums hold the rows the run still
    # holds (culling drops its culled rows within COMPACT_FRACTION of those left), so a pass over a third of the
    # rows moves a third of the bytes (its masks: a bit per splat of the first scene and one per row held)
    third = rows[::3]
    part = passes.partial(work.subset(third), third, enabled[third], "score")
    local_part = local.partial(work.subset(third), third, enabled[third], "score")
    np.testing.assert_array_equal(part.delta_se, local_part.delta_se)
    smaller = views_at.traffic[-1]
    assert 32 * third.size * 3 <= smaller.results <= 32 * third.size * 3 + 3 * 1024
    assert smaller.sent < traffic.sent


@pytest.mark.parametrize("folds", [1, 3])
def test_cluster_culling_equals_one_process(local_cluster, folds: int) -> None:
    """Every pass, a fold's score and its plain renders run on the workers (three folds: one group each)."""
    scene, views, views_at = local_cluster
    here, log_here = cull(scene, views, iterations=4, progress=False, folds=folds)
    there, log_there = cull(scene, views, iterations=4, progress=False, view_map=views_at, folds=folds)
    assert here.num_splats < scene.num_splats
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(there, name), getattr(here, name), name)
    assert log_there.to_json() == log_here.to_json()


def test_cluster_compensation_equals_one_process(local_cluster) -> None:
    """Both fits, their every trial and CG product run on the workers: the same offsets, errors and colours."""
    scene, views, views_at = local_cluster
    here = compensate_culled(scene, views, progress=False)
    there = compensate_culled(scene, views, progress=False, view_map=views_at)
    assert here[1] == there[1] and here[2] == there[2]
    assert here[2].accepted and here[2].iterations > 0  # the colours moved: the CG products ran
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(there[0], name), getattr(here[0], name), name)
    tasks = {t.task for t in views_at.traffic}
    assert {"_offset_errors", "_colour_sums", "_normal_products", "_changed_errors"} <= tasks


def test_cluster_importance_equals_one_process_and_the_plain_sum(local_cluster) -> None:
    """The precision classes' importance measured on the workers: the same bytes as in this process, and the
    plain camera-by-camera sum of the contributions to rounding."""
    from splatpress.stages.observations import importance, view_importance

    scene, views, views_at = local_cluster
    there = view_importance(scene, views_at, progress=False)
    np.testing.assert_array_equal(there, view_importance(scene, LocalMap(views), progress=False))
    np.testing.assert_allclose(there, importance(scene, [c for c, _ in views], progress=False), rtol=1e-12)
    assert (there > 0).mean() > 0.5 and views_at.traffic[-1].task == "_importance_task"


def test_local_map_sums_like_a_plain_loop() -> None:
    """The colour fit's grouped sums against the plain sum over views they replace (to rounding)."""
    from splatpress.stages.colour_fit import _normal_products

    scene, views = _noisy_views(11, 800)
    x = np.random.default_rng(5).normal(size=(scene.num_splats, 3))
    weights = np.linspace(0.5, 2.0, len(views))
    grouped = LocalMap(views).map_reduce(_normal_products, scene, x, weights, "no logs")
    plain = sum(_normal_products(scene, [view], i, x, weights, "no logs") for i, view in enumerate(views))
    np.testing.assert_allclose(grouped, plain, rtol=1e-12, atol=1e-14)


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("example")
    return make_example(out, num_splats=1500, num_views=17, width=96, height=72, show_progress=False)


def test_compress_with_workers_writes_the_same_file(example: Path, tmp_path: Path) -> None:
    args = ["compress", "-q", "-m", str(example / "model"), "-s", str(example / "data"), "-r", "1",
            "--iterations", "2", "--final-iterations", "1"]
    assert main([*args, "-o", str(tmp_path / "one.splatpress")]) == 0
    proc = subprocess.run([sys.executable, "-m", "splatpress", *args, "--workers", "2",
                           "-o", str(tmp_path / "two.splatpress")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "two.splatpress").read_bytes() == (tmp_path / "one.splatpress").read_bytes()


def test_unreachable_scheduler_is_one_line(example: Path, tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "splatpress", "cull", "-q", "-m", str(example / "model"),
                           "-s", str(example / "data"), "-o", str(tmp_path / "out.ply"), "--iterations", "1",
                           "--scheduler", "tcp://127.0.0.1:9"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Dask scheduler at tcp://127.0.0.1:9" in proc.stderr
    assert not (tmp_path / "out.ply").exists()
