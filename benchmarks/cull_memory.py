"""Peak memory of culling a large scene: a generated 1,000,000-splat scene, 100 self-referenced cameras.

Memory does not grow with the iteration count (scores stream over the cameras into per-splat sums), so one
iteration shows the peak. Run under ``/usr/bin/time -v`` and read "Maximum resident set size":

    /usr/bin/time -v python -m benchmarks.cull_memory [--splats 1000000] [--cameras 100] [--iterations 1]

``--smoke`` (CI): 5,000 splats, 4 cameras at 64×48, results into the smoke folder. Writes
``benchmarks/results/cull_memory.json`` (the process's peak RSS as ``getrusage`` reports it).
"""

from __future__ import annotations

import argparse
import resource
import time

from benchmarks.results_io import write_results
from splatpress.app.example import example_scene
from splatpress.app.references import cameras_around, self_reference
from splatpress.stages.cull import cull


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--splats", type=int, default=1_000_000)
    parser.add_argument("--cameras", type=int, default=100)
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--smoke", action="store_true", help="5,000 splats, 4 cameras of 64x48 (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.splats, args.cameras, args.width, args.height, args.iterations = 5000, 4, 64, 48, 1
    start = time.perf_counter()
    scene = example_scene(args.splats)
    views = self_reference(scene, cameras_around(scene, args.cameras, args.width, args.height))
    culled, report = cull(scene, views, iterations=args.iterations)
    peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    seconds = time.perf_counter() - start
    print(f"{args.splats:,} splats, {args.cameras} cameras at {args.width}x{args.height}, {args.iterations} "
          f"iteration(s): {report.final_splats:,} left, peak RSS {peak_gib:.2f} GiB, {seconds:.0f} s")
    path = write_results("cull_memory", {"splats": args.splats, "cameras": args.cameras, "width": args.width,
                                         "height": args.height, "iterations": args.iterations,
                                         "final_splats": report.final_splats, "peak_rss_gib": peak_gib,
                                         "wall_seconds": seconds}, smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
