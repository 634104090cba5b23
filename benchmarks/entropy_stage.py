"""The entropy stage measured: per attribute class, bits per splat of zstd, of the context coder and the order-0
entropy of the stored symbols, on the same quantized streams, side by side in one run.

For each trained fixture (``~/.cache/splatpress/fixtures/<name>/``) two files are made in this run:

- **defaults**: ``compress``'s defaults (culling, compensation, compaction, precision classes), the scene the web
  would get;
- **codec alone**: ``compress --no-cull --no-compact`` (no compensation either): the unculled scene, the codec's
  own factor.

Of each file's streams (the integers the decoder gets) this prints, per class (position = octree + splats per leaf,
scale, opacity, rotation, DC, AC, precision classes): the smallest zstd frame of the candidate layouts at level 22
(the encoder ranks them at level 9, so its own may be a little larger; the file row compares the real files, the
carried cameras included), the context code (:mod:`splatpress.codec.context_coding`), the order-0 entropy of
the symbols (each component's histogram, no model cost), and which the file holds. The stage is lossless: the
file decodes to the scene of its zstd-only twin (:func:`splatpress.codec.transcode.transcode`: the same streams
coded as ``--coder zstd`` codes them) bit for bit (checked here), so its PSNR is the zstd file's, and the factor
against the input ``.ply`` is the only change. Decode speed: both files decoded
side by side in this process, best of 5. Encode speed: the decoded scene encoded again (the fixture's training
cameras, its importance on them) with the streams on threads and in one thread, alternated, best of 3.

Run: ``python -m benchmarks.entropy_stage [--fixtures fox snowmiku_plush]``; writes
``benchmarks/results/entropy_stage.{json,md}``. ``--smoke``: the smoke fixture, results into the smoke folder.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.codec import decode_seconds
from benchmarks.make_fixtures import (
    FIXTURES,
    codec_alone,
    fixture_dir,
    fixture_ply_bytes,
    fixture_resolution,
    fixture_source,
    use_smoke_fixtures,
)
from benchmarks.precision import order0_bits
from benchmarks.results_io import write_results
from splatpress import codec
from splatpress.app.model_ops import compress_full
from splatpress.codec import context_coding, entropy, octree, octree_coding, streams
from splatpress.codec.scene_codec import encode_scene
from splatpress.codec.transcode import transcode
from splatpress.encoder import EncoderSettings
from splatpress.io.dataset import load_dataset
from splatpress.scene import GaussianScene
from splatpress.stages.observations import importance

SCENE_ATTRIBUTES = ("means", "log_scales", "quats", "opacity_logits", "sh")


def stream_sizes(data: bytes) -> list[dict]:
    """Per stream of a file: its class, zstd bytes (smallest candidate layout, level 22), context-coded bytes
    (None: no shorter than its raw bytes), order-0 bits and the coder the file holds."""
    h = codec.read_header(data)
    stored = codec.stream_values(data)  # the octree's bytes depth first, as the coders take them
    coders = h.stream_coders()
    out = []
    for i, (name, cls, signed) in enumerate(h.streams):
        values = stored[i]
        if name == "octree":
            occ = values.reshape(-1).astype(np.uint8)
            zstd = min(len(entropy.compress(occ.tobytes())),
                       len(entropy.compress(octree.to_level_order(occ).tobytes())))
            coded = octree_coding.encode_octree(occ)
            bits0 = order0_bits(occ.reshape(-1, 1))
        else:
            packed, width = streams.pack(values, 0, signed)
            zstd = min(len(entropy.compress(streams.pack(values, lay, signed)[0] if lay else packed))
                       for lay in streams.candidate_layouts(name, width)) if values.size else 0
            coded = context_coding.encode_values(values, width, signed)
            bits0 = order0_bits(values) if values.size else 0.0
        out.append({"stream": name, "class": cls, "zstd": zstd, "context": None if coded is None else len(coded),
                    "order0_bits": bits0, "held": coders[name],
                    "frame": h.frame_lengths[i]})
    return out


def class_table(rows: list[dict], n: int) -> dict[str, dict]:
    """Bits per splat per class: zstd, context coder, order 0, the file's, and which coder the file holds."""
    out: dict[str, dict] = {}
    for r in rows:
        c = out.setdefault(r["class"], {"zstd": 0.0, "context": 0.0, "order0": 0.0, "file": 0.0, "held": []})
        c["zstd"] += 8 * r["zstd"] / n
        c["context"] += 8 * (r["context"] if r["context"] is not None else r["zstd"]) / n
        c["order0"] += r["order0_bits"] / n
        c["file"] += 8 * r["frame"] / n
        c["held"].append(f"{r['stream']}: {r['held']}")
    return out


