"""The codec measured (thesis chapter 8): bytes per splat per attribute, the dB each attribute's quantization costs,
the whole codec's cost and compression factor, and the entropy-coding choice.

Scenes, whichever exist:

- the trained fixtures, ``~/.cache/splatpress/fixtures/<name>/`` (INRIA model folders with ``cameras.json``,
  trained from ``../shared/data/<name>``): quality on the test views (every 8th image, ``resolution=2``) against
  the photos; the cost of a step is PSNR(original) − PSNR(decoded);
- the real trained scene ``../shared/data/trained_ply_unpaired/point_cloud.ply`` (no cameras, no photos):
  self-referenced, the original's renders from cameras around and inside the scene are the reference. Its PSNR is
  finite only for the decoded scene; the cost is quoted as the loss it would be on a scene whose test views
  score ``--baseline`` dB (30): 10·log10(1 + 10^((baseline − PSNR_self)/10)), i.e. independent errors adding;
- the generated example (``splatpress.app.example``): a noisy copy of a procedural scene, scored on its photos.

Entropy coding compared on the same quantized streams: one zstd-22 frame against one frame per attribute, each with
splat-major or component-major values, little-endian or byte-plane bytes, dense or sparse (non-zero mask, then the
non-zero values), the default's choice of the smallest layout per stream, and an ANS coder (``constriction``):
static per-stream histograms (table cost included) and a block-adaptive model (counts of the previous blocks, no
table). Decode speeds are measured side by side in this process and are noisy on a shared machine: read the ratios.

``--stage`` runs only the entropy stage's table per attribute class (zstd, the context coder, order-0 entropy;
``benchmarks/entropy_stage.py``, whose options follow). Also measured: the alternatives to the default choices
(opacity boost, DC differences, YCoCg). Run:
``python -m benchmarks.codec [--calibrate] [--speed-splats 200000] [--json out.json]``. Writes
``benchmarks/results/codec.json``. ``--smoke`` (CI): the fox smoke fixture (``make_fixtures.py --smoke``), the
trained scene self-referenced at 64×48, a 2,000-splat example at 64×48 (two views of each), the calibration sweep
at two precision factors per attribute and the decode speed on 5,000 splats; results into the smoke folder.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.make_fixtures import cache_root, fixture_resolution, fixture_source, use_smoke_fixtures
from benchmarks.results_io import write_results
from splatpress import codec
from splatpress.cameras import Camera, look_at, orbit_cameras
from splatpress.codec import container, streams
from splatpress.codec.params import CodecParams
from splatpress.io.ply import read_ply
from splatpress.render import render
from splatpress.scene import GaussianScene

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
TRAINED = SHARED / "trained_ply_unpaired" / "point_cloud.ply"
CLASSES = container.CLASSES
STREAM_OF_CLASS = {"position": [0, 1], "scale": [2], "opacity": [3], "rotation": [4], "dc": [5], "ac": [6]}

#: PF candidates of the calibration sweep (coarse to fine).
SWEEP = {
    "position": ("position_pf", [1e-3, 4e-4, 2e-4, 1e-4, 3e-5]),
    "scale": ("scale_pf", [8, 12, 16, 24, 32, 48, 64]),
    "opacity": ("opacity_pf", [16, 24, 32, 48, 64, 96, 128]),
    "rotation": ("rotation_pf", [32, 48, 64, 96, 128, 192, 256]),
    "dc": ("dc_pf", [8, 12, 16, 24, 32, 48, 64, 128]),
    "ac": ("ac_pf", [8, 12, 16, 24, 32, 48, 64]),
}


@dataclass
class Bench:
    """A scene with the views its quality is measured on (``images`` None: self-referenced)."""

    name: str
    scene: GaussianScene
    cameras: list[Camera] | None
    views: list[Camera]
    images: list[np.ndarray] | None
    ply_bytes: int
    reference: list[np.ndarray] = field(default_factory=list)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((np.clip(a, 0, 1).astype(np.float64) - np.clip(b, 0, 1)) ** 2))
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


def self_views(scene: GaussianScene, width: int = 400, height: int = 300) -> list[Camera]:
    """8 orbit cameras at twice the scene's bulk radius and 4 inside the bulk looking out."""
    c = np.median(scene.means.astype(np.float64), axis=0)
    r = float(np.percentile(np.linalg.norm(scene.means - c, axis=1), 90))
    cams = orbit_cameras(c, 2.0 * r, 8, width, height, math.radians(60), math.radians(20))
    up = np.array([0.0, 0.0, 1.0])
    for i, a in enumerate(np.linspace(0, 2 * math.pi, 4, endpoint=False)):
        d = np.array([math.cos(a), math.sin(a), 0.15])
        cams.append(look_at(c + 0.3 * r * d, c + r * d, up, width, height, math.radians(70), name=f"inside_{i}"))
    return cams


