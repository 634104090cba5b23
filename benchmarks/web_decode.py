"""Decode speed of the JavaScript decoder (Node, one thread) against the Python decoder, side by side.

Scenes: the files given (``--files``: the fixtures' compressed files, say) and a generated scene of ``--splats``
splats whose lighting coefficients are mostly zero, as after energy compaction (the streams then take the sparse
layouts), written without and with the default precision classes (the importance is drawn from a log-normal law).
``--coders auto zstd`` times each file coded again both ways (the same scene: context-coded streams, container
version 3, and zstd only). The Python
decoder runs in this process, the JavaScript one in ``node web/bench/decode_speed.mjs``, one after the other on the
same file; both are timed as the median of ``--repeats`` runs after a warm-up (the first decode in a fresh process,
which is what the viewer page pays, is ``node_cold_s``). ``--baseline COMMIT`` times that commit's
``web/src`` in the same Node process, run for run alternating with the current one, so that the two are compared
under the same load; the stage times (``decode``'s ``timings``) are those of the current decoder. Every file is also
decoded to a ply by ``node web/bin/decode.mjs`` and by ``splatpress decompress``, and the two plys must have the same
bytes. ``--example`` adds the README example's file, made by its two commands (``splatpress example`` and
``splatpress compress --iterations 8 --final-iterations 2``, minutes). ``--smoke`` decodes a tiny scene in seconds
(CI). Results: ``benchmarks/results/web_decode.json``.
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


def time_node(path: Path, repeats: int, baseline: Path | None) -> dict:
    """The JavaScript decoder in Node (``web/bench/decode_speed.mjs``): splats, median wall and CPU seconds, the
    cold first decode, median stage milliseconds, and the same medians for the ``baseline`` copy of ``web/src``."""
    cmd = ["node", str(ROOT / "web" / "bench" / "decode_speed.mjs"), str(path), str(repeats)]
    if baseline is not None:
        cmd.append(str(baseline))
    r = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])
    out = {"splats": r["numSplats"], "node_s": statistics.median(r["seconds"]),
           "node_cpu_s": statistics.median(r["cpuSeconds"]), "node_cold_s": r["coldSeconds"],
           "node_stages_ms": r["stages"]}
    if baseline is not None:
        out |= {"baseline_node_s": statistics.median(r["baselineSeconds"]),
                "baseline_node_cpu_s": statistics.median(r["baselineCpuSeconds"]),
                "baseline_node_cold_s": r["baselineColdSeconds"]}
    return out


def same_ply(path: Path, tmp: Path) -> bool:
    """Whether ``node web/bin/decode.mjs`` and ``splatpress decompress`` write the same ply bytes for ``path``."""
    from splatpress.cli import main as cli

    subprocess.run(["node", str(ROOT / "web" / "bin" / "decode.mjs"), str(path), str(tmp / "js.ply")],
                   capture_output=True, text=True, check=True)
    assert cli(["decompress", "-q", str(path), "-o", str(tmp / "py.ply")]) == 0
    return (tmp / "js.ply").read_bytes() == (tmp / "py.ply").read_bytes()


def make_readme_example(tmp: Path) -> Path:
    """The README example's compressed file, made by the README's two commands."""
    from splatpress.cli import main as cli

    assert cli(["example", str(tmp / "example")]) == 0
    out = tmp / "example.splatpress"
    assert cli(["compress", "-m", str(tmp / "example" / "model"), "-s", str(tmp / "example" / "data"), "-o",
                str(out), "--iterations", "8", "--final-iterations", "2"]) == 0
    return out


def baseline_sources(commit: str, tmp: Path) -> Path:
    """``web/src`` as it was at ``commit``, extracted into ``tmp``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "web/src"], capture_output=True,
                             check=True).stdout
    tmp.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
    return tmp / "web" / "src"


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


def markdown(results: dict) -> str:
    """The results' tables: speeds, page time and ply identity per file, then the decoder's stage times."""
    rows = results["rows"]
    baseline = next((r["baseline_commit"] for r in rows if "baseline_commit" in r), None)
    nan = float("nan")
    before = baseline is not None  # the baseline's column only when one was timed
    lines = ["| file | splats | bytes | node (M splats/s) | node, CPU time (M splats/s) | "
             + ("before, CPU time (M splats/s) | " if before else "")
             + "python (M splats/s) | node / python | cold first decode (ms) | page (ms) | plys identical | "
             "load average |",
             "| --- | ---: | ---: | ---: | ---: |" + (" ---: |" if before else "")
             + " ---: | ---: | ---: | ---: | --- | ---: |"]
    lines += [f"| {r['file']} | {r['splats']:,} | {r['bytes']:,} | {r['node_splats_per_s'] / 1e6:.2f} | "
              f"{r['node_cpu_splats_per_s'] / 1e6:.2f} | "
              + (f"{r.get('baseline_node_cpu_splats_per_s', nan) / 1e6:.2f} | " if before else "")
              + f"{r['python_splats_per_s'] / 1e6:.2f} | {r['node_over_python']:.2f} | {r['node_cold_s'] * 1e3:.0f} | "
              f"{r.get('page_interactive_ms', nan):.0f} | {'yes' if r['ply_identical'] else 'NO'} | "
              f"{r['load_average']:.1f} |" for r in rows]
    stage_names = list(dict.fromkeys(k for r in rows for k in r["node_stages_ms"]))  # every row's, in order
    lines += ["", "Stage times of the current decoder (median wall-clock ms, so under the load above): "
              + ", ".join(stage_names) + ".", "",
              "| file | " + " | ".join(stage_names) + " |", "| --- |" + " ---: |" * len(stage_names)]
    lines += [f"| {r['file']} | " + " | ".join(f"{r['node_stages_ms'].get(k, 0.0):.1f}" for k in stage_names)
              + " |" for r in rows]
    if before:
        lines += ["", f"Before: the decoder at commit {baseline}, timed in the same Node process, alternating."]
    return "\n".join(lines) + "\n"


