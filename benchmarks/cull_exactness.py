"""How exact is ΔSE, and does the exact stop treatment cull better than the thesis's formula?

1. Error distributions of ΔSE_j (exact treatment and the thesis's fixed-stop formula) against two references:
   a dense per-pixel removal reference (float32 decisions, float64 colours) and brute-force re-rendering, on a
   surface scene and on an opaque shell (opacities 0.88–0.99), over the splats whose |ΔSE| exceeds 1e-6 of the
   largest; and the float32 re-render against the dense reference, the floor that its own rounding sets.
2. Culling with each formula from the same views, then PSNR on held-out views at the splat count each reached.

Run: ``python -m benchmarks.cull_exactness`` (a few minutes on 2 cores); ``--smoke`` (CI): the first 200 splats
of each scene, and culling a 2,000-splat scene from 6 views of 48×36 for 2 iterations, results into the smoke folder.
Writes ``benchmarks/results/cull_exactness.json`` and ``.md``.
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.results_io import write_results
from splatpress.app.example import example_cameras, example_scene
from splatpress.evaluate.metrics import psnr
from splatpress.render import render
from splatpress.render.removal import score_camera
from splatpress.stages.cull import cull
from tests.test_score import brute_force_delta_se, score_cases
from tests.twins.removal import dense_delta_se


def stats(estimate: np.ndarray, truth: np.ndarray) -> dict:
    big = np.abs(truth) > 1e-6 * np.abs(truth).max()
    rel = np.abs(estimate[big] - truth[big]) / np.abs(truth[big])
    return {"n": int(big.sum()), "within_0.1%": float(100 * (rel <= 1e-3).mean()),
            "within_1%": float(100 * (rel <= 1e-2).mean()), "within_5%": float(100 * (rel <= 5e-2).mean()),
            "median": float(np.median(rel)), "max": float(rel.max())}


def distribution(estimate: np.ndarray, truth: np.ndarray) -> dict:
    """Relative errors of ``estimate`` over the splats whose |truth| exceeds 1e-6 of the largest."""
    big = np.abs(truth) > 1e-6 * np.abs(truth).max()
    rel = np.abs(estimate[big] - truth[big]) / np.abs(truth[big])
    return {"splats": int(big.sum()), "within_0.1%": float((rel <= 1e-3).mean()),
            "within_1%": float((rel <= 1e-2).mean()), "within_5%": float((rel <= 5e-2).mean()),
            "median_relative_error": float(np.median(rel)),
            "max_relative_error": float(rel.max())}


def show(d: dict) -> str:
    return (f"n={d['splats']:5d}  ≤0.1%: {100 * d['within_0.1%']:5.1f}%  ≤1%: {100 * d['within_1%']:5.1f}%  "
            f"≤5%: {100 * d['within_5%']:5.1f}%  median {d['median_relative_error']:.1e}  "
            f"max {d['max_relative_error']:.3f}")


_ESTIMATES = {"float32 re-render": "float32 re-render", "exact": "exact stop", "thesis": "thesis formula"}
_FORMULAS = {"exact": "exact stop", "thesis": "thesis formula"}


def markdown(results: dict) -> str:
    """The results tables: ΔSE against the references, then culling with each formula."""
    lines = ["| scene | ΔSE of | against | splats | within 0.1 % | within 1 % | within 5 % | median | max |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for scene, entry in results["delta_se"].items():
        for key, d in entry["comparisons"].items():
            estimate, against = key.split(" vs ")
            lines.append(f"| {scene} | {_ESTIMATES[estimate]} | {against} | {d['splats']:,} | "
                         f"{100 * d['within_0.1%']:.1f} % | {100 * d['within_1%']:.1f} % | "
                         f"{100 * d['within_5%']:.1f} % | {d['median_relative_error']:.1e} | "
                         f"{d['max_relative_error']:.3f} |")
    lines += ["", "| culling with | splats before | after | removed | held-out PSNR |", "|---|---:|---:|---:|---:|"]
    for label, r in results["culling"].items():
        lines.append(f"| {_FORMULAS[label]} | {r['initial_splats']:,} | {r['final_splats']:,} | "
                     f"{100 * r['removed']:.1f} % | {r['heldout_psnr']:.2f} dB |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="tiny inputs (CI)")
    args = parser.parse_args(argv)
    out: dict = {"delta_se": {}, "culling": {}}
    lines = ["## ΔSE_j against references (splats with |ΔSE| > 1e-6 of the largest)", ""]
    print(lines[0] + "\n")
    for name, scene, cam, gt in score_cases():
        if args.smoke:
            scene = scene.subset(np.arange(min(200, scene.num_splats)))
        dense = dense_delta_se(scene, cam, gt)
        brute = brute_force_delta_se(scene, cam, gt)
        rows = {"float32 re-render vs dense removal": distribution(brute, dense)}
        for label, exact in (("exact", True), ("thesis", False)):
            est = score_camera(scene, cam, gt, exact=exact).delta_se
            rows[f"{label} vs dense removal"] = distribution(est, dense)
            rows[f"{label} vs re-rendering"] = distribution(est, brute)
        out["delta_se"][name] = {"splats": scene.num_splats, "comparisons": rows}
        for key, d in rows.items():
            lines.append(f"{name:12s} {key:<36s}: {show(d)}")
            print(lines[-1])
    splats, (w, h), n_train, iterations = (2000, (48, 36), 6, 2) if args.smoke else (20000, (128, 96), 16, 16)
    title = (f"## Culling with each formula (self-referenced, {n_train} views of {w}x{h}, {iterations} iterations; "
             "PSNR on 8 other views)")
    lines += ["", title, ""]
    print("\n" + title + "\n")
    scene = example_scene(splats, seed=3)
    train = example_cameras(n_train, w, h)
    test = example_cameras(40, w, h)[1::5]
    views = [(c, np.clip(render(scene, c).rgb, 0, 1)) for c in train]
    refs = [np.clip(render(scene, c).rgb, 0, 1) for c in test]
    for label, exact in (("exact", True), ("thesis", False)):
        culled, report = cull(scene, views, iterations=iterations, dmse_max=5e-9, exact=exact, progress=False)
        p = float(np.mean([psnr(np.clip(render(culled, c).rgb, 0, 1), r) for c, r in zip(test, refs, strict=True)]))
        out["culling"][label] = {"initial_splats": report.initial_splats, "final_splats": report.final_splats,
                                 "removed": 1 - report.final_splats / report.initial_splats, "heldout_psnr": p,
                                 "views": n_train, "width": w, "height": h, "iterations": iterations, "dmse_max": 5e-9}
        lines.append(f"{label}: {report.initial_splats:,} -> {report.final_splats:,} splats "
                     f"({100 * (1 - report.final_splats / report.initial_splats):.1f} % removed), held-out PSNR "
                     f"{p:.2f} dB")
        print(lines[-1])
    path = write_results("cull_exactness", out, markdown=markdown(out), smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
