"""The command bodies of ``splatpress``: one function per subcommand, printing its table.

Each ``cmd_NAME(args)`` runs one command on the parsed arguments of :mod:`splatpress.cli` and returns the exit
status; the work itself is in :mod:`splatpress.app.model_ops`, :mod:`splatpress.app.sh_ops`,
:mod:`splatpress.evaluate.views` and :mod:`splatpress.train`, imported when the command runs so that a command
loads only what it needs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, replace

from splatpress.errors import InputError, SplatpressError


def _write_json(data: dict, path: str) -> None:
    from splatpress.io.atomic import atomic_write_bytes

    atomic_write_bytes(path, (json.dumps(data, indent=2) + "\n").encode())


def _load_model(args: argparse.Namespace):
    """The model of ``-m``, with ``--drop-invalid``; what the reader left out is noted on stderr."""
    from splatpress.io.model_folder import load_model

    model = load_model(args.model, drop_invalid=args.drop_invalid)
    for note in model.notes:
        print(f"splatpress: note: {note}", file=sys.stderr)
    return model


def cmd_info(args: argparse.Namespace) -> int:
    from splatpress.codec.files import describe, is_compressed_file
    from splatpress.io.model_folder import find_ply
    from splatpress.io.ply import read_ply_contents

    if is_compressed_file(args.file):
        print(describe(args.file))
        return 0
    ply, _ = find_ply(args.file)
    contents = read_ply_contents(ply, drop_invalid=True)  # describe a file with invalid splats, do not refuse it
    scene = contents.scene
    lo, hi = scene.bounds()
    size = ply.stat().st_size
    print(f"file            {ply}")
    print(f"splats          {contents.total:,}")
    if contents.invalid:
        print(f"invalid splats  {contents.invalid:,} ({contents.invalid_text()}); left out below; other "
              "commands refuse the file unless --drop-invalid")
    if contents.ignored_properties:
        print(f"ignored         {', '.join(contents.ignored_properties)} (not used, not carried to outputs)")
    print(f"sh degree       {scene.sh_degree}")
    print(f"bounding box    min ({lo[0]:.4g}, {lo[1]:.4g}, {lo[2]:.4g})  max ({hi[0]:.4g}, {hi[1]:.4g}, {hi[2]:.4g})")
    print(f"file size       {size:,} bytes")
    print(f"bytes per splat {size / contents.total:.1f}")
    return 0


def _say_background(why: str) -> None:
    """Name the background on stderr unless it is the plain default, so a cfg_args that chose white is seen."""
    if not why.startswith("black (the default)"):
        print(f"splatpress: note: background {why}", file=sys.stderr)


def _background(args: argparse.Namespace, model):
    """The command's background (:func:`splatpress.app.references.choose_background`), said when not black."""
    from splatpress.app.references import choose_background

    background, why = choose_background(model, args.white)
    _say_background(why)
    return background


def _cameras_for(args: argparse.Namespace, model, need_images: bool, background):
    """Views for a command by :func:`splatpress.app.references.choose_views`: the source's split with ``-s``
    (photos on ``background``), else the model's cameras.json resized by ``-r`` (no images)."""
    from splatpress.app.references import choose_views

    if not args.source and need_images:
        raise InputError("evaluate needs the source images: pass -s SOURCE")
    return choose_views(model, args.source, args.resolution, split=args.split, load_images=need_images,
                        around=False, background=background).views


def cmd_render(args: argparse.Namespace) -> int:
    from splatpress.evaluate.views import render_to_dir

    model = _load_model(args)
    background = _background(args, model)
    views = _cameras_for(args, model, need_images=False, background=background)
    start = time.perf_counter()
    paths = render_to_dir(model.scene, [v.camera for v in views], args.output, progress=not args.quiet,
                          background=background)
    elapsed = time.perf_counter() - start
    print(f"rendered {len(paths)} views to {args.output} ({1000 * elapsed / max(1, len(paths)):.1f} ms per view)")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from splatpress.evaluate.views import evaluate_scene

    model = _load_model(args)
    background = _background(args, model)
    views = _cameras_for(args, model, need_images=True, background=background)
    if args.compressed:
        return _evaluate_compressed(args, model, views, background)
    report = evaluate_scene(model.scene, views, use_lpips=not args.no_lpips, progress=not args.quiet,
                            lpips_backbone=args.lpips_backbone, lpips_linear=args.lpips_linear,
                            background=background)
    mean = report.summary()
    print(f"{'view':<24} {'PSNR':>8} {'SSIM':>8} {'LPIPS':>8} {'ms':>8}")
    for v in report.views:
        lp = f"{v.lpips:.4f}" if v.lpips is not None else "n/a"
        print(f"{v.name:<24} {v.psnr:8.3f} {v.ssim:8.4f} {lp:>8} {v.render_ms:8.1f}")
    lp = f"{mean['lpips']:.4f}" if mean["lpips"] is not None else "n/a"
    print(f"{'mean (' + str(mean['views']) + ' views)':<24} {mean['psnr']:8.3f} {mean['ssim']:8.4f} {lp:>8} "
          f"{mean['render_ms_per_frame']:8.1f}")
    if report.lpips_note:
        print(report.lpips_note)
    if args.json:
        data = report.to_json()
        data["model"] = str(model.ply_path)
        data["splats"] = model.scene.num_splats
        _write_json(data, args.json)
    return 0


