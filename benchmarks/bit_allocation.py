"""Bits spread over the attributes by equal slope: each attribute's precision factor measured for the bits it
saves and the test dB it costs, then whole encodes at the chosen factors against the previous ones.

A file spends bits well when the last bit saved in each attribute costs the images the same: that is the
Lagrangian condition for allocating bits over a set of quantizers (Shoham and Gersho, "Efficient bit allocation
for an arbitrary set of quantizers"), −ΔD/ΔR equal for every attribute. An attribute whose coarser step costs
less dB per bit saved than the others is quantized too finely, and the other way round.

Per trained fixture (``~/.cache/splatpress/fixtures/<name>/``), in one run:

1. **Whole encodes** at each variant's precision factors, the first being the reference: ``compress``'s defaults
   (culling, compensation, compaction, precision classes, the context coder) and the codec alone (``--no-cull
   --no-compact``, no compensation). Bytes, bits per splat, the factor against the input ``.ply``, test PSNR on
   the held-out photos, and the encode's seconds. The encoder's own steps after quantization (SH compaction towards
   the AC step's zeros, the final culling and colour fit) see each variant's factors.
2. **Slopes**, on the reference variant's culled scene (its defaults file, decoded): each attribute's factor made
   coarser by √2 and by 2 (the position tolerance γ_j of Eq. 8.1 larger by the same), re-encoded alone, the bits
   saved and the test dB lost, and their ratio in dB per bit. The scene is on the reference's grid already, so a
   coarser step re-rounds rounded values; this ranks the attributes, and part 1 measures the result.

Run: ``python -m benchmarks.bit_allocation [--fixtures fox snowmiku_plush] [--variants NAME=pf=v,pf=v ...]``
(a variant may also set ``fundamental_zone=off|on|auto``, :mod:`splatpress.codec.symmetry`, and the precision
classes' ``precision_classes`` and ``full_precision_fraction``, :mod:`splatpress.codec.precision`); writes
``benchmarks/results/bit_allocation.{json,md}`` (``--results NAME``: ``NAME.{json,md}``). ``--smoke``: the smoke
fixture, 2 culling iterations.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import fields, replace
from pathlib import Path

from benchmarks.make_fixtures import (
    FIXTURES,
    codec_alone,
    fixture_dir,
    fixture_ply_bytes,
    fixture_resolution,
    fixture_source,
    use_smoke_fixtures,
)
from benchmarks.results_io import write_results
from splatpress import codec
from splatpress.app.model_ops import compress_full
from splatpress.codec.files import class_sizes
from splatpress.codec.params import CodecParams
from splatpress.encoder import EncoderSettings
from splatpress.evaluate.views import evaluate_scene
from splatpress.io.dataset import load_dataset
from splatpress.stages.observations import importance

PF_FIELDS = tuple(f.name for f in fields(CodecParams) if f.name.endswith("_pf"))
#: The precision factors and classes before this benchmark's second round chose the present ones (the reference
#: variant by default): one AC factor whether or not the lighting was compacted, and three classes.
PREVIOUS = {"position_pf": 2.8e-4, "scale_pf": 16.0, "opacity_pf": 128.0, "rotation_pf": 64.0, "dc_pf": 45.0,
            "ac_pf": 34.0, "dense_ac_pf": 34.0, "precision_classes": 3}
#: Steps of the slope study: a factor made coarser by these (PF divided; the position PF multiplied).
STEPS = (2 ** 0.5, 2.0)


#: Switches of the codec a variant may set besides the factors (one of its values, e.g. off, on, auto).
SWITCHES = ("fundamental_zone",)
#: Numbers of the precision classes a variant may set (:mod:`splatpress.codec.precision`), with their types.
CLASS_SETTINGS = {"precision_classes": int, "full_precision_fraction": float}
#: The factors of the slope study: those the codec applies to the culled (compacted) scene it re-encodes.
SLOPE_FIELDS = tuple(f for f in PF_FIELDS if f != "dense_ac_pf")


def parse_variant(text: str) -> tuple[str, dict[str, float | str]]:
    """``NAME=pf=value,pf=value`` (``NAME=`` alone: the defaults) to a name and its precision factors (and any
    of :data:`SWITCHES`, by value, and of :data:`CLASS_SETTINGS`, as their types)."""
    name, _, spec = text.partition("=")
    pfs: dict[str, float | str] = {}
    for item in filter(None, spec.split(",")):
        key, _, value = item.partition("=")
        if key in SWITCHES:
            pfs[key] = value
            continue
        if key in CLASS_SETTINGS:
            pfs[key] = CLASS_SETTINGS[key](value)
            continue
        if key not in PF_FIELDS:
            raise SystemExit(f"variant {name!r}: unknown precision factor {key!r}; expected one of "
                             f"{PF_FIELDS + SWITCHES + tuple(CLASS_SETTINGS)}")
        pfs[key] = float(value)
    return name, pfs


def codec_params(pfs: dict[str, float]) -> CodecParams:
    return replace(CodecParams(), **pfs)


def encode_run(name: str, mode: str, pfs: dict[str, float], path: Path, smoke: bool) -> dict:
    settings = EncoderSettings(iterations=2, final_iterations=1) if smoke else EncoderSettings()
    if mode == "codec alone":
        settings = codec_alone(settings)
    settings = replace(settings, codec=codec_params(pfs))
    start = time.perf_counter()
    _, report = compress_full(fixture_dir(name), path, source=fixture_source(name),
                              resolution=fixture_resolution(name), settings=settings, progress=False)
    seconds = time.perf_counter() - start
    data = path.read_bytes()
    header = codec.read_header(data)
    n = header.num_splats
    ply_bytes = fixture_ply_bytes(name)
    classes = {c: 8 * (s[1] if s[1] is not None else s[0]) / n for c, s in class_sizes(header).items()}
    return {"mode": mode, "bytes": len(data), "splats": n, "bits_per_splat": 8 * len(data) / n,
            "factor": ply_bytes / len(data), "psnr": report.steps[-1].psnr, "input_psnr": report.steps[0].psnr,
            "seconds": seconds, "class_bits": classes}


def slopes(name: str, file: Path, variant: dict[str, float]) -> list[dict]:
    """Part 2 of the module docstring on ``file``, encoded at ``variant``'s factors."""
    scene = codec.decode(file.read_bytes())
    n = scene.num_splats
    ds = load_dataset(fixture_source(name), resolution=fixture_resolution(name), eval_split=True, load_images=True)
    cameras = [v.camera for v in ds.train]
    weights = importance(scene, cameras, desc=f"{name}: importance")
    base = codec_params(variant)

    def measure(params: CodecParams) -> tuple[float, float, dict[str, float]]:
        enc = codec.encode_scene(scene, cameras, params, importance=weights)
        psnr = evaluate_scene(enc.decoded, ds.test, use_lpips=False, progress=False).mean("psnr")
        sizes = {c: 8 * (s[1] or 0) / n for c, s in class_sizes(enc.header).items()}
        return 8 * len(enc.data) / n, psnr, sizes

    bits0, psnr0, _ = measure(base)
    rows = []
    for pf in SLOPE_FIELDS:
        for step in STEPS:
            value = getattr(base, pf) * step if pf == "position_pf" else getattr(base, pf) / step
            bits, psnr, _ = measure(replace(base, **{pf: value}))
            saved, lost = bits0 - bits, psnr0 - psnr
            rows.append({"pf": pf, "step": step, "value": value, "bits_saved": saved, "db_lost": lost,
                         "db_per_bit": lost / saved if saved > 0 else None})
            print(f"{name}: {pf} {value:g}: {saved:+.2f} bits/splat saved, {lost:+.4f} dB lost", flush=True)
    return rows


