"""Culling against the pruning rules other tools use, at the same numbers of splats kept (thesis 6.1, 6.4).

On every trained fixture (``benchmarks/make_fixtures.py``), the culling controller runs against the training photos
at the fixture's resolution; after chosen iterations its scene is kept, and each baseline prunes the *original*
scene to the same splat count in one step:

- opacity: keep the most opaque splats (the rule of the reference 3DGS trainer's pruning);
- LightGaussian's global significance (Fan et al., *LightGaussian: Unbounded 3D Gaussian Compression with 15x
  Reduction and 200+ FPS*): hit count × opacity × γ(Σ), the hit count being the training-view pixels the splat is
  composited in and γ = (V / V₉₀)^β with V the product of the scales, V₉₀ the volume 90 % of the way down the
  descending sort, β = 0.1 — without LightGaussian's fine-tuning afterwards, since everything here is post-training;
- contribution: keep the splats with the largest I_k (Eq. 5.3).

The culled scene is also scored after scale and colour compensation (:mod:`splatpress.stages.scale_fit`,
:mod:`splatpress.stages.colour_fit`: what ``splatpress cull`` writes), and so is the strongest baseline,
LightGaussian, so that the gain of the selection and of the compensation show apart.

Every scene is scored on the held-out test views (PSNR, SSIM) and timed (mean render ms per test view, all in
this one process so that the ratios are comparable).

Run: ``python -m benchmarks.cull_baselines [--fixtures snowmiku_plush fox] [--json OUT] [--save-scenes DIR]`` — a
default culling run at ``-r 2`` takes 20–30 minutes per fixture on 2 cores. The render times here are one pass over
the test views each; for a careful comparison save the scenes and time them with ``benchmarks/render_culled.py``
(best of five interleaved rounds). ``--smoke`` (CI): the smoke fixture of fox (``make_fixtures.py --smoke``) with its
first 6 training and 6 test views, 2 culling iterations compared after 1 and 2, results into the smoke folder. Writes
``benchmarks/results/cull_baselines.json`` (with the table as printed).
"""

from __future__ import annotations

import argparse
import json
import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.make_fixtures import (
    FIXTURES,
    fixture_dir,
    fixture_resolution,
    fixture_source,
    use_smoke_fixtures,
)
from benchmarks.results_io import relative, write_results
from splatpress.defaults import DMSE_MAX
from splatpress.evaluate.views import evaluate_scene
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model
from splatpress.io.ply import read_ply, write_ply
from splatpress.scene import GaussianScene
from splatpress.stages.compensation import compensate_culled
from splatpress.stages.cull import cull
from splatpress.stages.scores import SceneScore, score_views

BETA = 0.1  # LightGaussian's volume power


def lightgaussian_significance(scene: GaussianScene, hits: np.ndarray, beta: float = BETA) -> np.ndarray:
    """Global significance: hit count × opacity × (V / V₉₀)^β, V the product of the three scales."""
    volume = np.exp(scene.log_scales.astype(np.float64).sum(axis=1))
    v90 = np.sort(volume)[::-1][int(0.9 * volume.size)]
    return hits.astype(np.float64) * scene.opacities.astype(np.float64) * (volume / v90) ** beta


def baseline_rankings(scene: GaussianScene, scores: SceneScore) -> dict[str, np.ndarray]:
    """Importance per splat for each baseline; a baseline keeping n splats keeps the n most important."""
    return {
        "opacity": scene.opacities.astype(np.float64),
        "LightGaussian": lightgaussian_significance(scene, scores.hits),
        "contribution": scores.contribution,
    }


def keep_top(scene: GaussianScene, importance: np.ndarray, count: int) -> GaussianScene:
    order = np.argsort(-importance, kind="stable")[:count]
    return scene.subset(np.sort(order))


def scene_file_name(name: str, splats: int, method: str) -> str:
    """``FIXTURE_SPLATS_METHOD.ply``: the method's label without its parentheses, made a file name."""
    label = re.sub(r"\s*\([^)]*\)", "", method).replace(" + ", "+").replace(" ", "_")
    return f"{name}_{splats}_{label}.ply"


