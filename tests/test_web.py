"""The JavaScript decoder and the viewer page against the Python decoder and renderer.

Node runs ``web/`` (after ``npm ci`` there) and headless Chromium (Debian's ``/usr/bin/chromium``, software GL) the
page; ``.ci/web`` installs both. Without them the tests skip, except under CI, where a missing tool fails.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import threading
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from plyfile import PlyData, PlyElement

from splatpress import codec
from splatpress.codec import container
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.streams import CONTEXT_CODED, SPARSE
from splatpress.io.ply import scene_to_ply_array
from splatpress.stages.observations import importance

ROOT = Path(__file__).resolve().parents[1]
WEB = ROOT / "web"
CHROMIUM = Path(os.environ.get("CHROMIUM", "/usr/bin/chromium"))
SCREENSHOT = ROOT / "docs" / "viewer.png"
#: Mutated files compared; each decoded by both decoders.
MUTATIONS = 600


def _need(ok: bool, what: str) -> None:
    if not ok:
        if os.environ.get("CI"):
            pytest.fail(f"{what} is missing (.ci/web installs it)")
        pytest.skip(f"{what} is missing (run .ci/web)")


@pytest.fixture(scope="module")
def node() -> str:
    exe = shutil.which("node")
    _need(exe is not None, "node")
    _need((WEB / "node_modules" / "zstddec").is_dir(), "web/node_modules (npm ci in web/)")
    return str(exe)


@pytest.fixture(scope="module")
def chromium(node: str) -> Path:
    _need(CHROMIUM.is_file(), str(CHROMIUM))
    _need((WEB / "node_modules" / "puppeteer-core").is_dir(), "puppeteer-core (npm ci in web/)")
    return CHROMIUM


#: Splats of the browser tests' scene: the README example's procedural scene, smaller.
EXAMPLE_SPLATS = 6000


@pytest.fixture(scope="session")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The README example's scene (``splatpress.app.example``: sphere, ring and disc in flat splats of SH degree 3) at
    6,000 splats, encoded with 8 of its cameras carried, in seconds. Its SH bands 2 and 3 are zeroed, and band 1
    on two splats in three, as energy compaction leaves a scene, so the encoder picks the sparse layouts for the
    lighting as on a compressed scene (the README example itself, culled and compacted, is checked by
    ``python -m benchmarks.web_decode --example``)."""
    from splatpress.app.example import example_cameras, example_scene

    scene = example_scene(EXAMPLE_SPLATS, seed=0)
    rng = np.random.default_rng(0)
    sh = scene.sh.copy()
    sh[:, 4:] = 0.0
    sh[rng.random(len(sh)) < 2 / 3, 1:4] = 0.0
    scene = type(scene)(scene.means, scene.log_scales, scene.quats, scene.opacity_logits, sh)
    cameras = example_cameras(8)
    encoded = codec.encode_scene(scene, cameras, carry_cameras=cameras)
    layouts = codec.read_header(encoded.data).layouts
    assert layouts[-1] & (SPARSE | CONTEXT_CODED)  # the AC stream sparse or context-coded, as after compaction
    out = tmp_path_factory.mktemp("web-example") / "scene.splatpress"
    out.write_bytes(encoded.data)
    return out


def _ply_bytes(scene) -> bytes:
    out = io.BytesIO()
    PlyData([PlyElement.describe(scene_to_ply_array(scene), "vertex")], text=False, byte_order="<").write(out)
    return out.getvalue()


def _python_result(data: bytes, name: str) -> tuple[bool, str | None, str | None, str]:
    """(accepted, sha256 of the ply, sha256 of the decompressed streams and cameras or None, message)."""
    try:
        header = codec.read_header(data, name)
        raw = [bytes(s) for s in container.read_streams(data, header, name)]
        raw.append(container.read_cameras_frame(data, header, name) or b"")
        streams = hashlib.sha256(b"".join(raw)).hexdigest()
    except CorruptFileError:
        streams = None
    try:
        scene = codec.decode(data, name)
        codec.decode_cameras(data, name)
    except CorruptFileError as exc:
        return False, None, streams, str(exc)
    return True, hashlib.sha256(_ply_bytes(scene)).hexdigest(), streams, ""


def _decode_many(node: str, folder: Path) -> dict[str, dict]:
    out = subprocess.run([node, str(WEB / "test" / "decode_many.mjs"), str(folder)], capture_output=True, text=True,
                         check=True, timeout=600).stdout
    return {r["file"]: r for r in map(json.loads, out.splitlines())}


