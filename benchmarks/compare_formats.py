"""splatpress against the 3DGS formats in use, on every trained fixture: size, compression factor, test quality,
encode and decode time, as a Markdown table, a JSON file and a rate–distortion plot per fixture.

Rows per fixture (``benchmarks/make_fixtures.py``; the input is its ``point_cloud.ply``):

- the input ``.ply`` (factor 1);
- Niantic SPZ, PlayCanvas SOG and PlayCanvas ``.compressed.ply``, written and read back by PlayCanvas
  ``splat-transform`` (pinned, installed locally; see ``benchmarks/peers.py``, which also finds SOG a WebGPU
  adapter or falls back to the CPU with fewer k-means iterations); each row names the settings it ran with;
- splatpress: :func:`splatpress_variants`, the codec alone and the full ``compress`` (against the training photos
  at the fixture's resolution) at its defaults and two other settings, :data:`PIPELINE_SETTINGS`;
- splatpress's culled-and-compacted scene written through SPZ and SOG (and through splatpress's codec alone):
  :func:`preprocessed_ply`, the decoded default output unless ``--preprocessed NAME=PLY`` names one.
- ``compress -o FILE.spz`` at its defaults: the same encoder quantizing as SPZ does, written by our own SPZ
  writer (:mod:`splatpress.codec.spz`), beside splat-transform's SPZ of the same preprocessed scene;
- rate-controlled points (:func:`rate_points`, unless ``--no-rate-points``): ``compress -o FILE.spz
  --target-size`` at the bytes of SPZ of the original, and ``compress --target-size`` at SOG's bytes when SOG ran
  (of the original, else of the preprocessed scene).

Size is the bytes of the compressed file (SOG: the ``.sog`` bundle), the factor is input ``.ply`` bytes / size,
bits per splat are over the input's splat count (so culling shows as fewer bits). Quality: PSNR and SSIM on the
held-out test views (every 8th image, ``resolution=2``) of the decoded scene, rendered by splatpress. Encode and
decode times are wall seconds of the whole command (process start and file I/O included), on a shared machine.

Writes ``benchmarks/results/compare_formats/results.json`` and ``results.md`` (through ``results_io``: command, commit
and date inside) and ``rd_<fixture>.png`` (x: file size, log scale; y: test PSNR; splatpress's curve is the best
PSNR of its points at each size or less) beside them or in ``--out``.
Run: ``python -m benchmarks.compare_formats [--only fox] [--out DIR] [--preprocessed fox=/path/culled.ply]``.

SOG's SH k-means (a 64K palette for these 110K–143K splat scenes) on Mesa's lavapipe took 15–18 min per iteration
on a shared 2-core machine, hence ``--sog-cpu-iterations 1`` there by default (splat-transform's default is 10; the
count is in the table). Its cost is the splats times the palette, which splat-transform sizes by the splat count
(16K–32K for the preprocessed scenes), so ``--sog-on preprocessed --sog-cpu-iterations 10`` runs the default
iterations on the preprocessed scenes only, in a fraction of the time. ``--reuse`` takes the peers' files and
times from an earlier run with the same input and settings.

``--smoke`` (CI): the fox smoke fixture (``make_fixtures.py --smoke``), SPZ and compressed.ply through the pinned
splat-transform (``npm ci`` in ``benchmarks/node``), the codec alone and ``compress`` at its defaults with 2 culling
iterations, the preprocessed scene through SPZ and the codec, and the rate-controlled point at SPZ's size; SOG is
left out (it needs a WebGPU adapter, a Mesa lavapipe fetched into ``~/.cache``, and minutes per k-means iteration)
and the output says so. Results go to the smoke folder.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

from benchmarks import peers
from benchmarks.make_fixtures import (
    DATA,
    FIXTURES,
    cache_root,
    data_relative,
    fixture_dir,
    fixture_resolution,
    use_smoke_fixtures,
)
from benchmarks.results_io import results_dir, write_results

ROOT = Path(__file__).resolve().parents[1]
SPLATPRESS = Path(sys.executable).with_name("splatpress")
if not SPLATPRESS.exists():
    SPLATPRESS = Path(shutil.which("splatpress") or SPLATPRESS)
ITERATION = "iteration_4000"

#: The full ``splatpress compress`` (cull → compensation → compaction → codec) at its default and two other
#: settings, one at each end of the rate–distortion curve: (label, extra ``compress`` arguments).
PIPELINE_SETTINGS: list[tuple[str, list[str]]] = [
    ("splatpress (defaults)", []),
    ("splatpress no culling (compaction + codec)", ["--no-cull"]),
    ("splatpress ΔMSE_MAX 4e-9", ["--dmse-max", "4e-9"]),
]
#: The codec alone, on the scene as trained.
CODEC_ONLY = ("splatpress codec only", ["--no-cull", "--no-compact"])


class Variant(NamedTuple):
    """One splatpress row: the compressed file, its decoded ``.ply`` and the wall seconds of both commands."""

    label: str
    file: Path
    decoded_ply: Path
    encode_s: float
    decode_s: float
    settings: dict = {}


@dataclass
class Row:
    fixture: str
    family: str  # ply | spz | sog | compressed.ply | splatpress; the plot groups by it
    label: str
    settings: dict
    preprocessed: bool = False
    file: str | None = None
    bytes: int | None = None
    factor: float | None = None
    bits_per_splat: float | None = None
    splats: int | None = None
    sh_degree: int | None = None
    psnr: float | None = None
    ssim: float | None = None
    dpsnr: float | None = None
    encode_s: float | None = None
    decode_s: float | None = None
    eval_s: float | None = None
    notes: list[str] = field(default_factory=list)
    error: str | None = None


# ---------------------------------------------------------------------------------------------- splatpress


def _splatpress(args: list[str], timeout: float | None = None) -> float:
    cmd = [str(SPLATPRESS), *args]
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"exit {proc.returncode}: {' '.join(cmd)}: {(proc.stderr or proc.stdout).strip()[-500:]}")
    return seconds


def _source_tree() -> str:
    """The git tree of ``src/`` (with "+dirty" when it has uncommitted changes): what a reused run must match."""
    try:
        tree = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD:src"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "HEAD", "--", "src"]).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return tree + ("+dirty" if dirty else "")


def run_key(model: Path, extra: list[str]) -> dict:
    """What identifies a splatpress run: its arguments, the input file and the ``src/`` tree."""
    ply = next((model / "point_cloud").rglob("point_cloud.ply"), None) if model.is_dir() else model
    key = {"args": extra, "model": str(model.resolve()), "source_tree": _source_tree()}
    return key | (peers._input_key(ply) if ply is not None else {})


def _compress_decompress(model: Path, work: Path, stem: str, extra: list[str],
                         reuse: bool = False, suffix: str = ".splatpress") -> tuple[Path, Path, float, float]:
    """Compress (to the format ``suffix`` names) and decompress with the CLI, timing both; ``stem.run.json``
    records the run. With ``reuse`` a recorded run of the same arguments, input and ``src/`` tree is taken as is,
    timings included."""
    file = work / f"{stem}{suffix}"
    decoded = work / f"{stem}.decoded.ply"
    side = work / f"{stem}.run.json"
    key = run_key(model, extra)
    if reuse and side.is_file() and file.is_file() and decoded.is_file() and "unknown" not in key["source_tree"] \
            and "dirty" not in key["source_tree"]:
        rec = json.loads(side.read_text())
        if rec.get("key") == key:
            return file, decoded, rec["encode_s"], rec["decode_s"]
    # --no-cameras: the peers' files carry no cameras either (the fixtures' cameras.json add 11 kB and 7 kB)
    encode_s = _splatpress(["compress", "-q", "-m", str(model), "-o", str(file), "--no-cameras", *extra])
    decode_s = _splatpress(["decompress", "-q", str(file), "-o", str(decoded)])
    side.write_text(json.dumps({"key": key, "encode_s": encode_s, "decode_s": decode_s}, indent=1) + "\n")
    return file, decoded, encode_s, decode_s


def splatpress_variants(model_dir: Path, source: Path, work: Path | None = None, reuse: bool = False,
                        pipelines: list[int] | None = None, pipeline_extra: list[str] | None = None) -> list[Variant]:
    """Every splatpress setting compared, each as a :class:`Variant`; ``source`` (the photos) is for settings whose
    culling renders the training views. The codec alone always; the full pipeline for each :data:`PIPELINE_SETTINGS`
    (or those of the indices ``pipelines``), with ``pipeline_extra`` added to their arguments.
    """
    work = work or cache_root().parent / "compare_formats" / model_dir.name
    work.mkdir(parents=True, exist_ok=True)
    out = []
    for i, (label, extra) in enumerate([CODEC_ONLY, *PIPELINE_SETTINGS]):
        if i > 0 and pipelines is not None and i - 1 not in pipelines:
            continue
        if i > 0:  # the full encoder culls against the training photos at the fixture's resolution
            extra = [*extra, *(pipeline_extra or []), "-s", str(source), "-r", str(fixture_resolution(model_dir.name))]
        file, decoded, enc, dec = _compress_decompress(model_dir, work, f"splatpress_{i}", extra, reuse)
        out.append(Variant(label, file, decoded, enc, dec, {"compress": " ".join(extra) or "(defaults)",
                                                            "source": str(source)}))
    return out


def preprocessed_ply(model_dir: Path, source: Path, given: Path | None, variants: list[Variant]) -> Path | None:
    """The culled-and-compacted scene to write through the peers: the one given on the command line, else the
    decoded output of splatpress at its defaults (culled, compacted and quantized)."""
    if given is not None:
        return given
    default = next((v for v in variants if v.label == PIPELINE_SETTINGS[0][0]), None) if PIPELINE_SETTINGS else None
    return default.decoded_ply if default is not None else None


def _model_folder(ply: Path, like: Path, work: Path) -> Path:
    """An INRIA model folder holding ``ply`` with the cameras of model ``like`` (the codec reads cameras.json)."""
    model = work / "preprocessed_model"
    target = model / "point_cloud" / ITERATION / "point_cloud.ply"
    target.parent.mkdir(parents=True, exist_ok=True)
    for name in ("cameras.json", "cfg_args"):
        link = model / name
        if (like / name).is_file() and not link.exists():
            link.symlink_to((like / name).resolve())
    if target.is_symlink() or target.exists():
        target.unlink()
    target.symlink_to(ply.resolve())
    return model


# ---------------------------------------------------------------------------------------------- measuring


def _score(row: Row, decoded: Path, views, input_bytes: int, input_splats: int, base_psnr: float | None) -> None:
    from splatpress.evaluate.views import evaluate_scene
    from splatpress.io.ply import read_ply

    scene = read_ply(decoded)
    row.splats, row.sh_degree = scene.num_splats, scene.sh_degree
    if row.bytes:
        row.factor = input_bytes / row.bytes
        row.bits_per_splat = 8 * row.bytes / input_splats
    start = time.perf_counter()
    report = evaluate_scene(scene, views, use_lpips=False, progress=False)
    row.eval_s = time.perf_counter() - start
    row.psnr, row.ssim = report.mean("psnr"), report.mean("ssim")
    if base_psnr is not None and row.psnr is not None:
        row.dpsnr = row.psnr - base_psnr


def _fmt_settings(settings: dict) -> str:
    skip = {"tool", "source", "driver", "layout"}
    parts = [f"{k}={v.split(' (')[0] if k == 'adapter' else v}" for k, v in settings.items()
             if k not in skip and v is not None]
    return ", ".join(parts)


def latest_ply(model: Path) -> Path:
    """The model folder's ``point_cloud/iteration_N/point_cloud.ply`` of the largest N."""
    plys = sorted(model.glob("point_cloud/iteration_*/point_cloud.ply"), key=lambda p: int(p.parent.name[10:]))
    if not plys:
        raise FileNotFoundError(f"{model}: no point_cloud/iteration_*/point_cloud.ply")
    return plys[-1]


