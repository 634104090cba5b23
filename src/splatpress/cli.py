"""The ``splatpress`` command line: argparse only, one line per command; the bodies are :mod:`splatpress.app.commands`.

The arguments several commands share (``-m``, ``-s``, ``-o``, ``-r`` and the threads / quiet pair) are declared once
below, and every default is imported from the module that defines it, so the help cannot drift from the library.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from splatpress import __version__
from splatpress.app import commands
from splatpress.app.sh_ops import DEGREE_ALPHA
from splatpress.codec.params import CodecParams
from splatpress.codec.precision import MAX_CLASSES
from splatpress.codec.spz import DEFAULT_VERSION as SPZ_DEFAULT_VERSION
from splatpress.codec.spz import VERSIONS as SPZ_VERSIONS
from splatpress.defaults import COMPRESS_DMSE_MAX, DMSE_MAX, VIEW_FOLDS
from splatpress.encoder import COLOUR_ITERATIONS, DEFAULT_FINAL_ITERATIONS
from splatpress.errors import SplatpressError
from splatpress.io.dataset import AUTO_RESOLUTION, MAX_AUTO_SIDE
from splatpress.rate_control import LOSS_TOLERANCE, SIZE_TOLERANCE, parse_size
from splatpress.stages.cull import DEFAULT_DESIGN, DEFAULT_ITERATIONS
from splatpress.stages.sh_fit import DEFAULT_ALPHA, DEFAULT_LAMBDA, DEGREE_LAMBDA
from splatpress.train.trainer import DEFAULT_ITERATIONS as DEFAULT_TRAIN_ITERATIONS
from splatpress.train.trainer import DEFAULT_SEED

MODEL_IN = "INRIA model folder or a .ply"
OUTPUT_MODEL = "OUT.ply, or a folder for an INRIA model layout"
SOURCE_DATA = "training data: COLMAP folder or transforms.json folder"
SOURCE_REFERENCE = "training data; without it the model's own renders are the reference"


def _set_threads(threads: int | None) -> None:
    if threads:
        import numba

        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


def _size(text: str) -> int:
    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_model(p: argparse.ArgumentParser, help: str = MODEL_IN) -> None:
    p.add_argument("-m", "--model", required=True, help=help)


def add_source(p: argparse.ArgumentParser, help: str = SOURCE_REFERENCE, required: bool = False) -> None:
    p.add_argument("-s", "--source", required=required, help=help)


def add_output(p: argparse.ArgumentParser, help: str = OUTPUT_MODEL) -> None:
    p.add_argument("-o", "--output", required=True, help=help)


def add_resolution(p: argparse.ArgumentParser, what: str = "") -> None:
    p.add_argument("-r", "--resolution", type=int, default=AUTO_RESOLUTION,
                   help=f"3DGS resolution rule{what}: 1, 2, 4, 8, or {AUTO_RESOLUTION} (longest side at most "
                        f"{MAX_AUTO_SIDE})")


def add_view_folds(p: argparse.ArgumentParser) -> None:
    p.add_argument("--view-folds", type=int, default=VIEW_FOLDS, metavar="K",
                   help="culling scores every reference view at a run's first pass, then one of K folds of them "
                        f"per pass in turn: passes about K times cheaper (default {VIEW_FOLDS}; 1 scores every view "
                        "at every pass, as the thesis does)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="splatpress", description=__doc__)
    parser.add_argument("--version", action="version", version=f"splatpress {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    common.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    sub = parser.add_subparsers(dest="command", required=True)
    background = argparse.ArgumentParser(add_help=False)
    colour = background.add_mutually_exclusive_group()
    colour.add_argument("-w", "--white-background", dest="white", action="store_const", const=True, default=None,
                        help="the scene is on a white background (3DGS's -w): photos' alpha and masks composite "
                             "on white, and every render does (default: what the model's cfg_args says, else "
                             "black)")
    colour.add_argument("--black-background", dest="white", action="store_const", const=False,
                        help="a black background even where the model's cfg_args says white")
    cluster = argparse.ArgumentParser(add_help=False)
    where = cluster.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="culling's score passes on a local Dask cluster of N worker processes sharing the "
                            "cores (the same file as without; needs splatpress[dask])")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="culling's score passes on the Dask cluster at ADDRESS (tcp://HOST:8786, started by "
                            "dask-scheduler and dask-worker with this splatpress installed; the same file as "
                            "without)")
    scene_input = argparse.ArgumentParser(add_help=False)
    scene_input.add_argument("--drop-invalid", action="store_true",
                             help="leave out splats with NaN or Inf values or a zero-length rotation (and say how "
                                  "many) instead of refusing the ply")

    p = sub.add_parser("info", parents=[common], help="describe a scene")
    p.add_argument("file", help="a point_cloud.ply, an INRIA model folder or a .splatpress file")
    p.set_defaults(func=commands.cmd_info)

    def views_args(p: argparse.ArgumentParser, default_split: str) -> None:
        add_model(p)
        add_source(p, SOURCE_DATA)
        add_resolution(p)
        p.add_argument("--split", choices=["train", "test", "all"], default=default_split,
                       help="which views of the source (every 8th image is a test view)")

    p = sub.add_parser("render", parents=[common, scene_input, background], help="render a model's views to PNG")
    views_args(p, "all")
    add_output(p, "output folder")
    p.set_defaults(func=commands.cmd_render)

    p = sub.add_parser("evaluate", parents=[common, scene_input, background],
                       help="PSNR / SSIM / LPIPS against the source images")
    views_args(p, "test")
    p.add_argument("--json", help="write the report as JSON")
    p.add_argument("--no-lpips", action="store_true", help="skip LPIPS")
    p.add_argument("--lpips-backbone", help="path of torchvision's vgg16 weights (vgg16-397923af.pth)")
    p.add_argument("--lpips-linear", help="path of the LPIPS v0.1 VGG linear-layer weights (vgg.pth)")
    p.add_argument("--compressed", help="a .splatpress or .spz file of the model: both side by side, with the "
                                        "deltas")
    p.add_argument("--compress-report", help="the compress --report JSON, for the runtime column")
    p.set_defaults(func=commands.cmd_evaluate)

    p = sub.add_parser("compress", parents=[common, scene_input, background, cluster],
                       help="compress a model to a .splatpress, .spz or (culled) .ply file")
    add_model(p)
    add_output(p, "output file: .splatpress (our codec), .spz (Niantic SPZ) or .ply (INRIA); the suffix picks "
                  "the format and the encoder quantizes as that format does")
    add_source(p)
    add_resolution(p, " for the reference views")
    p.add_argument("--no-cull", action="store_true", help="skip splat culling")
    p.add_argument("--no-compact", action="store_true", help="skip SH energy compaction")
    p.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS,
                   help=f"culling iterations in all (default {DEFAULT_ITERATIONS})")
    p.add_argument("--final-iterations", type=int, default=DEFAULT_FINAL_ITERATIONS,
                   help=f"of those, how many run after quantization and compaction (default "
                        f"{DEFAULT_FINAL_ITERATIONS})")
    p.add_argument("--dmse-max", type=float, default=COMPRESS_DMSE_MAX,
                   help=f"largest ΔMSE a removal may cost (default {COMPRESS_DMSE_MAX:g})")
    add_view_folds(p)
    p.add_argument("--lambda", dest="lam", type=float, default=DEFAULT_LAMBDA,
                   help=f"compaction's ridge λ (default {DEFAULT_LAMBDA})")
    p.add_argument("--alpha", type=float, default=DEFAULT_ALPHA,
                   help=f"compaction's column-rule α (default {DEFAULT_ALPHA})")
    p.add_argument("--no-compensate", action="store_true",
                   help="leave the splats' sizes and colours as they are after culling (no scale or colour "
                        "compensation)")
    p.add_argument("--step-sizes", action="store_true",
                   help="measure every step's file size for the report, each an encode of its own (with precision "
                        "classes, after a pass over the references for each new set of splats); by default only "
                        "the file's")
    p.add_argument("--colour-iterations", type=int, default=COLOUR_ITERATIONS, metavar="N",
                   help="conjugate-gradient iterations of each colour compensation at most: each costs a render "
                        f"and a backward of every reference (default {COLOUR_ITERATIONS})")
    p.add_argument("--precision-classes", type=int, choices=range(1, MAX_CLASSES + 1),
                   default=CodecParams().precision_classes, metavar="K",
                   help="precision classes of a .splatpress output: the splats that contribute least to the "
                        "reference views store scale, rotation and lighting at up to K - 1 doublings of the step "
                        f"(default {CodecParams().precision_classes}; 1: every splat at full precision)")
    p.add_argument("--coder", choices=["auto", "zstd"], default=CodecParams().coder,
                   help="entropy coding of a .splatpress output: per stream the smaller of zstd and the context "
                        "coder (auto, the default; container version 3), or zstd only, which decoders before "
                        "version 3 read (the same scene, a larger file)")
    p.add_argument("--no-cameras", action="store_true",
                   help="do not store the cameras (the model's cameras.json, else the source's) in the file")
    p.add_argument("--spz-version", type=int, choices=SPZ_VERSIONS, default=SPZ_DEFAULT_VERSION,
                   help=f"SPZ version for a .spz output (default {SPZ_DEFAULT_VERSION}, which every current viewer "
                        "reads; 4 is zstd, read by splat-transform and the reference library)")
    p.add_argument("--spz-reference", action="store_true",
                   help="for a .spz output, quantize as the reference library writes (12 fractional bits, SH at "
                        "5, 4, 4 bits per degree) instead of the encoder's choice (positions to half a pixel "
                        "for the median splat at the cameras' focal length, SH at 5 bits)")
    goal = p.add_mutually_exclusive_group()
    goal.add_argument("--target-size", type=_size, metavar="SIZE",
                      help="the largest file to write, in bytes or as 2MB, 800kB, 1.5MiB: culling goes as deep as "
                           f"it must, landing within {SIZE_TOLERANCE * 100:g} %% below; a target that cannot be met is "
                           "an error and writes nothing")
    goal.add_argument("--target-loss", type=float, metavar="DB",
                      help="the most PSNR the file may lose against the model, in dB, on the report's evaluation views "
                           f"(held-out test views, else the references), landing within {LOSS_TOLERANCE:g} dB below")
    p.add_argument("--band", type=float, metavar="B",
                   help="with a target, how far below it the file may land: a fraction of --target-size (default "
                        f"{SIZE_TOLERANCE:g}) or dB of --target-loss (default {LOSS_TOLERANCE:g}); narrower costs "
                        "more tries")
    p.add_argument("--report", help="write the step report as JSON")
    p.set_defaults(func=commands.cmd_compress)

    p = sub.add_parser("decompress", parents=[common],
                       help="decode a .splatpress or .spz file to an INRIA ply or model folder")
    p.add_argument("file", help="a .splatpress or .spz file")
    add_output(p)
    p.set_defaults(func=commands.cmd_decompress)

    p = sub.add_parser("view", parents=[common], help="show a .splatpress file in the browser (Spark viewer page)")
    p.add_argument("file", help="a .splatpress file")
    p.add_argument("--port", type=int, default=8000, help="port on localhost (default 8000; 0: any free port)")
    p.add_argument("--export", metavar="DIR", help="write a self-contained folder for a static host instead")
    p.set_defaults(func=commands.cmd_view)

    p = sub.add_parser("train", parents=[common, background], help="train a 3DGS scene from posed photos (CPU)")
    add_source(p, SOURCE_DATA, required=True)
    add_model(p, "output model folder (INRIA layout)")
    add_resolution(p)
    p.add_argument("--iterations", type=int, default=DEFAULT_TRAIN_ITERATIONS,
                   help="iteration budget; the reference schedule is scaled to it "
                        f"(default {DEFAULT_TRAIN_ITERATIONS})")
    p.add_argument("--eval", action="store_true", help="hold out every 8th image as a test view")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help="random seed (initialisation, view order, splits)")
    p.set_defaults(func=commands.cmd_train)

    p = sub.add_parser("cull", parents=[common, scene_input, background, cluster],
                       help="remove the splats that matter least (thesis chapter 6)")
    add_model(p)
    add_source(p)
    add_output(p)
    add_resolution(p, " for the reference views")
    p.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS,
                   help=f"culling iterations (default {DEFAULT_ITERATIONS})")
    p.add_argument("--dmse-max", type=float, default=DMSE_MAX,
                   help=f"largest ΔMSE a removal may cost (default {DMSE_MAX:g})")
    p.add_argument("--design", type=int, choices=[1, 2], default=DEFAULT_DESIGN,
                   help="1: contribution budget; 2: spatially dispersed k-d tree selection "
                        f"(default {DEFAULT_DESIGN})")
    p.add_argument("--thesis-formula", action="store_true",
                   help="score removals with the thesis's fixed-stop formula instead of the exact one")
    p.add_argument("--pooled", action="store_true",
                   help="cost a removal by the pooled ΔMSE of all pixels (the thesis) instead of its effect on the "
                        "mean per-view PSNR")
    add_view_folds(p)
    p.add_argument("--no-verify", action="store_true",
                   help="keep every batch, even one that cost more than |S|·ΔMSE_MAX (the thesis's controller)")
    p.add_argument("--no-compensate", action="store_true",
                   help="leave the splats' sizes and colours as they are (no scale or colour compensation after "
                        "culling)")
    p.add_argument("--json", help="write the per-iteration report as JSON")
    p.set_defaults(func=commands.cmd_cull)

    def sh_source_args(p: argparse.ArgumentParser) -> None:
        add_model(p)
        add_source(p, "training data, for its cameras (no images are read); without it the model's cameras.json, "
                   "else cameras around the scene")
        add_output(p)
        add_resolution(p, " for the cameras")
        p.add_argument("--json", help="write the report as JSON")

    p = sub.add_parser("compact", parents=[common, scene_input, background],
                       help="SH energy compaction (thesis chapter 7)")
    sh_source_args(p)
    p.add_argument("--lambda", dest="lam", type=float, default=DEFAULT_LAMBDA,
                   help=f"regularisation strength λ of the AC coefficients (default {DEFAULT_LAMBDA})")
    p.add_argument("--alpha", type=float, default=DEFAULT_ALPHA,
                   help=f"column rule: zero an AC basis more parallel than this to an earlier one (default "
                        f"{DEFAULT_ALPHA}; 1 turns it off)")
    p.set_defaults(func=commands.cmd_compact)

    p = sub.add_parser("sh", parents=[common, scene_input, background],
                       help="change the SH degree (lower: fitted to the original colours)")
    sh_source_args(p)
    p.add_argument("--degree", type=int, required=True, choices=[0, 1, 2, 3], help="the new SH degree")
    p.add_argument("--truncate", action="store_true", help="lower the degree by dropping coefficients, no fit")
    p.add_argument("--lambda", dest="lam", type=float, default=DEGREE_LAMBDA,
                   help=f"regularisation λ of the fitted AC coefficients, in the units of compact's (default "
                        f"{DEGREE_LAMBDA})")
    p.add_argument("--alpha", type=float, default=DEGREE_ALPHA,
                   help=f"column rule of the fit (default {DEGREE_ALPHA:g}: off)")
    p.set_defaults(func=commands.cmd_sh)

    p = sub.add_parser("example", parents=[common], help="write a small generated example dataset and model")
    p.add_argument("output", help="output folder")
    p.set_defaults(func=commands.cmd_example)
    return parser


# The outputs of each command, checked before any work: "file", "folder", or "model" (a .ply or a model folder).
_OUTPUTS = {
    "render": {"output": "folder"}, "evaluate": {"json": "file"}, "compress": {"output": "file", "report": "file"},
    "decompress": {"output": "model"}, "train": {"model": "folder"}, "cull": {"output": "model", "json": "file"},
    "compact": {"output": "model", "json": "file"}, "sh": {"output": "model", "json": "file"},
    "example": {"output": "folder"},
}


def _check_outputs(args: argparse.Namespace) -> None:
    from splatpress.io.atomic import check_output

    for name, kind in _OUTPUTS.get(args.command, {}).items():
        if getattr(args, name, None):
            check_output(getattr(args, name), kind)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _set_threads(args.threads)
        _check_outputs(args)
        return int(args.func(args) or 0)
    except SplatpressError as exc:
        print(f"splatpress: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("splatpress: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        name = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"splatpress: error: {name}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
