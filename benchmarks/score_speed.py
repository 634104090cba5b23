"""The score pass's cost against a plain render of the same frames.

Per scene, the same cameras rendered plainly, scored with the exact stop treatment (the default) and with the
thesis's formula; each variant's best total over the rounds, run interleaved in one process so that a noisy
neighbour slows them alike. Scenes: the real trained scene from a 4-view orbit at 800×600 and, when the fixtures
exist, snowmiku_plush's first 4 training views at the fixtures' resolution, each against its own plain render.
Run: ``python benchmarks/score_speed.py [--rounds 3]``; ``--smoke`` (CI): 2 frames of 80×60 of the trained scene
and 2 views of the smoke fixture (``make_fixtures.py --smoke``), one round, results into the smoke folder.
Writes ``benchmarks/results/score_speed.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))

from make_fixtures import fixture_dir, fixture_resolution, fixture_source, use_smoke_fixtures  # noqa: E402
from render_speed import TRAINED, orbit_for  # noqa: E402
from results_io import write_results  # noqa: E402

from splatpress.dataset import load_dataset  # noqa: E402
from splatpress.model import load_model  # noqa: E402
from splatpress.render import render  # noqa: E402
from splatpress.scene import read_ply  # noqa: E402
from splatpress.score import score_camera  # noqa: E402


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
        print("fixture snowmiku_plush missing (python benchmarks/make_fixtures.py): measuring without it")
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
    table = ["| scene | splats | frames | render ms/frame | score (exact stop) | score (thesis formula) |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        ms, ratio = r["ms_per_frame"], r["ratio_to_render"]
        table.append(f"| {r['scene']} | {r['splats']:,} | {r['cameras']} | {ms['render']:.1f} | "
                     f"{ms['score (exact stop)']:.1f} ms ({ratio['score (exact stop)']:.2f}x) | "
                     f"{ms['score (thesis formula)']:.1f} ms ({ratio['score (thesis formula)']:.2f}x) |")
    path = write_results("score_speed", {"rounds": rounds, "scenes": rows}, markdown="\n".join(table),
                         smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
