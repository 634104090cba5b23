"""SPZ (Niantic) written and read: against bytes of the reference's own test file, against PlayCanvas
splat-transform (an independent reader and writer, through the reference library's WebAssembly build), against
forged and truncated files, and through the command line."""

from __future__ import annotations

import gzip
import math
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from splatpress.app.example import example_scene, make_example
from splatpress.cameras import look_at
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.spz import (
    MAGIC,
    REFERENCE_SH_BITS,
    decode_spz,
    encode_spz,
    encoded_size,
    pixel_bits,
    position_bits,
    read_header,
    sh_bits_used,
    sh_zero_threshold,
    spz_round_trip,
)
from splatpress.codec.targets import SPZ_PIXEL_ERROR, SPZ_SH_BITS, SpzTarget
from splatpress.errors import SplatpressError
from splatpress.io.ply import read_ply, write_ply
from splatpress.scene import GaussianScene

ROOT = Path(__file__).resolve().parents[1]
SPLAT_TRANSFORM = ROOT / "benchmarks" / "node" / "node_modules" / ".bin" / "splat-transform"


def _fixture_scene() -> GaussianScene:
    """The four splats of splat-transform's ``minimal-v3.spz`` (SH degree 0, identity rotations), with the values
    its bytes decode to: positions (−1, 0, 1), (0, 0, 1), (−1, 0, 0), (0, 0, 0); opacity byte 0xe6; colour
    bytes 0x69 / 0x96 / 0x80; log-scale byte 0x7b."""
    means = np.array([[-1, 0, 1], [0, 0, 1], [-1, 0, 0], [0, 0, 0]], np.float32)
    a = 0xE6 / 255.0
    dc = lambda b: (b / 255.0 - 0.5) / 0.15  # noqa: E731
    colours = np.array([[dc(0x69), dc(0x69), dc(0x80)], [dc(0x96), dc(0x69), dc(0x80)],
                        [dc(0x69), dc(0x96), dc(0x80)], [dc(0x96), dc(0x96), dc(0x80)]], np.float32)
    return GaussianScene(means, np.full((4, 3), 0x7B / 16.0 - 10.0, np.float32), np.tile([1, 0, 0, 0], (4, 1)),
                         np.full(4, math.log(a / (1 - a)), np.float32), colours[:, None, :])


def test_blocks_are_the_reference_files_bytes() -> None:
    """Our v3 blocks of those four splats are, byte for byte, the blocks of the reference-written test file (as
    read by hand from its gunzipped bytes); v2 writes the identity rotation as 80 80 80."""
    scene = _fixture_scene()
    raw = gzip.decompress(encode_spz(scene, 3))
    assert raw[:16] == bytes.fromhex("4e475350 03000000 04000000 00 0c 00 00".replace(" ", ""))
    body = raw[16:]
    positions = bytes.fromhex("00f0ff000000001000" "000000000000001000" "00f0ff000000000000" "000000000000000000")
    assert body[:36] == positions
    assert body[36:40] == bytes.fromhex("e6e6e6e6")
    assert body[40:52] == bytes.fromhex("696980" "966980" "699680" "969680")
    assert body[52:64] == bytes([0x7B]) * 12
    assert body[64:80] == bytes.fromhex("000000c0") * 4
    assert len(body) == 80
    v2 = gzip.decompress(encode_spz(scene, 2))
    assert v2[16 + 64:16 + 76] == bytes.fromhex("808080") * 4


def test_v4_layout() -> None:
    """Version 4: the 32-byte plain header (5 streams without SH), the table of contents, the zstd frames."""
    data = encode_spz(_fixture_scene(), 4)
    magic, version, n, degree, bits, flags, streams, toc = struct.unpack_from("<IIIBBBBI", data)
    assert (magic, version, n, degree, bits, flags, streams, toc) == (MAGIC, 4, 4, 0, 12, 0, 5, 32)
    sizes = [struct.unpack_from("<QQ", data, 32 + 16 * k) for k in range(5)]
    assert [raw for _, raw in sizes] == [36, 4, 12, 12, 16]
    assert 32 + 16 * 5 + sum(comp for comp, _ in sizes) == len(data)
    assert read_header(data)[1] == read_header(encode_spz(_fixture_scene(), 3))[1]


