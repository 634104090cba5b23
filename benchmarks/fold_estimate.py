"""The view folds' estimate against full scoring: how far the scores culling chooses its batches from, with k view
folds, are from a full pass over every view of the same scene.

With k folds (``cull(folds=k)``, ``compress --view-folds k``) each pass after the first scores one fold and takes
the other folds' sums from their last pass. After every pass's selection this benchmark also scores the same scene
over every view (a full pass, the one-fold controller's) and compares, per pass:

- **batch overlap**: |S_est ∩ S_full| / |S_est ∪ S_full|, S_est the batch the folds' scores chose and S_full the
  batch the same selection (same budget, same shrink) takes from the full scores;
- **batch cost**: the chosen batch's estimated objective ΔMSE summed under the folds' scores against the same
  splats' sum under the full scores (a ratio below 1: the estimate promised less than a full pass sees);
- **per-splat error**: the median relative error |est − full| / |full| of the objective ΔMSE over the splats
  either batch holds.

One culling run per fixture at the encoder's culling settings (ΔMSE_MAX of ``compress``, its iterations before the
final run, the budget spread over all of them) on the references ``compress`` uses. Run:
``python -m benchmarks.fold_estimate [--folds 2] [--fixtures …]``; writes
``benchmarks/results/fold_estimate.{json,md}``. ``--smoke``: the smoke fixture, 3 iterations.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.make_fixtures import FIXTURES, fixture_dir, fixture_resolution, fixture_source, use_smoke_fixtures
from benchmarks.results_io import write_results
from splatpress.app.references import choose_background, choose_views, with_self_references
from splatpress.defaults import COMPRESS_DMSE_MAX
from splatpress.encoder import DEFAULT_FINAL_ITERATIONS
from splatpress.io.model_folder import load_model
from splatpress.stages.cull import DEFAULT_ITERATIONS, cull
from splatpress.stages.scores import LocalPasses


def measure(name: str, folds: int, iterations: int, total: int) -> dict:
    model = load_model(fixture_dir(name))
    background, _ = choose_background(model, None)
    refs = with_self_references(choose_views(model, fixture_source(name), fixture_resolution(name),
                                             background=background), model.scene, False)
    full = LocalPasses(refs.views, progress=False)
    full.start(model.scene, True, background)
    passes: list[dict] = []

    def compare(it, work, enabled, scores, chosen, select) -> None:
        if it == 0:  # the first pass scores every view: nothing to compare
            return
        truth = full.partial(work, np.arange(work.num_splats), enabled, "full").finish()
        other = select(truth)
        est_d, true_d = scores.objective_dmse(), truth.objective_dmse()
        union = np.union1d(chosen, other)
        both = np.intersect1d(chosen, other)
        rel = np.abs(est_d[union] - true_d[union]) / np.maximum(np.abs(true_d[union]), 1e-30)
        passes.append({"pass": it, "splats": int(enabled.sum()), "batch": int(chosen.size),
                       "full_batch": int(other.size),
                       "overlap": float(both.size / union.size) if union.size else 1.0,
                       "cost_estimated": float(est_d[chosen].sum()), "cost_full": float(true_d[chosen].sum()),
                       "median_relative_error": float(np.median(rel)) if rel.size else 0.0})

    t0 = time.perf_counter()
    culled, report = cull(model.scene, refs.views, iterations=iterations, dmse_max=COMPRESS_DMSE_MAX,
                          budget_iterations=total, progress=False, background=background, folds=folds,
                          on_scores=compare)
    seconds = time.perf_counter() - t0
    cost_est = sum(p["cost_estimated"] for p in passes)
    cost_full = sum(p["cost_full"] for p in passes)
    return {"fixture": name, "folds": folds, "iterations": iterations, "views": len(refs.views),
            "input_splats": model.scene.num_splats, "splats": culled.num_splats, "seconds": seconds,
            "rejected": sum(bool(i.rejected) for i in report.iterations), "passes": passes,
            "mean_overlap": float(np.mean([p["overlap"] for p in passes])) if passes else 1.0,
            "cost_ratio": cost_est / cost_full if cost_full else 1.0,
            "median_relative_error": float(np.median([p["median_relative_error"] for p in passes]))
            if passes else 0.0}


def markdown(results: dict) -> str:
    lines = ["| fixture | view folds | passes compared | batch overlap (mean) | batch cost, estimate / full | "
             "per-splat error (median) | splats kept | batches put back |",
             "|---|--:|--:|--:|--:|--:|--:|--:|"]
    for r in results["runs"]:
        lines.append(f"| {r['fixture']} | {r['folds']} | {len(r['passes'])} | {r['mean_overlap']:.3f} | "
                     f"{r['cost_ratio']:.3f} | {100 * r['median_relative_error']:.1f} % | {r['splats']:,} | "
                     f"{r['rejected']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fixtures", nargs="+", default=[f.name for f in FIXTURES])
    parser.add_argument("--folds", type=int, nargs="+", default=[2])
    parser.add_argument("--smoke", action="store_true", help="the smoke fixture, 3 iterations (CI)")
    args = parser.parse_args(argv)
    total = DEFAULT_ITERATIONS
    iterations = total - DEFAULT_FINAL_ITERATIONS
    if args.smoke:
        use_smoke_fixtures(["fox"])
        args.fixtures, iterations, total = ["fox"], 3, 4
    runs = []
    for name in args.fixtures:
        for folds in args.folds:
            runs.append(measure(name, folds, iterations, total))
            print(markdown({"runs": runs[-1:]}), flush=True)
    results = {"runs": runs}
    path = write_results("fold_estimate", results, markdown(results), smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
