"""The long fuzz run of the codec's decoder: ≥ 100,000 mutated files (hypothesis drives the mutators of
``tests/codec_mutations.py``: truncations, bit flips, forged counts, lengths and zstd frames, half of them with the
CRC recomputed). Every case must end in a decoded finite scene or a one-line ``CorruptFileError``.

Prints the number of cases per mutation kind, how many decoded, the slowest case and the peak traced memory
(tracemalloc: numpy and Python allocations) against the mutated file's size; the process's peak RSS at the end.
Run: ``python -m benchmarks.fuzz_codec [--cases 100000]`` (about 10 minutes on one busy core); ``--smoke`` (CI):
300 cases, results into the smoke folder. Writes ``benchmarks/results/fuzz_codec.json``.
"""

from __future__ import annotations

import argparse
import collections
import resource
import sys
import time

import numpy as np
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from tqdm import tqdm

from benchmarks.results_io import write_results
from tests.twins.codec_mutations import check, mutate, seed_files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true", help="300 cases (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.cases = 300
    seeds = seed_files()
    for data in seeds:
        assert check("seed", data).accepted
    kinds: collections.Counter[str] = collections.Counter()
    accepted: collections.Counter[str] = collections.Counter()
    failures: list[str] = []
    worst = {"seconds": 0.0, "seconds_kind": "", "cpu": 0.0, "cpu_kind": "", "peak": 0, "peak_kind": "",
             "peak_size": 0}
    times: list[float] = []
    bar = tqdm(total=args.cases, desc="fuzz", unit="case", mininterval=2.0)

    @seed(args.seed)
    @settings(max_examples=args.cases, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(index=st.integers(0, len(seeds) - 1), salt=st.integers(0, 2**63 - 1))
    def one(index: int, salt: int) -> None:
        kind, mutated = mutate(seeds[index], np.random.default_rng(salt))
        out = check(kind, mutated, measure_memory=True)
        kinds[kind] += 1
        accepted[kind] += out.accepted
        if out.failure is not None:
            failures.append(f"{kind} (seed file {index}, salt {salt}): {out.failure}")
        times.append(out.seconds)
        if out.seconds > worst["seconds"]:
            worst.update(seconds=out.seconds, seconds_kind=kind)
        if out.cpu_seconds > worst["cpu"]:
            worst.update(cpu=out.cpu_seconds, cpu_kind=kind)
        if out.peak_bytes > worst["peak"]:
            worst.update(peak=out.peak_bytes, peak_kind=kind, peak_size=out.size)
        bar.update(1)

    start = time.perf_counter()
    one()
    bar.close()
    elapsed = time.perf_counter() - start
    total = sum(kinds.values())
    print(f"cases           {total:,} in {elapsed:.0f} s ({1000 * elapsed / max(total, 1):.2f} ms per case)")
    print(f"seed files      {len(seeds)} ({min(map(len, seeds)):,} to {max(map(len, seeds)):,} bytes)")
    for kind, count in sorted(kinds.items()):
        print(f"  {kind:<22}{count:>8,}  decoded {accepted[kind]:>6,}")
    print(f"slowest case    {1000 * worst['cpu']:.1f} ms CPU ({worst['cpu_kind']}), {1000 * worst['seconds']:.1f} ms "
          f"wall ({worst['seconds_kind']}; wall time includes waits for a busy CPU)")
    print(f"wall per case   99.9th percentile {1000 * float(np.percentile(times, 99.9)):.1f} ms, "
          f"median {1000 * float(np.median(times)):.2f} ms")
    print(f"peak memory     {worst['peak']:,} bytes traced ({worst['peak_kind']}, file of {worst['peak_size']:,} "
          "bytes)")
    print(f"process max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    print(f"failures        {len(failures)}")
    for line in failures[:20]:
        print("  " + line)
    path = write_results("fuzz_codec", {
        "cases": total, "seed": args.seed, "seconds": elapsed, "seed_files": len(seeds),
        "seed_file_bytes": [min(map(len, seeds)), max(map(len, seeds))],
        "kinds": {k: {"cases": c, "decoded": accepted[k]} for k, c in sorted(kinds.items())},
        "slowest_cpu_ms": 1000 * worst["cpu"], "slowest_cpu_kind": worst["cpu_kind"],
        "slowest_wall_ms": 1000 * worst["seconds"], "slowest_wall_kind": worst["seconds_kind"],
        "wall_ms_p99_9": 1000 * float(np.percentile(times, 99.9)), "wall_ms_median": 1000 * float(np.median(times)),
        "peak_traced_bytes": worst["peak"], "peak_kind": worst["peak_kind"], "peak_file_bytes": worst["peak_size"],
        "max_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "failures": failures,
    }, smoke=args.smoke)
    print(f"wrote {path}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