_ABSOLUTE = re.compile(r"(?<![\w.~])/[^\s|,;:)'\"]+")


def _relative_paths(obj):
    """``obj`` with every absolute path in its strings written as ``../shared/data/...``, ``~/...`` or relative to
    the repository (never this machine's absolute paths), also inside command lines and settings."""
    if isinstance(obj, dict):
        return {k: _relative_paths(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_relative_paths(v) for v in obj]
    if isinstance(obj, str):
        return _ABSOLUTE.sub(lambda m: data_relative(m.group(0)), obj)
    return obj


def run_fixture(name: str, args: argparse.Namespace, exe: Path, gpu: peers.GpuSetup) -> list[Row]:
    from splatpress.io.dataset import load_dataset

    fx = next(f for f in FIXTURES if f.name == name)
    model = fixture_dir(name)
    meta = json.loads((model / "fixture.json").read_text())
    source = Path(meta["settings"]["source"]) if Path(meta["settings"]["source"]).is_dir() else args.data / fx.source
    ply = latest_ply(model)
    work = args.work / name
    work.mkdir(parents=True, exist_ok=True)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, flush=True))
    resolution = fixture_resolution(name)
    say(f"== {name}: {ply} ({ply.stat().st_size:,} bytes), test views of {source} at -r {resolution}")
    views = load_dataset(source, resolution=resolution, eval_split=True, load_images=True).test
    input_bytes = ply.stat().st_size
    rows: list[Row] = []

    base = Row(name, "ply", "input .ply (float32, INRIA)", {"file": str(ply)}, file=str(ply), bytes=input_bytes)
    _score(base, ply, views, input_bytes, 1, None)
    base.dpsnr, base.factor = 0.0, 1.0
    input_splats = base.splats or 1
    base.bits_per_splat = 8 * input_bytes / input_splats
    rows.append(base)
    say(f"   input: {input_splats:,} splats, test PSNR {base.psnr:.3f} dB, SSIM {base.ssim:.4f} "
        f"({len(views)} views, {base.eval_s:.0f} s)")

    def score(row: Row, decoded: Path) -> None:
        try:
            _score(row, decoded, views, input_bytes, input_splats, base.psnr)
        except Exception as exc:  # a decode splatpress cannot read: report it in the row
            row.error = f"{type(exc).__name__}: {exc}"
        rows.append(row)
        if row.error:
            say(f"   {row.label}: FAILED: {row.error}")
        else:
            say(f"   {row.label}: {row.bytes:,} bytes ({row.factor:.1f}x), {row.splats:,} splats, "
                f"PSNR {row.psnr:.3f} ({row.dpsnr:+.3f}) dB, SSIM {row.ssim:.4f}, encode {row.encode_s:.1f} s, "
                f"decode {row.decode_s:.1f} s")

    sog = peers.sog_settings(gpu, args.sog_iterations, args.sog_cpu_iterations)

    def peer(fmt: str, src: Path, pre: bool) -> None:
        settings = peers.format_settings(fmt, sog if fmt == "sog" else None)
        label = {"spz": "SPZ", "sog": "SOG", "compressed.ply": "compressed.ply"}[fmt]
        label = f"splatpress preprocessing → {label}" if pre else label
        row = Row(name, fmt, label, settings, preprocessed=pre)
        timeout = args.sog_timeout if fmt == "sog" else args.timeout
        say(f"   {label}: encoding ({_fmt_settings(settings)})")
        try:
            run = peers.run_peer(exe, fmt, src, work, settings, gpu.env, timeout=timeout, reuse=args.reuse,
                                 stem=f"{'pre_' if pre else ''}{fmt.replace('.', '_')}")
        except peers.PeerError as exc:
            row.error = str(exc)
            rows.append(row)
            say(f"   {label}: FAILED: {row.error}")
            return
        row.file, row.bytes, row.encode_s, row.decode_s = run.file, run.bytes, run.encode_s, run.decode_s
        row.notes += run.notes + (["encode/decode times from an earlier run (--reuse)"] if run.reused else [])
        score(row, Path(run.decoded_ply))

    for fmt in ("spz", "sog", "compressed.ply"):
        if fmt not in args.skip and not (fmt == "sog" and args.sog_on == "preprocessed"):
            peer(fmt, ply, False)

    if "splatpress" not in args.skip:
        try:
            variants = splatpress_variants(model, source, work, args.reuse, args.pipeline, args.pipeline_extra)
        except Exception as exc:
            rows.append(Row(name, "splatpress", "splatpress", {}, error=f"{type(exc).__name__}: {exc}"))
            say(f"   splatpress: FAILED: {exc}")
            variants = []
        for v in variants:
            row = Row(name, "splatpress", v.label, dict(v.settings), file=str(v.file), bytes=v.file.stat().st_size,
                      encode_s=v.encode_s, decode_s=v.decode_s)
            score(row, v.decoded_ply)
        extra = [*(args.pipeline_extra or []), "-s", str(source), "-r", str(fixture_resolution(name))]
        if "spz" not in args.skip:  # our encoder written as SPZ by our own writer, at compress's defaults
            row = Row(name, "spz", "splatpress compress → SPZ v3 (our writer)", {"compress": " ".join(extra)},
                      preprocessed=True)
            splatpress_row(row, rows, model, work, "splatpress_spz", extra, args.reuse, ".spz", score,
                           lambda exc: say(f"   splatpress → SPZ: FAILED: {exc}"))
    else:
        variants = []
    pre = preprocessed_ply(model, source, args.preprocessed.get(name), variants)
    if pre is not None:
        for fmt in ("spz", "sog"):
            if fmt not in args.skip and not (fmt == "sog" and args.sog_on == "original"):
                peer(fmt, pre, True)
        if "splatpress" not in args.skip:
            extra = CODEC_ONLY[1]
            row = Row(name, "splatpress", "splatpress preprocessing → splatpress codec",
                      {"compress": " ".join(extra), "input": str(pre)}, preprocessed=True)
            splatpress_row(row, rows, _model_folder(pre, model, work), work, "pre_splatpress", extra, False,
                           ".splatpress", score)
    if "splatpress" not in args.skip and not args.no_rate_points:
        extra = [*(args.pipeline_extra or []), "-s", str(source), "-r", str(fixture_resolution(name))]
        rate_points(rows, model, work, extra, args.reuse, score, say)
    return rows


