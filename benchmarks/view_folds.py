"""Culling's view folds and iteration count on the trained fixtures: the whole encoder with every view scored at
every pass, with the views in folds, and with fewer passes, side by side in one process.

Per fixture (``benchmarks/make_fixtures.py``; against its training photos at its resolution, PSNR on its held-out
test views), the encoder at ``compress``'s defaults but for ``--view-folds``, ``--iterations`` and
``--verify-shares``, once per combination asked (every fold count with every iteration count and verified share; the
first is the reference; the final iterations after compaction keep the defaults' share of them): its wall time and
the culling steps' share of it, the splats it keeps (and the share of the input's it removed), the file's bytes and
its test PSNR, each against the reference run. What a faster culling must hold: at most 0.05 dB of test PSNR lost
and at most one point of the input's splats removed fewer or more than the reference's. The runs alternate per
fixture in the order asked, on one machine whose speed drifts: compare the times within a fixture.

Writes ``benchmarks/results/view_folds.json`` and ``.md`` (``--results NAME``: ``NAME.json`` and ``.md``;
``--smoke``: the first smoke fixture, 2 iterations, in the smoke folder).

Run: ``python -m benchmarks.view_folds [--only fox] [--folds 1 4] [--iterations 32 16] [--verify-shares 1 0.25]
[--before FIELD=VALUE ...]`` (``--verify-shares``: the share of the next fold's views that verifies each batch, per
run; ``--before``: first a run with those encoder settings changed, the reference of the rows after it).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from benchmarks.make_fixtures import FIXTURES, fixture_dir, fixture_resolution, fixture_source, use_smoke_fixtures
from benchmarks.results_io import relative, write_results
from splatpress.app.model_ops import compress_full
from splatpress.defaults import VERIFY_SHARE
from splatpress.encoder import DEFAULT_FINAL_ITERATIONS, EncoderSettings
from splatpress.stages.cull import DEFAULT_ITERATIONS


def parse_changes(pairs: list[str]) -> dict:
    """``KEY=VALUE`` pairs as :class:`EncoderSettings` fields, each value read as its field's default's type."""
    defaults = EncoderSettings()
    out: dict = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if not hasattr(defaults, key) or not value:
            raise SystemExit(f"{pair!r} is not FIELD=VALUE of an encoder setting")
        kind = type(getattr(defaults, key))
        out[key] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value)
    return out


def run(name: str, settings: EncoderSettings, work: Path, changed: str = "") -> dict:
    t0 = time.perf_counter()
    out = work / (f"{name}_{settings.view_folds}_{settings.iterations}_{settings.verify_share:g}"
                  f"{'_before' if changed else ''}.splatpress")
    encoded, report = compress_full(fixture_dir(name), out,
                                    source=fixture_source(name), resolution=fixture_resolution(name),
                                    settings=settings)
    seconds = time.perf_counter() - t0
    culling = sum(s.seconds for s in report.steps if s.name.startswith("cull"))
    return {"fixture": name, "changed": changed, "folds": settings.view_folds, "iterations": settings.iterations,
            "verify_share": settings.verify_share,
            "final_iterations": settings.final_iterations, "seconds": seconds, "cull_seconds": culling,
            "input_splats": report.steps[0].splats, "splats": report.steps[-1].splats, "bytes": len(encoded.data),
            "psnr": report.steps[-1].psnr, "rejected": sum(c["rejected"] for c in report.culling),
            "steps": [{"name": s.name, "seconds": s.seconds, "splats": s.splats, "bytes": s.bytes, "psnr": s.psnr}
                      for s in report.steps]}


def table(rows: list[dict], shares: bool | None = None) -> str:
    """The runs against each fixture's first; the verified share's column where a run changed it (``shares``
    None) or where asked."""
    if shares is None:
        shares = any(row.get("verify_share", 1.0) != 1.0 for row in rows)
    share_head, share_rule = ("verified share | ", "--:|") if shares else ("", "")
    changes = any(row.get("changed") for row in rows)
    change_head, change_rule = ("settings | ", "---|") if changes else ("", "")
    lines = ["| fixture | " + change_head + "view folds | culling iterations | " + share_head + "encode s | "
             "culling s | time / reference | splats kept (removed) | removed vs reference | bytes | test PSNR (dB) | "
             "dB vs reference | batches put back |",
             "|---|" + change_rule + "--:|--:|" + share_rule + "--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    reference: dict[str, dict] = {}
    for row in rows:
        ref = reference.setdefault(row["fixture"], row)
        removed = 1.0 - row["splats"] / row["input_splats"]
        ref_removed = 1.0 - ref["splats"] / ref["input_splats"]
        its = row.get("iterations", DEFAULT_ITERATIONS)
        share = f"{row.get('verify_share', 1.0):g} | " if shares else ""
        change = f"{row.get('changed') or 'defaults'} | " if changes else ""
        lines.append(f"| {row['fixture']} | {change}{row['folds']} | {its} | {share}{row['seconds']:.0f} | "
                     f"{row['cull_seconds']:.0f} | {row['seconds'] / ref['seconds']:.2f} | "
                     f"{row['splats']:,} ({100 * removed:.1f} %) | {100 * (removed - ref_removed):+.2f} pt | "
                     f"{row['bytes']:,} | {row['psnr']:.3f} | "
                     f"{row['psnr'] - ref['psnr']:+.3f} | {row['rejected']} |")
    return "\n".join(lines)


def markdown(results: dict) -> str:
    """The table the docs quote, from a results file's ``results``."""
    return table(results["rows"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", action="append", choices=[f.name for f in FIXTURES])
    parser.add_argument("--folds", nargs="+", type=int, default=[1, 4],
                        help="view fold counts, the first the reference (default 1 4)")
    parser.add_argument("--iterations", nargs="+", type=int, default=[DEFAULT_ITERATIONS],
                        help=f"culling iteration counts (default {DEFAULT_ITERATIONS})")
    parser.add_argument("--verify-shares", nargs="+", type=float, default=[VERIFY_SHARE],
                        help=f"shares of the next fold's views that verify a batch (default {VERIFY_SHARE:g})")
    parser.add_argument("--before", nargs="+", default=[], metavar="FIELD=VALUE",
                        help="first, per fixture, a reference run of the first combination with these encoder "
                             "settings changed (e.g. step_sizes=true scale_fit_fold=false): a change of the "
                             "encoder measured against what it replaced, side by side")
    parser.add_argument("--results", default="view_folds", help="results file name (default view_folds)")
    parser.add_argument("--smoke", action="store_true", help="the first smoke fixture, 2 culling iterations (CI)")
    args = parser.parse_args(argv)
    names = args.only or [f.name for f in FIXTURES]
    settings = EncoderSettings()
    if args.smoke:
        names = names[:1]
        use_smoke_fixtures(names)
        settings = EncoderSettings(iterations=2, final_iterations=1)
    before = parse_changes(args.before)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            if before:
                first = replace(settings, view_folds=args.folds[0], verify_share=args.verify_shares[0], **before)
                rows.append(run(name, first, Path(tmp), " ".join(args.before)))
                print(table(rows[-1:], shares=True).splitlines()[-1], flush=True)
            for folds in args.folds:
                for its in ([settings.iterations] if args.smoke else args.iterations):
                    final = max(1, round(its * DEFAULT_FINAL_ITERATIONS / DEFAULT_ITERATIONS)) if its > 1 else 0
                    final = settings.final_iterations if args.smoke else final
                    for share in args.verify_shares:
                        rows.append(run(name, replace(settings, view_folds=folds, iterations=its,
                                                      final_iterations=final, verify_share=share), Path(tmp)))
                        print(table(rows[-1:], shares=True).splitlines()[-1], flush=True)
    results = {"rows": rows, "settings": {"iterations": args.iterations, "folds": args.folds,
                                          "verify_shares": args.verify_shares, "before": args.before}}
    print(markdown(results))
    path = write_results(args.results, results, markdown(results), smoke=args.smoke)
    print(f"wrote {relative(path)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
