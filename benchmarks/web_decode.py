"""Decode speed of the JavaScript decoder (Node, one thread) against the Python decoder, side by side.

Scenes: the trained fixtures' codec-only files when they exist (``--files``), else a generated scene whose lighting
coefficients are mostly zero, as after energy compaction (the streams then take the sparse layouts). The Python
decoder runs in this process, the JavaScript one in ``node web/bench/decode_speed.mjs``, one after the other on the
same file; both are timed as the median of ``--repeats`` runs after a warm-up. ``--smoke`` decodes a tiny scene in
seconds (CI). Results: ``benchmarks/results/web_decode.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.results_io import relative, write_results
from splatpress import codec
from splatpress.scene import GaussianScene

ROOT = Path(__file__).resolve().parents[1]


def generated_scene(n: int, seed: int = 0) -> GaussianScene:
    """``n`` splats of SH degree 3 in a unit ball, 90 % of the AC coefficients zero (as after compaction)."""
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(n, 3)) * 0.5
    sh = rng.normal(0, 0.3, size=(n, 16, 3))
    sh[:, 1:] *= rng.random((n, 15, 3)) < 0.1
    return GaussianScene(means, rng.normal(-4, 0.7, size=(n, 3)), rng.normal(size=(n, 4)),
                         rng.normal(0, 2, size=n), sh)


def time_python(data: bytes, repeats: int) -> tuple[float, float]:
    """Median wall and CPU seconds of the Python decoder."""
    codec.decode(data)
    runs, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        codec.decode(data)
        runs.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(runs), statistics.median(cpu)


def time_node(path: Path, repeats: int) -> tuple[int, float, float]:
    """Splats, median wall and CPU seconds of the JavaScript decoder in Node."""
    out = subprocess.run(["node", str(ROOT / "web" / "bench" / "decode_speed.mjs"), str(path), str(repeats)],
                         capture_output=True, text=True, check=True).stdout
    r = json.loads(out.strip().splitlines()[-1])
    return r["numSplats"], statistics.median(r["seconds"]), statistics.median(r["cpuSeconds"])


def time_page(path: Path, tmp: Path) -> float:
    """Milliseconds from navigation to the page's first frame of the scene (``web/test/screenshot.mjs``), the page
    and file served by ``splatpress view``'s server on localhost."""
    import threading

    from splatpress.app.view import make_server

    server = make_server(path, port=0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        out = subprocess.run(["node", str(ROOT / "web" / "test" / "screenshot.mjs"),
                              f"http://127.0.0.1:{server.server_address[1]}/", str(tmp / "page.png"), "800", "600"],
                             capture_output=True, text=True, check=True).stdout
    finally:
        server.shutdown()
        server.server_close()
    return float(json.loads(out.strip().splitlines()[-1])["navigationToReadyMs"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", nargs="*", default=[], help=".splatpress files to time (default: a generated one)")
    parser.add_argument("--splats", type=int, default=200_000, help="splats of the generated scene")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--smoke", action="store_true", help="a tiny generated scene, one repeat (seconds)")
    parser.add_argument("--page", action="store_true",
                        help="also time the viewer page in headless Chromium (navigation to first frame)")
    args = parser.parse_args()
    if args.smoke:
        args.files, args.splats, args.repeats = [], 2_000, 1
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        files = [Path(f).expanduser() for f in args.files]
        if not files:
            path = Path(tmp) / f"generated_{args.splats}.splatpress"
            path.write_bytes(codec.encode(generated_scene(args.splats)))
            files = [path]
        for path in files:
            data = path.read_bytes()
            py, py_cpu = time_python(data, args.repeats)
            n, js, js_cpu = time_node(path, args.repeats)
            name = path.name if path.parent == Path(tmp) else relative(path)
            row = {"file": name, "splats": n, "bytes": len(data), "python_s": py, "node_s": js,
                   "node_splats_per_s": n / js, "python_splats_per_s": n / py, "node_over_python": py / js,
                   "python_cpu_s": py_cpu, "node_cpu_s": js_cpu, "node_cpu_splats_per_s": n / js_cpu,
                   "load_average": os.getloadavg()[0]}
            if args.page:
                row["page_interactive_ms"] = time_page(path, Path(tmp))
                print(f"{name}: page interactive {row['page_interactive_ms']:.0f} ms after navigation")
            rows.append(row)
            print(f"{name}: {n:,} splats, {len(data):,} bytes: node {js * 1e3:.1f} ms ({n / js / 1e6:.2f} M splats/s),"
                  f" python {py * 1e3:.1f} ms ({n / py / 1e6:.2f} M splats/s), node {py / js:.2f}x python; CPU time: "
                  f"node "
                  f"{js_cpu * 1e3:.1f} ms ({n / js_cpu / 1e6:.2f} M splats/s), python {py_cpu * 1e3:.1f} ms; load "
                  f"average {os.getloadavg()[0]:.1f}")
    lines = ["| file | splats | bytes | node (M splats/s) | node, CPU time (M splats/s) | python (M splats/s) | "
             "node / python | page (ms) | load average |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['file']} | {r['splats']:,} | {r['bytes']:,} | {r['node_splats_per_s'] / 1e6:.2f} | "
              f"{r['node_cpu_splats_per_s'] / 1e6:.2f} | "
              f"{r['python_splats_per_s'] / 1e6:.2f} | {r['node_over_python']:.2f} | "
              f"{r.get('page_interactive_ms', float('nan')):.0f} | {r['load_average']:.1f} |" for r in rows]
    path = write_results("web_decode", {"repeats": args.repeats, "rows": rows}, "\n".join(lines) + "\n",
                         smoke=args.smoke)
    print(f"results: {relative(path)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
