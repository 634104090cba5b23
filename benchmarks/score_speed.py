"""The score pass's cost against a plain render of the same frames.

Per scene, the same cameras rendered plainly, scored with the exact stop treatment (the default) and with the
thesis's formula; each variant's best total over the rounds, run interleaved in one process so that a noisy
neighbour slows them alike. Scenes: the real trained scene from a 4-view orbit at 800×600 and, when the fixtures
exist, snowmiku_plush's first 4 training views at the fixtures' resolution, each against its own plain render.
Run: ``python -m benchmarks.score_speed [--rounds 3]``; ``--smoke`` (CI): 2 frames of 80×60 of the trained scene
and 2 views of the smoke fixture (``make_fixtures.py --smoke``), one round, results into the smoke folder.
Writes ``benchmarks/results/score_speed.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from benchmarks.make_fixtures import fixture_dir, fixture_resolution, fixture_source, use_smoke_fixtures
from benchmarks.render_speed import TRAINED, orbit_for
from benchmarks.results_io import write_results
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model
from splatpress.io.ply import read_ply
from splatpress.render import render
from splatpress.render.removal import score_camera


def markdown(results: dict) -> str:
    """The results table: ms per frame and the ratio to a plain render of the same frames."""
    lines = ["| scene | splats | cameras | render, ms/frame | score, exact stop | score, thesis formula |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in results["scenes"]:
        ms = r["ms_per_frame"]
        base = ms["render"]
        cells = [f"{ms[k]:.1f} ms ({ms[k] / base:.2f}×)" for k in ("score (exact stop)", "score (thesis formula)")]
        lines.append(f"| {r['scene']} | {r['splats']:,} | {r['cameras']} | {base:.1f} | {' | '.join(cells)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--smoke", action="store_true", help="tiny inputs, one round (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        use_smoke_fixtures(["snowmiku_plush"])
    rounds, views_n, (w, h) = (1, 2, (80, 60)) if args.smoke else (args.rounds, 4, (800, 600))
    cases = []
    if TRAINED.is_file():
        trained = read_ply(TRAINED)
        cases.append((f"trained {w}x{h}", trained, orbit_for(trained, views_n, w, h)))
    if (fixture_dir("snowmiku_plush", require=False) / "fixture.json").is_file():
        views = load_dataset(fixture_source("snowmiku_plush"), resolution=fixture_resolution("snowmiku_plush"),
                             eval_split=True, load_images=False).train[:views_n]
        cases.append(("snowmiku_plush train views", load_model(fixture_dir("snowmiku_plush")).scene,
                      [v.camera for v in views]))
    else:
        print("fixture snowmiku_plush missing (python -m benchmarks.make_fixtures): measuring without it")
    rows = []
    for label, scene, cams in cases:
        refs = [np.clip(render(scene, c).rgb, 0.0, 1.0) for c in cams]  # also compiles
        score_camera(scene, cams[0], refs[0])
        score_camera(scene, cams[0], refs[0], exact=False)
        runs = ("render", "score (exact stop)", "score (thesis formula)")
        best = dict.fromkeys(runs, np.inf)
        for _ in tqdm(range(rounds), desc=label, unit="round"):
            for key in runs:
                start = time.perf_counter()
                for cam, ref in zip(cams, refs, strict=True):
                    if key == "render":
                        render(scene, cam)
                    else:
                        score_camera(scene, cam, ref, exact=key == "score (exact stop)")
                best[key] = min(best[key], time.perf_counter() - start)
        base = best["render"]
        print(f"{label} ({scene.num_splats:,} splats, {len(cams)} cameras): " + ", ".join(
            f"{k} {1000 * v / len(cams):.1f} ms/frame ({v / base:.2f}x)" for k, v in best.items()))
        rows.append({"scene": label, "splats": scene.num_splats, "cameras": len(cams),
                     "width": cams[0].width, "height": cams[0].height,
                     "ms_per_frame": {k: 1000 * v / len(cams) for k, v in best.items()},
                     "ratio_to_render": {k: v / base for k, v in best.items()}})
    results = {"rounds": rounds, "scenes": rows}
    print(markdown(results))
    path = write_results("score_speed", results, markdown=markdown(results), smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
