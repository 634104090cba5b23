"""Renderer speed: ms per frame, splat-pixel evaluations per second, and the 1- vs 2-thread speedup.

Two scenes, measured in the same run:
- the real trained scene in ``../shared/data/trained_ply_unpaired/`` from an 8-view orbit at 800×600;
- a generated 500,000-splat scene (the example's geometry, denser) at 1280×720.

Thread counts are interleaved frame by frame (1, 2, 1, 2, …) and each frame's best time over the repeats is
kept, so a noisy neighbour hurts both counts alike. The last column renders the same frames from the reference's
unpruned tile lists (2 threads): the same images, with every splat in every tile of its rectangle evaluated.
Run: ``python -m benchmarks.render_speed [--repeats 5]``; ``--smoke`` (CI): the same measurement on 2 small
frames of each scene (a 5,000-splat generated one), one round; results into the smoke folder.
Writes ``benchmarks/results/render_speed.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numba
import numpy as np
from tqdm import tqdm

from benchmarks.results_io import write_results
from splatpress.app.example import example_cameras, example_scene
from splatpress.cameras import orbit_cameras
from splatpress.io.ply import read_ply
from splatpress.kernels.schedule import claim
from splatpress.render import bin_tiles, composite, project, render
from splatpress.scene import GaussianScene

ROOT = Path(__file__).resolve().parents[1]
TRAINED = ROOT.parent / "shared" / "data" / "trained_ply_unpaired" / "point_cloud.ply"


@numba.njit(parallel=True)
def _ceiling_loop(out, n, lanes):
    next_item = np.zeros(1, np.int64)
    for _lane in numba.prange(lanes):  # items claimed one at a time, as the renderer's kernels do
        while True:
            k = claim(next_item)
            if k >= out.shape[0]:
                break
            s = 0.0
            for i in range(n):
                s += math.exp(-i * 1e-9)
            out[k] = s


def machine_ceiling(repeats: int, n: int = 400_000) -> float:
    """The 1- to 2-thread speedup of a trivially parallel compute loop (scheduled as the renderer's kernels are):
    what this machine allows at best."""
    out = np.zeros(64)
    _ceiling_loop(out, 10, 2)
    best = {1: math.inf, 2: math.inf}
    for _ in range(repeats):
        for threads in (1, 2):
            numba.set_num_threads(threads)
            start = time.perf_counter()
            _ceiling_loop(out, n, threads)
            best[threads] = min(best[threads], time.perf_counter() - start)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return best[1] / best[2]


def orbit_for(scene: GaussianScene, count: int, width: int, height: int):
    """An orbit around the robust centre of the splats, far enough to frame 90 % of them."""
    centre = np.median(scene.means, axis=0)
    extent = np.percentile(np.linalg.norm(scene.means - centre, axis=1), 90)
    return orbit_cameras(centre, 2.0 * extent, count, width, height, math.radians(60), math.radians(20))


def render_full_lists(scene: GaussianScene, camera) -> int:
    """A frame from the reference's tile lists (every tile of each splat's rectangle, no pruning): the same image;
    returns the splat-pixel evaluations."""
    proj = project(scene, camera)
    return composite(proj, bin_tiles(proj, prune=False))[3]


def measure(scene: GaussianScene, cameras, repeats: int, label: str) -> dict:
    """Per frame, the best time over ``repeats`` interleaved rounds at 1 and at 2 threads (and, at 2 threads, from
    the reference's unpruned tile lists); then the means."""
    render(scene, cameras[0])  # compile / warm up
    render_full_lists(scene, cameras[0])
    times = {1: np.full(len(cameras), math.inf), 2: np.full(len(cameras), math.inf),
             "full": np.full(len(cameras), math.inf)}
    evals = np.zeros(len(cameras))
    evals_full = np.zeros(len(cameras))
    for _ in tqdm(range(repeats), desc=label, unit="round"):
        for c, cam in enumerate(cameras):
            for threads in (1, 2, "full"):
                numba.set_num_threads(2 if threads == "full" else threads)
                start = time.perf_counter()
                if threads == "full":
                    evals_full[c] = render_full_lists(scene, cam)
                else:
                    evals[c] = render(scene, cam).evaluations
                times[threads][c] = min(times[threads][c], time.perf_counter() - start)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    best = {k: float(v.mean()) for k, v in times.items()}
    evals = float(evals.mean())
    pixels = cameras[0].width * cameras[0].height
    return {
        "scene": label,
        "splats": scene.num_splats,
        "ms_full_lists_2t": best["full"] * 1000,
        "evals_full_lists": float(evals_full.mean()),
        "pixels": pixels,
        "ms_1t": best[1] * 1000,
        "ms_2t": best[2] * 1000,
        "evals_per_frame": evals,
        "meval_per_s_1t": evals / best[1] / 1e6,
        "meval_per_s_2t": evals / best[2] / 1e6,
        "speedup": best[1] / best[2],
    }


def markdown(results: dict) -> str:
    """The results table (the README quotes it; ``tests/test_docs.py`` regenerates it from the JSON)."""
    table = ["| scene | splats | ms/frame, 1 thread | ms/frame, 2 threads | speedup | M evals/s per core, 2 threads "
             "| unpruned tile lists: ms/frame, 2 threads |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in results["scenes"]:
        table.append(f"| {r['scene']} | {r['splats']:,} | {r['ms_1t']:.1f} | {r['ms_2t']:.1f} | {r['speedup']:.2f}× | "
                     f"{r['meval_per_s_2t'] / 2:.0f} | {r['ms_full_lists_2t']:.1f} |")
    table += ["", f"Machine ceiling: a trivially parallel loop ran {results['machine_ceiling_speedup']:.2f}× as fast "
              f"on 2 threads as on 1 (best of {results['repeats']} interleaved rounds)."]
    return "\n".join(table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--smoke", action="store_true", help="tiny frames, one round (CI)")
    args = parser.parse_args(argv)
    repeats = 1 if args.smoke else args.repeats
    (tw, th), (gw, gh), views, splats = ((80, 60), (64, 36), 2, 5000) if args.smoke else \
        ((800, 600), (1280, 720), 8, 500_000)
    rows = []
    if TRAINED.is_file():
        trained = read_ply(TRAINED)
        rows.append(measure(trained, orbit_for(trained, views, tw, th), repeats, f"trained {tw}x{th}"))
    else:
        print(f"skipping the trained scene: {TRAINED} not found")
    big = example_scene(splats, seed=0)
    cams = [c.resized(gw, gh) for c in example_cameras(views, 320, 180)]
    rows.append(measure(big, cams, repeats, f"generated {gw}x{gh}"))
    ceiling = machine_ceiling(repeats, 20_000 if args.smoke else 400_000)
    print()
    print(f"machine ceiling: a trivially parallel loop runs {ceiling:.2f}x faster on 2 threads than on 1")
    results = {"trained_scene": "../" + TRAINED.relative_to(ROOT.parent).as_posix(), "repeats": repeats,
               "machine_ceiling_speedup": ceiling, "scenes": rows}
    print(markdown(results))
    path = write_results("render_speed", results, markdown=markdown(results), smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