def measure(name: str, variant: str, settings: EncoderSettings, work: Path) -> dict:
    path = work / f"{name}_{variant}.splatpress"
    encoded, report = compress_full(fixture_dir(name), path, source=fixture_source(name),
                                    resolution=fixture_resolution(name), settings=settings, progress=False)
    data = path.read_bytes()
    h = codec.read_header(data)
    rows = stream_sizes(data)
    plain = transcode(data, "zstd")
    zstd_total = len(plain)
    got, want = codec.decode(data), codec.decode(plain)
    same = all(np.array_equal(getattr(got, a), getattr(want, a)) for a in SCENE_ATTRIBUTES)
    ply_bytes = fixture_ply_bytes(name)
    n = h.num_splats
    t_auto = decode_seconds(data, repeats=5)
    t_zstd = decode_seconds(plain, repeats=5)
    threads, serial = encode_seconds(got, name)
    return {"fixture": name, "variant": variant, "splats": n, "bytes": len(data), "zstd_bytes": zstd_total,
            "encode_seconds": threads, "serial_encode_seconds": serial,
            "ply_bytes": ply_bytes, "psnr": report.steps[-1].psnr, "input_psnr": report.steps[0].psnr,
            "streams": rows,
            "classes": class_table(rows, n), "lossless_check": same,
            "decode_splats_per_s": n / t_auto, "zstd_decode_splats_per_s": n / t_zstd,
            "version": h.version}


def encode_seconds(scene: GaussianScene, name: str, repeats: int = 3) -> tuple[float, float]:
    """The best of ``repeats`` encodes of ``scene`` (the fixture's training cameras for the positions, its
    importance on them for the classes) with the streams on threads (the default) and in one thread, alternated."""
    cameras = [v.camera for v in load_dataset(fixture_source(name), resolution=fixture_resolution(name),
                                              eval_split=True, load_images=False).train]
    weights = importance(scene, cameras, progress=False)
    best = {1: np.inf, None: np.inf}
    for _ in range(repeats):
        for threads in best:
            start = time.perf_counter()
            encode_scene(scene, cameras, importance=weights, threads=threads)
            best[threads] = min(best[threads], time.perf_counter() - start)
    return best[None], best[1]


def markdown(results: dict) -> str:
    parts = []
    for r in results["runs"]:
        n = r["splats"]
        lost = f" ({r['input_psnr'] - r['psnr']:.3f} dB below the input's)" if "input_psnr" in r else ""
        parts.append(f"### {r['fixture']}, {r['variant']}: {n:,} splats, test PSNR {r['psnr']:.3f} dB{lost}\n")
        parts.append("| class | zstd | context coder | order-0 entropy | in the file | coder in the file |")
        parts.append("|---|--:|--:|--:|--:|---|")
        for cls, c in r["classes"].items():
            parts.append(f"| {cls} | {c['zstd']:.2f} | {c['context']:.2f} | {c['order0']:.2f} | {c['file']:.2f} | "
                         f"{', '.join(c['held'])} |")
        z, f = 8 * r["zstd_bytes"] / n, 8 * r["bytes"] / n
        parts.append(f"| **file** | {z:.2f} | | | {f:.2f} | {100 * (1 - r['bytes'] / r['zstd_bytes']):.1f} % "
                     "smaller |")
        parts.append("")
        ratio = (f"{r['ply_bytes'] / r['zstd_bytes']:.1f}× → {r['ply_bytes'] / r['bytes']:.1f}×"
                 if r["ply_bytes"] else "-")
        same = "yes" if r["lossless_check"] else "NO"
        parts.append(f"Bits per splat. File {r['zstd_bytes']:,} B with zstd only → {r['bytes']:,} B (container "
                     f"v{r['version']}); against the input ply {ratio}. Decoded scene equal to the zstd-only "
                     f"file's: {same}. Decode {r['zstd_decode_splats_per_s'] / 1e6:.2f} → "
                     f"{r['decode_splats_per_s'] / 1e6:.2f} M splats/s (zstd only → this file)."
                     + (f" Encode of the decoded scene {r['encode_seconds']:.2f} s with the streams on threads, "
                        f"{r['serial_encode_seconds']:.2f} s in one thread." if "encode_seconds" in r else "")
                     + "\n")
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fixtures", nargs="+", default=[f.name for f in FIXTURES])
    parser.add_argument("--variants", nargs="+", default=["defaults", "codec alone"],
                        choices=["defaults", "codec alone"])
    parser.add_argument("--keep", metavar="DIR", help="also keep the files made, as DIR/<fixture>_<variant>.splatpress")
    parser.add_argument("--smoke", action="store_true", help="the smoke fixture (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        use_smoke_fixtures(["fox"])
        args.fixtures = ["fox"]
    settings = {"defaults": EncoderSettings(),
                "codec alone": codec_alone(EncoderSettings())}
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.fixtures:
            for variant in args.variants:
                r = measure(name, variant, settings[variant], Path(tmp))
                runs.append(r)
                if args.keep:
                    keep = Path(args.keep).expanduser()
                    keep.mkdir(parents=True, exist_ok=True)
                    made = Path(tmp) / f"{name}_{variant}.splatpress"
                    (keep / made.name.replace(" ", "_")).write_bytes(made.read_bytes())
                print(markdown({"runs": [r]}), flush=True)
    results = {"runs": runs}
    path = write_results("entropy_stage", results, markdown(results), smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