def _evaluate_compressed(args: argparse.Namespace, model, views, background) -> int:
    """Table 8.1: the model and its compressed file side by side on the same views (on the same background),
    with the deltas."""
    from pathlib import Path

    from splatpress.codec.files import load_compressed
    from splatpress.evaluate.views import evaluate_scene

    decoded = load_compressed(args.compressed).scene
    size = Path(args.compressed).stat().st_size
    kw = {"use_lpips": not args.no_lpips, "progress": not args.quiet, "lpips_backbone": args.lpips_backbone,
          "lpips_linear": args.lpips_linear, "background": background}
    before = evaluate_scene(model.scene, views, **kw).summary()
    after = evaluate_scene(decoded, views, **kw).summary()
    runtime = None
    if args.compress_report:
        try:
            runtime = float(json.loads(Path(args.compress_report).read_text())["seconds"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise SplatpressError(f"{args.compress_report}: not a compress report ({exc})") from None
    ply_bytes = model.ply_path.stat().st_size
    rows = [
        ("PSNR (dB)", before["psnr"], after["psnr"], "{:.3f}"),
        ("SSIM", before["ssim"], after["ssim"], "{:.4f}"),
        ("LPIPS", before["lpips"], after["lpips"], "{:.4f}"),
        ("size (bytes)", ply_bytes, size, "{:,.0f}"),
        ("compression factor", 1.0, ply_bytes / size, "{:.1f}x"),
        ("splats", model.scene.num_splats, decoded.num_splats, "{:,.0f}"),
        ("render ms/frame", before["render_ms_per_frame"], after["render_ms_per_frame"], "{:.1f}"),
        ("fps", 1000.0 / before["render_ms_per_frame"], 1000.0 / after["render_ms_per_frame"], "{:.2f}"),
    ]
    print(f"{len(views)} views; before: {model.ply_path}; after: {args.compressed}")
    print(f"{'':<20} {'before':>14} {'after':>14} {'delta':>14}")
    table = {}
    for name, b, a, fmt in rows:
        if b is None or a is None:
            print(f"{name:<20} {'n/a':>14} {'n/a':>14} {'':>14}")
            continue
        delta = a - b
        signed = ("+" if delta >= 0 else "") + fmt.format(delta)
        print(f"{name:<20} {fmt.format(b):>14} {fmt.format(a):>14} {signed:>14}")
        table[name] = {"before": b, "after": a, "delta": delta}
    print(f"{'runtime (s)':<20} {'':>14} {(f'{runtime:.1f}' if runtime is not None else 'n/a'):>14}")
    if before["lpips_note"]:
        print(before["lpips_note"])
    if args.json:
        _write_json({"views": len(views), "table": table, "runtime_s": runtime, "model": str(model.ply_path),
                     "compressed": str(args.compressed)}, args.json)
    return 0


def cmd_compress(args: argparse.Namespace) -> int:
    asked = "size" if args.target_size is not None else "loss" if args.target_loss is not None else None
    if asked is not None and (args.no_cull or args.iterations < 1):
        raise SplatpressError(f"--target-{asked} needs culling: leave out --no-cull, and give --iterations >= 1")
    if asked is None and args.band is not None:
        raise SplatpressError("--band applies to a --target-size or --target-loss; give one")
    if args.no_cull and args.no_compact:
        from splatpress.app.model_ops import compress_codec_only
        from splatpress.codec.params import CodecParams

        encoded = compress_codec_only(_load_model(args), args.output,
                                      replace(CodecParams(), precision_classes=args.precision_classes,
                                              coder=args.coder),
                                      carry_cameras=not args.no_cameras, spz_version=args.spz_version,
                                      white=args.white, spz_reference=args.spz_reference, progress=not args.quiet)
        n = encoded.decoded.num_splats
        print(f"compressed {n:,} splats to {args.output}: {len(encoded.data):,} bytes "
              f"({len(encoded.data) / max(n, 1):.2f} bytes per splat)")
        return 0
    from splatpress.app.model_ops import compress_full
    from splatpress.codec.params import CodecParams
    from splatpress.encoder import EncoderSettings
    from splatpress.rate_control import Goal

    goal = None
    try:
        settings = EncoderSettings(cull=not args.no_cull, compensate=not args.no_compensate,
                                   compact=not args.no_compact, iterations=args.iterations,
                                   final_iterations=min(args.final_iterations, args.iterations),
                                   dmse_max=args.dmse_max, lam=args.lam, alpha=args.alpha,
                                   colour_iterations=args.colour_iterations, view_folds=args.view_folds,
                                   step_sizes=args.step_sizes,
                                   codec=replace(CodecParams(), precision_classes=args.precision_classes,
                                                       coder=args.coder))
        if asked is not None:
            goal = Goal(asked, args.target_size if asked == "size" else args.target_loss, args.band)
    except ValueError as exc:
        raise SplatpressError(str(exc)) from None
    encoded, report = compress_full(_load_model(args), args.output, source=args.source, resolution=args.resolution,
                                    settings=settings, progress=not args.quiet, carry_cameras=not args.no_cameras,
                                    spz_version=args.spz_version, spz_reference=args.spz_reference, goal=goal,
                                    white=args.white, workers=args.workers, scheduler=args.scheduler)
    print(f"references: {report.references}; PSNR on {report.evaluation}; background "
          f"{report.settings['background_from']}")
    print(f"{'step':<42} {'time s':>8} {'splats':>10} {'file bytes':>12} {'saved':>11} {'PSNR':>8} {'dB lost':>8}")
    prev = None
    sized = None  # the last step whose bytes were measured
    for st in report.steps:
        saved = (f"{sized.bytes - st.bytes:11,d}" if sized is not None and st.bytes is not None
                 else f"{'':>11}")
        lost = f"{prev.psnr - st.psnr:8.3f}" if prev else f"{'':>8}"
        size = f"{st.bytes:12,d}" if st.bytes is not None else f"{'-':>12}"
        print(f"{st.name:<42} {st.seconds:8.1f} {st.splats:10,d} {size} {saved} {st.psnr:8.3f} {lost}")
        prev = st
        sized = st if st.bytes is not None else sized
    ply_bytes = report.settings["input_ply_bytes"]
    first, last = report.steps[0], report.steps[-1]
    print(f"wrote {args.output}: {len(encoded.data):,} bytes, {ply_bytes / len(encoded.data):.1f}x smaller than the "
          f"input ply ({ply_bytes:,} bytes), {first.splats:,} -> {last.splats:,} splats, PSNR {first.psnr:.3f} -> "
          f"{last.psnr:.3f} dB, {report.seconds:.0f} s")
    if report.rate_control:
        print(_rate_control_line(report))
    if args.report:
        _write_json(report.to_json(), args.report)
    return 0


def _rate_control_line(report) -> str:
    rc = report.rate_control
    probe = rc["probes"][rc["chosen"]]
    if rc["goal"] == "size":
        asked = f"at most {rc['target']:,.0f} bytes"
        reached = f"{probe['reached']:,.0f} bytes ({probe['reached'] / rc['target']:.1%} of it)"
    else:
        asked = f"a loss of at most {rc['target']:.3f} dB"
        reached = f"a loss of {probe['reached']:.3f} dB"
    tries = ", ".join(f"{p['splats']:,} splats -> {p['reached']:,.0f} B" if rc["goal"] == "size"
                      else f"{p['splats']:,} splats -> {p['reached']:.3f} dB" for p in rc["probes"])
    note = "" if rc["close"] else " (the closest that does not pass it)"
    stages = rc["stages"] if probe["after_compaction"] else 0
    depth = f", deepened in {stages} stage(s) to ΔMSE_MAX {rc['deepest_dmse_max']:g}" if stages else ""
    run = "after compaction" if probe["after_compaction"] else "before compaction"
    return (f"rate control: asked {asked}; cut the culling run {run}{depth} at {probe['splats']:,} splats, "
            f"reaching {reached}{note}; tried {tries}")


def cmd_decompress(args: argparse.Namespace) -> int:
    from splatpress.app.model_ops import decompress_model

    scene, ply = decompress_model(args.file, args.output)
    print(f"decompressed {scene.num_splats:,} splats to {ply}")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from splatpress.app import view

    if args.export:
        print(f"wrote the viewer and {args.file} to {view.export(args.file, args.export)}")
        return 0
    view.serve(args.file, args.port)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from splatpress.train import train

    result = train(args.source, args.model, resolution=args.resolution, iterations=args.iterations,
                   eval_split=args.eval, seed=args.seed, progress=not args.quiet, white_background=bool(args.white))
    test = (f", test PSNR {result.test_psnr:.2f} dB, SSIM {result.test_ssim:.4f}"
            if result.test_psnr is not None else "")
    print(f"trained {result.iterations:,} iterations in {result.train_seconds / 60:.1f} min: "
          f"{result.num_splats:,} splats{test}; model written to {result.model_dir}")
    return 0


def cmd_cull(args: argparse.Namespace) -> int:
    from splatpress.app.model_ops import cull_model

    result = cull_model(_load_model(args), args.output, source=args.source, resolution=args.resolution,
                        iterations=args.iterations, dmse_max=args.dmse_max, design=args.design,
                        exact=not args.thesis_formula, verify=not args.no_verify,
                        objective="pooled" if args.pooled else "views", compensate=not args.no_compensate,
                        progress=not args.quiet, white=args.white, workers=args.workers,
                        scheduler=args.scheduler, folds=args.view_folds)
    _say_background(result.background)
    report, fit, colour, kind = result.report, result.scale, result.colour, result.references
    print(f"{'iter':>4} {'splats':>10} {'removed':>9} {'est. dMSE':>11} {'real dMSE':>11} {'PSNR':>8}")
    for it in report.iterations:
        real = f"{it.real_dmse:11.3e}" if it.real_dmse is not None else f"{'':>11}"
        print(f"{it.iteration:4d} {it.splats_left:10,d} {it.removed:9,d} {it.estimated_dmse:11.3e} {real} "
              f"{it.psnr:8.3f}")
    kept = report.final_splats / max(report.initial_splats, 1)
    if fit is not None:
        print(f"scale compensation: log-scales {fit.offset:+.4f} (splats {100 * (math.exp(fit.offset) - 1):+.1f} %), "
              f"{fit.gain_db:+.3f} dB against {kind}")
    if colour is not None:
        state = f"mean change {colour.mean_change:.4f}" if colour.accepted else "not kept (no gain)"
        print(f"colour compensation: {colour.iterations} CG iterations, {state}, {colour.gain_db:+.3f} dB "
              f"against {kind}")
    print(f"culled {report.initial_splats:,} -> {report.final_splats:,} splats ({100 * (1 - kept):.1f} % removed), "
          f"PSNR against {kind}: {report.initial_psnr:.3f} -> {result.final_psnr:.3f} dB; wrote {result.ply}")
    if args.json:
        data = report.to_json()
        data["references"] = kind
        data["compensation"] = None if fit is None else asdict(fit) | {"gain_db": fit.gain_db}
        data["colour_compensation"] = None if colour is None else asdict(colour) | {"gain_db": colour.gain_db}
        _write_json(data, args.json)
    return 0


def _print_sh_report(report, ply) -> None:
    za, zb = report.zero_after, report.zero_before
    if report.cameras:
        print(f"weighted by {report.cameras} cameras ({report.references}): {report.seen_splats:,} of "
              f"{report.splats:,} splats seen; contribution pass {report.contribution_seconds:.1f} s, "
              f"solver {report.solver_seconds:.2f} s")
    if zb:
        print(f"AC coefficients quantizing to zero (PF {report.ac_pf:g}, YCoCg): {100 * zb['all']:.1f} % -> "
              f"{100 * za['all']:.1f} % (Y {100 * za['Y']:.1f} %, Co {100 * za['Co']:.1f} %, "
              f"Cg {100 * za['Cg']:.1f} %); mean AC L2 norm {report.ac_norm_before:.4f} -> {report.ac_norm_after:.4f}")
    print(f"SH degree {report.degree_before} -> {report.degree_after} ({report.operation}); wrote {ply}")


def cmd_compact(args: argparse.Namespace) -> int:
    from splatpress.app.sh_ops import compact_model

    report, ply = compact_model(_load_model(args), args.output, source=args.source, resolution=args.resolution,
                                lam=args.lam, alpha=args.alpha, progress=not args.quiet, white=args.white)
    _print_sh_report(report, ply)
    if args.json:
        _write_json(report.to_json(), args.json)
    return 0


def cmd_sh(args: argparse.Namespace) -> int:
    from splatpress.app.sh_ops import change_degree_model

    report, ply = change_degree_model(_load_model(args), args.output, args.degree, source=args.source,
                                      resolution=args.resolution, lam=args.lam, alpha=args.alpha,
                                      truncate=args.truncate, progress=not args.quiet, white=args.white)
    _print_sh_report(report, ply)
    if args.json:
        _write_json(report.to_json(), args.json)
    return 0


def cmd_example(args: argparse.Namespace) -> int:
    from splatpress.app.example import make_example

    out = make_example(args.output, show_progress=not args.quiet)
    print(f"example written: model {out / 'model'}, source {out / 'data'}")
    return 0
