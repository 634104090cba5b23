"""Train the fixture scenes every later benchmark uses, and cache them outside the repository.

Fixtures (3DGS trained on the CPU by ``splatpress train``, reference recipe scaled to ``ITERATIONS``):

- ``snowmiku_plush``: COLMAP, 97 photos 800×600, initialised from its 25,784 SfM points;
- ``fox``: ``transforms.json``, 67 frames 450×800, no points (random initialisation in the scene bounds).

Both at ``-r 2`` with ``--eval`` (every 8th image held out) and a fixed seed. Each lands in
``$SPLATPRESS_FIXTURES/<name>/`` (default ``~/.cache/splatpress/fixtures/<name>/``) as an INRIA model folder
(``point_cloud/iteration_N/point_cloud.ply``, ``cameras.json``, ``cfg_args``, ``train_log.json``) plus
``fixture.json``, the settings and results. A cached fixture whose settings match is reused, not retrained.

Benchmarks locate a fixture with :func:`fixture_dir` (``from make_fixtures import fixture_dir`` from another
script in this folder). Run: ``python -m benchmarks.make_fixtures [--only fox] [--force]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
ITERATIONS = 4000
RESOLUTION = 2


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


def fixture_dir(name: str, require: bool = True) -> Path:
    """The model folder of fixture ``name``; with ``require``, a clear error if it has not been trained yet."""
    path = cache_root() / name
    if require and not (path / "fixture.json").is_file():
        raise FileNotFoundError(f"fixture {name!r} not found in {path}: run python -m benchmarks.make_fixtures")
    return path


def _settings(fx: Fixture, data_root: Path, iterations: int) -> dict:
    return {"name": fx.name, "source": str((data_root / fx.source).resolve()), "resolution": RESOLUTION,
            "eval": True, "iterations": iterations, "seed": fx.seed}


def make_fixture(fx: Fixture, data_root: Path, iterations: int, force: bool, progress: bool) -> dict:
    """Train (or reuse) one fixture; returns its ``fixture.json`` content."""
    from splatpress.train import train

    out = cache_root() / fx.name
    settings = _settings(fx, data_root, iterations)
    meta_path = out / "fixture.json"
    if meta_path.is_file() and not force:
        meta = json.loads(meta_path.read_text())
        if meta.get("settings") == settings:
            meta["cached"] = True
            return meta
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    result = train(settings["source"], out, resolution=RESOLUTION, iterations=iterations, eval_split=True,
                   seed=fx.seed, progress=progress)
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
    args = parser.parse_args(argv)
    chosen = [f for f in FIXTURES if not args.only or f.name in args.only]
    rows = []
    for fx in chosen:
        print(f"== {fx.name}: -r {RESOLUTION} --eval --iterations {args.iterations} --seed {fx.seed} "
              f"-> {cache_root() / fx.name}", flush=True)
        meta = make_fixture(fx, args.data, args.iterations, args.force, not args.quiet)
        rows.append(meta)
        print(f"   {'cached' if meta['cached'] else 'trained'}: test PSNR {meta['test_psnr']:.2f} dB, "
              f"SSIM {meta['test_ssim']:.4f}, {meta['splats']:,} splats, wall {meta['wall_seconds'] / 60:.1f} min "
              f"(CPU {meta['cpu_seconds'] / 60:.1f} min)", flush=True)
    print()
    print(f"{'fixture':<16} {'iters':>6} {'test PSNR':>10} {'SSIM':>7} {'splats':>9} {'wall min':>9} {'CPU min':>8}")
    for m in rows:
        print(f"{m['settings']['name']:<16} {m['settings']['iterations']:>6} {m['test_psnr']:>10.2f} "
              f"{m['test_ssim']:>7.4f} {m['splats']:>9,} {m['wall_seconds'] / 60:>9.1f} {m['cpu_seconds'] / 60:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