def splatpress_row(row: Row, rows: list[Row], model: Path, work: Path, stem: str, extra: list[str], reuse: bool,
                   suffix: str, score, failed=None) -> None:
    """Fill ``row`` from ``compress`` and ``decompress`` of ``model`` (:func:`_compress_decompress`) and score it
    (``score`` adds it to ``rows``); on a failure the row keeps the error, is added, and ``failed(exc)`` is told."""
    try:
        file, decoded, enc, dec = _compress_decompress(model, work, stem, extra, reuse, suffix=suffix)
        row.file, row.bytes, row.encode_s, row.decode_s = str(file), file.stat().st_size, enc, dec
        score(row, decoded)
    except Exception as exc:
        row.error = f"{type(exc).__name__}: {exc}"
        rows.append(row)
        if failed is not None:
            failed(exc)


#: Rate-controlled points: our ``.spz`` at the size of the peer's SPZ of the original, our ``.splatpress`` at SOG's
#: (peer family, our suffix, label).
RATE_POINTS = (("spz", ".spz", "splatpress compress → SPZ v3 at SPZ's size (--target-size)"),
               ("sog", ".splatpress", "splatpress at SOG's size (--target-size)"))


def rate_points(rows: list[Row], model: Path, work: Path, extra: list[str], reuse: bool, score, say) -> None:
    """For each peer of :data:`RATE_POINTS` with a file on the original scene, ``compress --target-size`` of its
    bytes: the quality at equal size in the same format (SPZ) or against the smallest peer (SOG). Where SOG ran on
    the preprocessed scene only (``--sog-on preprocessed``), its point is at that file's bytes, and says so."""
    for family, suffix, label in RATE_POINTS:
        done = [r for r in rows if r.family == family and r.bytes and not r.error]
        peer = next((r for r in done if not r.preprocessed), None)
        if peer is None and family == "sog":
            peer = next((r for r in done if r.preprocessed), None)
            label = label.replace("SOG's size", "the size of SOG of the preprocessed scene")
        if peer is None:
            continue
        args = [*extra, "--target-size", str(peer.bytes)]
        row = Row(rows[0].fixture, "spz" if suffix == ".spz" else "splatpress", label,
                  {"compress": " ".join(args)}, preprocessed=suffix == ".spz")
        splatpress_row(row, rows, model, work, f"rate_{family}", args, reuse, suffix, score,
                       lambda exc, label=label: say(f"   {label}: FAILED: {exc}"))


