"""Rate control: the size parser and the goal's band by hand, the cut search against brute force, the culling
order against the culling run itself, and whole encodes that must never pass the target."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from splatpress.app.example import example_cameras, example_scene, make_example
from splatpress.app.references import self_reference
from splatpress.encoder import EncoderSettings
from splatpress.rate_control import (
    MAX_LATE_PROBES,
    MAX_PROBES,
    SECANT_REACH,
    Goal,
    Probe,
    _proxy_aim,
    compress_to_goal,
    parse_size,
)
from splatpress.stages.cull import cull
from splatpress.stages.cull_path import DEEPEN_STAGES, CullPath, find_cut

ROOT = Path(__file__).resolve().parents[1]


def test_parse_size_units() -> None:
    assert parse_size("2000000") == 2_000_000
    assert parse_size("2MB") == parse_size("2 mb") == parse_size("2M") == 2_000_000
    assert parse_size("800kB") == 800_000
    assert parse_size("1.5MiB") == 1_572_864
    assert parse_size("3KiB") == 3072
    for bad in ("", "2QB", "-1", "MB", "0", "1e6", "2 M B"):
        with pytest.raises(ValueError, match="not a size"):
            parse_size(bad)


def test_goal_band() -> None:
    size = Goal("size", 1_000_000)
    assert size.met(1_000_000) and not size.met(1_000_001)
    assert size.close(950_000) and size.close(1_000_000) and not size.close(949_999)
    assert 950_000 < size.aim < 1_000_000
    loss = Goal("loss", 0.3)
    assert loss.close(0.25) and loss.close(0.3) and not loss.close(0.2499) and not loss.close(0.3001)
    assert 0.25 < loss.aim < 0.3
    assert Goal("loss", -0.5).met(-0.6) and not Goal("loss", -0.5).met(-0.4)  # a gain asked for
    for kind, value in (("size", 0), ("size", float("inf")), ("loss", float("nan")), ("psnr", 1.0)):
        with pytest.raises(ValueError):
            Goal(kind, value)


def test_a_narrower_band() -> None:
    """A band given replaces the default one, below the target only, and its aim is its middle."""
    size = Goal("size", 1_000_000, 0.01)
    assert size.close(990_000) and size.close(1_000_000) and not size.close(989_999)
    assert not size.close(1_000_001) and 990_000 < size.aim < 1_000_000
    loss = Goal("loss", 0.3, 0.01)
    assert loss.close(0.29) and not loss.close(0.2899) and 0.29 < loss.aim < 0.3
    for kind, band in (("size", 0.0), ("size", 1.0), ("size", -0.1), ("loss", 0.0), ("loss", float("inf"))):
        with pytest.raises(ValueError, match="band"):
            Goal(kind, 1000.0, band)


@pytest.mark.parametrize("flags", [["--no-cull", "--no-compact", "--target-size", "1MB"],
                                   ["--band", "0.01"]])
def test_a_target_the_command_cannot_follow_is_refused(example, tmp_path: Path, flags: list[str]) -> None:
    """A target without culling (the codec alone cannot aim at a size) or a band without a target: one line,
    no output, before any work."""
    root = example[0]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), *sys.path])}
    out = tmp_path / "out.splatpress"
    proc = subprocess.run([sys.executable, "-m", "splatpress", "compress", "-q", "-m", str(root / "model"),
                           "-s", str(root / "data"), "-o", str(out), *flags],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0
    assert ("needs culling" if "--no-cull" in flags else "--band applies") in proc.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("seed", range(6))
def test_find_cut_matches_brute_force(seed: int) -> None:
    """The search on monotone step functions with plateaus, against a scan of every cut; with a resolution, a cut
    that meets the aim within that many cuts of the exact one."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    steps = np.cumsum(rng.integers(0, 3, n + 1)).astype(float)  # non-decreasing, with repeats
    calls: list[int] = []
    for decreasing in (True, False):
        values = steps[::-1].copy() if decreasing else steps

        def proxy(r: int, values: np.ndarray = values) -> float:
            calls.append(r)
            return float(values[r])

        for aim in (values.min() - 1, values.max() + 1, *rng.choice(values, 4), *(rng.choice(values, 2) + 0.5)):
            calls.clear()
            ok = [r for r in range(n + 1) if values[r] <= aim]
            if decreasing:
                expected = min(ok) if ok else n
            else:
                expected = max(ok) if ok else 0
            assert find_cut(proxy, n, aim, decreasing, progress=False) == expected
            assert len(calls) <= 2 + 2 * int(np.ceil(np.log2(n + 1)))
            for resolution in (2, 7, 40):
                r = find_cut(proxy, n, aim, decreasing, progress=False, resolution=resolution)
                assert abs(r - expected) <= resolution
                assert (values[r] <= aim) == (values[expected] <= aim)
            # values already at hand narrow the range, and never change the cut
            known = {int(r): float(values[r]) for r in rng.choice(n + 1, size=min(n + 1, 5), replace=False)}
            calls.clear()
            assert find_cut(proxy, n, aim, decreasing, progress=False, known=known) == expected