def load_benches(with_example: bool, smoke: bool = False) -> list[Bench]:
    """The fixtures (smoke: the fox smoke fixture only), the trained scene and the example (smoke: all small)."""
    from splatpress.io.dataset import load_dataset
    from splatpress.io.model_folder import load_model

    benches = []
    fixtures = cache_root()
    if fixtures.is_dir():
        for folder in sorted(p for p in fixtures.iterdir() if (p / "cameras.json").is_file()
                             and (p / "fixture.json").is_file() and (not smoke or p.name == "fox")):
            source = fixture_source(folder.name)
            if not source.is_dir():
                continue
            model = load_model(folder)
            ds = load_dataset(source, resolution=fixture_resolution(folder.name), eval_split=True)
            benches.append(Bench(f"fixture {folder.name}", model.scene, model.cameras, [v.camera for v in ds.test],
                                 [v.image for v in ds.test], model.ply_path.stat().st_size))
    if TRAINED.is_file():
        scene = read_ply(TRAINED)
        views = self_views(scene, 64, 48) if smoke else self_views(scene)
        benches.append(Bench("trained_ply_unpaired (self-ref)", scene, None, views, None, TRAINED.stat().st_size))
    if with_example:
        import tempfile

        from splatpress.app.example import make_example
        from splatpress.io.dataset import load_dataset

        out = Path(tempfile.mkdtemp(prefix="splatpress-bench-"))
        if smoke:
            make_example(out, num_splats=2000, num_views=8, width=64, height=48, show_progress=False)
        else:
            make_example(out, num_splats=24000, num_views=24, width=320, height=240, show_progress=False)
        model = load_model(out / "model")
        ds = load_dataset(out / "data", resolution=1, eval_split=True)
        benches.append(Bench("generated example", model.scene, model.cameras, [v.camera for v in ds.test],
                             [v.image for v in ds.test], model.ply_path.stat().st_size))
    if smoke:  # two views each: the same measurements, seconds instead of minutes
        for b in benches:
            b.views = b.views[:2]
            b.images = None if b.images is None else b.images[:2]
    return benches


def quality(bench: Bench, scene: GaussianScene) -> float:
    """Mean PSNR over the bench's views (against the photos, or the original's renders when self-referenced)."""
    refs = bench.images if bench.images is not None else bench.reference
    return float(np.mean([min(psnr(render(scene, cam).rgb, ref), 100.0) for cam, ref in zip(bench.views, refs,
                                                                                              strict=True)]))


def cost_db(bench: Bench, base: float, value: float, baseline: float) -> float:
    if bench.images is not None:
        return base - value
    return 10.0 * math.log10(1.0 + 10.0 ** ((baseline - value) / 10.0))


