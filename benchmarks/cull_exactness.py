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

from splatpress.app.example import example_cameras, example_scene
from splatpress.evaluate.metrics import psnr
from splatpress.render import render
from splatpress.render.removal import score_camera
from splatpress.stages.cull import cull
from tests.test_score import brute_force_delta_se, score_cases
from tests.twins.removal import dense_delta_se


def distribution(estimate: np.ndarray, truth: np.ndarray) -> str:
    big = np.abs(truth) > 1e-6 * np.abs(truth).max()
    rel = np.abs(estimate[big] - truth[big]) / np.abs(truth[big])
    return (f"n={big.sum():5d}  ≤0.1%: {100 * (rel <= 1e-3).mean():5.1f}%  ≤1%: {100 * (rel <= 1e-2).mean():5.1f}%  "
            f"≤5%: {100 * (rel <= 5e-2).mean():5.1f}%  median {np.median(rel):.1e}  max {rel.max():.3f}")


def main() -> None:
    print("## ΔSE_j against references (splats with |ΔSE| > 1e-6 of the largest)\n")
    for name, scene, cam, gt in score_cases():
        dense = dense_delta_se(scene, cam, gt)
        brute = brute_force_delta_se(scene, cam, gt)
        print(f"{name:12s} float32 re-render vs dense removal: {distribution(brute, dense)}")
        for label, exact in (("exact ", True), ("thesis", False)):
            est = score_camera(scene, cam, gt, exact=exact).delta_se
            print(f"{name:12s} {label} vs dense removal : {distribution(est, dense)}")
            print(f"{name:12s} {label} vs re-rendering  : {distribution(est, brute)}")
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


if __name__ == "__main__":
    main()