@pytest.mark.parametrize("decreasing", [True, False])
def test_find_cut_is_quick_on_a_smooth_proxy(decreasing: bool) -> None:
    """On a smooth convex proxy with a little noise (as a culling path's bytes or loss), the interpolating search
    finds the exact cut in a fraction of bisection's log₂(length) evaluations."""
    n = 200_000
    rng = np.random.default_rng(5)
    r = np.arange(n + 1)
    loss = 0.2 + 1.5 * (r / n) ** 2 + np.cumsum(rng.normal(0.0, 1e-5, n + 1))
    values = np.maximum.accumulate(loss)
    values = values[::-1].copy() if decreasing else values
    calls: list[int] = []

    def proxy(cut: int) -> float:
        calls.append(cut)
        return float(values[cut])

    for aim in (0.3, 0.9, 1.6):
        calls.clear()
        ok = np.flatnonzero(values <= aim)
        expected = int(ok.min()) if decreasing else int(ok.max())
        assert find_cut(proxy, n, aim, decreasing, progress=False) == expected
        assert len(calls) <= 12 < np.log2(n)


def _views(n: int = 4000, seed: int = 3):
    scene = example_scene(n, seed=seed)
    return scene, self_reference(scene, example_cameras(6, 64, 48), progress=False)


def test_batches_replay_the_culling_run() -> None:
    """Removing the recorded order from the input gives the culling run's own output, and every batch boundary the
    scene ``on_iteration`` saw; ``stop`` ends the run after the batch that made it true."""
    scene, views = _views()
    batches: list[np.ndarray] = []
    seen: list[np.ndarray] = []
    culled, report = cull(scene, views, iterations=4, dmse_max=1e-6, progress=False,
                          on_batch=lambda _it, removed: batches.append(removed.copy()),
                          on_iteration=lambda _it, s: seen.append(np.sort(s.means[:, 0])))
    order = np.concatenate(batches)
    assert order.size == np.unique(order).size == scene.num_splats - culled.num_splats > 0
    keep = np.ones(scene.num_splats, bool)
    keep[order] = False
    np.testing.assert_array_equal(scene.subset(keep).means, culled.means)
    done = 0
    for batch, after in zip(batches, seen, strict=True):
        done += batch.size
        keep = np.ones(scene.num_splats, bool)
        keep[order[:done]] = False
        np.testing.assert_array_equal(np.sort(scene.means[keep, 0]), after)
    first = batches[0].size
    stopped, short = cull(scene, views, iterations=4, dmse_max=1e-6, progress=False,
                          stop=lambda: True)
    assert stopped.num_splats == scene.num_splats - first
    assert len(short.iterations) == 1 and report.final_splats < stopped.num_splats