def mixed(original: GaussianScene, decoded: GaussianScene, cls: str) -> GaussianScene:
    """``original`` with only the attribute class ``cls`` taken from ``decoded`` (both in octree order)."""
    s = original.copy()
    if cls == "position":
        s.means = decoded.means.copy()
    elif cls == "scale":
        s.log_scales = decoded.log_scales.copy()
    elif cls == "opacity":
        s.opacity_logits = decoded.opacity_logits.copy()
    elif cls == "rotation":
        s.quats = decoded.quats.copy()
    elif cls == "dc":
        s.sh[:, 0] = decoded.sh[:, 0]
    elif cls == "ac":
        s.sh[:, 1:] = decoded.sh[:, 1:]
    return s


def attribute_table(bench: Bench, params: CodecParams, baseline: float) -> dict:
    enc = codec.encode_scene(bench.scene, bench.cameras, params)
    original = bench.scene.subset(enc.order)
    base = quality(bench, bench.scene) if bench.images is not None else math.inf
    n = bench.scene.num_splats
    rows = {}
    for cls in tqdm(CLASSES, desc=f"{bench.name}: attributes", unit="attr", leave=False):
        value = quality(bench, mixed(original, enc.decoded, cls))
        size = sum(enc.header.frame_lengths[i] for i in STREAM_OF_CLASS[cls])
        rows[cls] = {"bytes_per_splat": size / n, "psnr": value, "cost_db": cost_db(bench, base, value, baseline)}
    value = quality(bench, enc.decoded)
    rows["all"] = {"bytes_per_splat": len(enc.data) / n, "psnr": value, "cost_db": cost_db(bench, base, value,
                                                                                           baseline)}
    return {"base_psnr": base, "rows": rows, "file_bytes": len(enc.data), "ply_bytes": bench.ply_bytes,
            "factor": bench.ply_bytes / len(enc.data), "splats": n}


def calibrate(bench: Bench, params: CodecParams, baseline: float, per_attribute: int | None = None) -> dict:
    """Cost and bytes of each attribute across the PF sweep (the others exact); ``per_attribute``: only the first
    that many values of each attribute's sweep."""
    base = quality(bench, bench.scene) if bench.images is not None else math.inf
    out: dict[str, list] = {}
    n = bench.scene.num_splats
    for cls, (key, values) in SWEEP.items():
        out[cls] = []
        for v in tqdm(values[:per_attribute], desc=f"{bench.name}: sweep {cls}", unit="PF", leave=False):
            enc = codec.encode_scene(bench.scene, bench.cameras, replace(params, **{key: v}))
            value = quality(bench, mixed(bench.scene.subset(enc.order), enc.decoded, cls))
            size = sum(enc.header.frame_lengths[i] for i in STREAM_OF_CLASS[cls])
            out[cls].append({"pf": v, "bytes_per_splat": size / n, "psnr": value,
                             "cost_db": cost_db(bench, base, value, baseline)})
    return out


# --- entropy coding ----------------------------------------------------------------------------------------------


def stream_values(enc: codec.Encoded) -> list[np.ndarray]:
    """The integer streams of an encoded file, (count, components), as the decoder sees them."""
    return codec.stream_values(enc.data)