@pytest.mark.parametrize("version", [2, 3, 4])
def test_round_trip_within_the_format_steps(version: int) -> None:
    """Each attribute comes back within half of its quantization step, and quantizing again changes nothing."""
    scene = example_scene(2000, seed=3)
    back, header = decode_spz(encode_spz(scene, version))
    assert (header.version, header.num_points, header.sh_degree) == (version, 2000, 3)
    assert np.abs(back.means - scene.means).max() <= 0.5 / 4096 + 1e-7
    assert np.abs(back.log_scales - scene.log_scales).max() <= 0.5 / 16 + 1e-6
    assert np.abs(back.opacities - scene.opacities).max() <= 0.5 / 255 + 1e-6
    assert np.abs(back.sh[:, 0] - scene.sh[:, 0]).max() <= 0.5 / (255 * 0.15) + 1e-6
    ac = scene.sh[:, 1:]
    inside = np.abs(ac) < 0.9  # the byte range ends at 127/128
    err = np.abs(back.sh[:, 1:] - ac)
    assert err[:, :3][inside[:, :3]].max() <= 4.5 / 128 and err[:, 3:][inside[:, 3:]].max() <= 8.5 / 128
    q = scene.quats / np.linalg.norm(scene.quats, axis=1, keepdims=True)
    angle = 2 * np.arccos(np.clip(np.abs(np.sum(q * back.quats, axis=1)), 0, 1))
    # v2 keeps x, y, z at 8 bits and rebuilds w = √(1 − |xyz|²): coarse where w is near 0 (why v3 exists)
    assert angle.max() < (0.25 if version == 2 else 0.005)
    # quantizing again changes no value, but for a rotation whose two largest components are within a step: its
    # rebuilt largest may come out the smaller, and the other is then dropped (within one step of the first)
    again = decode_spz(encode_spz(back, version))[0]
    for name in ("means", "log_scales", "opacity_logits", "sh"):
        assert np.array_equal(getattr(again, name), getattr(back, name)), name
    moved = np.any(again.quats != back.quats, axis=1)
    assert moved.mean() < 0.01
    assert np.all(np.abs(np.sum(again.quats * back.quats, axis=1)) > np.cos(0.005 / 2))
    assert encode_spz(scene, version) == encode_spz(scene, version)


def test_v3_and_v4_hold_the_same_scene() -> None:
    """v3 and v4 share every quantization (v4 changes the container: a plain header and one zstd frame per block
    instead of one gzip stream), so a scene reads back the same from both, and the encoder's steps, which quantize
    through the format, are the same for both versions."""
    scene = example_scene(3000, seed=5)
    v3, v4 = (decode_spz(encode_spz(scene, v))[0] for v in (3, 4))
    for name in ("means", "log_scales", "quats", "opacity_logits", "sh"):
        assert np.array_equal(getattr(v3, name), getattr(v4, name)), name
    assert read_header(encode_spz(scene, 3))[1] == read_header(encode_spz(scene, 4))[1]  # the same six blocks


def test_positions_take_fewer_bits_when_far_and_never_wrap() -> None:
    assert position_bits(np.array([[2047.9, 0, 0]], np.float32)) == 12
    assert position_bits(np.array([[3000.0, 0, -5000.0]], np.float32)) == 10
    scene = example_scene(50, seed=1)
    scene.means[:] += np.float32(6000.0)
    back, header = decode_spz(encode_spz(scene, 3))
    assert header.fractional_bits == 10 and np.abs(back.means - scene.means).max() <= 0.5 / 1024 + 1e-3
    scene.means[0, 0] = 1e7
    with pytest.raises(SplatpressError, match="beyond the format's range"):
        encode_spz(scene, 3)


def test_pixel_bits_is_the_fewest_bits_within_the_pixel_error() -> None:
    """Against a direct scan: the fewest bits b ≤ 12 whose largest error √3/2·2⁻ᵇ, at ``distance`` through a focal
    length of ``focal`` pixels, is at most the error asked; 12 when no camera says otherwise."""
    for distance, focal, px in [(2.92, 596.0, 0.25), (2.5, 662.0, 0.25), (0.01, 5000.0, 0.1), (1e4, 10.0, 1.0),
                                (3.0, 300.0, 0.5)]:
        scan = next((b for b in range(13) if math.sqrt(3) / 2 * 2.0**-b * focal / distance <= px), 12)
        assert pixel_bits(distance, focal, px) == scan
    assert pixel_bits(2.92, 596.0, 0.5) == 9  # fox's median splat at its training cameras
    assert pixel_bits(0.0, 596.0, 0.25) == pixel_bits(float("nan"), 596.0, 0.25) == 12