def markdown(results: dict) -> str:
    parts = []
    names = [v["name"] for v in results["variants"]]
    parts.append("Variants (precision factors; the rest as the defaults):\n")
    for v in results["variants"]:
        spec = ", ".join(f"{k} {val:g}" if isinstance(val, float) else f"{k} {val}"
                         for k, val in v["pfs"].items()) or "the defaults"
        parts.append(f"- **{v['name']}**: {spec}")
    parts.append("")
    parts.append("| fixture | run | variant | bytes | splats | bits/splat | vs input .ply | test PSNR (dB) | "
                 "dB vs " + names[0] + " | dB vs the input model | bits vs " + names[0] + " | encode s |")
    parts.append("|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|")
    for fx in results["fixtures"]:
        for mode in ("defaults", "codec alone"):
            runs = [r for r in fx["runs"] if r["mode"] == mode]
            if not runs:
                continue
            ref = runs[0]
            for r in runs:
                parts.append(f"| {fx['fixture']} | {mode} | {r['variant']} | {r['bytes']:,} | {r['splats']:,} | "
                             f"{r['bits_per_splat']:.2f} | {r['factor']:.1f}× | {r['psnr']:.3f} | "
                             f"{r['psnr'] - ref['psnr']:+.3f} | {r['psnr'] - r['input_psnr']:+.3f} | "
                             f"{100 * (r['bytes'] / ref['bytes'] - 1):+.1f} % | "
                             f"{r['seconds']:.0f} |")
    parts.append("")
    if any("class_bits" in r for fx in results["fixtures"] for r in fx["runs"]):
        classes = list(next(r["class_bits"] for fx in results["fixtures"] for r in fx["runs"] if "class_bits" in r))
        parts.append("Bits per splat per attribute class, as the file stores them:\n")
        parts.append("| fixture | run | variant | " + " | ".join(classes) + " |")
        parts.append("|---|---|---|" + "--:|" * len(classes))
        for fx in results["fixtures"]:
            for r in fx["runs"]:
                if "class_bits" in r:
                    parts.append(f"| {fx['fixture']} | {r['mode']} | {r['variant']} | "
                                 + " | ".join(f"{r['class_bits'].get(c, 0.0):.2f}" for c in classes) + " |")
        parts.append("")
    for fx in results["fixtures"]:
        if not fx.get("slopes"):
            continue
        parts.append(f"### {fx['fixture']}: slopes on the {names[0]} culled scene\n")
        parts.append("| factor | value | bits/splat saved | dB lost | dB per bit |")
        parts.append("|---|--:|--:|--:|--:|")
        for s in fx["slopes"]:
            per = "-" if s["db_per_bit"] is None else f"{s['db_per_bit']:.4f}"
            parts.append(f"| {s['pf']} | {s['value']:g} | {s['bits_saved']:.2f} | {s['db_lost']:+.4f} | {per} |")
        parts.append("")
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fixtures", nargs="+", default=[f.name for f in FIXTURES])
    parser.add_argument("--variants", nargs="+", metavar="NAME=pf=v,...",
                        default=["previous=" + ",".join(f"{k}={v:g}" for k, v in PREVIOUS.items()), "defaults="],
                        help="named precision factors; the first is the reference")
    parser.add_argument("--modes", nargs="+", default=["defaults", "codec alone"], choices=["defaults", "codec alone"])
    parser.add_argument("--no-slopes", action="store_true", help="skip the slope study")
    parser.add_argument("--results", default="bit_allocation", help="results file name (default bit_allocation)")
    parser.add_argument("--smoke", action="store_true", help="the smoke fixture (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        use_smoke_fixtures(["fox"])
        args.fixtures = ["fox"]
    variants = [parse_variant(v) for v in args.variants]
    results = {"variants": [{"name": n, "pfs": p} for n, p in variants], "fixtures": []}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.fixtures:
            fx = {"fixture": name, "runs": []}
            for mode in args.modes:
                for vname, pfs in variants:
                    path = Path(tmp) / f"{name}_{mode.replace(' ', '_')}_{vname}.splatpress"
                    r = {"variant": vname, **encode_run(name, mode, pfs, path, args.smoke)}
                    fx["runs"].append(r)
                    print(f"{name}, {mode}, {vname}: {r['bytes']:,} B, {r['bits_per_splat']:.2f} bits/splat, "
                          f"{r['factor']:.1f}x, {r['psnr']:.3f} dB, {r['seconds']:.0f} s", flush=True)
            if not args.no_slopes and "defaults" in args.modes:
                ref = Path(tmp) / f"{name}_defaults_{variants[0][0]}.splatpress"
                fx["slopes"] = slopes(name, ref, variants[0][1])
            results["fixtures"].append(fx)
    path = write_results(args.results, results, markdown(results), smoke=args.smoke)
    print(markdown(results))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