@pytest.mark.parametrize(("iterations", "budget"), [(3, None), (2, 5)])
def test_cull_path_starts_as_the_encoder_culling_and_deepens(iterations: int, budget: int | None) -> None:
    """The path's first run is the encoder's culling (all of it, or its part before compaction with the budget
    spread over every iteration); deepening goes on from its end in stages, each test seeing the cut it names."""
    scene, views = _views()
    path = CullPath(scene, views, iterations, 1e-7, budget, progress=False)
    culled, _ = cull(scene, views, iterations=iterations, dmse_max=1e-7, budget_iterations=budget, progress=False)
    np.testing.assert_array_equal(path.cut(path.order.size).means, culled.means)
    np.testing.assert_array_equal(path.cut(0).means, scene.means)
    start = path.order.size
    goal = culled.num_splats // 2
    asked: list[tuple[int, int]] = []  # (cut asked about, splats the path's cut there holds)

    def reached(r: int) -> bool:
        asked.append((r, path.cut(r).num_splats))
        return scene.num_splats - r <= goal

    assert path.deepen(reached)
    # every test, the ones a running stage asks after each batch included, sees the cut it names
    assert len(asked) > 2 and all(n == scene.num_splats - r for r, n in asked)
    assert path.dmse_max > 1e-7 and path.stages >= 1 and len(path.reports) == 1 + path.stages
    assert not path.deepen(lambda r: False)  # never: every stage runs, and no more
    assert path.stages == DEEPEN_STAGES and path.dmse_max == 1e-7 * 2**DEEPEN_STAGES
    assert scene.num_splats - path.order.size <= goal < scene.num_splats - start
    np.testing.assert_array_equal(path.order[:start], np.concatenate(path.parts)[:start])
    assert np.unique(path.order).size == path.order.size


def test_a_path_without_a_first_run_deepens_from_the_scene() -> None:
    """No iterations (an encoder without culling after compaction): the path starts empty, at the scene itself."""
    scene, views = _views()
    path = CullPath(scene, views, 0, 1e-7, progress=False)
    assert path.order.size == 0 and path.reports == [] and path.cut(0).num_splats == scene.num_splats
    assert path.deepen(lambda r: r > 0) and path.stages >= 1 and path.order.size > 0


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory):
    from splatpress.io.dataset import load_dataset
    from splatpress.io.model_folder import load_model

    root = make_example(tmp_path_factory.mktemp("rate") / "ex", num_splats=1500, num_views=10, width=64, height=48,
                        show_progress=False)
    ds = load_dataset(root / "data", resolution=1, eval_split=True, load_images=True)
    return (root, load_model(root / "model"), [(v.camera, v.image) for v in ds.train],
            [(v.camera, v.image) for v in ds.test])


def _free_encode(example, settings: EncoderSettings) -> tuple[int, float]:
    from splatpress.encoder import compress_scene

    _, model, refs, test = example
    encoded, report = compress_scene(model.scene, refs, test, None, settings, progress=False)
    return len(encoded.data), report.steps[0].psnr - report.steps[-1].psnr