@pytest.mark.parametrize("sh_bits", [REFERENCE_SH_BITS, SPZ_SH_BITS, (8, 8, 8), (3, 6, 2)])
def test_sh_bytes_keep_each_degrees_bits(sh_bits: tuple[int, int, int]) -> None:
    """Each degree's AC bytes are the nearest multiple of its bucket 2^(8−bits) to round(128·v) + 128 (halves up,
    clamped to 255), computed here value by value; every value below :func:`sh_zero_threshold` in magnitude is
    written as the zero byte, and no positive value above it at the finest degree (the bucket is one unit wider
    below zero: round(128·v) in −b/2 … b/2 − 1)."""
    rng = np.random.default_rng(9)
    scene = example_scene(300, seed=8)
    scene.sh[:, 1:] = rng.uniform(-0.3, 0.3, scene.sh[:, 1:].shape).astype(np.float32)
    raw = gzip.decompress(encode_spz(scene, 3, sh_bits=sh_bits))
    n = scene.num_splats
    got = np.frombuffer(raw[-45 * n:], np.uint8).reshape(n, 15, 3)
    for k in range(15):
        degree = 1 if k < 3 else 2 if k < 8 else 3
        bucket = 2 ** (8 - sh_bits[degree - 1])
        for v, byte in zip(scene.sh[:, 1 + k].ravel()[:40], got[:, k].ravel()[:40], strict=True):
            q = math.floor(abs(float(np.float32(v) * np.float32(128.0))) + 0.5) * (1 if v >= 0 else -1) + 128
            want = min(255, (q + bucket // 2) // bucket * bucket)
            assert byte == want, (k, v)
    t = sh_zero_threshold(sh_bits)
    finest = np.array([1, 2, 3])[np.argmax(sh_bits)]
    lo = {1: 0, 2: 3, 3: 8}[finest]
    grid = np.linspace(-0.2, 0.2, 40001, dtype=np.float32)
    probe = example_scene(grid.size, seed=1)
    probe.sh[:, 1:] = 0.0
    probe.sh[:, 1 + lo, 0] = grid
    written = np.frombuffer(gzip.decompress(encode_spz(probe, 3, sh_bits=sh_bits))[-45 * grid.size:],
                            np.uint8).reshape(-1, 15, 3)[:, lo, 0]
    assert np.all(written[np.abs(grid) < t] == 128) and not np.any(written[grid >= t + 1e-6] == 128)


@pytest.mark.parametrize("sh_bits", [REFERENCE_SH_BITS, SPZ_SH_BITS, (8, 8, 8), (3, 6, 2)])
def test_the_sh_bits_are_read_back_from_the_bytes(sh_bits: tuple[int, int, int], tmp_path: Path) -> None:
    """:func:`sh_bits_used` finds the bits each degree was written at, and ``info`` prints them; a degree whose
    coefficients are all zero says so."""
    scene = example_scene(400, seed=12)
    scene.sh[:, 1:] = np.random.default_rng(3).uniform(-0.6, 0.6, scene.sh[:, 1:].shape).astype(np.float32)
    data = encode_spz(scene, 3, sh_bits=sh_bits)
    assert sh_bits_used(read_header(data)[1][5], 400, 3) == sh_bits
    scene.sh[:, 9:] = 0.0
    assert sh_bits_used(read_header(encode_spz(scene, 3, sh_bits=sh_bits))[1][5], 400, 3) == (*sh_bits[:2], None)
    (tmp_path / "x.spz").write_bytes(data)
    info = _cli("info", "x.spz", cwd=tmp_path)
    assert info.returncode == 0, info.stderr
    assert f"degree 1 {sh_bits[0]} bits, degree 2 {sh_bits[1]} bits, degree 3 {sh_bits[2]} bits" in info.stdout


def test_target_chooses_position_bits_from_its_cameras() -> None:
    """The target's bits are :func:`pixel_bits` at the median splat's distance to its nearest camera and the
    cameras' median focal length; the file holds them, and every position is within half a step."""
    scene = example_scene(400, seed=3)
    cams = [look_at(np.array([0.0, 0.0, -d]), np.zeros(3), np.array([0.0, -1.0, 0.0]), 400, 300,
                    math.radians(60.0))
            for d in (6.0, 9.0, 12.0)]
    target = SpzTarget(3, cams)
    distance = np.median(np.min([np.linalg.norm(scene.means - c.center, axis=1) for c in cams], axis=0))
    bits = target.fractional_bits(scene)
    assert bits == pixel_bits(float(distance), cams[0].fx, SPZ_PIXEL_ERROR) and bits < 12
    written = target.write(scene)
    header = read_header(written.data)[0]
    assert header.fractional_bits == bits
    assert np.abs(written.decoded.means - scene.means).max() <= 0.5 / 2**bits + 1e-6
    assert SpzTarget(3).fractional_bits(scene) == 12 and SpzTarget.reference(3).fractional_bits(scene) == 12
    assert target.size(scene) == encoded_size(scene, 3, bits, SPZ_SH_BITS) >= len(written.data)
    assert SpzTarget.reference().ac_pf == pytest.approx(128 / 7) == SpzTarget().ac_pf


def _forgeries(good: bytes) -> list[bytes]:
    rng = np.random.default_rng(7)
    out = [good[:k] for k in (0, 1, 3, 10, 16, 31, 40, len(good) // 2, len(good) - 1)]
    for _ in range(150):
        b = bytearray(good)
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
        out.append(bytes(b))
    return out


@pytest.mark.parametrize("version", [3, 4])
def test_forged_files_raise_only_corrupt_file_error(version: int) -> None:
    """Truncations and random byte changes: a :class:`CorruptFileError` or a scene of the header's size, never
    another exception; a header claiming a billion splats in a small file is refused before any allocation."""
    good = encode_spz(example_scene(300, seed=2), version)
    for data in _forgeries(good):
        try:
            scene, header = decode_spz(data)
        except CorruptFileError:
            continue
        assert scene.num_splats == header.num_points
    huge = struct.pack("<IIIBBBB", MAGIC, 3, 1 << 30, 0, 12, 0, 0)
    with pytest.raises(CorruptFileError, match="claims"):
        decode_spz(gzip.compress(huge + bytes(1000)))
    v4 = bytearray(encode_spz(_fixture_scene(), 4))
    v4[8:12] = struct.pack("<I", 1 << 30)
    with pytest.raises(CorruptFileError, match="claims"):
        decode_spz(bytes(v4))
    with pytest.raises(CorruptFileError, match="after the last stream"):
        decode_spz(encode_spz(_fixture_scene(), 4) + b"x")


def test_target_quantizes_only_the_named_classes() -> None:
    scene = example_scene(500, seed=4)
    q = spz_round_trip(scene)
    out = SpzTarget().quantize(scene, ("scale", "rotation"))
    assert np.array_equal(out.log_scales, q.log_scales) and np.array_equal(out.quats, q.quats)
    assert np.array_equal(out.means, scene.means) and np.array_equal(out.sh, scene.sh)
    assert np.array_equal(out.opacity_logits, scene.opacity_logits)


def _splat_transform() -> Path:
    if not SPLAT_TRANSFORM.exists() or shutil.which("node") is None:
        pytest.skip("splat-transform not installed (npm ci in benchmarks/node; .ci/web does it)")
    return SPLAT_TRANSFORM


def _run(cmd: list[str], cwd: Path) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


def _same_splats(a: GaussianScene, b: GaussianScene) -> None:
    np.testing.assert_allclose(a.means, b.means, atol=1e-6)
    np.testing.assert_allclose(a.log_scales, b.log_scales, atol=1e-6)
    np.testing.assert_allclose(a.opacities, b.opacities, atol=1e-6)
    np.testing.assert_allclose(a.sh, b.sh, atol=1e-6)
    sign = np.where(np.sum(a.quats * b.quats, axis=1) < 0, -1.0, 1.0)[:, None]  # q and −q: one rotation
    np.testing.assert_allclose(a.quats, sign * b.quats, atol=1e-6)


@pytest.mark.parametrize(("version", "bits", "sh_bits"), [(2, 12, REFERENCE_SH_BITS), (3, 12, REFERENCE_SH_BITS),
                                                           (4, 12, REFERENCE_SH_BITS), (3, 9, SPZ_SH_BITS),
                                                           (4, 7, (8, 6, 4))])
def test_splat_transform_reads_our_files(tmp_path: Path, version: int, bits: int,
                                         sh_bits: tuple[int, int, int]) -> None:
    """splat-transform (3.10.2, the reference library's WebAssembly build) reads our file to the splats we
    decode (to float32 rounding), at the reference's quantization and at the writer's own choices of position
    and SH bits."""
    exe = _splat_transform()
    scene = example_scene(1500, seed=5)
    (tmp_path / "ours.spz").write_bytes(encode_spz(scene, version, fractional_bits=bits, sh_bits=sh_bits))
    assert read_header((tmp_path / "ours.spz").read_bytes())[0].fractional_bits == bits
    _run([str(exe), "-w", "ours.spz", "theirs.ply"], tmp_path)
    _same_splats(read_ply(tmp_path / "theirs.ply"), decode_spz((tmp_path / "ours.spz").read_bytes())[0])


@pytest.mark.parametrize("version", [3, 4])
def test_we_read_splat_transforms_files(tmp_path: Path, version: int) -> None:
    """splat-transform's SPZ of a ply holds exactly the blocks we write for that ply, so we read it to the same
    scene our own file decodes to."""
    exe = _splat_transform()
    scene = example_scene(1500, seed=6)
    write_ply(scene, tmp_path / "in.ply")
    _run([str(exe), "-w", "in.ply", "theirs.spz", "--spz-version", str(version)], tmp_path)
    theirs = (tmp_path / "theirs.spz").read_bytes()
    header, blocks = read_header(theirs)
    assert (header.version, header.num_points) == (version, 1500)
    assert blocks == read_header(encode_spz(read_ply(tmp_path / "in.ply"), version))[1]


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), *sys.path])}
    return subprocess.run([sys.executable, "-m", "splatpress", *args], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=900)


