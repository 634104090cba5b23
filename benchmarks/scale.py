"""Where an encode's time and memory go at real-scene sizes, and what a whole encode at the defaults would take.

Workloads: a trained fixture's splats (a real 3DGS scene trained on real photos) multiplied to the splat count of
a published scene, each splat split into k jittered copies inside its own footprint: its two largest axes shrunk
by √k, its normal axis kept, the copies offset so that their mixture has the splat's own spread. They cover what
it covered, so the scale distribution's shape, the opacities and the colours stay the trained scene's (the
composited splats per pixel are measured beside it). Seen from the fixture's cameras at the published photos'
pixel count:

- ``truck``: Tanks and Temples Truck as 3DGS trains it: 2.5 M splats, 251 photos (219 training views with every
  8th held out) of 979×546;
- ``garden``: Mip-NeRF 360 garden at its 4× downscale: 5.8 M splats, 185 photos (161 training) of 1297×840;
- ``memory``: the memory target, 6 M splats and 300 views of 1 megapixel (1155×866).

The trained fixtures themselves are rows too, at their own views. Each row runs in a child process (its peak RSS is
its own) and times, per view over a few sample views, every kind of pass the encoder makes — the plain render,
culling's score pass, the colour fit's operator (its colour pass, and beside it the training forward and colour
backward that computed it before; the pass keeping its log, the walk over a kept log, and the log's size) and the
compaction's contribution pass — at the full splat count and at the count left after culling, plus the compaction's
solve (timed with the observations of one sample view and of all, which separates its cost per observation from its
cost per splat, each solve's kernels loaded beforehand) and the codec runs a default encode makes with its frame
memo (:func:`codec_costs`). The projection multiplies these by the encoder's pass counts at the defaults: culling's
score passes (the splat count falling linearly between the two measured ones; with every view scored at every pass,
as before view folds, and with ``--view-folds`` folds, the encoder's default: :func:`culling_seconds`), the scale
fit's trials (on one fold with folds), the two colour fits' CG iterations (at their cap unless ``--report`` gives a
real encode's counts), the compaction, the evaluation renders after every step and the codec's run on the file (the
steps' sizes, ``EncoderSettings.step_sizes``, are off by default; with them the codec would run after every step,
coding again only the streams a step changed, :data:`MEMO_CODES`). ``--workers N`` runs a score pass and a
colour-fit product over 16 views of the Truck-like scene in this process and on a local Dask cluster of N workers,
reports the bytes each moves, and projects the encode to k machines (:func:`cluster_projection`).

Memory: each row's peak RSS with its sample views' photos held (the renders stand for the photos as 8-bit
:class:`~splatpress.cameras.Photo` objects, as a source's photos are held). For ``memory`` the projected peak at
all its views (:func:`memory_projection`) adds to the measured peak what grows with the views: the photos of the
views it does not hold, the compaction's (camera, splat) pairs up to the observation budget, and the partial sums
the streamed tree of a pass holds (one per bit of the group count).

Run: ``python -m benchmarks.scale [--only truck] [--views 2] [--workers 2] [--report FOX_REPORT.json]
[--results NAME]``; ``--from NAME`` measures nothing and projects an earlier results file's unit costs again with
this version's pass counts (rows measured before the codec's memo keep a whole encode per record);
``--smoke`` (CI): the smoke fixture multiplied to tiny workloads, and the cluster row on 2 workers. Writes
``benchmarks/results/scale.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.make_fixtures import (
    fixture_dir,
    fixture_resolution,
    fixture_source,
    use_smoke_fixtures,
)
from benchmarks.results_io import read_results, write_results
from splatpress.defaults import VIEW_FOLDS
from splatpress.stages.colour_logs import LOG_BYTES, LogArena

#: The template every workload multiplies.
TEMPLATE = "fox"
#: Of the splats, the share left after culling at the defaults where no real encode's report says: inside the
#: thesis's 54–84 % removed.
CULLED_LEFT = 0.35
#: A held scene's bytes per splat on the wire: float32 position, scale, rotation, opacity and SH of degree 3.
SPLAT_BYTES = 4 * (3 + 3 + 4 + 1 + 48)
#: Bytes per second between machines for the cluster projection (1 Gbit/s).
NETWORK = 1.25e8
#: Views a cluster pass scores: two groups.
CLUSTER_VIEWS = 16


@dataclass(frozen=True)
class Workload:
    name: str
    splats: int
    views: int  # training views (the references)
    test_views: int
    width: int
    height: int
    what: str


WORKLOADS = {
    "truck": Workload("truck", 2_500_000, 219, 32, 979, 546,
                      "Tanks and Temples Truck (3DGS): 2.5 M splats, 219 + 32 photos of 979×546"),
    "garden": Workload("garden", 5_800_000, 161, 24, 1297, 840,
                       "Mip-NeRF 360 garden, 4× downscale: 5.8 M splats, 161 + 24 photos of 1297×840"),
    "memory": Workload("memory", 6_000_000, 262, 38, 1155, 866, "6 M splats, 300 views of 1 megapixel"),
}
SMOKE = {
    "truck": Workload("truck", 20_000, 219, 32, 98, 55, "smoke: 20k splats, 98×55"),
    "memory": Workload("memory", 30_000, 262, 38, 115, 87, "smoke: 30k splats, 115×87"),
}


def multiplied(template, splats: int, seed: int = 0):
    """``template`` with each splat split into about k = splats / N copies, jittered within its footprint along
    its two largest axes, those axes shrunk by √k (the normal axis kept): the same coverage in more splats."""
    from splatpress.scene import GaussianScene

    rng = np.random.default_rng(seed)
    k = splats / template.num_splats
    src = np.sort(rng.integers(0, template.num_splats, splats)) if k < 1 else np.arange(splats) % template.num_splats
    q = template.quats[src].astype(np.float64)
    rot = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # ours is (w, x, y, z), scipy's scalar last
    log_scales = template.log_scales[src].astype(np.float64)
    normal_axis = np.argmin(log_scales, axis=1)
    surface = np.ones_like(log_scales)
    surface[np.arange(splats), normal_axis] = 0.0
    # copies of σ/√k at offsets of σ·√(1 − 1/k): their mixture has the parent's variance, so the same footprint
    spread = math.sqrt(max(1.0 - 1.0 / k, 0.0))
    jitter = rng.normal(0.0, spread, (splats, 3)) * np.exp(log_scales) * surface
    means = template.means[src] + np.einsum("nij,nj->ni", rot, jitter)
    shrink = 0.5 * math.log(max(k, 1.0)) * surface
    return GaussianScene(means, log_scales - shrink, template.quats[src], template.opacity_logits[src],
                         template.sh[src])


def _mean_seconds(fn, items) -> float:
    times = []
    for item in items:
        t0 = time.perf_counter()
        fn(item)
        times.append(time.perf_counter() - t0)
    return float(np.mean(times))


def unit_costs(scene, views) -> dict:
    """Seconds per view of each pass kind on ``scene`` over ``views`` (camera, reference) pairs."""
    from splatpress.render import render
    from splatpress.render.backward import colour_gradient
    from splatpress.render.colour_pass import colour_pass
    from splatpress.render.contribution import camera_contribution
    from splatpress.render.removal import score_camera
    from splatpress.render.train_forward import forward

    colours = np.full((scene.num_splats, 3), 0.5, np.float32)

    def colour_op_forward_backward(view) -> None:
        """The colour fit's product as it was computed before its own pass: the training forward, then the
        colour part of the backward."""
        state = forward(scene, view[0], colors=colours)
        colour_gradient(state, state.rgb)

    hits = []

    def score(view) -> None:
        cs = score_camera(scene, view[0], view[1])
        hits.append(cs.hits.sum() / cs.pixels)

    arena, logs = LogArena(LOG_BYTES), []

    def colour_op_keep(view) -> None:
        """The right-hand side's pass keeping its log, in pages fresh as a fit's are (the arena is released)."""
        arena.release(arena.token)
        token = f"view {len(logs)}"
        arena.keep(token, 0, colour_pass(scene, view[0], image=view[1], log_into=arena.lend(token)).log)
        log = arena.log(token, 0)
        logs.append((log, 5 * log.entries + 8 * log.ids.shape[0]) if log is not None else (None, math.inf))

    costs = {"render": _mean_seconds(lambda v: render(scene, v[0]), views),
             "score": _mean_seconds(score, views),
             "colour_op": _mean_seconds(lambda v: colour_pass(scene, v[0], colours=colours), views),
             "colour_op_forward_backward": _mean_seconds(colour_op_forward_backward, views),
             "colour_op_keep": _mean_seconds(colour_op_keep, views),
             "observe": _mean_seconds(lambda v: camera_contribution(scene, v[0]), views),
             "composited_per_pixel": float(np.mean(hits))}
    # the last view's log is still in the arena: its product, walked; the others' sizes were noted as kept
    last = logs[-1][0]
    costs["colour_op_log"] = (_mean_seconds(lambda _: last.normal_pass(colours), views) if last is not None
                              else costs["colour_op"])
    costs["colour_log_bytes"] = float(np.mean([b for _, b in logs]))
    arena.release(arena.token)
    return costs


def colour_fit_seconds(c: dict, views: float, products: int, views_per_process: float) -> float:
    """One colour fit over ``views`` with ``products`` CG products, in a process (a machine) holding
    ``views_per_process`` of them: the views whose logs fit in :data:`LOG_BYTES` keep them in the right-hand
    side's pass and walk them for each product; the others render every product. The final errors cost a
    render (an upper bound: a kept log draws the image without binning)."""
    kept = min(1.0, LOG_BYTES / max(c["colour_log_bytes"] * views_per_process, 1.0))
    return views * (kept * (c["colour_op_keep"] + products * c["colour_op_log"])
                    + (1.0 - kept) * (1 + products) * c["colour_op"] + c["render"])


def workload(name: str, sample: int, smoke: bool) -> tuple:
    """Row ``name``'s scene, its ``sample`` views, the view counts it stands for and its description."""
    from splatpress.app.references import self_reference
    from splatpress.cameras import Photo, View
    from splatpress.io.dataset import load_dataset
    from splatpress.io.model_folder import load_model

    template = load_model(fixture_dir(TEMPLATE if name in WORKLOADS or name in SMOKE else name))
    if name in (SMOKE if smoke else WORKLOADS):
        wl = (SMOKE if smoke else WORKLOADS)[name]
        scene = multiplied(template.scene, wl.splats)
        cams = [c.resized(*_fit_pixels(c.width, c.height, wl.width * wl.height)) for c in template.cameras]
        cams = cams[:: max(1, len(cams) // sample)][:sample]
        # the scene's own renders stand for the photos, held as a source's photos are
        views = [View(c, Photo(np.round(np.clip(np.asarray(img), 0.0, 1.0) * 255.0).astype(np.uint8)))
                 for c, img in self_reference(scene, cams, progress=False)]
        return scene, views, {"views": wl.views, "test_views": wl.test_views}, wl.what
    ds = load_dataset(fixture_source(name), resolution=fixture_resolution(name), eval_split=True)
    views = ds.train[:: max(1, len(ds.train) // sample)][:sample]
    return template.scene, views, {"views": len(ds.train), "test_views": len(ds.test)}, f"trained fixture {name}"


def solve_costs(scene, cameras) -> dict:
    """The compaction solve's cost model from two timed solves, the observations of the first sample view and of
    all of them: per (camera, splat) pair (the rows) and per splat seen (the fixed part of each splat's
    solve), in seconds. Its kernels are loaded on a small subset first, so that no timing holds a compilation."""
    from splatpress.stages.observations import observe
    from splatpress.stages.sh_fit import compact

    small = scene.subset(np.arange(min(1000, scene.num_splats)))
    compact(small, observe(small, cameras[:1], progress=False))
    points = []
    for k in sorted({1, len(cameras)}):
        obs = observe(scene, cameras[:k], progress=False)
        seen = int(np.count_nonzero(obs.total_weight()))
        t0 = time.perf_counter()
        compact(scene, obs)
        points.append((obs.num_pairs, seen, time.perf_counter() - t0))
        del obs
    (p1, s1, t1), (p2, _, t2) = points[0], points[-1]
    per_pair = max(t2 - t1, 0.0) / (p2 - p1) if p2 > p1 else 0.0
    per_splat = max(t1 - per_pair * p1, 0.0) / max(s1, 1)
    return {"per_pair": per_pair, "per_splat": per_splat, "pairs_per_view": p2 / len(cameras),
            "timed": [{"pairs": p, "seen": n, "seconds": t} for p, n, t in points]}


def solve_seconds(solve: dict, splats: int, pairs: float) -> float:
    """The solve's projected seconds for ``splats`` splats (all seen) and ``pairs`` observations."""
    return solve["per_splat"] * splats + solve["per_pair"] * pairs


#: The encodes a default encode's records make with the steps' sizes (``EncoderSettings.step_sizes``), by what each
#: codes again (its frame memo hands back every stream whose integers did not change,
#: :func:`splatpress.encoder.plan_steps`): the input scene whole; the scene after each culling whole; the scales after
#: the scale fit, the base colours after each colour fit, every SH coefficient after the compaction (which refits the
#: base colours too); nothing after the quantize steps and at the final write.
MEMO_CODES = {"input": 1, "culled": 2, "scale": 1, "dc": 2, "sh": 1}


def codec_costs(scene, left, cameras) -> dict:
    """Seconds of the encodes of :data:`MEMO_CODES`: ``scene`` whole, ``left`` (a culled scene) whole, and
    ``left`` again with its memo after a change of its scales alone, its base colours alone or all its SH."""
    from splatpress.codec.scene_codec import FrameMemo, encode_scene
    from splatpress.stages.scale_fit import with_scale_offset

    def timed(s, memo=None) -> float:
        t0 = time.perf_counter()
        encode_scene(s, cameras, memo=memo)
        return time.perf_counter() - t0

    def sh_moved(s, coefficients: slice):
        sh = s.sh.copy()
        sh[:, coefficients] += np.float32(0.01)
        return replace(s, sh=sh)

    out = {"input": timed(scene), "culled": timed(left)}
    for what, changed in (("scale", with_scale_offset(left, 0.02)), ("dc", sh_moved(left, slice(0, 1))),
                          ("sh", sh_moved(left, slice(0, None)))):
        memo = FrameMemo()
        encode_scene(left, cameras, memo=memo)
        out[what] = timed(changed, memo)
    return out


def measure_row(name: str, sample: int, smoke: bool) -> dict:
    """One row, in this (child) process: the scene, its sample views, the unit costs at two splat counts."""
    from splatpress.cameras import Photo

    t0 = time.perf_counter()
    scene, views, counts, what = workload(name, sample, smoke)
    setup = time.perf_counter() - t0
    unit_costs(scene.subset(np.arange(min(1000, scene.num_splats))), views[:1])  # load every kernel first
    full = unit_costs(scene, views)
    left = scene.subset(np.arange(0, scene.num_splats, round(1 / CULLED_LEFT)))
    culled = unit_costs(left, views)
    solve = solve_costs(left, [c for c, _ in views])
    codec = codec_costs(scene, left, [c for c, _ in views])
    image = views[0][1]
    return {"encode_probe": None, "row": name, "what": what, "splats": scene.num_splats,
            "culled_splats": left.num_splats,
            "width": views[0][0].width, "height": views[0][0].height, "sample_views": len(views), **counts,
            "full": full, "culled": culled, "solve": solve, "codec_seconds": codec["culled"], "codec": codec,
            "setup_seconds": setup, "observation_pairs_per_view": solve["pairs_per_view"],
            "photo_bytes": int(image.pixels.nbytes if isinstance(image, Photo) else np.asarray(image).nbytes),
            "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}


def memory_projection(row: dict) -> dict:
    """The peak of the ``memory`` row's encode at all its views: the measured peak (sample views held) plus what
    grows with the view count V: the other views' photos; the compaction's (camera, splat) pairs at the culled
    splat count, up to :data:`~splatpress.stages.observations.OBSERVATION_BUDGET_BYTES`; and the partial sums a
    pass's streamed tree holds beyond the sample's, one :class:`~splatpress.stages.scores.PartialScore` (4 × 8 B
    per splat) per bit of the group count, at the full splat count; and the larger of the observations and the
    colour fits' logs at every view (up to :data:`~splatpress.stages.colour_logs.LOG_BYTES`), which are never
    held at once."""
    from splatpress.stages.observations import OBSERVATION_BUDGET_BYTES, PAIR_BYTES
    from splatpress.stages.scores import GROUP_VIEWS

    measured = row["encode_probe"]["peak_rss_bytes"]
    views = row["views"] + row["test_views"]
    photos = (views - row["sample_views"]) * row["photo_bytes"]
    pairs = row["observation_pairs_per_view"] * row["views"] * PAIR_BYTES
    groups = math.ceil(row["views"] / GROUP_VIEWS)
    sample_groups = math.ceil(row["sample_views"] / GROUP_VIEWS)
    partials = (groups.bit_length() - sample_groups.bit_length()) * row["splats"] * 4 * 8
    logs = min(LOG_BYTES, row["culled"]["colour_log_bytes"] * row["views"])
    parts = {"measured": measured, "photos": photos, "observations": min(pairs, OBSERVATION_BUDGET_BYTES),
             "observations_unblocked": pairs, "partial_sums": partials, "colour_logs": logs}
    # the observations live during the compaction and the logs during a colour fit, each released after it
    parts["total"] = measured + photos + max(parts["observations"], logs) + partials
    return parts


def encode_memory(name: str, sample: int, smoke: bool) -> dict:
    """In a child process of its own, holding only what an encode holds (the scene and its reference views): the
    whole encoder (two culling passes, then one, every other step at the defaults) on row ``name``'s scene with
    its base colours moved (so that both fits work). Its peak RSS is every step's working set with these views
    held; iterations do not add memory, as each pass streams over the views into per-splat sums."""
    from splatpress.encoder import EncoderSettings, compress_scene

    scene, views, _, _ = workload(name, sample, smoke)
    scene.sh[:, 0] += np.random.default_rng(1).normal(0, 0.05, scene.sh[:, 0].shape).astype(np.float32)
    held = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # the setup's own peak (the multiplying)
    t0 = time.perf_counter()
    encoded, report = compress_scene(scene, views, views[:1], [c for c, _ in views],
                                     EncoderSettings(iterations=2, final_iterations=1), progress=False)
    return {"seconds": time.perf_counter() - t0, "bytes": len(encoded.data), "splats": report.steps[-1].splats,
            "setup_peak_rss_bytes": held, "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}


def _fit_pixels(width: int, height: int, pixels: int) -> tuple[int, int]:
    """A size of about ``pixels`` with the aspect of ``width``×``height``."""
    s = math.sqrt(pixels / (width * height))
    return max(8, round(width * s)), max(8, round(height * s))


#: The share of a culling run's batches whose estimated cost fails where no view is rendered to check a batch
#: (``verify_share`` 0), each then costing a render of its fold: the batches put back (2 to 5 of 32 in the
#: fixtures' encodes at the defaults, ``benchmarks/results/verify_unrendered.md``) and the few accepted after it.
RENDERED_CHECK_SHARE = 5 / 32


def culling_seconds(iterations: int, views: int, score: float, render: float, folds: int,
                    verify_share: float = 1.0) -> float:
    """A culling run of ``iterations`` batches over ``views`` at ``score`` and ``render`` seconds per view: with
    one fold, every pass scores every view; with k folds, the first pass scores every view and each batch costs a
    plain render of ``verify_share`` of the next fold's views and that fold's pass; at a share of 0, no render but
    one of a fold per batch whose estimate fails (:data:`RENDERED_CHECK_SHARE`). The last pass, which only measures
    the last batch, renders its views instead of scoring them."""
    if folds <= 1:
        return iterations * views * score + views * render
    fold = views / folds
    checks = iterations * fold * render * (verify_share if verify_share > 0 else RENDERED_CHECK_SHARE)
    return views * score + (iterations - 1) * fold * score + fold * render + checks


def project(row: dict, counts: dict, folds: int = 1, verify_share: float = 1.0, step_sizes: bool = False) -> dict:
    """The encode's seconds at the defaults from ``row``'s unit costs and the pass ``counts``, culling with
    ``folds`` view folds, each batch checked on ``verify_share`` of the next fold's views rendered for it, and the
    scale fit's trials on one fold; with ``step_sizes``, every step's file sized for the report
    (``EncoderSettings.step_sizes``), else only the file written."""
    from splatpress.encoder import DEFAULT_FINAL_ITERATIONS
    from splatpress.stages.cull import DEFAULT_ITERATIONS

    v, t, f, c = row["views"], row["test_views"], row["full"], row["culled"]
    first = DEFAULT_ITERATIONS - DEFAULT_FINAL_ITERATIONS  # batches of the first run
    # the first run's splat count falls from full to culled: its passes cost the mean of the two on average
    mean = {k: 0.5 * (f[k] + c[k]) for k in ("score", "render")}
    steps = {
        "cull": culling_seconds(first, v, mean["score"], mean["render"], folds, verify_share),
        "scale fit": counts["scale_trials"] * (v / folds if folds > 1 else v) * c["render"],
        "colour fits": sum(colour_fit_seconds(c, v, k, v) for k in counts["cg"]),
        "compaction": v * c["observe"] + solve_seconds(row["solve"], row["culled_splats"],
                                                       row["observation_pairs_per_view"] * v),
        "final cull": culling_seconds(DEFAULT_FINAL_ITERATIONS, v, c["score"], c["render"], folds, verify_share),
        # the precision classes' importance: a contribution pass per view on each set of positions the encoder
        # writes (after the final culling) or sizes (the input and after the first culling, with step sizes)
        "importance": v * ((f["observe"] + 2 * c["observe"]) if step_sizes else c["observe"]),
        # each record renders the test views and, with step sizes, sizes the scene (rows measured before the
        # memo: a whole encode each); the file is coded whole once
        "evaluation": counts["records"] * t * c["render"] + (
            (sum(n * row["codec"][k] for k, n in MEMO_CODES.items()) if "codec" in row
             else counts["records"] * row["codec_seconds"]) if step_sizes
            else (row["codec"]["culled"] if "codec" in row else row["codec_seconds"])),
    }
    steps["total"] = sum(steps.values())
    return steps


def cluster_row(sample: int, workers: int, smoke: bool) -> dict:
    """A score pass and a colour-fit product over ``sample`` views of the Truck-like scene, here and on
    ``workers`` local workers (the same sums asserted), with the bytes each moves. The product is rendered, as
    for a view whose log the fit did not keep: what it sends and returns is the same either way."""
    from splatpress.app.references import self_reference
    from splatpress.cluster import cluster_map
    from splatpress.io.model_folder import load_model
    from splatpress.stages.colour_fit import _normal_products
    from splatpress.stages.view_map import LocalMap

    wl = (SMOKE if smoke else WORKLOADS)["truck"]
    template = load_model(fixture_dir(TEMPLATE))
    scene = multiplied(template.scene, wl.splats)
    cams = [c.resized(*_fit_pixels(c.width, c.height, wl.width * wl.height)) for c in template.cameras]
    views = self_reference(scene, (cams * sample)[:sample], progress=False)
    rows, enabled = np.arange(scene.num_splats), np.ones(scene.num_splats, bool)
    x = np.full((scene.num_splats, 3), 0.25)
    weights = np.ones(len(views))
    here_map = LocalMap(views)
    timed = {}
    with cluster_map(views, workers=workers) as there_map:
        for name, views_at in (("local", here_map), ("cluster", there_map)):
            passes = views_at.score_passes(progress=False)
            passes.start(scene, True, None)
            held = views_at.hold(scene)
            if name == "cluster":  # the workers' first pass loads their kernels
                passes.score(scene, rows, enabled, "warm-up")
            t0 = time.perf_counter()
            score = passes.score(scene, rows, enabled, "score")
            t1 = time.perf_counter()
            product = views_at.map_reduce(_normal_products, held, x, weights, "no logs")
            timed[name] = (score, product, t1 - t0, time.perf_counter() - t1)
        traffic = {t.task: t for t in there_map.traffic[-2:]}
    (s0, p0, a0, b0), (s1, p1, a1, b1) = timed["local"], timed["cluster"]
    assert np.array_equal(s0.delta_se, s1.delta_se) and np.array_equal(p0, p1), "the cluster's sums differ"
    score_t, colour_t = traffic["score_group_task"], traffic["_normal_products"]
    return {"splats": scene.num_splats, "views": len(views), "workers": workers, "identical": True,
            "score_local_seconds": a0, "score_cluster_seconds": a1, "colour_local_seconds": b0,
            "colour_cluster_seconds": b1, "speedup": (a0 + b0) / (a1 + b1),
            "score_sent_bytes_per_worker": score_t.sent / workers,
            "score_partial_bytes": score_t.results / score_t.groups,
            "colour_sent_bytes_per_worker": colour_t.sent / workers,
            "colour_partial_bytes": colour_t.results / colour_t.groups}


def cluster_projection(truck: dict, c: dict, counts: dict, machines: int, folds: int = 1,
                       projection: str = "projection_folds", verify_share: float = 1.0) -> float:
    """Minutes of the Truck-like encode on ``machines`` machines of this kind: the passes over the references
    divided among them, each pass also paying its traffic at :data:`NETWORK` (its arguments sent to every
    machine, then the tree's levels each moving one partial sum in parallel, and the last to the caller), the
    precision classes' importance among them too (its scenes sent to every machine); the compaction and the
    evaluation as on one. With ``folds``, culling's passes as :func:`culling_seconds` counts them (``truck``'s
    ``projection`` at ``verify_share``): each run's first pass over every group of views, then a fold's groups per
    pass (a shallower tree), and per batch (or per batch whose estimate fails, where no view is rendered to check a
    batch) plain renders of a fold, which send the masks and return only each view's error.

    A partial sum holds a value per splat the pass scores, and culling drops its culled rows as it goes (within
    ``COMPACT_FRACTION`` of the splats left), so the first run's partial sums shrink from the whole scene's to the
    culled one's (the mean of the two on average, as its passes' costs), the final run's are the culled scene's, and
    so are the colour fits' (``c`` measured them on the whole scene: each scaled by the share of splats)."""
    from splatpress.encoder import DEFAULT_FINAL_ITERATIONS
    from splatpress.stages.cull import DEFAULT_ITERATIONS

    p = truck["projection"] if folds <= 1 else truck[projection]

    def levels(groups: int) -> int:
        return math.ceil(math.log2(max(groups, 2))) + 1

    groups = math.ceil(truck["views"] / 8)
    every, fold = levels(groups), levels(math.ceil(groups / max(folds, 1)))
    kept = truck["culled_splats"] / truck["splats"]
    first_share, final_share = 0.5 * (1.0 + kept), kept
    checks = 1.0 if verify_share > 0 else RENDERED_CHECK_SHARE  # a batch's renders: masks out, errors back
    runs = ((DEFAULT_ITERATIONS - DEFAULT_FINAL_ITERATIONS, first_share), (DEFAULT_FINAL_ITERATIONS, final_share))
    score_sums = 0.0  # partial sums moved up the trees, in units of the whole scene's
    score_sends = 0.0  # passes sending the masks
    for iterations, share in runs:
        if folds <= 1:
            score_sums += (iterations + 1) * every * share
            score_sends += iterations + 1
        else:
            score_sums += (every + iterations * fold) * share
            score_sends += 1 + (1 + checks) * iterations
    colour_passes = sum(counts["cg"]) + 4  # the products, each fit's right-hand side and its final errors
    traffic = (score_sends * machines * c["score_sent_bytes_per_worker"] + score_sums * c["score_partial_bytes"]
               + colour_passes * kept * (machines * c["colour_sent_bytes_per_worker"]
                                         + every * c["colour_partial_bytes"])) / NETWORK if machines > 1 else 0.0
    # each machine keeps the logs of its own share of the views, within its own budget
    colour_fits = sum(colour_fit_seconds(truck["culled"], truck["views"], k, truck["views"] / machines)
                      for k in counts["cg"])
    # the precision classes' importance: its scene (the final one; the steps' sizes are off by default) held on
    # every machine, and one float64 per splat up the tree
    held = (truck["culled_splats"],)
    traffic += sum(machines * n * SPLAT_BYTES + every * 8 * n for n in held) / NETWORK if machines > 1 else 0.0
    spread = p["cull"] + p["final cull"] + p["scale fit"] + colour_fits + p["importance"]
    return (spread / machines + traffic + p["compaction"] + p["evaluation"]) / 60


def run_child(args: list[str]) -> dict:
    proc = subprocess.run([sys.executable, "-m", "benchmarks.scale", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"benchmarks.scale {' '.join(args)} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def markdown(results: dict) -> str:
    folds = results.get("view_folds")  # absent from results written before culling had folds
    unrendered = all("projection_unrendered" in row for row in results["rows"])  # likewise before share 0
    lines = ["| row | splats | views × pixels | composited / px | render s/view | score s/view (× render) | "
             "colour op s/view: pass (forward + backward) / kept log | log MB/view | peak RSS GiB | "
             "projected encode, 2 cores |" + (f" with {folds} view folds |" if folds else "")
             + (" and checks unrendered |" if unrendered else ""),
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|" if folds else "")
             + ("---:|" if unrendered else "")]
    for row in results["rows"]:
        f, p = row["full"], row["projection"]
        lines.append(f"| {row['row']} | {row['splats']:,} | {row['views']} × {row['width']}×{row['height']} | "
                     f"{f['composited_per_pixel']:.1f} | {f['render']:.2f} | {f['score']:.2f} "
                     f"({f['score'] / f['render']:.2f}×) | {f['colour_op']:.2f} "
                     f"({f.get('colour_op_forward_backward', float('nan')):.2f}) / "
                     f"{f.get('colour_op_log', float('nan')):.3f} | "
                     f"{f.get('colour_log_bytes', float('nan')) / 1e6:.0f} | "
                     f"{row['peak_rss_bytes'] / 2**30:.2f} | {p['total'] / 60:.0f} min |"
                     + (f" {row['projection_folds']['total'] / 60:.0f} min |" if folds else "")
                     + (f" {row['projection_unrendered']['total'] / 60:.0f} min |" if unrendered else ""))
    lines += ["", "| row | " + " | ".join(k for k in results["rows"][0]["projection"] if k != "total") + " |",
              "|---|" + "---:|" * (len(results["rows"][0]["projection"]) - 1)]
    for row in results["rows"]:
        for label, proj in ((row["row"], row["projection"]),
                            (f"{row['row']}, {folds} view folds", row.get("projection_folds")),
                            (f"{row['row']}, {folds} view folds, checks unrendered",
                             row.get("projection_unrendered"))):
            if proj is not None:
                lines.append(f"| {label} | " + " | ".join(f"{s / 60:.1f} min" for k, s in proj.items()
                                                          if k != "total") + " |")
    if "memory_projection" in results:
        m = {k: v / 2**30 for k, v in results["memory_projection"].items()}
        what = next(r["what"] for r in results["rows"] if r["row"] == "memory")
        lines += ["", f"{what}: projected peak {m['total']:.1f} GiB: the measured peak of a "
                      f"whole encode holding its sample views ({m['measured']:.1f}), the other views' 8-bit photos "
                      f"({m['photos']:.1f}), the compaction's observations within their budget "
                      f"({m['observations']:.1f}; {m['observations_unblocked']:.1f} in one block) or the colour "
                      f"fits' logs within theirs ({m['colour_logs']:.1f}), whichever is larger, and the partial "
                      f"sums of a pass's tree ({m['partial_sums']:.1f})"]
    if results.get("cluster"):
        c = results["cluster"]
        lines += ["", f"Cluster: a score pass and a colour-fit product over {c['views']} views of {c['splats']:,} "
                      f"splats took {c['score_local_seconds'] + c['colour_local_seconds']:.1f} s in one process and "
                      f"{c['score_cluster_seconds'] + c['colour_cluster_seconds']:.1f} s on {c['workers']} local "
                      f"workers sharing its cores ({c['speedup']:.2f}×, the same sums); a score pass sends "
                      f"{c['score_sent_bytes_per_worker'] / 1e6:.2f} MB to each worker and moves "
                      f"{c['score_partial_bytes'] / 1e6:.0f} MB per partial sum, a colour product "
                      f"{c['colour_sent_bytes_per_worker'] / 1e6:.0f} MB and {c['colour_partial_bytes'] / 1e6:.0f} "
                      "MB. Truck-like encode on k machines: "
                      + ", ".join(f"{k}: {m:.1f} min" for k, m in c["projection_minutes"].items())
                      + (f"; with {folds} view folds: " + ", ".join(
                          f"{k}: {m:.1f} min" for k, m in c["projection_minutes_folds"].items()) if folds else "")
                      + ("; and checks unrendered: " + ", ".join(
                          f"{k}: {m:.1f} min" for k, m in c["projection_minutes_unrendered"].items())
                         if c.get("projection_minutes_unrendered") else "")]
    return "\n".join(lines)


def project_all(rows: list[dict], counts: dict, folds: int, cluster: dict | None,
                step_sizes: bool = False) -> dict:
    """The results of measured ``rows`` (and the ``cluster`` row): each row's encode projected with every view
    scored at every pass, with ``folds`` view folds and each batch's check rendered, and with the checks
    unrendered (each with every step sized, as ``compress --step-sizes``, if ``step_sizes``); the memory
    projection; the Truck-like encode on k machines."""
    for row in rows:
        row["projection"] = project(row, counts, step_sizes=step_sizes)
        row["projection_folds"] = project(row, counts, folds, step_sizes=step_sizes)
        row["projection_unrendered"] = project(row, counts, folds, 0.0, step_sizes=step_sizes)
    results = {"template": TEMPLATE, "counts": counts, "rows": rows, "view_folds": folds, "step_sizes": step_sizes}
    mem = next((r for r in rows if r["row"] == "memory"), None)
    if mem is not None:
        results["memory_projection"] = memory_projection(mem)
    if cluster is not None:
        c = dict(cluster)
        truck = next((r for r in rows if r["row"] == "truck"), None)
        c["projection_minutes"] = ({k: cluster_projection(truck, c, counts, k) for k in (1, 2, 4, 8)}
                                   if truck is not None else {})
        c["projection_minutes_folds"] = ({k: cluster_projection(truck, c, counts, k, folds)
                                          for k in (1, 2, 4, 8)} if truck is not None else {})
        c["projection_minutes_unrendered"] = ({k: cluster_projection(truck, c, counts, k, folds,
                                                                     "projection_unrendered", 0.0)
                                               for k in (1, 2, 4, 8)} if truck is not None else {})
        results["cluster"] = c
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append", help="rows to run (workloads and fixture names)")
    parser.add_argument("--results", default="scale", help="results name (default scale: benchmarks/results/"
                                                           "scale.json and .md)")
    parser.add_argument("--views", type=int, default=2, help="sample views per row (default 2)")
    parser.add_argument("--workers", type=int, default=0, help="also time a pass on a local Dask cluster")
    parser.add_argument("--report", help="a real encode's report (compress --report) of the template fixture: "
                                         "its scale trials and CG iterations replace the caps")
    parser.add_argument("--smoke", action="store_true", help="tiny workloads of the smoke fixture (CI)")
    parser.add_argument("--view-folds", type=int, default=VIEW_FOLDS, metavar="K",
                        help="project the encode with every view scored at every pass (as before view folds) and "
                             f"with K view folds (default {VIEW_FOLDS}, the encoder's)")
    parser.add_argument("--from", dest="from_results", metavar="NAME",
                        help="measure nothing: project again the unit costs of the results file NAME (in "
                             "benchmarks/results) with this version's pass counts and cost model")
    parser.add_argument("--step-sizes", action="store_true",
                        help="project an encode that sizes every step for its report (compress --step-sizes), "
                             "its codec runs and importance passes counted with the frame memo (MEMO_CODES)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--encode-child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.smoke:
        use_smoke_fixtures([TEMPLATE])
        args.workers = args.workers or 2  # the cluster path runs in CI too
    if args.child:
        print(json.dumps(measure_row(args.child, args.views, args.smoke)))
        return 0
    if args.encode_child:
        print(json.dumps(encode_memory(args.encode_child, args.views, args.smoke)))
        return 0
    from splatpress.stages.colour_fit import ITERATIONS
    from splatpress.stages.scale_fit import MAX_OFFSET, STEP

    counts = {"scale_trials": int(round(MAX_OFFSET / STEP)) + 4, "cg": [ITERATIONS, ITERATIONS], "records": 10,
              "from": "the caps"}
    if args.report:
        report = json.loads(open(args.report, encoding="utf-8").read())
        counts = {"scale_trials": len(report["compensation"]["trials"]),
                  "cg": [report["colour_compensation"]["iterations"],
                         report["final_colour_compensation"]["iterations"]],
                  "records": len(report["steps"]), "from": "a real encode's report"}
    if args.from_results:
        # the unit costs another run measured, projected again with this version's pass counts and model
        source = read_results(args.from_results)
        results = project_all(source["results"]["rows"], counts if args.report else source["results"]["counts"],
                              args.view_folds, source["results"].get("cluster"), args.step_sizes)
        results["measured_by"] = {k: source[k] for k in ("command", "commit", "date")}
    else:
        names = args.only or [*(SMOKE if args.smoke else WORKLOADS), TEMPLATE]
        rows = []
        for name in names:
            print(f"--- {name}", flush=True)
            row = run_child(["--child", name, "--views", str(args.views), *(["--smoke"] if args.smoke else [])])
            if name == "memory":
                row["encode_probe"] = run_child(["--encode-child", name, "--views", str(args.views),
                                                 *(["--smoke"] if args.smoke else [])])
            print(json.dumps({k: row[k] for k in ("row", "splats", "full")}), flush=True)
            rows.append(row)
        cluster = cluster_row(CLUSTER_VIEWS, args.workers, args.smoke) if args.workers else None
        results = project_all(rows, counts, args.view_folds, cluster, args.step_sizes)
        results["load_average_at_end"] = os.getloadavg()  # other jobs on the cores slow every unit alike
    md = markdown(results)
    print(md)
    path = write_results(args.results, results, markdown=md, smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