@pytest.mark.parametrize("kind", ["size", "loss"])
def test_encode_meets_the_goal_and_keeps_the_closest_probe(example, kind: str) -> None:
    """A target a little past the default's point: the file meets it, the report's last step is the file, and
    the kept probe is the one closest to the target among those that meet it. (The loss goal runs without
    compaction: on this tiny scene compaction's loss dwarfs culling's, and the colour fit recovers more of it the
    fewer splats are left, so the loss does not grow with the cut.)"""
    _, model, refs, test = example
    settings = EncoderSettings(iterations=4, final_iterations=1, compact=kind == "size", step_sizes=True)
    size, loss = _free_encode(example, settings)
    goal = Goal("size", 0.9 * size) if kind == "size" else Goal("loss", loss + 0.3)
    encoded, report = compress_to_goal(model.scene, refs, test, None, goal, settings, progress=False)
    rc = report.rate_control
    reached = len(encoded.data) if kind == "size" else report.steps[0].psnr - report.steps[-1].psnr
    assert goal.met(reached) and rc["reached"] == pytest.approx(reached)
    assert report.steps[-1].bytes == len(encoded.data)
    assert all(st.bytes > 0 for st in report.steps)  # the kept try's deferred sizes were measured
    cuts = [st for st in report.steps if st.name.startswith("cull")]
    assert cuts[-1].splats == encoded.decoded.num_splats and all("cut at" in st.name for st in cuts)
    met = [p["reached"] for p in rc["probes"] if goal.met(p["reached"])]
    assert rc["reached"] == max(met) and 1 <= len(rc["probes"]) <= max(MAX_PROBES, MAX_LATE_PROBES)
    assert rc["close"] == goal.close(reached)
    # deeper than the junction (the encoder's file without its last iterations): cut after compaction, where
    # the steps between the two culling runs are those of the encoder and ran once; a size target below the
    # junction's compacted bytes goes there without trying the junction
    first = rc["culling_runs"][0]
    junction = rc["probes"][0]
    if junction["after_compaction"]:
        assert kind == "size" and rc["after_compaction"]
    else:
        assert junction["cut"] == first["initial_splats"] - first["final_splats"]
        assert rc["after_compaction"] == goal.beyond(junction["reached"])
    chosen = rc["probes"][rc["chosen"]]
    if chosen["after_compaction"]:
        names = [st.name for st in report.steps]
        assert names[1].startswith("cull (cut at") and names[-3].startswith("cull (after compaction, cut at")
        assert report.steps[1].splats == first["final_splats"]


def test_the_pieces_of_a_cut_after_compaction_are_the_encoders(example) -> None:
    """The encoder run step by step gives compress_scene's file; the culling run after compaction starts as the
    encoder's final culling: so the try at the end of that run's first part is the default encode, byte for
    byte."""
    from splatpress.encoder import FINAL_CULL, Encoder, compress_scene, plan_steps

    _, model, refs, test = example
    settings = EncoderSettings(iterations=4, final_iterations=2)
    whole, _ = compress_scene(model.scene, refs, test, None, settings, progress=False)
    encoder = Encoder(refs, test, None, settings, progress=False)
    steps = plan_steps(settings, encoder.target)
    current = encoder.target.prepare(model.scene)  # the input as compress_scene hands it to the steps
    for name in steps[: steps.index(FINAL_CULL)]:
        current = encoder.run(name, current)
    path = CullPath(current, refs, 2, settings.dmse_max, 2, progress=False)
    current = path.cut(path.order.size)
    for name in steps[steps.index(FINAL_CULL) + 1:]:
        current = encoder.run(name, current)
    assert encoder.finish(current)[0].data == whole.data


def test_deferred_step_sizes_are_the_eager_ones(example) -> None:
    """An encoder that defers its steps' sizes (as the rate control's tries do) reports, once it measures them,
    the bytes an encoder measuring each step at once reports: the scenes it kept were not changed since."""
    from splatpress.encoder import FINAL_CULL, Encoder, plan_steps

    _, model, refs, test = example
    settings = EncoderSettings(iterations=3, final_iterations=1, step_sizes=True)
    eager, deferred = (Encoder(refs, test, None, settings, progress=False) for _ in range(2))
    deferred.defer_sizes = True
    steps = [name for name in plan_steps(settings, eager.target) if name != FINAL_CULL]
    for encoder in (eager, deferred):
        current = model.scene
        for name in steps:
            current = encoder.run(name, current)
    assert all(st.bytes == -1 for st in deferred.report.steps)
    deferred.size_steps()
    assert [(st.name, st.splats, st.bytes, st.psnr) for st in deferred.report.steps] == \
        [(st.name, st.splats, st.bytes, st.psnr) for st in eager.report.steps]


