"""Backgrounds: a generated object capture trained and compressed with and without its background handled.

Two generated object captures (:func:`splatpress.app.example.make_object_example`: a striped sphere and its ring,
no floor, posed COLMAP cameras at the photos' resolution):

- **masked**: photos of the object over clutter that changes from photo to photo (a turntable capture) with binary
  masks in ``masks/``. Trained with the background handled (masks applied, on white, ``train -w``) and without
  (the raw photos, black, the masks folder left out), each then compressed at ``compress``'s defaults against its
  own training photos. Test PSNR is given against the object (the masked test photos, every scene rendered on
  white: what the capture is of) and against each run's own test photos (the unhandled run's: raw, on black).
- **rgba**: the object's photos with alpha. A model of it (the object with parameter noise, ``cfg_args`` saying
  white) compressed at the defaults three ways: on white (from ``cfg_args``), its black twin (the same photos read
  on black, ``--black-background``), and mishandled: the photos flattened on white and scored against black
  renders. Test PSNR lost is on the test views of each run's own background (the mishandled run's on white).

Writes ``benchmarks/results/backgrounds.json`` and ``.md``. ``--smoke``: a tiny object, 60 training iterations,
2 culling iterations, into the smoke folder.
Run: ``python -m benchmarks.backgrounds [--smoke]``.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.results_io import write_results
from splatpress.app.example import flatten_photos, make_object_example
from splatpress.app.model_ops import compress_full
from splatpress.background import background_rgb
from splatpress.codec.files import load_compressed
from splatpress.encoder import EncoderSettings, evaluation_psnr
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model
from splatpress.train import Schedule, train

WHITE, BLACK = background_rgb(True), background_rgb(False)
FULL = {"num_splats": 6000, "num_views": 24, "width": 160, "height": 120, "train_iterations": 3000}
SMOKE = {"num_splats": 600, "num_views": 8, "width": 48, "height": 36, "train_iterations": 60}


def _test_views(source: Path, background: np.ndarray) -> list:
    return [(v.camera, v.image) for v in load_dataset(source, resolution=1, background=background).test]


def masked_rows(work: Path, size: dict, settings: EncoderSettings) -> list[dict]:
    """Train and compress the masked capture with and without the background handled."""
    capture = make_object_example(work / "masked", "masked", num_splats=size["num_splats"],
                                  num_views=size["num_views"], width=size["width"], height=size["height"],
                                  show_progress=False)
    data = capture / "data"
    raw = work / "raw"
    shutil.copytree(data, raw, ignore=shutil.ignore_patterns("masks"))
    objects = _test_views(data, WHITE)
    rows = []
    for name, source, white in (("masks + white background", data, True), ("ignored (raw photos, black)", raw,
                                                                            False)):
        t0 = time.perf_counter()
        trained = train(source, work / f"model_{white}", resolution=1, eval_split=True,
                        schedule=Schedule.scaled(size["train_iterations"]), white_background=white)
        train_s = time.perf_counter() - t0
        out = work / f"masked_{white}.splatpress"
        encoded, report = compress_full(work / f"model_{white}", out, source=source, resolution=1,
                                        settings=settings)
        decoded = load_compressed(out).scene
        rows.append({
            "case": name, "train_seconds": train_s, "splats": trained.num_splats,
            "trained_object_psnr": evaluation_psnr(trained.scene, objects, WHITE),
            "trained_own_psnr": trained.test_psnr,
            "compressed_object_psnr": evaluation_psnr(decoded, objects, WHITE),
            "compressed_own_psnr": report.steps[-1].psnr, "bytes": len(encoded.data),
            "compressed_splats": decoded.num_splats, "background": report.settings["background"],
        })
        print(rows[-1])
    return rows


def rgba_rows(work: Path, size: dict, settings: EncoderSettings) -> list[dict]:
    """The RGBA object compressed on its own background, as its black twin, and mishandled."""
    capture = make_object_example(work / "rgba", "rgba", num_splats=size["num_splats"], num_views=size["num_views"],
                                  width=size["width"], height=size["height"], show_progress=False)
    data, model = capture / "data", capture / "model"
    flat = flatten_photos(data, work / "flat", WHITE)
    ply = load_model(model).ply_path
    rows = []
    for name, m, source, white, judge in (("white (cfg_args)", model, data, None, WHITE),
                                          ("black twin (--black-background)", model, data, False, BLACK),
                                          ("mishandled: white photos, black renders", ply, flat, None, WHITE)):
        out = work / f"rgba_{len(rows)}.splatpress"
        t0 = time.perf_counter()
        encoded, report = compress_full(m, out, source=source, resolution=1, settings=settings, white=white)
        seconds = time.perf_counter() - t0
        views = _test_views(data, judge)
        before = evaluation_psnr(load_model(ply).scene, views, judge)
        after = evaluation_psnr(load_compressed(out).scene, views, judge)
        rows.append({"case": name, "background": report.settings["background"], "bytes": len(encoded.data),
                     "splats_in": report.steps[0].splats, "splats_out": report.steps[-1].splats,
                     "psnr_before": before, "psnr_after": after, "loss": before - after, "seconds": seconds})
        print(rows[-1])
    return rows


def markdown(results: dict) -> str:
    """One table for the docs: per capture and handling, the model's and the compressed file's test PSNR (dB)."""
    out = ["| capture | background | splats | model PSNR | compressed PSNR | change | file bytes | PSNR against |",
           "|---|---|---|---|---|---|---|---|"]
    for r in results["masked"]:
        against = [("the object on white", r["trained_object_psnr"], r["compressed_object_psnr"])]
        if r["background"] == "black":
            against.append(("its own raw test photos", r["trained_own_psnr"], r["compressed_own_psnr"]))
        for what, model, compressed in against:
            out.append(f"| masked photos | {r['case']} | {r['splats']:,} → {r['compressed_splats']:,} | {model:.2f} | "
                       f"{compressed:.2f} | {compressed - model:+.2f} | {r['bytes']:,} | {what} |")
    for r in results["rgba"]:
        out.append(f"| RGBA photos | {r['case']} | {r['splats_in']:,} → {r['splats_out']:,} | {r['psnr_before']:.2f} | "
                   f"{r['psnr_after']:.2f} | {-r['loss']:+.2f} | {r['bytes']:,} | its test views on "
                   f"{'black' if r['case'].startswith('black') else 'white'} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="a tiny object, a few iterations (CI)")
    args = parser.parse_args(argv)
    size = SMOKE if args.smoke else FULL
    settings = EncoderSettings(iterations=2, final_iterations=1) if args.smoke else EncoderSettings()
    with tempfile.TemporaryDirectory() as tmp:
        results = {"size": size, "settings": {"iterations": settings.iterations},
                   "rgba": rgba_rows(Path(tmp), size, settings), "masked": masked_rows(Path(tmp), size, settings)}
    text = markdown(results)
    print(text)
    path = write_results("backgrounds", results, text, smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
