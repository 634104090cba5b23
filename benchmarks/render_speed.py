"""Renderer speed: ms per frame, splat-pixel evaluations per second, and the 1- vs 2-thread speedup.

Two scenes, measured in the same run:
- the real trained scene in ``../shared/data/trained_ply_unpaired/`` from an 8-view orbit at 800×600;
- a generated 500,000-splat scene (the example's geometry, denser) at 1280×720.

Thread counts are interleaved (1, 2, 1, 2, …) and the best of the repeats is kept, so a noisy neighbour
hurts both counts alike. Run: ``python benchmarks/render_speed.py [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numba
import numpy as np
from tqdm import tqdm

from splatpress.cameras import orbit_cameras
from splatpress.example import example_cameras, example_scene
from splatpress.render import render
from splatpress.scene import GaussianScene, read_ply

ROOT = Path(__file__).resolve().parents[1]
TRAINED = ROOT.parent / "shared" / "data" / "trained_ply_unpaired" / "point_cloud.ply"


def orbit_for(scene: GaussianScene, count: int, width: int, height: int):
    """An orbit around the robust centre of the splats, far enough to frame 90 % of them."""
    centre = np.median(scene.means, axis=0)
    extent = np.percentile(np.linalg.norm(scene.means - centre, axis=1), 90)
    return orbit_cameras(centre, 2.0 * extent, count, width, height, math.radians(60), math.radians(20))


def measure(scene: GaussianScene, cameras, repeats: int, label: str) -> dict:
    render(scene, cameras[0])  # compile / warm up
    best = {1: math.inf, 2: math.inf}
    evals = pixels = 0
    for _ in tqdm(range(repeats), desc=label, unit="round"):
        for threads in (1, 2):
            numba.set_num_threads(threads)
            start = time.perf_counter()
            total_evals = 0
            for cam in cameras:
                total_evals += render(scene, cam).evaluations
            best[threads] = min(best[threads], (time.perf_counter() - start) / len(cameras))
            evals = total_evals / len(cameras)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    pixels = cameras[0].width * cameras[0].height
    return {
        "scene": label,
        "splats": scene.num_splats,
        "pixels": pixels,
        "ms_1t": best[1] * 1000,
        "ms_2t": best[2] * 1000,
        "evals_per_frame": evals,
        "meval_per_s_1t": evals / best[1] / 1e6,
        "meval_per_s_2t": evals / best[2] / 1e6,
        "speedup": best[1] / best[2],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rows = []
    if TRAINED.is_file():
        trained = read_ply(TRAINED)
        rows.append(measure(trained, orbit_for(trained, 8, 800, 600), args.repeats, "trained 800x600"))
    else:
        print(f"skipping the trained scene: {TRAINED} not found")
    big = example_scene(500_000, seed=0)
    cams = [c.resized(1280, 720) for c in example_cameras(8, 320, 180)]
    rows.append(measure(big, cams, args.repeats, "generated 1280x720"))
    print()
    print("| scene | splats | pixels | ms/frame 1T | ms/frame 2T | evals/frame | M evals/s 1T | M evals/s/core 2T "
          "| speedup 2T/1T |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['scene']} | {r['splats']:,} | {r['pixels']:,} | {r['ms_1t']:.1f} | {r['ms_2t']:.1f} | "
              f"{r['evals_per_frame'] / 1e6:.1f} M | {r['meval_per_s_1t']:.0f} | {r['meval_per_s_2t'] / 2:.0f} | "
              f"{r['speedup']:.2f}x |")


if __name__ == "__main__":
    main()
