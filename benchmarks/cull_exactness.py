"""How exact is ΔSE, and does the exact stop treatment cull better than the thesis's formula?

1. Error distributions of ΔSE_j (exact treatment and the thesis's fixed-stop formula) against two references:
   a dense per-pixel removal reference (float32 decisions, float64 colours) and brute-force re-rendering, on a
   surface scene and on an opaque shell (opacities 0.88–0.99), over the splats whose |ΔSE| exceeds 1e-6 of the
   largest; and the float32 re-render against the dense reference, the floor that its own rounding sets.
2. Culling with each formula from the same views, then PSNR on held-out views at the splat count each reached.

Run: ``python -m benchmarks.cull_exactness`` (a few minutes on 2 cores).
"""

from __future__ import annotations

import numpy as np

from benchmarks.results_io import relative, write_results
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


def distribution(estimate: np.ndarray, truth: np.ndarray) -> str:
    s = stats(estimate, truth)
    return (f"n={s['n']:5d}  ≤0.1%: {s['within_0.1%']:5.1f}%  ≤1%: {s['within_1%']:5.1f}%  "
            f"≤5%: {s['within_5%']:5.1f}%  median {s['median']:.1e}  max {s['max']:.3f}")


def markdown(results: dict) -> str:
    """The results tables: ΔSE against the references, then culling with each formula."""
    lines = ["| scene | ΔSE of | against | splats | within 0.1 % | within 1 % | within 5 % | median | max |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in results["delta_se"]:
        s = r["stats"]
        lines.append(f"| {r['scene']} | {r['estimate']} | {r['reference']} | {s['n']:,} | {s['within_0.1%']:.1f} % | "
                     f"{s['within_1%']:.1f} % | {s['within_5%']:.1f} % | {s['median']:.1e} | {s['max']:.3f} |")
    lines += ["", "| culling with | splats before | after | removed | held-out PSNR |", "|---|---:|---:|---:|---:|"]
    for r in results["culling"]:
        lines.append(f"| {r['formula']} | {r['initial']:,} | {r['final']:,} | "
                     f"{100 * (1 - r['final'] / r['initial']):.1f} % | {r['psnr']:.2f} dB |")
    return "\n".join(lines)


def main() -> None:
    results: dict = {"delta_se": [], "culling": []}
    print("## ΔSE_j against references (splats with |ΔSE| > 1e-6 of the largest)\n")
    for name, scene, cam, gt in score_cases():
        dense = dense_delta_se(scene, cam, gt)
        brute = brute_force_delta_se(scene, cam, gt)
        print(f"{name:12s} float32 re-render vs dense removal: {distribution(brute, dense)}")
        results["delta_se"].append({"scene": name, "estimate": "float32 re-render", "reference": "dense removal",
                                    "stats": stats(brute, dense)})
        for label, exact in (("exact ", True), ("thesis", False)):
            est = score_camera(scene, cam, gt, exact=exact).delta_se
            print(f"{name:12s} {label} vs dense removal : {distribution(est, dense)}")
            print(f"{name:12s} {label} vs re-rendering  : {distribution(est, brute)}")
            for reference, truth in (("dense removal", dense), ("re-rendering", brute)):
                results["delta_se"].append({"scene": name, "estimate": "exact stop" if exact else "thesis formula",
                                            "reference": reference, "stats": stats(est, truth)})
    print("\n## Culling with each formula (self-referenced, 16 views; PSNR on 8 other views)\n")
    scene = example_scene(20000, seed=3)
    train = example_cameras(16, 128, 96)
    test = example_cameras(40, 128, 96)[1::5]
    views = [(c, np.clip(render(scene, c).rgb, 0, 1)) for c in train]
    refs = [np.clip(render(scene, c).rgb, 0, 1) for c in test]
    for label, exact in (("exact ", True), ("thesis", False)):
        culled, report = cull(scene, views, iterations=16, dmse_max=5e-9, exact=exact, progress=False)
        p = np.mean([psnr(np.clip(render(culled, c).rgb, 0, 1), r) for c, r in zip(test, refs, strict=True)])
        print(f"{label}: {report.initial_splats:,} -> {report.final_splats:,} splats "
              f"({100 * (1 - report.final_splats / report.initial_splats):.1f} % removed), held-out PSNR {p:.2f} dB")
        results["culling"].append({"formula": "exact stop" if exact else "thesis formula",
                                   "initial": report.initial_splats, "final": report.final_splats, "psnr": float(p)})
    print(f"wrote {relative(write_results('cull_exactness', results, markdown(results)))}")


if __name__ == "__main__":
    main()