def _symbols(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    alphabet, symbols = np.unique(values.reshape(-1), return_inverse=True)
    return alphabet, symbols.astype(np.int32)


def ans_static(values: np.ndarray) -> tuple[int, float, float]:
    """Static ANS, one histogram per stream (sent zstd-compressed): (bytes, encode s, decode s)."""
    import constriction

    if values.size == 0:
        return 0, 0.0, 0.0
    stack, model = constriction.stream.stack, constriction.stream.model
    t0 = time.perf_counter()
    alphabet, sym = _symbols(values)
    counts = np.bincount(sym, minlength=alphabet.size).astype(np.float64)
    m = model.Categorical(counts / counts.sum(), perfect=False)
    coder = stack.AnsCoder()
    coder.encode_reverse(sym, m)
    payload = coder.get_compressed()
    table = codec.entropy.compress(alphabet.astype("<i4").tobytes() + counts.astype("<u4").tobytes())
    t1 = time.perf_counter()
    decoded = stack.AnsCoder(payload).decode(model.Categorical(counts / counts.sum(), perfect=False), sym.size)
    _ = alphabet[decoded]
    t2 = time.perf_counter()
    assert np.array_equal(decoded, sym)
    return 4 * payload.size + len(table), t1 - t0, t2 - t1


def ans_adaptive(values: np.ndarray, block: int = 4096) -> tuple[int, float, float]:
    """Block-adaptive ANS: block k is coded with the counts of blocks 0..k−1 plus one (no table; the alphabet is
    the value range, sent as two integers): (bytes, encode s, decode s)."""
    import constriction

    flat = values.reshape(-1)
    if flat.size == 0:
        return 0, 0.0, 0.0
    stack, model = constriction.stream.stack, constriction.stream.model
    lo = int(flat.min())
    sym = (flat - lo).astype(np.int32)
    k = int(sym.max()) + 1
    t0 = time.perf_counter()
    counts = np.ones(k)
    models = []
    for start in range(0, sym.size, block):
        models.append(counts / counts.sum())
        counts = counts + np.bincount(sym[start:start + block], minlength=k)
    coder = stack.AnsCoder()
    for b in range(len(models) - 1, -1, -1):
        coder.encode_reverse(sym[b * block:(b + 1) * block], model.Categorical(models[b], perfect=False))
    payload = coder.get_compressed()
    t1 = time.perf_counter()
    dec = stack.AnsCoder(payload)
    counts = np.ones(k)
    parts = []
    for start in range(0, sym.size, block):
        size = min(block, sym.size - start)
        part = dec.decode(model.Categorical(counts / counts.sum(), perfect=False), size)
        counts = counts + np.bincount(part, minlength=k)
        parts.append(part)
    t2 = time.perf_counter()
    assert np.array_equal(np.concatenate(parts), sym)
    return 4 * payload.size + 8, t1 - t0, t2 - t1


def decode_seconds(data: bytes, repeats: int = 3) -> float:
    codec.decode(data)
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        codec.decode(data)
        best = min(best, time.perf_counter() - start)
    return best


def entropy_table(scene: GaussianScene, cameras: list[Camera] | None, params: CodecParams) -> dict:
    n = scene.num_splats
    rows = {}
    for frame_mode, fname in ((container.SINGLE_FRAME, "one frame"), (container.PER_STREAM, "per-attribute")):
        for layout, lname in ((0, "splat-major LE"), (streams.BYTE_PLANES, "splat-major planes"),
                              (streams.COMPONENT_MAJOR, "component-major LE"),
                              (streams.COMPONENT_MAJOR | streams.BYTE_PLANES, "component-major planes"),
                              (streams.SPARSE | streams.COMPONENT_MAJOR | streams.BYTE_PLANES,
                               "sparse component-major planes")):
            enc = codec.encode_scene(scene, cameras, params, layout=layout, frame_mode=frame_mode, coder="zstd")
            rows[f"zstd-22 {fname}, {lname}"] = {
                "bytes_per_splat": len(enc.data) / n,
                "per_stream": [x / n for x in enc.header.frame_lengths] if frame_mode == container.PER_STREAM
                else None,
                "decode_splats_per_s": n / decode_seconds(enc.data)}
    base = codec.encode_scene(scene, cameras, params, coder="zstd")  # per-attribute frames, layout per stream
    rows["zstd-22 per-attribute, layout per stream"] = {
        "bytes_per_splat": len(base.data) / n, "per_stream": [x / n for x in base.header.frame_lengths],
        "layouts": base.header.layouts, "decode_splats_per_s": n / decode_seconds(base.data)}
    auto = codec.encode_scene(scene, cameras, params)  # the default: the smaller of zstd and the context coder
    rows["per stream, zstd or the context coder (default)"] = {
        "bytes_per_splat": len(auto.data) / n, "per_stream": [x / n for x in auto.header.frame_lengths],
        "layouts": auto.header.layouts, "decode_splats_per_s": n / decode_seconds(auto.data)}
    values = stream_values(base)
    zstd_dec = decode_seconds(base.data)
    try:
        import constriction  # noqa: F401
    except ImportError:
        print("constriction is not installed (pip install -e '.[bench]'): skipping the ANS rows")
        return rows
    for label, coder in (("ANS static, per stream", ans_static), ("ANS block-adaptive, per stream", ans_adaptive)):
        sizes, dec = [], 0.0
        try:
            for v in values:
                size, _, d = coder(v)
                sizes.append(size)
                dec += d
        except ValueError as exc:  # constriction refuses some histograms (very wide, very skewed alphabets)
            print(f"{label}: skipped ({str(exc).splitlines()[0]})")
            continue
        total = sum(sizes) + base.header.header_size
        # decode = entropy decode + everything after it in the zstd decoder (octree, dequantization) ~ zstd total
        rows[label] = {"bytes_per_splat": total / n, "per_stream": [s / n for s in sizes],
                       "decode_splats_per_s": n / (dec + zstd_dec), "entropy_decode_s": dec}
    return rows


VARIANTS = {
    "opacity boost b = 0.33 (thesis)": ("opacity", {"opacity_boost": 0.33}),
    "DC not differential": ("dc", {"dc_differential": False}),
    "RGB DC": ("dc", {"colour_space": "rgb"}),
    "RGB AC, PF 48": ("ac", {"colour_space": "rgb"}),
    "RGB AC, PF 32": ("ac", {"colour_space": "rgb", "ac_pf": 32.0}),
    "YCoCg AC, PF 32": ("ac", {"ac_pf": 32.0}),
}


def variants(bench: Bench, params: CodecParams, baseline: float) -> dict:
    """The measured alternatives to the default choices: bytes and cost of the attribute each one touches."""
    base = quality(bench, bench.scene) if bench.images is not None else math.inf
    n = bench.scene.num_splats
    out = {}
    for label, (cls, change) in tqdm(VARIANTS.items(), desc=f"{bench.name}: variants", leave=False):
        for name, p in (("default", params), (label, replace(params, **change))):
            enc = codec.encode_scene(bench.scene, bench.cameras, p)
            value = quality(bench, mixed(bench.scene.subset(enc.order), enc.decoded, cls))
            size = sum(enc.header.frame_lengths[i] for i in STREAM_OF_CLASS[cls])
            out.setdefault(label, {})[name] = {"attribute": cls, "bytes_per_splat": size / n,
                                               "cost_db": cost_db(bench, base, value, baseline)}
    return out


def speed_scene(num: int) -> tuple[float, float, int]:
    """Decode speed on a generated scene of ``num`` splats: (splats per second, encode seconds, bytes)."""
    from splatpress.app.example import example_scene

    scene = example_scene(num, seed=1)
    start = time.perf_counter()
    data = codec.encode(scene)
    enc_s = time.perf_counter() - start
    return num / decode_seconds(data), enc_s, len(data)


def print_attributes(name: str, table: dict, self_ref: bool, baseline: float) -> None:
    print(f"\n### {name}: {table['splats']:,} splats, ply {table['ply_bytes']:,} B -> {table['file_bytes']:,} B "
          f"({table['factor']:.2f}x)")
    ref = f"self-referenced PSNR; cost at a {baseline:g} dB scene" if self_ref else \
        f"test-view PSNR (original {table['base_psnr']:.3f} dB)"
    print(f"| attribute | bytes/splat | PSNR ({ref}) | cost dB |")
    print("|---|---:|---:|---:|")
    for cls, row in table["rows"].items():
        print(f"| {cls} | {row['bytes_per_splat']:.3f} | {row['psnr']:.3f} | {row['cost_db']:.4f} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibrate", action="store_true", help="also sweep every attribute's PF")
    parser.add_argument("--no-example", action="store_true", help="skip the generated example scene")
    parser.add_argument("--baseline", type=float, default=30.0,
                        help="test-view PSNR assumed when converting self-referenced PSNR to a cost (dB)")
    parser.add_argument("--speed-splats", type=int, default=200_000, help="generated scene size for decode speed")
    parser.add_argument("--json", help="also write every number as JSON to this file")
    parser.add_argument("--smoke", action="store_true", help="small scenes, a short sweep (CI)")
    parser.add_argument("--stage", action="store_true",
                        help="only the entropy stage per attribute class (benchmarks/entropy_stage.py)")
    args, rest = parser.parse_known_args()
    if args.stage:
        from benchmarks import entropy_stage

        return entropy_stage.main(rest + (["--smoke"] if args.smoke else []))
    if rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    if args.smoke:
        use_smoke_fixtures(["fox"])
        args.calibrate, args.speed_splats = True, 5000
    params = CodecParams()
    report: dict = {"params": asdict(params), "baseline_db": args.baseline, "benches": {}}
    for bench in load_benches(not args.no_example, args.smoke):
        if bench.images is None:
            bench.reference = [render(bench.scene, cam).rgb for cam in bench.views]
        entry: dict = {"attributes": attribute_table(bench, params, args.baseline)}
        print_attributes(bench.name, entry["attributes"], bench.images is None, args.baseline)
        entry["entropy"] = entropy_table(bench.scene, bench.cameras, params)
        print("| entropy coding | bytes/splat | decode splats/s |")
        print("|---|---:|---:|")
        for label, row in entry["entropy"].items():
            print(f"| {label} | {row['bytes_per_splat']:.3f} | {row['decode_splats_per_s']:,.0f} |")
        names = [s[0] for s in container.STREAMS]
        print("| per stream, bytes/splat | " + " | ".join(names) + " |")
        print("|---|" + "---:|" * len(names))
        for label, row in entry["entropy"].items():
            if row.get("per_stream"):
                print(f"| {label} | " + " | ".join(f"{x:.3f}" for x in row["per_stream"]) + " |")
        entry["variants"] = variants(bench, params, args.baseline)
        print("| variant | attribute | bytes/splat (default -> variant) | cost dB (default -> variant) |")
        print("|---|---|---:|---:|")
        for label, pair in entry["variants"].items():
            d, v = pair["default"], pair[label]
            print(f"| {label} | {d['attribute']} | {d['bytes_per_splat']:.3f} -> {v['bytes_per_splat']:.3f} | "
                  f"{d['cost_db']:.4f} -> {v['cost_db']:.4f} |")
        if args.calibrate:
            entry["calibration"] = calibrate(bench, params, args.baseline, 2 if args.smoke else None)
            print("| attribute | PF | bytes/splat | PSNR | cost dB |")
            print("|---|---:|---:|---:|---:|")
            for cls, rows in entry["calibration"].items():
                for row in rows:
                    print(f"| {cls} | {row['pf']:g} | {row['bytes_per_splat']:.3f} | {row['psnr']:.3f} | "
                          f"{row['cost_db']:.4f} |")
        report["benches"][bench.name] = entry
    if args.speed_splats:
        rate, enc_s, size = speed_scene(args.speed_splats)
        report["speed"] = {"splats": args.speed_splats, "decode_splats_per_s": rate, "encode_s": enc_s,
                           "bytes": size}
        print(f"\ndecode speed: {rate:,.0f} splats/s on a generated {args.speed_splats:,}-splat scene "
              f"(encode {enc_s:.1f} s, {size / args.speed_splats:.2f} B/splat)")
    if args.json:
        from splatpress.io.atomic import atomic_write_bytes

        atomic_write_bytes(args.json, (json.dumps(report, indent=2, default=float) + "\n").encode())
    path = write_results("codec", json.loads(json.dumps(report, default=float)), smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
