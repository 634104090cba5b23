"""Importance-aware precision measured: bits per splat per attribute class and test dB, one precision class
against several, on the defaults' culled scenes.

Per fixture, the input is ``compress``'s output at the defaults with one precision class (every splat at Eq. 8.2's
step: the codec before precision classes), decoded: the culled, compensated and compacted scene. Each splat's
importance is its contribution Σ T·α over the training cameras at the fixture's resolution (thesis Eq. 5.2), the
measure the encoder uses (:mod:`splatpress.codec.precision`). The scene is then encoded:

1. with one class (the input's own codec, re-encoded: the reference row);
2. with K = 3 classes and a sweep of the full-precision fraction f (class 0 from f times the mean importance) on
   scale, rotation, DC and AC; at the default fraction also with opacity, with positions (γ_j doubled per class),
   with both (every attribute), and with K = 3 and 4 classes.

Each row gives, per attribute class, the bits per splat of the class's zstd frames in the file and the order-0
entropy of its stored symbols (per component; a class-by-class stream's given each symbol's class, the class
stream's own entropy counted under ``precision``), the file's bits per splat, and test PSNR on the held-out photos
with its change against the reference. No colour refit runs after the change (the encoder's final fit does): this
measures the quantizer alone. Writes ``benchmarks/results/precision.{json,md}``.

With ``--encode``, each fixture is also compressed at the defaults (precision classes, so the final colour fit
sees them): the whole encoder's file against the one-class file, bytes, bits per splat, the factor against the
input ``.ply`` and test PSNR, and the time of the encode.

Run: ``python -m benchmarks.precision [--encode] [--files fox=FILE snowmiku_plush=FILE]`` (files written with one
precision class; a fixture without one is compressed first, minutes); ``--smoke``: the smoke fixture, 2 culling
iterations.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.make_fixtures import (
    FIXTURES,
    fixture_dir,
    fixture_ply_bytes,
    fixture_resolution,
    fixture_source,
    use_smoke_fixtures,
)
from benchmarks.results_io import relative, write_results
from benchmarks.spz_precision import CACHE, add_fixture_file_arguments
from splatpress import codec
from splatpress.app.model_ops import compress_full
from splatpress.codec import container
from splatpress.codec.files import class_sizes
from splatpress.codec.params import CodecParams
from splatpress.encoder import EncoderSettings
from splatpress.evaluate.views import evaluate_scene
from splatpress.io.dataset import load_dataset
from splatpress.stages.observations import importance

FRACTIONS = (0.2, 0.4, 0.7, 1.0)
DEFAULT = CodecParams()
#: The attributes of the fraction sweep; opacity and positions are added one at a time, then together.
BASE = ("scale", "rotation", "dc", "ac")
BASE_LABEL = "scale, rotation, DC, AC"
CLASSES = (*container.CLASSES, "precision")


def one_class_file(name: str, given: Path | None, smoke: bool) -> Path:
    """``given`` (which must hold one precision class), else the fixture compressed at the defaults with one class
    (cached beside the other studies' files)."""
    if given is not None:
        if codec.read_header(given.read_bytes(), str(given)).precision_classes != 1:
            raise SystemExit(f"{given}: written with precision classes; give a file with one class")
        return given
    path = CACHE / ("smoke" if smoke else "") / f"{name}_one_class.splatpress"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        settings = EncoderSettings(iterations=2, final_iterations=1) if smoke else EncoderSettings()
        settings = replace(settings, codec=CodecParams(precision_classes=1))
        print(f"{name}: compress at the defaults with one precision class into {relative(path)} (minutes)",
              flush=True)
        compress_full(fixture_dir(name), path, source=fixture_source(name), resolution=fixture_resolution(name),
                      settings=settings, progress=not smoke)
    return path


def order0_bits(values: np.ndarray, condition: np.ndarray | None = None) -> float:
    """Σ over components of the empirical order-0 entropy of the column's symbols, in bits (given ``condition``,
    one class per row, the sum over its values of each part's entropy)."""
    total = 0.0
    parts = [np.arange(values.shape[0])] if condition is None else [np.flatnonzero(condition == c)
                                                                     for c in np.unique(condition)]
    for rows in parts:
        for col in values[rows].T:
            _, counts = np.unique(col, return_counts=True)
            p = counts / counts.sum()
            total += float(-(counts * np.log2(p)).sum())
    return total


def class_entropy(data: bytes) -> dict[str, float]:
    """Order-0 bits of the stored symbols per attribute class of a file (module docstring)."""
    h = codec.read_header(data)
    stored = codec.stream_values(data)
    classes = codec.decode_classes(data)
    by_class = np.sort(classes)  # row r of a class-by-class stream belongs to a splat of this class
    out = {c: 0.0 for c in CLASSES}
    for (stream, cls, _), values in zip(h.streams, stored, strict=True):
        coarse = h.precision_classes > 1 and stream in h.precision_attributes
        out[cls] += order0_bits(values, by_class if coarse else None)
    return out


def run_fixture(name: str, file: Path) -> dict:
    data = file.read_bytes()
    scene = codec.decode(data)
    n = scene.num_splats
    ds = load_dataset(fixture_source(name), resolution=fixture_resolution(name), eval_split=True, load_images=True)
    cameras = [v.camera for v in ds.train]
    weights = importance(scene, cameras, desc=f"{name}: importance")
    variants = [("one class (reference)", CodecParams(precision_classes=1))]
    variants += [(f"3 classes, fraction {f:g}, {BASE_LABEL}", replace(DEFAULT, precision_classes=3,
                                                                    full_precision_fraction=f,
                                                                    precision_attributes=BASE))
                 for f in FRACTIONS]
    at = DEFAULT.full_precision_fraction
    variants += [
        (f"3 classes, fraction {at:g}, {BASE_LABEL} + opacity", replace(DEFAULT, precision_classes=3,
                                                                       precision_attributes=(*BASE, "opacity"))),
        (f"3 classes, fraction {at:g}, {BASE_LABEL} + position", replace(DEFAULT, precision_classes=3,
                                                                        precision_attributes=("position", *BASE))),
        (f"3 classes, fraction {at:g}, every attribute", replace(DEFAULT, precision_classes=3)),
        (f"4 classes, fraction {at:g}, every attribute", replace(DEFAULT, precision_classes=4)),
    ]
    variants = [(label + (" (the default)" if params == DEFAULT else ""), params) for label, params in variants]
    rows = []
    for label, params in variants:
        enc = codec.encode_scene(scene, cameras, params, importance=weights)
        psnr = evaluate_scene(enc.decoded, ds.test, use_lpips=False, progress=False).mean("psnr")
        sizes = class_sizes(enc.header)
        entropy = class_entropy(enc.data)
        classes = codec.decode_classes(enc.data)
        row = {"variant": label, "params": {k: getattr(params, k) for k in (
                   "precision_classes", "full_precision_fraction", "precision_attributes")},
               "bytes": len(enc.data), "bits_per_splat": 8 * len(enc.data) / n, "psnr": psnr,
               "class_shares": (np.bincount(classes, minlength=params.precision_classes) / max(n, 1)).tolist(),
               "zstd_bits": {c: 8 * (sizes[c][1] or 0) / n for c in CLASSES if c in sizes},
               "order0_bits": {c: v / n for c, v in entropy.items()}}
        rows.append(row)
        print(f"{name}: {label}: {row['bits_per_splat']:.2f} bits/splat, {psnr:.3f} dB", flush=True)
    for r in rows:
        r["db_change"] = r["psnr"] - rows[0]["psnr"]
        r["bits_change"] = r["bits_per_splat"] - rows[0]["bits_per_splat"]
    return {"fixture": name, "file": relative(file), "splats": n, "test_views": len(ds.test),
            "training_views": len(cameras), "rows": rows}


def encode_fixture(name: str, one_class: Path, smoke: bool) -> dict:
    """The fixture compressed at the defaults (with precision classes) against its one-class file."""

    views = load_dataset(fixture_source(name), resolution=fixture_resolution(name), eval_split=True,
                         load_images=True).test
    ply_bytes = fixture_ply_bytes(name)
    out = one_class.with_name(f"{name}_classes.splatpress")
    settings = EncoderSettings(iterations=2, final_iterations=1) if smoke else EncoderSettings()
    start = time.perf_counter()
    compress_full(fixture_dir(name), out, source=fixture_source(name), resolution=fixture_resolution(name),
                  settings=settings, progress=not smoke)
    seconds = time.perf_counter() - start
    rows = []
    for label, path in (("one class", one_class), ("precision classes (the defaults)", out)):
        data = path.read_bytes()
        scene = codec.decode(data)
        rows.append({"file": label, "path": relative(path), "bytes": len(data), "splats": scene.num_splats,
                     "bits_per_splat": 8 * len(data) / scene.num_splats, "factor": ply_bytes / len(data),
                     "psnr": evaluate_scene(scene, views, use_lpips=False, progress=False).mean("psnr"),
                     "version": codec.read_header(data).version})
    rows[1]["encode_seconds"] = seconds
    print(f"{name}: compress at the defaults: {rows[1]['bytes']:,} B ({rows[1]['factor']:.1f}x, "
          f"{rows[1]['psnr']:.3f} dB) against one class {rows[0]['bytes']:,} B ({rows[0]['factor']:.1f}x, "
          f"{rows[0]['psnr']:.3f} dB)", flush=True)
    return {"fixture": name, "input_ply_bytes": ply_bytes, "rows": rows}


def markdown(results: dict) -> str:
    out = []
    for fx in results["fixtures"]:
        out += [f"## {fx['fixture']}", "",
                f"{fx['splats']:,} splats, importance over {fx['training_views']} training views, PSNR on "
                f"{fx['test_views']} test views. Bits per splat per attribute class: zstd in the file / order-0 "
                "entropy of the stored symbols.", "",
                "| variant | " + " | ".join(CLASSES) + " | file bits/splat | change | test PSNR (dB) | dB change |",
                "|---|" + "--:|" * (len(CLASSES) + 4)]
        for r in fx["rows"]:
            cells = [f"{r['zstd_bits'].get(c, 0.0):.2f} / {r['order0_bits'].get(c, 0.0):.2f}" for c in CLASSES]
            out.append(f"| {r['variant']} | " + " | ".join(cells) + f" | {r['bits_per_splat']:.2f} | "
                       f"{r['bits_change']:+.2f} | {r['psnr']:.3f} | {r['db_change']:+.3f} |")
        out.append("")
    if results.get("encodes"):
        out += ["## The whole encoder at the defaults", "",
                "| fixture | file | bytes | splats | bits/splat | factor vs input .ply | test PSNR (dB) |",
                "|---|---|--:|--:|--:|--:|--:|"]
        for fx in results["encodes"]:
            out += [f"| {fx['fixture']} | {r['file']} | {r['bytes']:,} | {r['splats']:,} | "
                    f"{r['bits_per_splat']:.2f} | {r['factor']:.1f}x | {r['psnr']:.3f} |" for r in fx["rows"]]
        out.append("")
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_fixture_file_arguments(parser, "the smoke fixture, 2 culling iterations (seconds)")
    parser.add_argument("--encode", action="store_true",
                        help="also compress each fixture at the defaults, against its one-class file (minutes)")
    args = parser.parse_args()
    names = args.only or [fx.name for fx in FIXTURES]
    if args.smoke:
        names = names[:1]
        use_smoke_fixtures(names)
    given = {k: Path(v).expanduser() for k, v in (item.split("=", 1) for item in args.files)}
    files = {name: one_class_file(name, given.get(name), args.smoke) for name in names}
    fixtures = [run_fixture(name, files[name]) for name in names]
    results = {"fixtures": fixtures}
    if args.encode or args.smoke:  # the smoke run checks this part too, on the smoke fixture
        results["encodes"] = [encode_fixture(name, files[name], args.smoke) for name in names]
    path = write_results("precision", results, markdown(results), smoke=args.smoke)
    print(f"results: {relative(path)}")
    return 0 if all(math.isfinite(r["psnr"]) for fx in fixtures for r in fx["rows"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
