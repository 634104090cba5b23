"""Training speed of the CPU trainer: per-iteration time against splat count, from a run's ``train_log.json``.

Every 100 iterations the trainer logs the splat count, the mean wall time per iteration and its split into the
forward pass (projection, binning, compositing), the loss with its gradient, the backward pass, the density
control and the Adam step, plus the process CPU time. Wall time on a shared machine also counts other users'
load; the CPU-time column and the phase ratios are what to compare between runs.

Run: ``python -m benchmarks.train_speed [MODEL_DIR ...]`` (default: the cached fixtures of ``make_fixtures.py``);
``--smoke`` (CI): the smoke fixtures' logs (``make_fixtures.py --smoke``, trained if missing), results into the smoke
folder. Writes ``benchmarks/results/train_speed.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from benchmarks.make_fixtures import FIXTURES, fixture_dir, use_smoke_fixtures
from benchmarks.results_io import relative, write_results

PHASES = ("forward", "loss", "backward", "densify", "adam")


def report(model_dir: Path, every: int = 500) -> dict:
    """Print the table of ``model_dir``'s ``train_log.json``; returns its rows as printed."""
    log_path = model_dir / "train_log.json"
    data = json.loads(log_path.read_text())
    rows = data["log"]
    print(f"{model_dir}: {data['iterations']} iterations, {data['splats']:,} splats, "
          f"train {data['train_seconds'] / 60:.1f} min, test PSNR {data['test_psnr']:.2f} dB")
    head = " ".join(f"{p + ' ms':>12}" for p in PHASES)
    print(f"{'iter':>6} {'splats':>9} {'s/it':>6} {'it/s':>6} {head} {'CPU/wall':>9}")
    prev_cpu, prev_wall = 0.0, 0.0
    kept = []
    for row in rows:
        if row["iteration"] % every and row is not rows[-1]:
            continue
        cpu, wall = row.get("cpu_seconds", 0.0), row["seconds"]
        ratio = (cpu - prev_cpu) / max(wall - prev_wall, 1e-9)
        prev_cpu, prev_wall = cpu, wall
        phases = " ".join(f"{row.get('ms_' + p, float('nan')):>12.1f}" for p in PHASES)
        print(f"{row['iteration']:>6} {row['splats']:>9,} {row['seconds_per_it']:>6.3f} "
              f"{1.0 / row['seconds_per_it']:>6.2f} {phases} {ratio:>9.2f}")
        kept.append({"iteration": row["iteration"], "splats": row["splats"], "seconds_per_it": row["seconds_per_it"],
                     **{f"ms_{p}": row.get("ms_" + p) for p in PHASES}, "cpu_per_wall": ratio})
    return {"model": relative(model_dir), "iterations": data["iterations"], "splats": data["splats"],
            "train_seconds": data["train_seconds"], "test_psnr": data["test_psnr"], "rows": kept}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", type=Path, help="model folders with a train_log.json")
    parser.add_argument("--every", type=int, default=500, help="print every N iterations (default 500)")
    parser.add_argument("--smoke", action="store_true", help="the smoke fixtures (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        use_smoke_fixtures()
    every = min(args.every, 10) if args.smoke else args.every
    models = args.models or [fixture_dir(f.name) for f in FIXTURES]
    results = []
    for model in models:
        results.append(report(model, every))
        print()
    path = write_results("train_speed", {"every": every, "models": results}, smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
