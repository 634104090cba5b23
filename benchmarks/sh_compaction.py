"""SH energy compaction and SH degree change measured on the trained fixtures (thesis 7.5, Fig. 4.1).

For each fixture (``benchmarks/make_fixtures.py``: trained at ``-r 2`` with every 8th photo held out) the solver is
weighted by the contributions to the training cameras and judged on the held-out test views against the photos:

- compaction with the defaults (λ = 1.0, α = 0.9): the fraction of AC coefficients that quantize to zero with the
  codec's AC precision factor (q(x) = ⌊½ + x·32⌋ = 0 in YCoCg), overall and per Y, Co, Cg channel, before and
  after; the mean per-splat AC L2 norm (YCoCg) before and after; ΔPSNR = PSNR(original) − PSNR(compacted) on the
  test views, also with the AC coefficients of both quantized (the codec's step after compaction); the solver's
  time and splats per second; the contribution pass's time, separately;
- ``--sweep``: the same for λ at α = 0.9 and for α at λ = 1.0 (the calibration of the weight normalisation:
  λ/P_ref is what the solution depends on, so a λ sweep at fixed P_ref is a P_ref sweep);
- degree change: test PSNR of plain truncation against the solver's fit for 3 → 0, 1, 2;
- solver speed at degree 3 with 100 cameras that all see every splat (the densest case), 1 and 2 threads.

Run: ``nice python -m benchmarks.sh_compaction [--only fox] [--sweep] [--json out.json]``. Writes
``benchmarks/results/sh_compaction.json``. ``--smoke`` (CI): the fox smoke fixture
(``make_fixtures.py --smoke``), a two-point sweep, the degree change, the speed with 4 cameras and the memory
measurement on 2,000 splats; results into the smoke folder.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from benchmarks.make_fixtures import FIXTURES, fixture_dir, fixture_resolution, fixture_source, use_smoke_fixtures
from benchmarks.results_io import write_results
from splatpress.codec.params import CodecParams
from splatpress.evaluate.views import evaluate_scene
from splatpress.scene import GaussianScene
from splatpress.sh import rgb_to_ycocg, ycocg_to_rgb
from splatpress.stages.observations import REFERENCE_PIXELS, Observations, observe
from splatpress.stages.sh_fit import (
    DEFAULT_ALPHA,
    DEFAULT_LAMBDA,
    DEGREE_LAMBDA,
    ac_zero_fraction,
    change_degree,
    compact,
    fit_sh,
    mean_ac_norm,
    truncate_degree,
)

LAMBDAS = (0.1, 0.3, 0.6, 1.0, 1.5, 3.0, 10.0)
ALPHAS = (0.8, 0.85, 0.9, 0.95, 1.0)
#: (λ, α) of the degree-change solver: unregularised, the default (λ = 0.01, no column rule), the compaction's
DEGREE_FITS = ((0.0, 1.0), (DEGREE_LAMBDA, 1.0), (DEFAULT_LAMBDA, DEFAULT_ALPHA))


@dataclass
class Case:
    scene: GaussianScene
    test_views: list
    observations: Observations
    contribution_seconds: float
    base_psnr: float
    base_psnr_q: float


def quantize_ac(scene: GaussianScene, pf: float) -> GaussianScene:
    """``scene`` with its AC coefficients quantized and de-quantized in YCoCg (Eq. 8.2), as the codec stores them."""
    out = scene.copy()
    ac = rgb_to_ycocg(scene.sh[:, 1:].astype(np.float64))
    out.sh[:, 1:] = ycocg_to_rgb(np.floor(0.5 + ac * pf) / pf)
    return out


def test_psnr(scene: GaussianScene, views: list) -> float:
    return float(evaluate_scene(scene, views, use_lpips=False, progress=False).mean("psnr"))


def load_case(name: str, progress: bool) -> Case:
    from splatpress.io.dataset import load_dataset
    from splatpress.io.model_folder import load_model

    model = load_model(fixture_dir(name))
    ds = load_dataset(fixture_source(name), resolution=fixture_resolution(name), eval_split=True)
    start = time.perf_counter()
    obs = observe(model.scene, [v.camera for v in ds.train], progress=progress)
    seconds = time.perf_counter() - start
    pf = CodecParams().ac_pf
    return Case(model.scene, ds.test, obs, seconds, test_psnr(model.scene, ds.test),
                test_psnr(quantize_ac(model.scene, pf), ds.test))


def measure_compaction(case: Case, lam: float, alpha: float) -> dict:
    pf = CodecParams().ac_pf
    out, result = compact(case.scene, case.observations, lam=lam, alpha=alpha, ac_pf=pf)
    psnr = test_psnr(out, case.test_views)
    psnr_q = test_psnr(quantize_ac(out, pf), case.test_views)
    return {
        "lambda": lam, "alpha": alpha,
        "zero_before": ac_zero_fraction(case.scene.sh, pf), "zero_after": ac_zero_fraction(out.sh, pf),
        "ac_norm_before": mean_ac_norm(case.scene.sh), "ac_norm_after": mean_ac_norm(out.sh),
        "column_rule_fraction": float(result.column_rule.sum() / max(1, case.scene.num_splats * (out.sh.shape[1] - 1))),
        "psnr": psnr, "delta_psnr": case.base_psnr - psnr,
        "psnr_q": psnr_q, "delta_psnr_q": case.base_psnr - psnr_q,
        "solver_seconds": result.seconds, "splats_per_second": case.scene.num_splats / max(result.seconds, 1e-9),
        "seen_fraction": float(result.seen.mean()),
    }


def measure_degrees(case: Case) -> list[dict]:
    rows = []
    for degree in (0, 1, 2):
        row = {"degree": degree, "truncation": test_psnr(truncate_degree(case.scene, degree), case.test_views)}
        for lam, alpha in DEGREE_FITS:
            if degree == 0 and (lam, alpha) != DEGREE_FITS[0]:
                continue  # no AC coefficients: λ and α do not matter
            lowered, _ = change_degree(case.scene, degree, case.observations, lam=lam, alpha=alpha)
            row[f"fit lambda={lam:g} alpha={alpha:g}"] = test_psnr(lowered, case.test_views)
        rows.append(row)
    return rows


def dense_observations(scene: GaussianScene, cameras: int, seed: int = 0) -> Observations:
    """Every camera sees every splat (random weights, camera centres on a sphere): the solver's densest case."""
    from splatpress.app.references import cameras_around

    rng = np.random.default_rng(seed)
    cams = cameras_around(scene, count=cameras)
    n = scene.num_splats
    ptr = np.arange(cameras + 1, dtype=np.int64) * n
    index = np.tile(np.arange(n, dtype=np.int32), cameras)
    weight = rng.lognormal(0.0, 1.0, size=n * cameras).astype(np.float32)
    return Observations(np.stack([c.center for c in cams]), ptr, index, weight, n)


