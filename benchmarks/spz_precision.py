"""What each of the SPZ writer's own choices costs and saves: the positions' fractional bits and the SH bits per degree.

SPZ fixes the layout, but two quantizations are the writer's (every reader honours them): the fractional bits of
the 24-bit positions (the header says how many) and how many of each AC byte's 8 bits a degree keeps (the
reference library keeps 5, 4 and 4 for degrees 1, 2, 3). Per fixture, the scene of ``compress`` at its defaults
(decoded from its ``.splatpress`` file: culled, compensated and compacted) is written as SPZ v3 with each variant,
read back, and rendered on the fixture's held-out test views. No refit runs after the quantization, so each row is
what that quantizer alone costs; the encoder's own SPZ output refits its colours after it.

Rows: the reference library's quantization (12 bits; 5, 4, 4), positions at 11 … 8 bits, SH variants at 12 bits,
and the encoder's choice (:class:`splatpress.codec.targets.SpzTarget`: the bits :func:`~splatpress.codec.spz.
pixel_bits` gives for the median splat at the model's cameras, SH at ``SPZ_SH_BITS``). Each with its bytes, test
PSNR, the change against the reference row in per cent of bytes and dB, and dB per per cent (the slope a
rate–distortion choice compares). Writes ``benchmarks/results/spz_precision.{json,md}``.

Run: ``python -m benchmarks.spz_precision [--only fox] [--files fox=FILE.splatpress ...]`` (a fixture without a file
is compressed at the defaults first, minutes, into ``~/.cache/splatpress/spz_precision``); ``--smoke`` runs the
smoke fixture with 2 culling iterations in seconds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmarks.make_fixtures import FIXTURES, fixture_dir, fixture_resolution, fixture_source, use_smoke_fixtures
from benchmarks.results_io import relative, write_results
from splatpress.app.model_ops import compress_full
from splatpress.codec import decode, spz
from splatpress.codec.targets import SPZ_PIXEL_ERROR, SPZ_SH_BITS, SpzTarget
from splatpress.encoder import EncoderSettings
from splatpress.evaluate.views import evaluate_scene
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model
from splatpress.scene import GaussianScene

CACHE = Path("~/.cache/splatpress/spz_precision").expanduser()
POSITION_BITS = (11, 10, 9, 8)
SH_VARIANTS = ((5, 5, 4), (5, 4, 5), (5, 5, 5), (6, 5, 4), (6, 6, 5), (8, 8, 8))


def default_file(name: str, smoke: bool) -> Path:
    """The fixture's ``compress`` output at the defaults (made here when absent)."""
    path = CACHE / ("smoke" if smoke else "") / f"{name}_default.splatpress"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        settings = EncoderSettings(iterations=2, final_iterations=1) if smoke else EncoderSettings()
        print(f"{name}: compress at the defaults into {relative(path)} (minutes)", flush=True)
        compress_full(fixture_dir(name), path, source=fixture_source(name), resolution=fixture_resolution(name),
                      settings=settings, progress=not smoke)
    return path


def _row(label: str, scene: GaussianScene, views, bits: int, sh_bits: tuple[int, int, int]) -> dict:
    data = spz.encode_spz(scene, 3, fractional_bits=bits, sh_bits=sh_bits)
    back, header = spz.decode_spz(data)
    psnr = evaluate_scene(back, views, use_lpips=False, progress=False).mean("psnr")
    return {"variant": label, "fractional_bits": header.fractional_bits, "sh_bits": list(sh_bits),
            "bytes": len(data), "psnr": psnr}