def test_cli_writes_and_reads_spz(tmp_path: Path) -> None:
    """``compress -o X.spz`` (the codec step only: a conversion), then ``info``, ``decompress`` and a bad file."""
    model = make_example(tmp_path / "ex", num_splats=800, num_views=4, width=48, height=36, show_progress=False)
    proc = _cli("compress", "-q", "--no-cull", "--no-compact", "-m", str(model / "model"), "-o", "out.spz",
                cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = (tmp_path / "out.spz").read_bytes()
    assert data[:2] == b"\x1f\x8b" and read_header(data)[0].version == 3
    info = _cli("info", "out.spz", cwd=tmp_path)
    assert info.returncode == 0 and "SPZ v3" in info.stdout and "800" in info.stdout
    proc = _cli("decompress", "out.spz", "-o", "back.ply", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    back = read_ply(tmp_path / "back.ply")
    ref = decode_spz(data)[0]
    assert np.array_equal(back.means, ref.means) and np.array_equal(back.sh, ref.sh)
    (tmp_path / "bad.spz").write_bytes(data[: len(data) // 2])
    bad = _cli("decompress", "bad.spz", "-o", "bad.ply", cwd=tmp_path)
    assert bad.returncode != 0 and "bad.spz" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "bad.ply").exists()
    # the positions' bits come from the model's cameras; --spz-reference writes as the reference library does
    from splatpress.io.model_folder import load_model

    loaded = load_model(model / "model")
    assert loaded.cameras
    assert read_header(data)[0].fractional_bits == SpzTarget(3, loaded.cameras).fractional_bits(loaded.scene)
    proc = _cli("compress", "-q", "--no-cull", "--no-compact", "--spz-reference", "-m", str(model / "model"),
                "-o", "ref.spz", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "ref.spz").read_bytes() == encode_spz(loaded.scene, 3)


def test_encoder_writes_spz_with_spz_quantization(tmp_path: Path) -> None:
    """The encoder for an SPZ target: every quantization step is SPZ's, the last step's numbers are the real
    file's (its bytes, its decoded scene, its PSNR), and the same input gives the same file."""
    from splatpress.encoder import EncoderSettings, compress_scene
    from splatpress.evaluate.views import evaluate_scene
    from splatpress.io.dataset import load_dataset
    from splatpress.io.model_folder import load_model

    ex = make_example(tmp_path / "ex", num_splats=1200, num_views=10, width=64, height=48, show_progress=False)
    model = load_model(ex / "model")
    ds = load_dataset(ex / "data", resolution=1, eval_split=True, load_images=True)
    refs = [(v.camera, v.image) for v in ds.train]
    test = [(v.camera, v.image) for v in ds.test]
    settings = EncoderSettings(iterations=2, final_iterations=1, dmse_max=2e-8)
    written, report = compress_scene(model.scene, refs, test, None, settings, progress=False, target=SpzTarget())
    names = [s.name for s in report.steps]
    assert names[0] == "input (written as SPZ)" and names[-1].startswith("write SPZ v3")
    assert "quantize SH" in names and any(n.startswith("SH compaction") for n in names)
    last = report.steps[-1]
    assert last.bytes == len(written.data) and written.data[:2] == b"\x1f\x8b"
    decoded = decode_spz(written.data)[0]
    assert np.array_equal(decoded.means, written.decoded.means) and np.array_equal(decoded.sh, written.decoded.sh)
    psnr = evaluate_scene(decoded, ds.test, use_lpips=False, progress=False).mean("psnr")
    assert psnr == pytest.approx(last.psnr, abs=1e-9)
    # the scene the final colour refit saw was already SPZ-quantized: writing it moved nothing but positions
    assert abs(report.steps[-2].psnr - last.psnr) < 0.05
    assert report.settings["format"] == "spz"
    again, _ = compress_scene(model.scene, refs, test, None, settings, progress=False, target=SpzTarget())
    assert again.data == written.data
