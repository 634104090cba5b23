"""Render time of culled scenes against the original, on a fixture's test cameras.

Every scene renders every test camera in turn, five rounds, interleaved (original, culled 1, culled 2, …) so that a
noisy neighbour slows them alike; each frame keeps its best time. Prints splats kept and ms per frame, both as a
fraction of the original's, the splat-pixel evaluations per frame (the compositor's vectorised pre-pass) and the
composited splat-pixel pairs (α ≥ 1/255 before the pixel saturates: one exp and one blend each, most of a frame's
time), counted by the score pass (:func:`splatpress.render.removal.score_camera`'s hits).
Run: ``python -m benchmarks.render_culled FIXTURE CULLED.ply [CULLED.ply …]``; ``--smoke`` (CI): the smoke fixture
of snowmiku_plush (``make_fixtures.py --smoke``) against its most opaque half, one round, results into the smoke
folder. Writes ``benchmarks/results/render_culled.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.make_fixtures import fixture_dir, fixture_resolution, fixture_source, use_smoke_fixtures
from benchmarks.results_io import relative, write_results
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model
from splatpress.io.ply import read_ply, write_ply
from splatpress.render import render
from splatpress.render.removal import score_camera


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fixture", nargs="?")
    parser.add_argument("culled", nargs="*", type=Path)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--smoke", action="store_true",
                        help="the smoke fixture against its most opaque half, one round (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.fixture = args.fixture or "snowmiku_plush"
        use_smoke_fixtures([args.fixture])
        args.rounds = 1
    elif not args.fixture or not args.culled:
        parser.error("give a fixture and at least one culled .ply")
    cams = [v.camera for v in load_dataset(fixture_source(args.fixture), resolution=fixture_resolution(args.fixture),
                                           eval_split=True, load_images=False).test]
    scenes = {"original": load_model(fixture_dir(args.fixture)).scene}
    if args.smoke and not args.culled:
        original = scenes["original"]
        keep = np.sort(np.argsort(-original.opacities, kind="stable")[:original.num_splats // 2])
        half = Path(tempfile.mkdtemp(prefix="splatpress-smoke-")) / "most_opaque_half.ply"
        write_ply(original.subset(keep), half)
        args.culled = [half]
    scenes |= {relative(p): read_ply(p) for p in args.culled}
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
    rows = []
    for k, s in scenes.items():
        ms = best[k].mean()
        e = evals[k].mean()
        line = (f"{args.fixture} {k}: {s.num_splats:,} splats ({s.num_splats / n0:.1%}), {1000 * ms:.1f} ms/frame "
                f"({ms / base:.1%} of the original), {e / 1e6:.1f} M splat-pixel evaluations/frame ({e / e0:.1%}), "
                f"{composited[k] / 1e6:.2f} M composited ({composited[k] / composited['original']:.1%})")
        print(line)
        rows.append({"scene": k, "splats": s.num_splats, "splats_fraction": s.num_splats / n0,
                     "ms_per_frame": 1000 * ms, "time_fraction": ms / base, "evaluations_per_frame": e,
                     "evaluations_fraction": e / e0, "composited_per_frame": composited[k],
                     "composited_fraction": composited[k] / composited["original"], "line": line})
    path = write_results("render_culled", {"fixture": args.fixture, "test_cameras": len(cams),
                                           "rounds": args.rounds, "scenes": rows},
                         markdown="\n".join(f"- {r['line']}" for r in rows), smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
