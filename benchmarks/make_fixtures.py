"""Train the fixture scenes every later benchmark uses, and cache them outside the repository.

Fixtures (3DGS trained on the CPU by ``splatpress train``, reference recipe scaled to ``ITERATIONS``):

- ``snowmiku_plush``: COLMAP, 97 photos 800×600, initialised from its 25,784 SfM points;
- ``fox``: ``transforms.json``, 67 frames 450×800, no points (random initialisation in the scene bounds).

Both at ``-r 2`` with ``--eval`` (every 8th image held out) and a fixed seed. Each lands in
``$SPLATPRESS_FIXTURES/<name>/`` (default ``~/.cache/splatpress/fixtures/<name>/``) as an INRIA model folder
(``point_cloud/iteration_N/point_cloud.ply``, ``cameras.json``, ``cfg_args``, ``train_log.json``) plus
``fixture.json``, the settings and results. A cached fixture whose settings match is reused, not retrained.

Benchmarks locate a fixture with :func:`fixture_dir` (``from make_fixtures import fixture_dir`` from another
script in this folder), and its photos and resolution with :func:`fixture_source` and :func:`fixture_resolution`
(from its ``fixture.json``). Run: ``python -m benchmarks.make_fixtures [--only fox] [--force]``.

``--smoke`` (for CI; :func:`use_smoke_fixtures`): tiny stand-ins trained by the same code from the same photos, at
``-r 8`` for :data:`SMOKE_ITERATIONS` iterations on :data:`SMOKE_TRAIN_VIEWS` views (fox from
:data:`SMOKE_RANDOM_POINTS` random points), into ``$SPLATPRESS_SMOKE_FIXTURES`` (default a ``splatpress-smoke-fixtures``
folder in the system's temporary directory), never into the real cache. The other benchmarks' ``--smoke`` call
:func:`use_smoke_fixtures` and so run on these.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from benchmarks.results_io import relative, write_results

if TYPE_CHECKING:
    from splatpress.encoder import EncoderSettings

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
ITERATIONS = 4000
RESOLUTION = 2
SMOKE_ITERATIONS = 30
SMOKE_RESOLUTION = 8
SMOKE_TRAIN_VIEWS = 6
SMOKE_RANDOM_POINTS = 4000


@dataclass(frozen=True)
class Fixture:
    name: str
    source: str  # folder under the data root
    seed: int


FIXTURES = (Fixture("snowmiku_plush", "snowmiku_plush", 0), Fixture("fox", "fox", 1))


def cache_root() -> Path:
    """``$SPLATPRESS_FIXTURES`` or ``~/.cache/splatpress/fixtures``."""
    env = os.environ.get("SPLATPRESS_FIXTURES")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "splatpress" / "fixtures"


def use_smoke_fixtures(names: list[str] | None = None, progress: bool = False) -> list[dict]:
    """Point :func:`cache_root` (for this process and its children) at the smoke fixtures and make sure they exist:
    trained here if missing or made with other settings. Returns their ``fixture.json`` contents."""
    env = os.environ.get("SPLATPRESS_SMOKE_FIXTURES")
    root = Path(env).expanduser() if env else Path(tempfile.gettempdir()) / "splatpress-smoke-fixtures"
    os.environ["SPLATPRESS_FIXTURES"] = str(root)
    return [make_fixture(fx, DATA, SMOKE_ITERATIONS, force=False, progress=progress, smoke=True)
            for fx in FIXTURES if names is None or fx.name in names]


def fixture_dir(name: str, require: bool = True) -> Path:
    """The model folder of fixture ``name``; with ``require``, a clear error if it has not been trained yet."""
    path = cache_root() / name
    if require and not (path / "fixture.json").is_file():
        raise FileNotFoundError(f"fixture {name!r} not found in {path}: run python -m benchmarks.make_fixtures")
    return path


def data_relative(path: str | Path) -> str:
    """``path`` as ``../shared/data/...`` when it lies in the data root (as the repository sees it), else as
    :func:`results_io.relative` writes it: never this machine's absolute path."""
    try:
        return "../shared/data/" + Path(path).resolve().relative_to(DATA.resolve()).as_posix()
    except ValueError:
        return relative(path)


def _fixture_meta(name: str) -> dict:
    return json.loads((fixture_dir(name) / "fixture.json").read_text())


def fixture_source(name: str) -> Path:
    """The photos fixture ``name`` was trained on (its ``fixture.json``), else ``DATA/<name>``."""
    source = Path(_fixture_meta(name)["settings"]["source"])
    return source if source.is_dir() else DATA / name


def fixture_resolution(name: str) -> int:
    """The ``-r`` fixture ``name`` was trained at (its ``fixture.json``): the resolution its views are loaded at."""
    return int(_fixture_meta(name)["settings"].get("resolution", RESOLUTION))


