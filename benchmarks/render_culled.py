"""Render time of culled scenes against the original, on a fixture's test cameras.

Every scene renders every test camera in turn, five rounds, interleaved (original, culled 1, culled 2, …) so that a
noisy neighbour slows them alike; each frame keeps its best time. Prints splats kept and ms per frame, both as a
fraction of the original's, the splat-pixel evaluations per frame (the compositor's vectorised pre-pass) and the
composited splat-pixel pairs (α ≥ 1/255 before the pixel saturates: one exp and one blend each, most of a frame's
time), counted by the score pass (:func:`splatpress.render.removal.score_camera`'s hits).
Run: ``python -m benchmarks.render_culled FIXTURE CULLED.ply [CULLED.ply …]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.make_fixtures import DATA, RESOLUTION, fixture_dir
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model
from splatpress.io.ply import read_ply
from splatpress.render import render
from splatpress.render.removal import score_camera


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fixture")
    parser.add_argument("culled", nargs="+", type=Path)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    cams = [v.camera for v in load_dataset(DATA / args.fixture, resolution=RESOLUTION, eval_split=True,
                                           load_images=False).test]
    scenes = {"original": load_model(fixture_dir(args.fixture)).scene}
    scenes |= {str(p): read_ply(p) for p in args.culled}
    best = {k: np.full(len(cams), np.inf) for k in scenes}
    evals = {k: np.zeros(len(cams)) for k in scenes}
    composited = {k: 0.0 for k in scenes}
    for k, s in scenes.items():  # also compiles and warms up
        for cam in cams:
            composited[k] += score_camera(s, cam, render(s, cam).rgb).hits.sum() / len(cams)
    for _ in tqdm(range(args.rounds), desc="render rounds", unit="round"):
        for i, cam in enumerate(cams):
            for k, s in scenes.items():
                start = time.perf_counter()
                evals[k][i] = render(s, cam).evaluations
                best[k][i] = min(best[k][i], time.perf_counter() - start)
    base, n0, e0 = best["original"].mean(), scenes["original"].num_splats, evals["original"].mean()
    for k, s in scenes.items():
        ms = best[k].mean()
        e = evals[k].mean()
        print(f"{args.fixture} {k}: {s.num_splats:,} splats ({s.num_splats / n0:.1%}), {1000 * ms:.1f} ms/frame "
              f"({ms / base:.1%} of the original), {e / 1e6:.1f} M splat-pixel evaluations/frame ({e / e0:.1%}), "
              f"{composited[k] / 1e6:.2f} M composited ({composited[k] / composited['original']:.1%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