def measure_speed(scene: GaussianScene, cameras: int = 100) -> dict:
    obs = dense_observations(scene, cameras)
    pf = CodecParams().ac_pf
    fit_sh(scene.subset(np.arange(min(1000, scene.num_splats))), _head(obs, 1000), pf=pf)  # compile / warm up
    out = {"splats": scene.num_splats, "cameras": cameras, "degree": scene.sh_degree}
    threads = numba.get_num_threads()
    for t in sorted({1, threads}):
        numba.set_num_threads(t)
        seconds = min(fit_sh(scene, obs, pf=pf).seconds for _ in range(3))
        out[f"threads={t}"] = {"seconds": seconds, "splats_per_second": scene.num_splats / seconds}
    numba.set_num_threads(threads)
    return out


def _head(obs: Observations, n: int) -> Observations:
    """The observations of the first ``n`` splats."""
    keep = obs.index < n
    counts = np.array([keep[obs.ptr[c]:obs.ptr[c + 1]].sum() for c in range(obs.num_cameras)], np.int64)
    ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return Observations(obs.centres, ptr, obs.index[keep], obs.weight[keep], min(n, obs.num_splats))


def measure_memory(splats: int, cameras: int = 100, visible: float = 0.5, seed: int = 0) -> dict:
    """Peak memory (numpy allocations, ``tracemalloc``) of collecting the observations of ``cameras`` cameras that
    each see a random ``visible`` fraction of ``splats`` splats, and of solving them at degree 3."""
    import tracemalloc

    from splatpress.app.references import cameras_around
    from splatpress.stages.observations import ObservationBuilder

    rng = np.random.default_rng(seed)
    scene = GaussianScene(rng.normal(size=(splats, 3)), np.full((splats, 3), -3.0),
                          np.tile([1.0, 0, 0, 0], (splats, 1)), np.zeros(splats), rng.normal(0.0, 0.1, (splats, 16, 3)))
    cams = cameras_around(scene, count=cameras)
    fit_sh(scene.subset(np.arange(256)), dense_observations(scene.subset(np.arange(256)), 4), pf=1.0)  # compile
    scene_bytes = sum(a.nbytes for a in (scene.means, scene.log_scales, scene.quats, scene.opacity_logits, scene.sh))
    tracemalloc.start()
    builder = ObservationBuilder(splats, cams)
    for i in range(cameras):
        contribution = np.where(rng.random(splats) < visible, rng.lognormal(0.0, 1.0, splats), 0.0)
        builder.add(i, contribution)
        del contribution
    obs = builder.build()
    _, peak_build = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    result = fit_sh(scene, obs, pf=32.0)
    _, peak_fit = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"splats": splats, "cameras": cameras, "visible": visible, "pairs": obs.num_pairs,
            "observation_bytes": obs.index.nbytes + obs.weight.nbytes, "scene_bytes": scene_bytes,
            "peak_build_bytes": peak_build, "peak_fit_bytes": peak_fit, "fit_seconds": result.seconds}