# ---------------------------------------------------------------------------------------------- output


def _size(n: int | None) -> str:
    if n is None:
        return "–"
    return f"{n / 1e6:.2f} MB" if n >= 1e6 else f"{n / 1e3:.0f} kB"


def _num(x: float | None, fmt: str) -> str:
    return "–" if x is None else format(x, fmt)


def markdown(results: dict) -> str:
    """The page the docs quote, from a results file's ``results``: a table per fixture, in the order run."""
    gpu = results["sog_device"]
    device = peers.GpuSetup(env={}, adapter=gpu["adapter"], driver=gpu["driver"]).describe()
    md = [f"# splatpress against SPZ, SOG and compressed.ply\n\nsplat-transform {results['splat_transform']}; "
          f"SOG on {device}.\n"]
    for name, rows in results["fixtures"].items():
        md.append(f"## {name}\n\n{markdown_table([Row(**r) for r in rows])}")
    return "\n".join(md)


def markdown_table(rows: list[Row]) -> str:
    head = ("| format | settings | splats | size | × vs .ply | bits/splat | test PSNR (dB) | ΔPSNR | SSIM "
            "| encode (s) | decode (s) |")
    lines = [head, "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for r in rows:
        if r.error:
            lines.append(f"| {r.label} | {_fmt_settings(r.settings)} | failed: {r.error.splitlines()[0][:160]} "
                         "| | | | | | | | |")
            continue
        enc = "–" if r.family == "ply" else _num(r.encode_s, ".1f")
        dec = "–" if r.family == "ply" else _num(r.decode_s, ".1f")
        lines.append(f"| {r.label} | {_fmt_settings(r.settings) if r.family != 'ply' else ''} "
                     f"| {_num(r.splats, ',')} | {_size(r.bytes)} | {_num(r.factor, '.1f')} "
                     f"| {_num(r.bits_per_splat, '.1f')} | {_num(r.psnr, '.2f')} | {_num(r.dpsnr, '+.2f')} "
                     f"| {_num(r.ssim, '.4f')} | {enc} | {dec} |")
    notes = [f"- {r.label}: {n}" for r in rows for n in r.notes]
    return "\n".join(lines) + ("\n\n" + "\n".join(notes) if notes else "") + "\n"


COLOURS = {"ply": (90, 90, 90), "spz": (31, 119, 180), "sog": (255, 127, 14), "compressed.ply": (44, 160, 44),
           "splatpress": (214, 39, 40)}
FAMILY_NAMES = {"ply": "input .ply", "spz": "SPZ", "sog": "SOG", "compressed.ply": "compressed.ply",
                "splatpress": "splatpress"}


def _font(size: int):
    from PIL import ImageFont

    for path in ("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "DejaVuSans.ttf"):
        try:
            return ImageFont.truetype(path, size)
        except OSError:
            continue
    return ImageFont.load_default(size)


def _nice_step(span: float, target: int = 6) -> float:
    raw = span / target
    mag = 10 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)


def _overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _point_label(r: Row) -> str:
    name = FAMILY_NAMES["ply"] if r.family == "ply" else r.label.removeprefix("splatpress preprocessing → ")
    if r.family == "sog":
        name += f" (-g {r.settings.get('gpu')}, {r.settings.get('sh_iterations')} it.)"
    return f"cull+compact → {name}" if r.preprocessed else name


def rd_plot(rows: list[Row], path: Path, title: str) -> None:
    """Test PSNR against file size (log scale), drawn with Pillow: one colour per format family; a format's
    preprocessed point is hollow and joined to the plain one by a dashed line; splatpress's points by a line."""
    from PIL import Image, ImageDraw

    pts = [r for r in rows if not r.error and r.bytes and r.psnr is not None]
    if not pts:
        return
    w, h = 1000, 640
    left, right, top, bottom = 90, 230, 50, 70
    img = Image.new("RGB", (w, h), "white")
    d = ImageDraw.Draw(img)
    f_small, f_label, f_title = _font(13), _font(15), _font(17)
    xs = [math.log10(r.bytes) for r in pts]
    ys = [r.psnr for r in pts]
    x0, x1 = math.floor(min(xs) * 5) / 5 - 0.1, math.ceil(max(xs) * 5) / 5 + 0.1
    ystep = _nice_step(max(ys) - min(ys) + 0.5)
    y0, y1 = math.floor((min(ys) - 0.2) / ystep) * ystep, math.ceil((max(ys) + 0.2) / ystep) * ystep

    def px(x: float, y: float) -> tuple[float, float]:
        return (left + (x - x0) / (x1 - x0) * (w - left - right), top + (y1 - y) / (y1 - y0) * (h - top - bottom))

    d.rectangle([left, top, w - right, h - bottom], outline=(0, 0, 0))
    for e in range(math.floor(x0), math.ceil(x1) + 1):  # decades with 2 and 5 between
        for m in (1, 2, 5):
            v = e + math.log10(m)
            if x0 <= v <= x1:
                gx, _ = px(v, y0)
                d.line([gx, top, gx, h - bottom], fill=(225, 225, 225) if m > 1 else (190, 190, 190))
                n = 10 ** v
                text = f"{n / 1e6:g} MB" if n >= 1e6 else f"{n / 1e3:g} kB"
                d.text((gx, h - bottom + 6), text, fill=(0, 0, 0), font=f_small, anchor="ma")
    y = y0
    while y <= y1 + 1e-9:
        _, gy = px(x0, y)
        d.line([left, gy, w - right, gy], fill=(225, 225, 225))
        d.text((left - 8, gy), f"{y:g}", fill=(0, 0, 0), font=f_small, anchor="rm")
        y += ystep
    d.rectangle([left, top, w - right, h - bottom], outline=(0, 0, 0))
    d.text(((left + w - right) / 2, h - 22), "file size (log scale)", fill=(0, 0, 0), font=f_label, anchor="mm")
    ylabel = Image.new("RGB", (260, 24), "white")
    ImageDraw.Draw(ylabel).text((130, 12), "test PSNR (dB)", fill=(0, 0, 0), font=f_label, anchor="mm")
    img.paste(ylabel.rotate(90, expand=True), (8, int((top + h - bottom) / 2 - 130)))
    d.text(((left + w - right) / 2, 24), title, fill=(0, 0, 0), font=f_title, anchor="mm")

    def dashed(a: tuple[float, float], b: tuple[float, float], colour) -> None:
        length = math.dist(a, b)
        n = max(1, int(length / 8))
        for i in range(0, n, 2):
            t0, t1 = i / n, min(1.0, (i + 1) / n)
            d.line([a[0] + (b[0] - a[0]) * t0, a[1] + (b[1] - a[1]) * t0,
                    a[0] + (b[0] - a[0]) * t1, a[1] + (b[1] - a[1]) * t1], fill=colour, width=2)

    def marker(p: tuple[float, float], family: str, hollow: bool) -> None:
        c, r = COLOURS[family], 6
        box = [p[0] - r, p[1] - r, p[0] + r, p[1] + r]
        shape = {"ply": "square", "spz": "diamond", "sog": "triangle", "compressed.ply": "square"}.get(family, "circle")
        fill = None if hollow else c
        if shape == "circle":
            d.ellipse(box, fill=fill if fill else "white", outline=c, width=2)
        elif shape == "square":
            d.rectangle(box, fill=fill if fill else "white", outline=c, width=2)
        else:
            q = r + 1
            poly = ([(p[0], p[1] - q), (p[0] + q, p[1]), (p[0], p[1] + q), (p[0] - q, p[1])] if shape == "diamond"
                    else [(p[0], p[1] - q), (p[0] + q, p[1] + r), (p[0] - q, p[1] + r)])
            d.polygon(poly, fill=fill if fill else "white", outline=c, width=2)

    # splatpress's rate-distortion curve: the best PSNR of its points at each file size or less (a staircase
    # through the points no other splatpress point beats in both size and PSNR), drawn to the plot's right edge
    frontier: list[Row] = []
    for r in sorted((r for r in pts if r.family == "splatpress"), key=lambda r: (r.bytes, -r.psnr)):
        if not frontier or r.psnr > frontier[-1].psnr:
            frontier.append(r)
    for i, a in enumerate(frontier):
        xa, ya = px(math.log10(a.bytes), a.psnr)
        xb = px(math.log10(frontier[i + 1].bytes), a.psnr)[0] if i + 1 < len(frontier) else w - right
        d.line([xa, ya, xb, ya], fill=COLOURS["splatpress"], width=3)
        if i + 1 < len(frontier):
            d.line([xb, ya, *px(math.log10(frontier[i + 1].bytes), frontier[i + 1].psnr)],
                   fill=COLOURS["splatpress"], width=3)
    for r in pts:
        if r.preprocessed:
            plain = next((q for q in pts if q.family == r.family and not q.preprocessed), None)
            if plain is not None:
                dashed(px(math.log10(plain.bytes), plain.psnr), px(math.log10(r.bytes), r.psnr), COLOURS[r.family])
    placed: list[tuple[float, float, float, float]] = []
    labelled: list[tuple[Row, tuple[float, float], list[str]]] = []
    for r in pts:  # points of one family that land on the same spot share one label
        p = px(math.log10(r.bytes), r.psnr)
        marker(p, r.family, r.preprocessed)
        same = next((g for g in labelled if g[0].family == r.family and math.dist(g[1], p) < 4), None)
        if same is not None:
            same[2].append(_point_label(r))
        else:
            labelled.append((r, p, [_point_label(r)]))
    for r, p, names in labelled:
        text = " = ".join(names)
        spots = [((p[0] + 10, p[1] - 9), "ls"), ((p[0] + 10, p[1] + 20), "ls"), ((p[0] - 10, p[1] - 9), "rs"),
                 ((p[0] - 10, p[1] + 20), "rs")]
        fits = [(xy, a) for xy, a in spots if left + 2 < d.textbbox(xy, text, font=f_small, anchor=a)[0]
                and d.textbbox(xy, text, font=f_small, anchor=a)[2] < w - right - 2]
        xy, anchor = next(((xy, a) for xy, a in fits if not any(_overlap(d.textbbox(xy, text, font=f_small,
                                                                                     anchor=a), b) for b in placed)),
                          (fits or spots)[0])
        placed.append(d.textbbox(xy, text, font=f_small, anchor=anchor))
        d.text(xy, text, fill=COLOURS[r.family], font=f_small, anchor=anchor)

    ly = top + 6
    for fam in COLOURS:
        if any(r.family == fam for r in pts):
            marker((w - right + 24, ly + 8), fam, False)
            d.text((w - right + 38, ly + 8), FAMILY_NAMES[fam], fill=(0, 0, 0), font=f_small, anchor="lm")
            ly += 24
    if any(r.preprocessed for r in pts):
        marker((w - right + 24, ly + 8), "splatpress", True)
        d.text((w - right + 38, ly + 8), "hollow: after splatpress", fill=(0, 0, 0), font=f_small, anchor="lm")
        d.text((w - right + 38, ly + 24), "cull + compaction", fill=(0, 0, 0), font=f_small, anchor="lm")
        ly += 48
    if frontier:
        d.line([w - right + 14, ly + 8, w - right + 34, ly + 8], fill=COLOURS["splatpress"], width=3)
        d.text((w - right + 38, ly + 8), "splatpress: best PSNR", fill=(0, 0, 0), font=f_small, anchor="lm")
        d.text((w - right + 38, ly + 24), "at this size or less", fill=(0, 0, 0), font=f_small, anchor="lm")
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)