def fixture_ply_bytes(name: str) -> int:
    """The size of the ``point_cloud.ply`` the encoder reads from fixture ``name`` (its newest iteration): what
    compression factors are taken against."""
    from splatpress.io.model_folder import load_model

    return load_model(fixture_dir(name)).ply_path.stat().st_size


def codec_alone(settings: EncoderSettings) -> EncoderSettings:
    """``settings`` without culling, colour compensation or SH compaction: the codec alone on the whole scene."""
    return replace(settings, cull=False, compensate=False, compact=False)


def _settings(fx: Fixture, data_root: Path, iterations: int, smoke: bool = False) -> dict:
    settings = {"name": fx.name, "source": str((data_root / fx.source).resolve()),
                "resolution": SMOKE_RESOLUTION if smoke else RESOLUTION, "eval": True, "iterations": iterations,
                "seed": fx.seed}
    if smoke:
        settings |= {"max_train_views": SMOKE_TRAIN_VIEWS, "random_init_points": SMOKE_RANDOM_POINTS}
    return settings


def make_fixture(fx: Fixture, data_root: Path, iterations: int, force: bool, progress: bool,
                 smoke: bool = False) -> dict:
    """Train (or reuse) one fixture; returns its ``fixture.json`` content. ``smoke``: the tiny stand-in's settings
    (the caller points :func:`cache_root` elsewhere first, see :func:`use_smoke_fixtures`)."""
    from splatpress.train import train

    out = cache_root() / fx.name
    settings = _settings(fx, data_root, iterations, smoke)
    meta_path = out / "fixture.json"
    if meta_path.is_file() and not force:
        meta = json.loads(meta_path.read_text())
        if meta.get("settings") == settings:
            meta["cached"] = True
            return meta
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    extra = {k: settings[k] for k in ("max_train_views", "random_init_points") if k in settings}
    result = train(settings["source"], out, resolution=settings["resolution"], iterations=iterations,
                   eval_split=True, seed=fx.seed, progress=progress, **extra)
    meta = {
        "settings": settings,
        "test_psnr": result.test_psnr,
        "test_ssim": result.test_ssim,
        "splats": result.num_splats,
        "train_seconds": round(result.train_seconds, 1),
        "wall_seconds": round(time.perf_counter() - wall0, 1),
        "cpu_seconds": round(time.process_time() - cpu0, 1),
        "model": str(out),
    }
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    meta["cached"] = False
    return meta


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=[f.name for f in FIXTURES], action="append", help="train only these")
    parser.add_argument("--force", action="store_true", help="retrain even if a matching fixture is cached")
    parser.add_argument("--iterations", type=int, default=ITERATIONS, help=f"budget (default {ITERATIONS})")
    parser.add_argument("--data", type=Path, default=DATA, help=f"data root (default {DATA})")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--smoke", action="store_true",
                        help=f"tiny stand-ins for CI ({SMOKE_ITERATIONS} iterations, -r {SMOKE_RESOLUTION}, "
                             f"{SMOKE_TRAIN_VIEWS} views) in a temporary folder; results not written over the "
                             "committed ones")
    args = parser.parse_args(argv)
    chosen = [f for f in FIXTURES if not args.only or f.name in args.only]
    if args.smoke:
        use_smoke_fixtures([])  # only points cache_root() at the smoke folder; trained below
    iterations = SMOKE_ITERATIONS if args.smoke else args.iterations
    rows = []
    for fx in chosen:
        res = SMOKE_RESOLUTION if args.smoke else RESOLUTION
        print(f"== {fx.name}: -r {res} --eval --iterations {iterations} --seed {fx.seed} "
              f"-> {cache_root() / fx.name}", flush=True)
        meta = make_fixture(fx, args.data, iterations, args.force, not args.quiet, smoke=args.smoke)
        rows.append(meta)
        print(f"   {'cached' if meta['cached'] else 'trained'}: test PSNR {meta['test_psnr']:.2f} dB, "
              f"SSIM {meta['test_ssim']:.4f}, {meta['splats']:,} splats, wall {meta['wall_seconds'] / 60:.1f} min "
              f"(CPU {meta['cpu_seconds'] / 60:.1f} min)", flush=True)
    lines = ["| fixture | -r | iterations | test PSNR | SSIM | splats | wall min | CPU min |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for m in rows:
        st = m["settings"]
        lines.append(f"| {st['name']} | {st['resolution']} | {st['iterations']} | {m['test_psnr']:.2f} | "
                     f"{m['test_ssim']:.4f} | {m['splats']:,} | {m['wall_seconds'] / 60:.1f} | "
                     f"{m['cpu_seconds'] / 60:.1f} |")
    table = "\n".join(lines)
    print("\n" + table)
    results = [{**{k: v for k, v in m.items() if k not in ("model", "settings")},
                "settings": {**m["settings"], "source": data_relative(m["settings"]["source"])}} for m in rows]
    path = write_results("fixtures", {"fixtures": results}, markdown=table, smoke=args.smoke)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
