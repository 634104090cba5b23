"""The AC coefficients as a codebook (vector quantization) against today's scalar path: bits per splat and test dB.

After compaction most AC coefficients are zero, and the scalar path codes what is left as integers of Eq. 8.2
(q = ⌊½ + v·PF⌋) through zstd. The alternative, as C3DGS (Niedermayr et al., "Compressed 3D Gaussian Splatting
for Accelerated Novel View Synthesis") and Self-Organizing Gaussians do for the SH, is a codebook of K vectors
(the 3·(M−1) AC coefficients of a splat) and one index per splat. Here, per fixture, the scene of ``compress`` at
its defaults (decoded from its ``.splatpress`` file, so compacted and quantized as the file holds it):

- scalar: the AC stream of that file as it is, and the scene re-encoded with the AC PF halved and quartered (no
  refit): bytes of the AC class (the container's own zstd frames, :func:`splatpress.codec.files.class_sizes`);
- VQ at K = 256 … 4096: the splats with a non-zero AC vector get the nearest of K centroids of an
  importance-weighted k-means (Lloyd's iterations from a weighted k-means++ seeding; the weight of a splat is its
  contribution Σ T·α over the training cameras, Eq. 5.2, as compaction weighs its observations), the others stay
  zero. Bytes: zstd-22 of the codebook quantized at the file's AC PF (int16), of the indices (uint8 below 257
  entries, else uint16) and of the zero flags packed as bits, in the file's splat order.

Each row gives AC bits per splat, test PSNR (held-out views, the fixture's resolution) and the change against
the file as written. No colour refit runs after the change: this measures the quantizers alone. Writes
``benchmarks/results/sh_vq_study.{json,md}``.

Run: ``python -m benchmarks.sh_vq_study --files fox=FILE.splatpress snowmiku_plush=FILE.splatpress`` (the
``compress`` outputs at the defaults; a fixture without a file is compressed first, minutes); ``--smoke``: the
smoke fixture with 2 culling iterations and K up to 64, in seconds.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import zstandard

from benchmarks.make_fixtures import fixture_resolution, fixture_source
from benchmarks.results_io import relative, write_results
from benchmarks.spz_precision import add_fixture_file_arguments, fixture_files
from splatpress import codec
from splatpress.codec.files import class_sizes
from splatpress.evaluate.views import evaluate_scene
from splatpress.io.dataset import load_dataset
from splatpress.scene import GaussianScene
from splatpress.stages import observations

CODEBOOK_SIZES = (256, 1024, 4096)
SMOKE_SIZES = (16, 64)
PF_FACTORS = (0.5, 0.25)
ITERATIONS = 10
CHUNK = 4096


def _zstd(data: bytes) -> int:
    return len(zstandard.ZstdCompressor(level=22).compress(data))


def nearest(x: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Index of the nearest centroid (squared L2) of every row of ``x``, in chunks of rows; ties to the lowest."""
    c2 = np.einsum("ij,ij->i", centroids, centroids)
    out = np.empty(x.shape[0], np.int64)
    for s in range(0, x.shape[0], CHUNK):
        block = x[s:s + CHUNK]
        d = c2[None, :] - 2.0 * block @ centroids.T
        out[s:s + CHUNK] = np.argmin(d, axis=1)
    return out