def _parse_preprocessed(items: list[str]) -> dict[str, Path]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in {f.name for f in FIXTURES}:
            raise SystemExit(f"--preprocessed {item!r}: expected NAME=PLY with NAME one of "
                             f"{', '.join(f.name for f in FIXTURES)}")
        p = Path(value).expanduser()
        if not p.is_file():
            raise SystemExit(f"--preprocessed {item!r}: {p} is not a file")
        out[name] = p
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=[f.name for f in FIXTURES], action="append", help="only these fixtures")
    parser.add_argument("--out", type=Path,
                        help="where rd_<fixture>.png go (default: beside results.json, benchmarks/results/"
                             "compare_formats, or the smoke folder)")
    parser.add_argument("--work", type=Path, default=cache_root().parent / "compare_formats",
                        help="encoded and decoded files (default ~/.cache/splatpress/compare_formats)")
    parser.add_argument("--data", type=Path, default=DATA, help=f"data root (default {DATA})")
    parser.add_argument("--preprocessed", action="append", default=[], metavar="NAME=PLY",
                        help="a fixture's culled-and-compacted scene, written through SPZ, SOG and the codec")
    parser.add_argument("--sog-iterations", type=int, default=10,
                        help="SOG SH k-means iterations on a WebGPU adapter (default 10, splat-transform's own)")
    parser.add_argument("--sog-cpu-iterations", type=int, default=1,
                        help="SOG SH k-means iterations on a CPU adapter (lavapipe) or with -g cpu (default 1)")
    parser.add_argument("--sog-on", choices=["both", "original", "preprocessed"], default="both",
                        help="the scenes SOG encodes: the input, splatpress's preprocessed scene, or both (default; "
                             "SOG's k-means costs the splats times its palette, which grows with them, so the "
                             "preprocessed scene takes a fraction of the input's time)")
    parser.add_argument("--sog-timeout", type=float, default=4 * 3600, help="seconds per SOG command")
    parser.add_argument("--timeout", type=float, default=1800, help="seconds per other peer command")
    parser.add_argument("--no-fetch-mesa", action="store_true",
                        help=f"do not fetch Mesa's lavapipe from {peers.MESA_SUITE} when no WebGPU adapter exists")
    parser.add_argument("--skip", action="append", default=[], choices=["spz", "sog", "compressed.ply", "splatpress"])
    parser.add_argument("--reuse", action="store_true",
                        help="reuse encodes (and their recorded times) from an earlier run with the same input and "
                             "settings (splatpress: and the same committed src/)")
    parser.add_argument("--pipeline", type=int, nargs="+", choices=range(len(PIPELINE_SETTINGS)),
                        help="run only these of the full-pipeline settings (indices into PIPELINE_SETTINGS)")
    parser.add_argument("--no-rate-points", action="store_true",
                        help="leave out the rate-controlled points at the peers' sizes (--target-size)")
    parser.add_argument("-q", "--quiet", action="store_true")
    parser.add_argument("--smoke", action="store_true",
                        help="the fox smoke fixture, no SOG, compress with 2 culling iterations (CI)")
    args = parser.parse_args(argv)
    args.preprocessed = _parse_preprocessed(args.preprocessed)
    args.pipeline_extra = []
    if args.smoke:
        args.only = args.only or ["fox"]
        use_smoke_fixtures(args.only)
        args.skip = sorted(set(args.skip) | {"sog"})
        args.pipeline, args.pipeline_extra = [0], ["--iterations", "2", "--final-iterations", "1"]
        args.work = results_dir(True) / "compare_formats_work"
        print("--smoke: SOG left out (it needs a WebGPU adapter, fetched as Mesa's lavapipe into ~/.cache, and "
              "minutes per k-means iteration); compress runs at its defaults with --iterations 2 "
              "--final-iterations 1 only", flush=True)
    args.out = args.out or results_dir(args.smoke) / "compare_formats"
    names = [f.name for f in FIXTURES if not args.only or f.name in args.only]

    exe = peers.ensure_splat_transform(quiet=args.quiet)
    gpu = peers.webgpu_setup(exe, fetch=not args.no_fetch_mesa) if "sog" not in args.skip else \
        peers.GpuSetup(dict(os.environ), None, "SOG skipped")
    if not args.quiet:
        print(f"splat-transform {peers.installed_version()} at {exe}; SOG: {gpu.describe()}", flush=True)
        for line in gpu.log:
            print(f"   {line}", flush=True)

    all_rows: dict[str, list[Row]] = {}
    for name in names:
        all_rows[name] = run_fixture(name, args, exe, gpu)

    args.out.mkdir(parents=True, exist_ok=True)
    for name, rows in all_rows.items():
        rd_plot(rows, args.out / f"rd_{name}.png", f"{name}: test PSNR against file size")
    results = {"splat_transform": peers.SPLAT_TRANSFORM_VERSION, "sog_device": asdict(gpu) | {"env": None},
               "skipped": sorted(args.skip), "smoke": args.smoke,
               "fixtures": {n: [asdict(r) for r in rows] for n, rows in all_rows.items()}}
    results = _relative_paths(results)
    text = markdown(results)
    path = write_results("compare_formats/results", results, text, smoke=args.smoke)
    table = path.with_suffix(".md")
    print()
    print(text)
    print(f"wrote {path}, {table} and {args.out}/rd_<fixture>.png")
    failed = [f"{r.fixture}: {r.label}" for rows in all_rows.values() for r in rows if r.error]
    if failed:
        print("failed rows: " + "; ".join(failed), file=sys.stderr)
    return 1 if failed and args.smoke else 0


if __name__ == "__main__":
    sys.exit(main())