def test_unreachable_size_is_an_error_and_writes_nothing(example, tmp_path: Path) -> None:
    root = example[0]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), *sys.path])}
    out = tmp_path / "small.splatpress"
    proc = subprocess.run([sys.executable, "-m", "splatpress", "compress", "-q", "-m", str(root / "model"),
                           "-s", str(root / "data"), "-o", str(out), "--iterations", "2", "--target-size", "1kB"],
                          capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and str(out) in proc.stderr
    assert "cannot reach 1,000 bytes" in proc.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_loss_goal_where_less_culling_loses_more(example) -> None:
    """With compaction on this tiny scene, the colour fits recover more the more is culled, so the loss falls along
    the path: a target just above the encoder's own point is still met (its first probe is that point)."""
    _, model, refs, test = example
    settings = EncoderSettings(iterations=3, final_iterations=0)
    _, loss = _free_encode(example, settings)
    goal = Goal("loss", loss + 0.3)
    encoded, report = compress_to_goal(model.scene, refs, test, None, goal, settings, progress=False)
    assert goal.met(report.rate_control["reached"])
    assert report.rate_control["probes"][0]["cut"] == report.rate_control["culling_runs"][0]["initial_splats"] - \
        report.rate_control["culling_runs"][0]["final_splats"]


def _probe(proxy: float, reached: float) -> Probe:
    return Probe(cut=0, splats=1, proxy=proxy, reached=reached, bytes=0, psnr=0.0, seconds=0.0)


def test_proxy_aim_interpolates_inside_a_bracket_and_extrapolates_outside() -> None:
    """Between a probe below the aim and one above, the next aim is where their line (proxy → reached) meets it;
    with probes on one side only, the line through the last two, its step capped at SECANT_REACH times their
    distance; with one probe, or a line that does not rise, the last correction applies."""
    goal = Goal("loss", 0.0)  # aim −0.025 dB
    one = [_probe(0.10, -0.388)]
    assert _proxy_aim(goal, one, correct=-0.388 - 0.10) == pytest.approx(-0.025 + 0.388 + 0.10)
    one_side = [*one, _probe(0.14, -0.352)]  # slope 0.9: the line meets the aim at 0.14 + 0.327 / 0.9
    assert _proxy_aim(goal, one_side, correct=-0.352 - 0.14) == pytest.approx(0.14 + SECANT_REACH * 0.04)
    near = [_probe(0.10, -0.100), _probe(0.14, -0.060)]  # slope 1: the aim within reach, met exactly
    assert _proxy_aim(goal, near, correct=-0.060 - 0.14) == pytest.approx(0.14 + 0.035)
    falling = [_probe(0.10, -0.352), _probe(0.14, -0.388)]  # deeper lost less: no line, the correction
    assert _proxy_aim(goal, falling, correct=-0.388 - 0.14) == pytest.approx(-0.025 + 0.388 + 0.14)
    bracket = [*one_side, _probe(0.60, 0.523)]  # the nearest below is the second, the one above the third
    t = (-0.025 + 0.352) / (0.523 + 0.352)
    aim = _proxy_aim(goal, bracket, correct=0.523 - 0.60)
    assert aim == pytest.approx(0.14 + t * (0.60 - 0.14)) and 0.14 < aim < 0.60
    size = Goal("size", 1000.0)  # aim 975 bytes; reached rises with the proxy (bytes) too
    assert _proxy_aim(size, [_probe(900.0, 1100.0), _probe(800.0, 950.0)], correct=950.0 / 800.0) == \
        pytest.approx(800.0 + (975.0 - 950.0) * (100.0 / 150.0))
    assert _proxy_aim(size, [_probe(900.0, 1100.0)], correct=1100.0 / 900.0) == pytest.approx(975.0 * 900.0 / 1100.0)