def run_fixture(name: str, checkpoints: list[int], iterations: int, dmse_max: float,
                culled_plys: list[Path] | None = None, save_dir: Path | None = None,
                max_views: int | None = None) -> list[dict]:
    """All rows of one fixture; ``max_views``: only the first that many training and test views (smoke runs)."""
    model = load_model(fixture_dir(name))
    scene = model.scene
    resolution = fixture_resolution(name)
    ds = load_dataset(fixture_source(name), resolution=resolution, eval_split=True, load_images=True)
    if max_views is not None:
        ds = replace(ds, train=ds.train[:max_views], test=ds.test[:max_views])
    views = [(v.camera, v.image) for v in ds.train]
    print(f"\n### {name}: {scene.num_splats:,} splats, {len(views)} training views, {len(ds.test)} test views "
          f"at -r {resolution}", flush=True)

    snapshots: dict[int, GaussianScene] = {}

    def keep(it: int, current: GaussianScene) -> None:
        if it + 1 in checkpoints:
            snapshots[it + 1] = current

    report = None
    if culled_plys:  # scenes culled earlier (e.g. by `splatpress cull` at several settings): the matched points
        for i, ply in enumerate(culled_plys):
            snapshots[-(i + 1)] = read_ply(ply)
        cull_s = 0.0
    else:
        start = time.perf_counter()
        culled, report = cull(scene, views, iterations=iterations, dmse_max=dmse_max, on_iteration=keep)
        cull_s = time.perf_counter() - start
        snapshots[iterations] = culled
    scores = score_views(scene, views, desc="baseline scores")
    rankings = baseline_rankings(scene, scores)

    rows = []
    base = evaluate_scene(scene, ds.test, use_lpips=False, progress=False)
    rows.append({"fixture": name, "method": "original", "iterations": 0, "splats": scene.num_splats,
                 "psnr": base.mean("psnr"), "ssim": base.mean("ssim"), "render_ms": base.mean("render_ms")})
    for it in sorted(snapshots, key=lambda k: -snapshots[k].num_splats):
        kept = snapshots[it]
        candidates = {"culling (design 1)": kept}
        for method, importance in rankings.items():
            candidates[method] = keep_top(scene, importance, kept.num_splats)
        for method in ("culling (design 1)", "LightGaussian"):
            fitted, scale, colour = compensate_culled(candidates[method], views, progress=False)
            label = f"scale {scale.offset:+.3f}" + (", colour" if colour.accepted else "")
            candidates[f"{method} + compensation ({label})"] = fitted
        for method, s in candidates.items():
            if save_dir is not None:
                write_ply(s, save_dir / scene_file_name(name, s.num_splats, method))
            ev = evaluate_scene(s, ds.test, use_lpips=False, progress=False)
            rows.append({"fixture": name, "method": method, "iterations": it, "splats": s.num_splats,
                         "psnr": ev.mean("psnr"), "ssim": ev.mean("ssim"), "render_ms": ev.mean("render_ms")})
        print(f"  {kept.num_splats:,} splats evaluated", flush=True)
    if report is not None:
        print(f"  culling: {cull_s / 60:.1f} min, training-view PSNR {report.initial_psnr:.3f} -> "
              f"{report.final_psnr:.3f}", flush=True)
        rows.append({"fixture": name, "method": "cull log", "cull_minutes": cull_s / 60, "report": report.to_json()})
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| fixture | kept after | method | splats | removed | test PSNR | ΔPSNR | SSIM | render ms |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|"]
    base = {r["fixture"]: r for r in rows if r["method"] == "original"}
    for r in rows:
        if "psnr" not in r:
            continue
        b = base[r["fixture"]]
        after = f"{r['iterations']} it" if r["iterations"] >= 0 else f"given #{-r['iterations']}"
        lines.append(f"| {r['fixture']} | {after} | {r['method']} | {r['splats']:,} | "
                     f"{1 - r['splats'] / b['splats']:.1%} | {r['psnr']:.3f} | {r['psnr'] - b['psnr']:+.3f} | "
                     f"{r['ssim']:.4f} | {r['render_ms']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fixtures", nargs="+")
    parser.add_argument("--iterations", type=int, default=32)
    parser.add_argument("--dmse-max", type=float, default=DMSE_MAX)
    parser.add_argument("--checkpoints", type=int, nargs="+", default=[4, 8, 16, 24],
                        help="culling iterations after which the scene is compared (the last one always is)")
    parser.add_argument("--culled", nargs="+", type=Path,
                        help="culled .ply files of one fixture (with a single --fixtures): compare at their counts "
                             "instead of running the controller")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--save-scenes", type=Path, metavar="DIR",
                        help="write every compared scene to DIR as FIXTURE_SPLATS_METHOD.ply, for "
                             "benchmarks/render_culled.py's careful render timing")
    parser.add_argument("--smoke", action="store_true",
                        help="the fox smoke fixture, 2 iterations compared after 1 and 2 (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.fixtures = args.fixtures or ["fox"]
        args.iterations, args.checkpoints = 2, [1, 2]
        use_smoke_fixtures(args.fixtures)
    args.fixtures = args.fixtures or [f.name for f in FIXTURES]
    rows: list[dict] = []
    if args.culled and len(args.fixtures) != 1:
        parser.error("--culled needs exactly one fixture")
    if args.save_scenes is not None:
        args.save_scenes.mkdir(parents=True, exist_ok=True)
    for name in args.fixtures:
        rows += run_fixture(name, sorted(set(args.checkpoints)), args.iterations, args.dmse_max, args.culled,
                            args.save_scenes, 6 if args.smoke else None)
    print("\n" + table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    settings = {"fixtures": args.fixtures, "iterations": args.iterations, "checkpoints": sorted(set(args.checkpoints)),
                "dmse_max": args.dmse_max, "culled": [relative(p) for p in args.culled or []],
                "resolution": {n: fixture_resolution(n) for n in args.fixtures}}
    # JSON only: benchmarks/results/cull_baselines.md is a written-up reading of these rows, not overwritten here
    path = write_results("cull_baselines", {"settings": settings, "rows": rows, "table": table(rows)},
                         smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