def fmt_zero(z: dict) -> str:
    return f"{100 * z['all']:.1f} ({100 * z['Y']:.1f} / {100 * z['Co']:.1f} / {100 * z['Cg']:.1f})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="one fixture by name")
    parser.add_argument("--sweep", action="store_true", help="also sweep λ and α")
    parser.add_argument("--lambdas", type=float, nargs="+", default=list(LAMBDAS), help="λ values of the sweep")
    parser.add_argument("--alphas", type=float, nargs="+", default=list(ALPHAS), help="α values of the sweep")
    parser.add_argument("--weight-power", type=float, default=1.0,
                        help="rows weighted by the normalised contribution to this power (2: the literal "
                             "substitution of Eq. 7.12-7.13; the library uses 1)")
    parser.add_argument("--no-degrees", action="store_true", help="skip the degree-change comparison")
    parser.add_argument("--no-speed", action="store_true", help="skip the dense 100-camera speed measurement")
    parser.add_argument("--memory-splats", type=int, default=0,
                        help="also measure peak memory for this many generated splats and 100 cameras (e.g. 1000000)")
    parser.add_argument("--json", help="write every number as JSON")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--smoke", action="store_true", help="the fox smoke fixture, everything small (CI)")
    args = parser.parse_args()
    speed_cameras = 100
    if args.smoke:
        args.only = args.only or "fox"
        use_smoke_fixtures([args.only])
        args.sweep, args.lambdas, args.alphas, args.memory_splats, speed_cameras = True, [0.3], [0.8], 2000, 4

    results: dict = {"reference_pixels": REFERENCE_PIXELS, "threads": numba.get_num_threads(),
                     "weight_power": args.weight_power, "fixtures": {}}
    names = [fx.name for fx in FIXTURES if args.only in (None, fx.name)]
    for name in names:
        if not (fixture_dir(name, require=False) / "fixture.json").is_file():
            print(f"fixture {name} missing: run python -m benchmarks.make_fixtures", file=sys.stderr)
            continue
        case = load_case(name, progress=not args.quiet)
        fit_sh(case.scene.subset(np.arange(256)), _head(case.observations, 256), pf=1.0)  # compile outside the timing
        if args.weight_power != 1.0:
            obs = case.observations
            obs.weight = (obs.weight.astype(np.float64) ** args.weight_power).astype(np.float32)
        entry: dict = {"splats": case.scene.num_splats, "train_cameras": case.observations.num_cameras,
                       "test_views": len(case.test_views), "pairs": case.observations.num_pairs,
                       "contribution_seconds": case.contribution_seconds, "base_psnr": case.base_psnr,
                       "base_psnr_ac_quantized": case.base_psnr_q}
        entry["default"] = measure_compaction(case, DEFAULT_LAMBDA, DEFAULT_ALPHA)
        if args.sweep:
            entry["sweep"] = [measure_compaction(case, lam, DEFAULT_ALPHA) for lam in args.lambdas
                              if lam != DEFAULT_LAMBDA]
            entry["sweep"] += [measure_compaction(case, DEFAULT_LAMBDA, a) for a in args.alphas if a != DEFAULT_ALPHA]
        if not args.no_degrees:
            entry["degrees"] = measure_degrees(case)
        results["fixtures"][name] = entry
        print(f"[{name}] done", file=sys.stderr, flush=True)

    print(f"\n### SH energy compaction (P_ref = {REFERENCE_PIXELS:g} px, {results['threads']} threads, test views "
          "against the photos)\n")
    print("| fixture | splats | λ | α | zero AC before, % (Y / Co / Cg) | zero AC after, % (Y / Co / Cg) | "
          "AC L2 before → after | ΔPSNR dB | ΔPSNR +q dB | solver s | splats/s | contribution pass s |")
    print("|---|---:|---:|---:|---|---|---|---:|---:|---:|---:|---:|")
    for name, e in results["fixtures"].items():
        for r in [e["default"], *e.get("sweep", [])]:
            print(f"| {name} | {e['splats']:,} | {r['lambda']:g} | {r['alpha']:g} | {fmt_zero(r['zero_before'])} | "
                  f"{fmt_zero(r['zero_after'])} | {r['ac_norm_before']:.4f} → {r['ac_norm_after']:.4f} | "
                  f"{r['delta_psnr']:.3f} | {r['delta_psnr_q']:.3f} | {r['solver_seconds']:.2f} | "
                  f"{r['splats_per_second']:,.0f} | {e['contribution_seconds']:.1f} ({e['train_cameras']} cams) |")
    for name, e in results["fixtures"].items():
        print(f"\n{name}: base test PSNR {e['base_psnr']:.3f} dB, with the AC quantized "
              f"{e['base_psnr_ac_quantized']:.3f} dB")
    if any("degrees" in e for e in results["fixtures"].values()):
        print("\n### SH degree change 3 → D: test PSNR, dB\n")
        keys = ["truncation"] + [f"fit lambda={lam:g} alpha={a:g}" for lam, a in DEGREE_FITS]
        print("| fixture | D | original | " + " | ".join(keys) + " |")
        print("|---|---:|---:|" + "---:|" * len(keys))
        for name, e in results["fixtures"].items():
            for r in e.get("degrees", []):
                cells = [f"{r[k]:.3f}" if k in r else "=" for k in keys]
                print(f"| {name} | {r['degree']} | {e['base_psnr']:.3f} | " + " | ".join(cells) + " |")

    if not args.no_speed and results["fixtures"]:
        from splatpress.io.model_folder import load_model

        scene = load_model(fixture_dir(names[0])).scene
        speed = measure_speed(scene, speed_cameras)
        results["speed"] = speed
        print(f"\n### Solver speed: degree {speed['degree']}, {speed['cameras']} cameras seeing all "
              f"{speed['splats']:,} splats ({names[0]})\n")
        print("| threads | seconds | splats/s |")
        print("|---:|---:|---:|")
        for key, v in speed.items():
            if key.startswith("threads="):
                print(f"| {key[8:]} | {v['seconds']:.2f} | {v['splats_per_second']:,.0f} |")
    if args.memory_splats:
        mem = measure_memory(args.memory_splats)
        results["memory"] = mem
        gib = 2.0**30
        print(f"\n### Memory: {mem['splats']:,} splats, {mem['cameras']} cameras each seeing "
              f"{100 * mem['visible']:.0f} % ({mem['pairs']:,} pairs)\n")
        print(f"observations {mem['observation_bytes'] / gib:.2f} GiB; peak while collecting "
              f"{mem['peak_build_bytes'] / gib:.2f} GiB, while solving {mem['peak_fit_bytes'] / gib:.2f} GiB "
              f"(the scene itself: {mem['scene_bytes'] / gib:.2f} GiB); solver {mem['fit_seconds']:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    path = write_results("sh_compaction", results, smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
