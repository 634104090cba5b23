"""Rate control on the trained fixtures: where ``--target-size`` and ``--target-loss`` land, and what they cost.

Per fixture (``benchmarks/make_fixtures.py``; against its training photos at its resolution, PSNR on its held-out
test views), in one process: the encoder at ``compress``'s defaults (its file size S and PSNR loss L; or taken from
``--default-report``, the ``--report`` JSON of such a run), then

- ``--target-size`` at ``SIZE_FRACTIONS`` × S: one deeper than the default's point, so the culling run deepens
  past the default's end;
- ``--target-loss`` at L + ``LOSS_OFFSETS``: 0.3 dB more than the default loses, as a user trading quality for
  size would ask; where culling and compensation gain PSNR (an under-trained scene), what the tail recovers
  varies along the path, and the tries must find where the loss crosses the target.

Each row: the target, what the file reached (bytes, dB lost), whether it is within the band (5 % below a size,
0.05 dB below a loss), the splats kept, the tries, and its wall time over the default encode's (``--default-report``
gives that run's time: compare only runs made under the same load). Writes ``benchmarks/results/rate_control.json``
and ``.md`` (``--smoke``: the first asked fixture's smoke stand-in, 2 culling iterations, into the smoke folder).

Run: ``python -m benchmarks.rate_control [--only fox] [--goals size loss] [--default-report fox=REPORT.json]
[--reference FIELD=VALUE ...]`` (``--reference``: the first encode with those settings, e.g. ``view_folds=1``, and
the goals its own bytes or loss: the defaults held against it at one size instead of at one ΔMSE_MAX).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from benchmarks.make_fixtures import FIXTURES, fixture_dir, fixture_resolution, fixture_source, use_smoke_fixtures
from benchmarks.results_io import relative, write_results
from benchmarks.view_folds import parse_changes
from splatpress.app.model_ops import compress_full
from splatpress.encoder import EncoderSettings
from splatpress.rate_control import Goal, TargetMissed

SIZE_FRACTIONS = (0.8,)
LOSS_OFFSETS = (0.3,)


def _default(name: str, model: Path, source: Path, resolution: int, settings: EncoderSettings,
             report_path: Path | None, work: Path) -> dict:
    if report_path is not None:
        report = json.loads(report_path.read_text())
        return {"bytes": report["steps"][-1]["bytes"], "loss": report["steps"][0]["psnr"] - report["steps"][-1]["psnr"],
                "splats": report["steps"][-1]["splats"], "seconds": report["seconds"], "from": relative(report_path)}
    t0 = time.perf_counter()
    encoded, report = compress_full(model, work / f"{name}_default.splatpress", source=source, resolution=resolution,
                                    settings=settings)
    return {"bytes": len(encoded.data), "loss": report.steps[0].psnr - report.steps[-1].psnr,
            "psnr": report.steps[-1].psnr, "splats": report.steps[-1].splats, "seconds": time.perf_counter() - t0,
            "from": "this run"}


def run_fixture(name: str, goals: list[str], settings: EncoderSettings, report_path: Path | None,
                work: Path, reference: dict | None = None, band: float | None = None) -> list[dict]:
    """The rows of one fixture; with ``reference`` (encoder settings changed), the first encode is made with those
    settings and each goal is that encode's own bytes or loss, reached at the defaults: two encoders compared at
    one size or one loss instead of at one ΔMSE_MAX. ``band``: each goal's band below its target (the rate
    control's default if None)."""
    model, source, resolution = fixture_dir(name), fixture_source(name), fixture_resolution(name)
    first = replace(settings, **reference) if reference else settings
    default = _default(name, model, source, resolution, first, None if reference else report_path, work)
    print(f"{name}: default {default['bytes']:,} bytes, {default['loss']:.3f} dB lost, {default['seconds']:.0f} s")
    if reference:
        wanted = [Goal("size", default["bytes"], band)] if "size" in goals else []
        wanted += [Goal("loss", round(default["loss"], 3), band)] if "loss" in goals else []
    else:
        wanted = [Goal("size", round(f * default["bytes"]), band) for f in SIZE_FRACTIONS] if "size" in goals else []
        wanted += [Goal("loss", round(default["loss"] + d, 3), band) for d in LOSS_OFFSETS] if "loss" in goals else []
    rows = []
    for goal in wanted:
        t0 = time.perf_counter()
        row = {"fixture": name, "goal": goal.kind, "target": goal.value, "band": goal.tolerance, "default": default,
               "reference": " ".join(f"{k}={v}" for k, v in (reference or {}).items())}
        try:
            encoded, report = compress_full(model, work / f"{name}_{goal.kind}.splatpress", source=source,
                                            resolution=resolution, settings=settings, goal=goal)
        except TargetMissed as exc:  # its message starts with the (temporary) output path
            row |= {"missed": str(exc).split(": ", 1)[-1], "seconds": time.perf_counter() - t0}
        else:
            rc = report.rate_control
            row |= {"bytes": len(encoded.data), "loss": rc["input_psnr"] - report.steps[-1].psnr,
                    "psnr": report.steps[-1].psnr, "splats": report.steps[-1].splats, "reached": rc["reached"],
                    "close": rc["close"], "tries": len(rc["probes"]), "stages": rc["stages"],
                    "seconds": time.perf_counter() - t0, "rate_control": rc}
        row["time_ratio"] = row["seconds"] / default["seconds"]
        print(json.dumps({k: v for k, v in row.items() if k not in ("rate_control", "default")}))
        rows.append(row)
    return rows