def weighted_kmeans(x: np.ndarray, w: np.ndarray, k: int, iterations: int = ITERATIONS,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Lloyd's k-means of the rows of ``x`` with weights ``w``, from the k-means++ seeding of Arthur and
    Vassilvitskii ("k-means++: The Advantages of Careful Seeding") with each row's probability also ∝ its weight
    (seeded): each iteration assigns every row to its nearest centroid and moves each centroid to the weighted
    mean of its rows (an empty one keeps its place). Returns (centroids, assignment)."""
    k = min(k, x.shape[0])
    rng = np.random.default_rng(seed)
    chosen = [int(rng.choice(x.shape[0], p=w / w.sum()))]
    d2 = ((x - x[chosen[0]]) ** 2).sum(axis=1)
    for _ in range(1, k):
        p = w * d2
        if p.sum() <= 0:
            break
        chosen.append(int(rng.choice(x.shape[0], p=p / p.sum())))
        d2 = np.minimum(d2, ((x - x[chosen[-1]]) ** 2).sum(axis=1))
    centroids = x[chosen].copy()
    for _ in range(iterations):
        assign = nearest(x, centroids)
        mass = np.bincount(assign, weights=w, minlength=len(centroids))
        sums = np.zeros_like(centroids)
        np.add.at(sums, assign, x * w[:, None])
        moved = mass > 0
        centroids[moved] = sums[moved] / mass[moved, None]
    return centroids, nearest(x, centroids)


def importance(scene: GaussianScene, cameras, progress: bool) -> np.ndarray:
    """Each splat's contribution Σ T·α over ``cameras`` (Eq. 5.2, in pixels): the precision classes' importance."""
    return observations.importance(scene, cameras, progress, desc="contributions")


def run_fixture(name: str, file: Path, sizes: tuple[int, ...], progress: bool) -> dict:
    data = file.read_bytes()
    encoded_header = codec.read_header(data)
    params = codec.params_of(encoded_header)
    scene = codec.decode(data)
    n = scene.num_splats
    ds = load_dataset(fixture_source(name), resolution=fixture_resolution(name), eval_split=True, load_images=True)
    views = ds.test
    cameras = [v.camera for v in ds.train]  # at the fixture's resolution, as culling and compaction see them

    def psnr(s: GaussianScene) -> float:
        return evaluate_scene(s, views, use_lpips=False, progress=False).mean("psnr")

    def ac_bytes(header) -> int:
        serialized, compressed = class_sizes(header)["ac"]
        if compressed is None:
            raise SystemExit(f"{file}: one zstd frame for all streams, so the AC class has no size of its own")
        return int(compressed)

    base_psnr = psnr(scene)
    base_ac = ac_bytes(encoded_header)
    rows = [{"variant": f"scalar, AC PF {params.ac_pf:g} (the file)", "ac_bytes": base_ac, "psnr": base_psnr}]
    for f in PF_FACTORS:
        p = replace(params, ac_pf=params.ac_pf * f)
        enc = codec.encode_scene(scene, cameras, p)
        rows.append({"variant": f"scalar, AC PF {p.ac_pf:g}", "ac_bytes": ac_bytes(enc.header),
                     "psnr": psnr(enc.decoded)})
    ac = scene.sh[:, 1:, :].reshape(n, -1).astype(np.float64)
    live = np.flatnonzero(np.any(ac != 0.0, axis=1))
    weights = importance(scene, cameras, progress)[live]
    flags = np.packbits(np.any(ac != 0.0, axis=1)).tobytes()
    for k in sizes if live.size else ():  # SH degree 0, or every AC vector zero: nothing to code
        centroids, assign = weighted_kmeans(ac[live], weights + 1e-12, k)
        q = np.floor(0.5 + centroids * params.ac_pf).astype(np.int16)
        book = q.astype(np.float64) / params.ac_pf
        index = assign.astype(np.uint8 if len(centroids) <= 256 else np.uint16)
        size = _zstd(q.tobytes()) + _zstd(index.tobytes()) + _zstd(flags)
        out = scene.copy()
        vq = np.zeros_like(ac)
        vq[live] = book[assign]
        out.sh[:, 1:, :] = vq.reshape(n, -1, 3).astype(np.float32)
        rows.append({"variant": f"VQ, K = {len(centroids):,}", "ac_bytes": size, "psnr": psnr(out),
                     "codebook_bytes": _zstd(q.tobytes()), "index_bytes": _zstd(index.tobytes()),
                     "flag_bytes": _zstd(flags)})
    for r in rows:
        r["ac_bits_per_splat"] = 8.0 * r["ac_bytes"] / n
        r["db_change"] = r["psnr"] - base_psnr
        print(f"{name}: {r['variant']}: AC {r['ac_bits_per_splat']:.2f} bits/splat, {r['psnr']:.3f} dB "
              f"({r['db_change']:+.3f})", flush=True)
    return {"fixture": name, "file": relative(file), "splats": n, "nonzero_ac_splats": int(live.size),
            "file_bits_per_splat": 8.0 * len(data) / n, "test_views": len(views), "rows": rows}


def markdown(results: dict) -> str:
    """One table per fixture: AC bits per splat and test PSNR of each variant."""
    out = []
    for fx in results["fixtures"]:
        out += [f"## {fx['fixture']}", "",
                f"{fx['splats']:,} splats ({fx['nonzero_ac_splats']:,} with a non-zero AC vector), "
                f"{fx['file_bits_per_splat']:.1f} bits per splat in the file, {fx['test_views']} test views.", "",
                "| variant | AC bits/splat | test PSNR (dB) | dB change |", "|---|--:|--:|--:|"]
        out += [f"| {r['variant']} | {r['ac_bits_per_splat']:.2f} | {r['psnr']:.3f} | {r['db_change']:+.3f} |"
                for r in fx["rows"]]
        out.append("")
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_fixture_file_arguments(parser, "the smoke fixture, small codebooks (seconds)")
    parser.add_argument("-q", "--quiet", action="store_true")
    args = parser.parse_args()
    sizes = SMOKE_SIZES if args.smoke else CODEBOOK_SIZES
    fixtures = [run_fixture(name, file, sizes, not args.quiet and not args.smoke)
                for name, file in fixture_files(args)]
    results = {"codebook_sizes": list(sizes), "iterations": ITERATIONS, "fixtures": fixtures}
    path = write_results("sh_vq_study", results, markdown(results), smoke=args.smoke)
    print(f"results: {relative(path)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