def test_seed_files_decode_to_the_same_ply(node: str, tmp_path: Path) -> None:
    """Every shape of file the format has (SH 0–3, both framings, every layout, with and without cameras): the
    JavaScript decoder's ply has the bytes of the Python decoder's."""
    sys.path.insert(0, str(ROOT / "tests"))
    from tests.twins.codec_mutations import seed_files

    expected = {}
    for i, data in enumerate(seed_files()):
        name = f"s{i:03d}.splatpress"
        (tmp_path / name).write_bytes(data)
        expected[name] = _python_result(data, name)
    got = _decode_many(node, tmp_path)
    assert set(got) == set(expected)
    for name, (accepted, ply, _, _) in expected.items():
        assert accepted and got[name]["accepted"], (name, got[name])
        assert got[name]["sha256"] == ply, name


def test_mutated_files_refused_alike(node: str, tmp_path: Path) -> None:
    """The Python mutation corpus (truncations, bit flips, forged counts, lengths, frames, octrees): the two
    decoders accept and refuse the same files, and what both accept decodes to the same ply.

    The one allowed difference is in the zstd layer itself: both use libzstd, but in different builds (the
    WebAssembly one forces libzstd's single-symbol Huffman decoder), which may disagree on whether a *corrupted*
    entropy-coded frame is valid, or decode it to different garbage. Such a case is allowed only when the side
    that refuses names a zstd error, or when the two zstd layers gave different bytes; everything behind the zstd
    layer must agree exactly."""
    sys.path.insert(0, str(ROOT / "tests"))
    from tests.twins.codec_mutations import mutate, seed_files

    rng = np.random.default_rng(20240611)
    seeds = seed_files()
    expected = {}
    for i in range(MUTATIONS):
        kind, data = mutate(seeds[i % len(seeds)], rng)
        name = f"m{i:05d}.splatpress"
        (tmp_path / name).write_bytes(data)
        expected[name] = (kind, *_python_result(data, name))
    got = _decode_many(node, tmp_path)
    zstd_only = []
    for name, (kind, accepted, ply, streams, message) in expected.items():
        js = got[name]
        assert "crash" not in js, (name, kind, js)
        if not js["accepted"]:
            assert js["error"] and "\n" not in js["error"] and js["error"].startswith(name), (name, js)
        if js["accepted"] == accepted and (not accepted or js["sha256"] == ply):
            continue
        refusal = message if not accepted else js.get("error", "")
        zstd_layer = "not valid zstd data" in refusal or js["streams"] != streams
        assert zstd_layer, (name, kind, "python", accepted, message, "js", js)
        zstd_only.append(name)
    accepted_count = sum(v[1] for v in expected.values())
    assert accepted_count > 20  # the corpus reaches the decoders behind the checks
    assert len(zstd_only) < 0.05 * MUTATIONS, zstd_only