def _label(path: Path, tmp: Path) -> str:
    if path == tmp / "example.splatpress":
        return "README example (splatpress example; compress --iterations 8 --final-iterations 2)"
    return path.name if path.parent == tmp else relative(path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", nargs="*", default=[], help=".splatpress files to time (default: a generated one)")
    parser.add_argument("--splats", type=int, default=200_000, help="splats of the generated scene (0: none)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--smoke", action="store_true", help="a tiny generated scene, one repeat (seconds)")
    parser.add_argument("--page", action="store_true",
                        help="also time the viewer page in headless Chromium (navigation to first frame)")
    parser.add_argument("--baseline", metavar="COMMIT", help="also time this commit's web/src, alternating")
    parser.add_argument("--example", action="store_true",
                        help="add the README example's file, made by its two commands (minutes)")
    parser.add_argument("--coders", nargs="*", choices=["auto", "zstd"], default=[],
                        help="time every file coded again by each of these stream coders instead "
                             "(splatpress.codec.transcode: the same scene; auto is the encoder's default, container "
                             "version 3; zstd what decoders before version 3 read)")
    args = parser.parse_args()
    if args.smoke:
        args.files, args.splats, args.repeats, args.example = [], 2_000, 1, False
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        files = [Path(f).expanduser() for f in args.files]
        if args.example:
            files.append(make_readme_example(Path(tmp)))
        if args.splats > 0:  # the speed target's scene, beside any files given
            path = Path(tmp) / f"generated_{args.splats}.splatpress"
            path.write_bytes(codec.encode(generated_scene(args.splats)))
            files.append(path)
            # the same scene with the default precision classes, from a drawn importance
            path = Path(tmp) / f"generated_{args.splats}_classes.splatpress"
            weights = np.random.default_rng(1).lognormal(0.0, 2.0, args.splats)
            path.write_bytes(codec.encode(generated_scene(args.splats), importance=weights))
            files.append(path)
        baseline = baseline_sources(args.baseline, Path(tmp) / "baseline") if args.baseline else None
        names = {}
        if args.coders:
            from splatpress.codec.transcode import transcode

            recoded = []
            for path in files:
                label = _label(path, Path(tmp))
                for coder in args.coders:
                    out = Path(tmp) / f"{path.stem}.{coder}.splatpress"
                    out.write_bytes(transcode(path.read_bytes(), coder))
                    names[out] = f"{label} ({'context-coded, v3' if coder == 'auto' else 'zstd only'})"
                    recoded.append(out)
            files = recoded
        for path in files:
            data = path.read_bytes()
            py, py_cpu = time_python(data, args.repeats)
            node = time_node(path, args.repeats, baseline)
            n, js, js_cpu = node["splats"], node["node_s"], node["node_cpu_s"]
            name = names.get(path) or _label(path, Path(tmp))
            identical = same_ply(path, Path(tmp))
            row = {"file": name, "bytes": len(data), **node, "python_s": py, "node_splats_per_s": n / js,
                   "python_splats_per_s": n / py, "node_over_python": py / js, "python_cpu_s": py_cpu,
                   "node_cpu_splats_per_s": n / js_cpu, "ply_identical": identical,
                   "load_average": os.getloadavg()[0]}
            if baseline is not None:
                row |= {"baseline_commit": args.baseline, "baseline_node_splats_per_s": n / node["baseline_node_s"],
                        "baseline_node_cpu_splats_per_s": n / node["baseline_node_cpu_s"],
                        "cpu_speedup_over_baseline": node["baseline_node_cpu_s"] / js_cpu}
            if args.page:
                row["page_interactive_ms"] = time_page(path, Path(tmp))
                print(f"{name}: page interactive {row['page_interactive_ms']:.0f} ms after navigation")
            rows.append(row)
            stages = ", ".join(f"{k} {v:.1f}" for k, v in node["node_stages_ms"].items())
            print(f"{name}: {n:,} splats, {len(data):,} bytes: node {js * 1e3:.1f} ms ({n / js / 1e6:.2f} M splats/s),"
                  f" python {py * 1e3:.1f} ms ({n / py / 1e6:.2f} M splats/s), node {py / js:.2f}x python; CPU time: "
                  f"node {js_cpu * 1e3:.1f} ms ({n / js_cpu / 1e6:.2f} M splats/s), python {py_cpu * 1e3:.1f} ms; "
                  f"cold first decode {node['node_cold_s'] * 1e3:.1f} ms; stages (ms) {stages}; plys identical "
                  f"{identical}; load average {os.getloadavg()[0]:.1f}")
            if baseline is not None:
                print(f"  baseline {args.baseline}: {n / node['baseline_node_s'] / 1e6:.2f} M splats/s wall, "
                      f"{n / node['baseline_node_cpu_s'] / 1e6:.2f} M splats/s CPU, cold "
                      f"{node['baseline_node_cold_s'] * 1e3:.1f} ms; CPU speed-up "
                      f"{row['cpu_speedup_over_baseline']:.2f}x")
    path = write_results("web_decode", {"repeats": args.repeats, "rows": rows}, markdown({"rows": rows}),
                         smoke=args.smoke)
    print(f"results: {relative(path)}")
    return 0 if all(r["ply_identical"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