def _band(row: dict) -> str:
    """The band of a row's goal where the results file has it (older files: the rate control's default)."""
    if "band" not in row:
        return ""
    return f" ({100 * row['band']:g} %)" if row["goal"] == "size" else f" ({row['band']:g} dB)"


def table(rows: list[dict]) -> str:
    out = ["| fixture | target | reached | within band | splats | tries (stages) | time / default |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        unit = (lambda x: f"{x:,.0f} B") if r["goal"] == "size" else (lambda x: f"{x:.3f} dB lost")
        d = r["default"]
        at_default = d["bytes"] if r["goal"] == "size" else d["loss"]
        of = (f"reference {r['reference']}: {unit(at_default)}, {d['psnr']:.3f} dB" if r.get("reference")
              else f"default: {unit(at_default)}")
        target = f"{r['goal']} ≤ {unit(r['target'])} ({of})"
        if "missed" in r:
            out.append(f"| {r['fixture']} | {target} | missed: {r['missed']} | no | | | {r['time_ratio']:.2f} |")
            continue
        out.append(f"| {r['fixture']} | {target} | {unit(r['reached'])} ({r['psnr']:.2f} dB) | "
                   f"{'yes' if r['close'] else 'no'}{_band(r)} | {r['splats']:,} | {r['tries']} ({r['stages']}) | "
                   f"{r['time_ratio']:.2f} |")
    return "\n".join(out)


def markdown(results: dict) -> str:
    """The table the docs quote, from a results file's ``results``."""
    return table(results["rows"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", action="append", choices=[f.name for f in FIXTURES])
    parser.add_argument("--goals", nargs="+", choices=["size", "loss"], default=["size", "loss"])
    parser.add_argument("--default-report", action="append", default=[], metavar="FIXTURE=JSON",
                        help="a compress --report of the default encode, instead of running it here")
    parser.add_argument("--reference", nargs="+", default=[], metavar="FIELD=VALUE",
                        help="the first encode with these encoder settings changed (e.g. view_folds=1), and each "
                             "goal its own bytes or loss, reached at the defaults: two encoders at one size")
    parser.add_argument("--band", type=float, default=None,
                        help="each goal's band below its target: a fraction of a size or dB of a loss (default "
                             "the rate control's); a narrow one holds two encoders at one size")
    parser.add_argument("--name", default="rate_control", help="results file name (default rate_control)")
    parser.add_argument("--smoke", action="store_true", help="the first smoke fixture, 2 culling iterations (CI)")
    args = parser.parse_args(argv)
    names = args.only or [f.name for f in FIXTURES]
    reports = dict(item.split("=", 1) for item in args.default_report)
    settings = EncoderSettings()
    if args.smoke:  # one fixture: the run only has to show that every step works
        names = names[:1]
        use_smoke_fixtures(names)
        settings = EncoderSettings(iterations=2, final_iterations=0)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            rows += run_fixture(name, args.goals, settings, Path(reports[name]) if name in reports else None,
                                Path(tmp), parse_changes(args.reference), args.band)
    results = {"rows": rows, "settings": {"iterations": settings.iterations, "reference": args.reference,
                                          "band": args.band}}
    print(markdown(results))
    path = write_results(args.name, results, markdown(results), smoke=args.smoke)
    print(f"wrote {relative(path)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