def test_decode_command_writes_the_python_ply(node: str, example: Path, tmp_path: Path) -> None:
    """``node web/bin/decode.mjs`` on the README example writes the bytes ``splatpress decompress`` writes."""
    from splatpress.cli import main

    assert main(["decompress", str(example), "-o", str(tmp_path / "py.ply")]) == 0
    run = subprocess.run([node, str(WEB / "bin" / "decode.mjs"), str(example), str(tmp_path / "js.ply")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "js.ply").read_bytes() == (tmp_path / "py.ply").read_bytes()


def test_decode_command_refuses_a_bad_file(node: str, example: Path, tmp_path: Path) -> None:
    data = example.read_bytes()
    for name, bad in [("truncated", data[: len(data) // 2]), ("flipped", data[:200] + bytes([data[200] ^ 1])
                                                                + data[201:]), ("text", b"hello")]:
        src = tmp_path / f"{name}.splatpress"
        src.write_bytes(bad)
        out = tmp_path / f"{name}.ply"
        run = subprocess.run([node, str(WEB / "bin" / "decode.mjs"), str(src), str(out)], capture_output=True,
                             text=True, timeout=60)
        assert run.returncode == 1, (name, run)
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1 and str(src) in lines[0], (name, run.stderr)
        assert not out.exists() and not list(tmp_path.glob(f".{name}.ply*"))


def test_built_bundle_is_reproduced(node: str) -> None:
    """The committed page bundle (package data of ``splatpress view``) is what ``npm run build`` makes now."""
    run = subprocess.run([node, str(WEB / "build.mjs"), "--check"], capture_output=True, text=True, timeout=300,
                         cwd=WEB)
    assert run.returncode == 0, run.stderr + run.stdout


def _screenshot(node: str, url: str, out: Path, width: int, height: int) -> dict:
    run = subprocess.run([node, str(WEB / "test" / "screenshot.mjs"), url, str(out), str(width), str(height)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr + run.stdout
    return json.loads(run.stdout.strip().splitlines()[-1])


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def _variant(example: Path, variant: str, folder: Path) -> Path:
    """The example file as it is, with its cameras' principal points off centre and fx ≠ fy (``"off-centre"``),
    flagged as trained on white (``"white"``), or with precision classes (``"classes"``); each as the encoder writes
    it by default (context-coded streams, container version 3)."""
    if variant == "plain":
        return example
    from dataclasses import replace

    data = example.read_bytes()
    scene, cameras = codec.decode(data), codec.decode_cameras(data)
    assert cameras
    if variant == "off-centre":
        cameras = [replace(c, cx=0.44 * c.width, cy=0.57 * c.height, fx=1.12 * c.fx) for c in cameras]
    # "classes": the precision classes of the encoder's default, from the splats' contribution to the cameras
    weights = importance(scene, cameras, progress=False) if variant == "classes" else None
    encoded = codec.encode_scene(scene, cameras, carry_cameras=cameras, white_background=variant == "white",
                                 importance=weights)
    assert encoded.header.version == 3
    assert (encoded.header.precision_classes > 1) == (variant == "classes")
    out = folder / "scene.splatpress"
    out.write_bytes(encoded.data)
    return out


@pytest.mark.parametrize("variant", ["plain", "off-centre", "white", "classes"])
def test_page_renders_the_example_like_our_renderer(node: str, chromium: Path, example: Path, tmp_path: Path,
                                                    variant: str) -> None:
    """``splatpress view`` serves the page; headless Chromium renders the README example from its first carried
    camera, and the screenshot matches our renderer's image of the decoded scene there (PSNR ≥ 25 dB; Spark sorts
    per splat and we per tile, and Spark packs colours in 8 bits and centres in float16, so not bit-exact). The
    page follows the camera's pinhole exactly (a principal point off centre, fx ≠ fy) and clears to the background
    the file records."""
    from splatpress.app.view import make_server
    from splatpress.render import render

    example = _variant(example, variant, tmp_path)
    data = example.read_bytes()
    cameras = codec.decode_cameras(data)
    assert cameras
    cam = cameras[0]
    server = make_server(example, port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        port = server.server_address[1]
        shot = tmp_path / "page.png"
        info = _screenshot(node, f"http://127.0.0.1:{port}/?camera=0&bare=1", shot, cam.width, cam.height)
    finally:
        server.shutdown()
        server.server_close()
    assert info["numSplats"] == codec.read_header(data).num_splats and info["fileSize"] == len(data)
    assert info["cameras"] == len(cameras) and info["cameraName"].startswith(f"camera 1/{len(cameras)}: {cam.name}")
    assert info["cameraNameAfterNext"].startswith(f"camera 2/{len(cameras)}: {cameras[1].name}")
    page = np.asarray(Image.open(shot).convert("RGB"), dtype=np.float64) / 255.0
    background = np.ones(3, np.float32) if codec.read_header(data).white_background else None
    ours = np.clip(render(codec.decode(data), cam, background).rgb, 0.0, 1.0)
    assert page.shape == ours.shape
    psnr = _psnr(page, ours)
    print(f"page vs renderer PSNR {psnr:.2f} dB; page interactive {info['navigationToReadyMs']:.0f} ms after "
          f"navigation, decode {info['decodeMs']:.0f} ms")
    if os.environ.get("SPLATPRESS_WRITE_SCREENSHOT") and variant == "plain":
        SCREENSHOT.parent.mkdir(exist_ok=True)
        Image.fromarray(np.concatenate([(page * 255).round(), (ours * 255).round()], axis=1).astype(np.uint8)).save(
            SCREENSHOT)
    assert psnr >= 25.0, psnr


def test_exported_folder_shows_the_scene(node: str, chromium: Path, example: Path, tmp_path: Path) -> None:
    """``splatpress view FILE --export DIR`` writes index.html, the bundles and the file; a plain static server of
    that folder shows the scene with nothing else."""
    from splatpress.cli import main

    out = tmp_path / "site"
    assert main(["view", str(example), "--export", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(["index.html", "viewer.js", "worker.js", "style.css",
                                                            example.name])
    server = ThreadingHTTPServer(("127.0.0.1", 0), partial(SimpleHTTPRequestHandler, directory=str(out)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        info = _screenshot(node, f"http://127.0.0.1:{server.server_address[1]}/", tmp_path / "site.png", 320, 240)
    finally:
        server.shutdown()
        server.server_close()
    assert info["state"] == "ready" and info["numSplats"] == codec.read_header(example.read_bytes()).num_splats


@pytest.mark.parametrize("splats", [0, 300])
def test_page_frames_a_file_without_cameras(node: str, chromium: Path, tmp_path: Path, splats: int) -> None:
    """A file that carries no cameras (and one with no splats at all) opens at a framing camera."""
    from splatpress.app.view import make_server
    from tests.conftest import make_scene

    path = tmp_path / "plain.splatpress"
    path.write_bytes(codec.encode(make_scene(3, n=splats, degree=1)))
    server = make_server(path, port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        info = _screenshot(node, f"http://127.0.0.1:{server.server_address[1]}/", tmp_path / "plain.png", 320, 240)
    finally:
        server.shutdown()
        server.server_close()
    assert info["state"] == "ready" and info["numSplats"] == splats and info["cameras"] == 1
    assert info["cameraName"] == "camera 1/1: framing"