def run_fixture(name: str, file: Path) -> dict:
    scene = decode(file.read_bytes())
    views = load_dataset(fixture_source(name), resolution=fixture_resolution(name), eval_split=True,
                         load_images=True).test
    cameras = load_model(fixture_dir(name)).cameras
    target = SpzTarget(3, cameras)
    chosen = target.fractional_bits(scene)
    ref = spz.REFERENCE_SH_BITS
    rows = [_row("reference library (12 bits; SH 5, 4, 4)", scene, views, 12, ref)]
    rows += [_row(f"positions at {b} bits", scene, views, b, ref) for b in POSITION_BITS]
    rows += [_row(f"SH at {', '.join(map(str, sh))}", scene, views, 12, sh) for sh in SH_VARIANTS]
    rows.append(_row(f"the encoder's choice ({chosen} bits; SH {', '.join(map(str, SPZ_SH_BITS))})", scene, views,
                     chosen, SPZ_SH_BITS))
    base = rows[0]
    for r in rows:
        r["bytes_change_pct"] = 100.0 * (r["bytes"] / base["bytes"] - 1.0)
        r["db_change"] = r["psnr"] - base["psnr"]
        r["db_per_pct"] = r["db_change"] / r["bytes_change_pct"] if abs(r["bytes_change_pct"]) > 1e-9 else None
        print(f"{name}: {r['variant']}: {r['bytes']:,} B ({r['bytes_change_pct']:+.2f} %), {r['psnr']:.3f} dB "
              f"({r['db_change']:+.3f})", flush=True)
    distance, focal = target.median_view(scene)
    return {"fixture": name, "file": relative(file), "splats": scene.num_splats, "test_views": len(views),
            "median_distance": distance, "focal": focal, "pixel_error": SPZ_PIXEL_ERROR, "chosen_bits": chosen,
            "rows": rows}


def markdown(results: dict) -> str:
    """One table per fixture: each variant's bytes and test PSNR, and its change against the reference row."""
    out = []
    for fx in results["fixtures"]:
        out += [f"## {fx['fixture']}", "",
                f"{fx['splats']:,} splats, {fx['test_views']} test views; median splat {fx['median_distance']:.2f} "
                f"from its nearest camera, focal length {fx['focal']:.0f} px: {fx['chosen_bits']} bits keep its "
                f"position within {fx['pixel_error']:g} px.", "",
                "| variant | bits | SH bits | bytes | bytes change | test PSNR (dB) | dB change | dB per % |",
                "|---|--:|---|--:|--:|--:|--:|--:|"]
        for r in fx["rows"]:
            slope = "–" if r["db_per_pct"] is None else f"{r['db_per_pct']:+.4f}"
            out.append(f"| {r['variant']} | {r['fractional_bits']} | {', '.join(map(str, r['sh_bits']))} | "
                       f"{r['bytes']:,} | {r['bytes_change_pct']:+.2f} % | {r['psnr']:.3f} | {r['db_change']:+.3f} | "
                       f"{slope} |")
        out.append("")
    return "\n".join(out)


def add_fixture_file_arguments(parser: argparse.ArgumentParser, smoke_help: str) -> None:
    """``--only``, ``--files NAME=FILE`` and ``--smoke``: the arguments of a study of the defaults' files."""
    parser.add_argument("--only", nargs="*", default=None, help="fixtures (default: all)")
    parser.add_argument("--files", nargs="*", default=[], metavar="NAME=FILE",
                        help="a fixture's .splatpress file made by compress at the defaults")
    parser.add_argument("--smoke", action="store_true", help=smoke_help)


def fixture_files(args: argparse.Namespace) -> list[tuple[str, Path]]:
    """The fixtures asked for and each one's file: the one given, else :func:`default_file` (``--smoke``: the
    first fixture's smoke stand-in)."""
    names = args.only or [fx.name for fx in FIXTURES]
    if args.smoke:
        names = names[:1]
        use_smoke_fixtures(names)
    given = dict(item.split("=", 1) for item in args.files)
    return [(n, Path(given[n]).expanduser() if n in given else default_file(n, args.smoke)) for n in names]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_fixture_file_arguments(parser, "the smoke fixture, 2 culling iterations (seconds)")
    args = parser.parse_args()
    fixtures = [run_fixture(name, file) for name, file in fixture_files(args)]
    results = {"fixtures": fixtures}
    path = write_results("spz_precision", results, markdown(results), smoke=args.smoke)
    print(f"results: {relative(path)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
