"""Bad input through the ``splatpress`` console script, as a user runs it: one class of bad input per test.

Every failure must be one line ``splatpress: error: FILE: problem`` on stderr, a non-zero exit, no traceback, no
partial output (the output folder is compared, hidden files included, before and after) and no change to the
inputs (every input file is hashed before and after). The inputs are small real files: plys written by the
project's writer or by plyfile, COLMAP binary models packed here with ``struct`` after COLMAP's
``read_write_model.py`` layout, ``transforms.json`` files and PNGs.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from numpy.lib.recfunctions import append_fields, repack_fields
from PIL import Image
from plyfile import PlyData, PlyElement

from splatpress.io.cameras_json import write_cameras_json
from splatpress.io.ply import read_ply, scene_to_ply_array, write_ply
from tests.conftest import make_cameras, make_scene

CLI = Path(sys.executable).parent / "splatpress"
W, H = 16, 12  # camera size of the sources below
SCENE_SPLATS = 64
# Splats of the scene above given NaN, +Inf, -Inf or a zero quaternion by ``poisoned_array``.
POISONED = {3: ("scale_2", np.nan), 17: ("f_rest_40", np.inf), 30: ("x", -np.inf), 41: ("opacity", np.nan)}
ZERO_ROTATION = 50


def run(*args: str | os.PathLike[str], cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The console script, in a subprocess, as a user runs it."""
    assert CLI.is_file(), f"the console script {CLI} is not installed"
    return subprocess.run([str(CLI), *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd)


def snapshot(*roots: Path) -> dict[str, str]:
    """Every file and folder under ``roots`` (hidden ones too): path → sha256 of the content, or 'dir'."""
    out: dict[str, str] = {}
    for root in roots:
        if root.is_file():
            out[str(root)] = hashlib.sha256(root.read_bytes()).hexdigest()
            continue
        for path in sorted(root.rglob("*")):
            out[str(path)] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def assert_error(proc: subprocess.CompletedProcess[str], *needles: str | os.PathLike[str]) -> str:
    """A non-zero exit with exactly one stderr line ``splatpress: error: ...`` holding every needle."""
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("splatpress: error: "), proc.stderr
    for needle in needles:
        assert str(needle) in lines[0], (needle, lines[0])
    return lines[0]


def fails_cleanly(args: list[str | os.PathLike[str]], inputs: list[Path], outputs: list[Path],
                  *needles: str | os.PathLike[str]) -> str:
    """Run the command; it must fail with one line naming ``needles``, leaving inputs and outputs as they were."""
    before_in, before_out = snapshot(*inputs), snapshot(*outputs)
    line = assert_error(run(*args), *needles)
    assert snapshot(*inputs) == before_in, "the command changed its input"
    assert snapshot(*outputs) == before_out, "the command left something in its output folder"
    return line


# --------------------------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------------------------


def write_array(array: np.ndarray, path: Path, extra_elements: list[PlyElement] | None = None) -> Path:
    PlyData([PlyElement.describe(array, "vertex"), *(extra_elements or [])], byte_order="<").write(str(path))
    return path


def poisoned_array() -> np.ndarray:
    """The scene's vertex array with the values of ``POISONED`` and a zero quaternion at ``ZERO_ROTATION``."""
    array = scene_to_ply_array(make_scene(0, SCENE_SPLATS, 3))
    for index, (name, value) in POISONED.items():
        array[name][index] = value
    for k in range(4):
        array[f"rot_{k}"][ZERO_ROTATION] = 0.0
    return array


def cameras_json_model(folder: Path, ply_array: np.ndarray, names: list[str] | None = None) -> Path:
    """An INRIA model folder: the ply and a cameras.json of two orbit cameras (optionally renamed)."""
    cams = [c for name, c in make_cameras(W, H, 2).items() if name.startswith("orbit")]
    if names is not None:
        from dataclasses import replace

        cams = [replace(c, name=n) for c, n in zip(cams, names, strict=True)]
    (folder / "point_cloud" / "iteration_100").mkdir(parents=True)
    write_array(ply_array, folder / "point_cloud" / "iteration_100" / "point_cloud.ply")
    write_cameras_json(cams, folder / "cameras.json")
    return folder


# COLMAP camera model ids and parameter counts, from COLMAP's read_write_model.py.
COLMAP_MODELS = {"SIMPLE_PINHOLE": (0, 3), "PINHOLE": (1, 4), "SIMPLE_RADIAL": (2, 4), "OPENCV": (4, 8),
                 "OPENCV_FISHEYE": (5, 8)}


def colmap_source(root: Path, model: str = "PINHOLE", params: list[float] | None = None,
                  images: dict[str, tuple[int, int] | None] | None = None) -> Path:
    """A COLMAP source: ``sparse/0/cameras.bin`` (one camera), ``images.bin`` and ``images/*.png``.

    ``images`` maps each listed image to the size its PNG is written at (None: not written). The cameras look down
    +z at the unit ball from z = -3 (identity rotation, ``t`` = (x, 0, 3)).
    """
    images = {"a.png": (W, H), "b.png": (W, H)} if images is None else images
    params = [14.0, 14.0, W / 2, H / 2] if params is None else params
    model_id, count = COLMAP_MODELS[model]
    assert len(params) == count
    sparse = root / "sparse" / "0"
    sparse.mkdir(parents=True)
    (root / "images").mkdir()
    cameras = struct.pack("<Q", 1) + struct.pack("<iiQQ", 1, model_id, W, H) + struct.pack(f"<{count}d", *params)
    (sparse / "cameras.bin").write_bytes(cameras)
    records = [struct.pack("<Q", len(images))]
    for index, name in enumerate(images):
        records.append(struct.pack("<i7di", index + 1, 1.0, 0.0, 0.0, 0.0, 0.3 * index - 0.15, 0.0, 3.0, 1))
        records.append(name.encode() + b"\0" + struct.pack("<Q", 0))
    (sparse / "images.bin").write_bytes(b"".join(records))
    rng = np.random.default_rng(1)
    for name, size in images.items():
        if size is not None:
            Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)).save(root / "images" / name)
    return root


def transforms_source(root: Path, frames: dict[str, tuple[int, int] | None]) -> Path:
    """A transforms.json source (global w/h and camera_angle_x) with PNGs of the given sizes (None: absent)."""
    root.mkdir()
    entries = []
    for index, (name, size) in enumerate(frames.items()):
        c2w = np.eye(4)
        c2w[:3, 3] = [0.3 * index, 0.0, 3.0]  # OpenGL axes: looking down -z at the origin
        entries.append({"file_path": f"./{name}", "transform_matrix": c2w.tolist()})
        if size is not None:
            Image.new("RGB", size, (40, 80, 120)).save(root / name)
    (root / "transforms.json").write_text(json.dumps({"camera_angle_x": 1.0, "w": W, "h": H, "frames": entries}))
    return root


@pytest.fixture
def scene_ply(tmp_path: Path) -> Path:
    path = tmp_path / "in" / "scene.ply"
    path.parent.mkdir()
    write_ply(make_scene(0, SCENE_SPLATS, 3), path)
    return path


# --------------------------------------------------------------------------------------------------------------
# A ply with NaN / Inf values: refused with the count, or dropped with --drop-invalid
# --------------------------------------------------------------------------------------------------------------

SCENE_COMMANDS = {
    "sh": ["sh", "--degree", "3", "-o", "{out}/o.ply"],
    "compact": ["compact", "-o", "{out}/o.ply"],
    "cull": ["cull", "-o", "{out}/o.ply"],
    "compress": ["compress", "-o", "{out}/o.splatpress"],
    "render": ["render", "-o", "{out}/views"],
    "evaluate": ["evaluate", "--no-lpips", "--json", "{out}/r.json"],
}


@pytest.mark.parametrize("command", sorted(SCENE_COMMANDS))
def test_non_finite_ply_is_refused_with_the_count_and_the_remedy(tmp_path: Path, command: str) -> None:
    model = cameras_json_model(tmp_path / "in", poisoned_array())
    out = tmp_path / "out"
    out.mkdir()
    args = [a.format(out=out) for a in SCENE_COMMANDS[command]]
    ply = model / "point_cloud" / "iteration_100" / "point_cloud.ply"
    # position comes first in the reader's order: splat 30's -Inf x is the one named
    fails_cleanly([*args, "-q", "-m", model], [model], [out], ply, "non-finite position value", "splat 30",
                  f"{len(POISONED) + 1} of {SCENE_SPLATS} splats", "--drop-invalid")


def test_drop_invalid_leaves_out_exactly_the_invalid_splats(tmp_path: Path) -> None:
    array = poisoned_array()
    bad = sorted([*POISONED, ZERO_ROTATION])
    src = write_array(array, tmp_path / "nan.ply")
    before = snapshot(src)
    proc = run("sh", "--degree", "3", "--drop-invalid", "-m", src, "-o", tmp_path / "kept.ply")
    assert proc.returncode == 0, proc.stderr
    assert (f"splatpress: note: {src}: dropped {len(bad)} of {SCENE_SPLATS} splats ({len(POISONED)} with NaN or Inf "
            f"values, 1 with a zero-length rotation" in proc.stderr), proc.stderr
    assert snapshot(src) == before
    kept = PlyData.read(str(tmp_path / "kept.ply"))["vertex"].data
    expected = np.delete(array, bad)  # the file's rows, in order, without the poisoned ones
    assert kept.dtype.names == expected.dtype.names
    for name in expected.dtype.names:
        np.testing.assert_array_equal(kept[name], expected[name], err_msg=name)
    # info describes the file (with the count) rather than refusing it
    proc = run("info", src)
    assert proc.returncode == 0, proc.stderr
    assert f"invalid splats  {len(bad)} ({len(POISONED)} with NaN or Inf values, 1 with a zero-length rotation)" \
        in proc.stdout, proc.stdout
    assert f"splats          {SCENE_SPLATS}" in proc.stdout


def test_drop_invalid_renders_like_the_clean_scene(tmp_path: Path) -> None:
    """Rendering with --drop-invalid gives the same PNGs as rendering a ply that never had the invalid splats."""
    array = poisoned_array()
    poisoned = cameras_json_model(tmp_path / "poisoned", array)
    clean = cameras_json_model(tmp_path / "clean", np.delete(array, sorted([*POISONED, ZERO_ROTATION])))
    proc = run("render", "-q", "--drop-invalid", "-m", poisoned, "-o", tmp_path / "a")
    assert proc.returncode == 0 and "dropped 5 of 64 splats" in proc.stderr, proc.stderr
    assert run("render", "-q", "-m", clean, "-o", tmp_path / "b").returncode == 0
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == ["orbit_000.png", "orbit_001.png"] == sorted(p.name for p in (tmp_path / "b").iterdir())
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
        assert np.asarray(Image.open(tmp_path / "a" / name)).std() > 0  # not a blank render


def test_a_ply_with_only_invalid_splats_is_refused_even_with_drop_invalid(tmp_path: Path) -> None:
    array = scene_to_ply_array(make_scene(0, 4, 0))
    array["opacity"][:] = np.nan
    src = write_array(array, tmp_path / "in.ply")
    fails_cleanly(["sh", "--degree", "0", "--drop-invalid", "-m", src, "-o", tmp_path / "out.ply"], [src], [tmp_path],
                  src, "all 4 splats are invalid")


# --------------------------------------------------------------------------------------------------------------
# Extra and missing properties
# --------------------------------------------------------------------------------------------------------------


def test_extra_properties_are_read_past_with_a_note(tmp_path: Path, scene_ply: Path) -> None:
    """Other trainers add properties (Mip-Splatting's filter_3D, 8-bit colours) and elements: the Gaussians are
    complete, so the ply is read; the note says which properties outputs will not carry."""
    base = scene_to_ply_array(make_scene(0, SCENE_SPLATS, 3))
    extra = append_fields(base, ["filter_3D", "red"], [np.full(SCENE_SPLATS, 0.01, np.float32),
                                                       np.arange(SCENE_SPLATS, dtype=np.uint8)], usemask=False)
    faces = PlyElement.describe(np.zeros(2, dtype=[("flags", "u1")]), "face")
    src = write_array(extra, tmp_path / "in" / "extra.ply", [faces])
    before = snapshot(src)
    proc = run("sh", "--degree", "3", "-m", src, "-o", tmp_path / "out.ply")
    assert proc.returncode == 0, proc.stderr
    notes = [line for line in proc.stderr.splitlines() if line.startswith("splatpress: note:")]
    assert notes == [f"splatpress: note: {src}: ignored vertex properties splatpress does not use: filter_3D, red "
                     "(outputs do not carry them)",
                     f"splatpress: note: {src}: ignored PLY elements other than 'vertex': face"], proc.stderr
    # the scene read is the one without the extras: its output is byte for byte the writer's file of that scene
    assert (tmp_path / "out.ply").read_bytes() == scene_ply.read_bytes()
    assert snapshot(src) == before
    proc = run("info", src)
    assert proc.returncode == 0 and "ignored         filter_3D, red" in proc.stdout, proc.stdout + proc.stderr


@pytest.mark.parametrize("drop, named", [(("scale_2", "rot_3"), "missing vertex properties scale_2, rot_3"),
                                         (("f_rest_7",), "missing f_rest_7"),
                                         (("x", "opacity"), "missing vertex properties x, opacity")])
def test_missing_properties_are_named(tmp_path: Path, drop: tuple[str, ...], named: str) -> None:
    base = scene_to_ply_array(make_scene(0, SCENE_SPLATS, 3))
    src = write_array(repack_fields(base[[n for n in base.dtype.names if n not in drop]]), tmp_path / "in.ply")
    out = tmp_path / "out"
    out.mkdir()
    fails_cleanly(["sh", "--degree", "3", "-m", src, "-o", out / "o.ply"], [src], [out], src, named)
    fails_cleanly(["info", src], [src], [out], src, named)


# --------------------------------------------------------------------------------------------------------------
# COLMAP cameras the renderer cannot draw
# --------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("model, params", [
    ("OPENCV", [14.0, 14.0, 8.0, 6.0, -0.05, 0.01, 0.0, 0.0]),
    ("SIMPLE_RADIAL", [14.0, 8.0, 6.0, 0.02]),
    ("OPENCV_FISHEYE", [14.0, 14.0, 8.0, 6.0, 0.0, 0.0, 0.0, 0.0]),  # not a pinhole even without distortion
])
def test_unsupported_colmap_camera_names_the_model_and_the_remedy(tmp_path: Path, scene_ply: Path, model: str,
                                                                 params: list[float]) -> None:
    src = colmap_source(tmp_path / "src", model, params)
    out = tmp_path / "out"
    out.mkdir()
    for command in (["render", "-o", out / "views"], ["evaluate", "--no-lpips", "--json", out / "r.json"]):
        fails_cleanly([*command, "-q", "-m", scene_ply, "-s", src], [src, scene_ply], [out],
                      src / "sparse" / "0" / "cameras.bin", f"the {model} camera model", "undistort",
                      "colmap image_undistorter")


def test_zero_distortion_colmap_camera_is_the_pinhole_and_images_may_be_downscaled(tmp_path: Path,
                                                                                  scene_ply: Path) -> None:
    """SIMPLE_RADIAL with k = 0 renders exactly as the PINHOLE camera with the same f, cx, cy; an image at half the
    camera's size (the same aspect ratio: a downscaled image folder) is accepted and its view drawn at its size."""
    sizes = {"a.png": (W, H), "b.png": (W // 2, H // 2)}
    radial = colmap_source(tmp_path / "radial", "SIMPLE_RADIAL", [14.0, 8.0, 6.0, 0.0], sizes)
    pinhole = colmap_source(tmp_path / "pinhole", "PINHOLE", [14.0, 14.0, 8.0, 6.0], sizes)
    for src, out in ((radial, tmp_path / "r"), (pinhole, tmp_path / "p")):
        proc = run("render", "-q", "-r", "1", "-m", scene_ply, "-s", src, "--split", "all", "-o", out)
        assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["a.png", "b.png"]
    for name, size in sizes.items():
        assert Image.open(tmp_path / "r" / name).size == size
        assert (tmp_path / "r" / name).read_bytes() == (tmp_path / "p" / name).read_bytes()


# --------------------------------------------------------------------------------------------------------------
# Camera files naming images that do not exist
# --------------------------------------------------------------------------------------------------------------


def test_colmap_images_bin_naming_missing_images(tmp_path: Path, scene_ply: Path) -> None:
    src = colmap_source(tmp_path / "src", images={"a.png": (W, H), "b.png": None, "c.png": None})
    out = tmp_path / "out"
    out.mkdir()
    fails_cleanly(["evaluate", "-q", "--no-lpips", "-m", scene_ply, "-s", src, "--split", "all", "--json",
                   out / "r.json"], [src, scene_ply], [out], f"{src / 'images' / 'b.png'}: image not found",
                  src / "sparse" / "0" / "images.bin", "2 of its 3 images are missing: b.png, c.png")


def test_transforms_json_naming_missing_images(tmp_path: Path, scene_ply: Path) -> None:
    src = transforms_source(tmp_path / "src", {"f0.png": (W, H), "f1.png": None})
    out = tmp_path / "out"
    out.mkdir()
    fails_cleanly(["evaluate", "-q", "--no-lpips", "-m", scene_ply, "-s", src, "--split", "all", "--json",
                   out / "r.json"], [src, scene_ply], [out], f"{src / 'f1.png'}: image not found",
                  src / "transforms.json", "1 of its 2 images are missing: f1.png")


def test_cameras_json_names_are_render_file_names_not_image_paths(tmp_path: Path) -> None:
    """A cameras.json stores no image paths (its img_name is only a name): images it names need not exist and
    nothing looks for them; evaluate asks for the source. Two cameras whose names give one file name (a folder in
    a name is dropped) are refused before anything is written."""
    array = scene_to_ply_array(make_scene(0, SCENE_SPLATS, 3))
    model = cameras_json_model(tmp_path / "m", array, names=["no_such_photo", "another"])
    assert run("render", "-q", "-m", model, "-o", tmp_path / "v").returncode == 0
    assert sorted(p.name for p in (tmp_path / "v").iterdir()) == ["another.png", "no_such_photo.png"]
    assert_error(run("evaluate", "-q", "--no-lpips", "-m", model), "evaluate needs the source images", "-s SOURCE")
    (tmp_path / "out").mkdir()
    for names, needle in ((["../escape", "escape"], "cameras '../escape' and 'escape' would both be rendered to "
                                                    "escape.png"),
                          (["twin", "twin"], "cameras 'twin' and 'twin' would both be rendered to twin.png")):
        shutil.rmtree(tmp_path / "bad", ignore_errors=True)
        bad = cameras_json_model(tmp_path / "bad", array, names=names)
        fails_cleanly(["render", "-q", "-m", bad, "-o", tmp_path / "out" / "views"], [bad], [tmp_path / "out"],
                      tmp_path / "out" / "views", needle)
        assert not (tmp_path / "out" / "escape.png").exists()


# --------------------------------------------------------------------------------------------------------------
# Images of the wrong size
# --------------------------------------------------------------------------------------------------------------


def test_image_of_another_aspect_ratio_is_refused(tmp_path: Path, scene_ply: Path) -> None:
    src = colmap_source(tmp_path / "src", images={"a.png": (W, H), "b.png": (W, W)})
    out = tmp_path / "out"
    out.mkdir()
    fails_cleanly(["evaluate", "-q", "--no-lpips", "-m", scene_ply, "-s", src, "--split", "all", "--json",
                   out / "r.json"], [src, scene_ply], [out], src / "images" / "b.png", f"image is {W}×{W}",
                  f"its camera is {W}×{H}", "aspect ratio")


def test_resolution_rule_that_shrinks_an_image_to_nothing_names_it(tmp_path: Path, scene_ply: Path) -> None:
    src = transforms_source(tmp_path / "src", {"f0.png": (W, H), "f1.png": (4, 3)})  # 4×3 at -r 8 is 0×0
    out = tmp_path / "out"
    out.mkdir()
    fails_cleanly(["evaluate", "-q", "--no-lpips", "-r", "8", "-m", scene_ply, "-s", src, "--split", "all",
                   "--json", out / "r.json"], [src, scene_ply], [out], src / "f1.png", "resolution 8",
                  "4×3 image into 0×0")


def test_sixteen_bit_grayscale_is_scaled_and_float_images_are_refused(tmp_path: Path, scene_ply: Path) -> None:
    """Pillow's own RGB conversion clips 16-bit grayscale at 255 (a white photo): evaluate must score the 16-bit
    image exactly as the same photo stored in 8-bit RGB, rounded v / 257 here; a float image is refused."""
    rng = np.random.default_rng(2)
    gray16 = rng.integers(0, 65536, (H, W), dtype=np.uint16)
    rgb8 = np.repeat(np.round(gray16 / 257.0).astype(np.uint8)[..., None], 3, axis=2)
    sixteen = transforms_source(tmp_path / "s16", {"f0.png": None})
    Image.fromarray(gray16).save(sixteen / "f0.png")
    assert Image.open(sixteen / "f0.png").mode.startswith("I;16")
    eight = transforms_source(tmp_path / "s8", {"f0.png": None})
    Image.fromarray(rgb8).save(eight / "f0.png")
    reports = []
    for src in (sixteen, eight):
        proc = run("evaluate", "-q", "--no-lpips", "-m", scene_ply, "-s", src, "--split", "all", "--json",
                   src / "r.json")
        assert proc.returncode == 0, proc.stderr
        reports.append(json.loads((src / "r.json").read_text())["per_view"])
    assert [(v["psnr"], v["ssim"]) for v in reports[0]] == [(v["psnr"], v["ssim"]) for v in reports[1]]
    floats = transforms_source(tmp_path / "sf", {"f0.tiff": None})
    Image.fromarray(rng.random((H, W), dtype=np.float32)).save(floats / "f0.tiff")
    fails_cleanly(["evaluate", "-q", "--no-lpips", "-m", scene_ply, "-s", floats, "--split", "all"],
                  [floats, scene_ply], [tmp_path / "in"], floats / "f0.tiff", "floating-point pixels",
                  "convert the image to 8-bit RGB")


# --------------------------------------------------------------------------------------------------------------
# Outputs that cannot be written
# --------------------------------------------------------------------------------------------------------------


@pytest.fixture
def readonly_dir(tmp_path: Path) -> Iterator[Path]:
    """A folder no new file can be created in: chmod 0555, or for root (whom modes do not stop) a read-only tmpfs.

    The condition is checked, so the test cannot pass without it."""
    folder = tmp_path / "readonly"
    folder.mkdir()
    mounted = False
    if os.geteuid() == 0:
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=16k", "tmpfs", str(folder)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            pytest.fail(f"running as root and cannot mount a read-only tmpfs: {proc.stderr.strip()}")
        mounted = True
    else:
        folder.chmod(0o555)
    try:
        with pytest.raises(OSError):
            (folder / "probe").write_bytes(b"x")
        yield folder
    finally:
        if mounted:
            subprocess.run(["umount", str(folder)], check=True)
        else:
            folder.chmod(0o755)


def test_output_in_a_missing_folder(tmp_path: Path, scene_ply: Path) -> None:
    for args, out in ((["sh", "--degree", "3", "-o"], "nowhere/o.ply"), (["sh", "--degree", "3", "-o"], "nowhere/m"),
                      (["compress", "--no-cull", "--no-compact", "-o"], "nowhere/o.splatpress"),
                      (["render", "-o"], "nowhere/views")):
        fails_cleanly([*args, tmp_path / out, "-q", "-m", scene_ply], [scene_ply], [tmp_path / "in"],
                      f"{tmp_path / out}: cannot write: the folder {tmp_path / 'nowhere'} does not exist")
        assert not (tmp_path / "nowhere").exists()
    # a report in a missing folder is refused before the (long) work, not after it
    fails_cleanly(["cull", "-q", "-m", scene_ply, "-o", tmp_path / "o.ply", "--json", tmp_path / "nowhere" / "r.json"],
                  [scene_ply], [tmp_path / "in"], f"{tmp_path / 'nowhere' / 'r.json'}: cannot write")
    assert not (tmp_path / "o.ply").exists()


def test_output_in_a_read_only_folder(tmp_path: Path, scene_ply: Path, readonly_dir: Path) -> None:
    for args, out in ((["sh", "--degree", "3", "-o"], "o.ply"), (["sh", "--degree", "3", "-o"], "m"),
                      (["compress", "--no-cull", "--no-compact", "-o"], "o.splatpress"), (["render", "-o"], "v")):
        fails_cleanly([*args, readonly_dir / out, "-q", "-m", scene_ply], [scene_ply], [readonly_dir],
                      f"{readonly_dir / out}: cannot write in {readonly_dir}")


def test_output_path_of_the_wrong_kind(tmp_path: Path, scene_ply: Path) -> None:
    """A file output that is a folder, a folder output that is a file: refused, neither touched."""
    folder = tmp_path / "existing_folder"
    folder.mkdir()
    (folder / "keep.txt").write_text("keep")
    a_file = tmp_path / "existing_file"
    a_file.write_text("keep")
    cases = ((["compress", "--no-cull", "--no-compact", "-o", folder], f"{folder}: is a folder; expected a file"),
             (["sh", "--degree", "3", "-o", tmp_path / "existing_folder.ply"], None),
             (["sh", "--degree", "3", "-o", a_file], f"{a_file}: exists and is not a folder"),
             (["render", "-o", a_file], f"{a_file}: exists and is not a folder"),
             (["sh", "--degree", "3", "-o", tmp_path / "o.ply", "--json", folder], f"{folder}: is a folder"))
    (tmp_path / "existing_folder.ply").mkdir()
    for args, needle in cases:
        needle = needle or f"{tmp_path / 'existing_folder.ply'}: is a folder; expected a file"
        fails_cleanly([*args, "-q", "-m", scene_ply], [scene_ply], [tmp_path], needle)


# --------------------------------------------------------------------------------------------------------------
# A disk that fills in the middle of a write
# --------------------------------------------------------------------------------------------------------------

# Mounts a tmpfs of 16 KiB on $1, reports its free bytes, runs the rest of the arguments with stderr to $2, reports
# the exit status, what is left on the tmpfs and its free bytes, and unmounts it. Run as root, or inside an
# unprivileged user and mount namespace (unshare -rm) where that is allowed.
FULL_DISK_SCRIPT = r"""
set -u
dir=$1; err=$2; shift 2
mount -t tmpfs -o size=16k tmpfs "$dir" || exit 97
echo "free_before=$(( $(stat -f -c %a "$dir") * $(stat -f -c %S "$dir") ))"
"$@" 2>"$err" >/dev/null
echo "rc=$?"
echo "left=$(ls -A "$dir" | tr '\n' ' ')"
echo "free_after=$(( $(stat -f -c %a "$dir") * $(stat -f -c %S "$dir") ))"
umount "$dir"
"""


def run_on_full_disk(folder: Path, args: list[str | os.PathLike[str]]) -> tuple[dict[str, str], str]:
    """``args`` (a splatpress command) with ``folder`` a 16 KiB tmpfs; (the script's report, stderr).

    RLIMIT_FSIZE would be no substitute: passing it raises SIGXFSZ, which kills the process before any cleanup
    (or EFBIG if ignored), not the ENOSPC a full disk gives, so it proves nothing about a full disk."""
    err = folder.parent / "stderr.txt"
    command = ["bash", "-c", FULL_DISK_SCRIPT, "bash", str(folder), str(err), str(CLI), *map(str, args)]
    if os.geteuid() != 0:
        if shutil.which("unshare") is None:
            pytest.skip("cannot mount a tmpfs: not root and no unshare for a user namespace")
        command = ["unshare", "--user", "--map-root-user", "--mount", *command]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=300)
    if proc.returncode == 97:
        pytest.skip(f"cannot mount a tmpfs here (needs root or user namespaces): {proc.stderr.strip()}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = dict(line.split("=", 1) for line in proc.stdout.splitlines() if "=" in line)
    return report, err.read_text()


@pytest.mark.parametrize("command, output", [(["sh", "--degree", "3"], "o.ply"), (["sh", "--degree", "3"], "model"),
                                             (["compress", "--no-cull", "--no-compact"], "o.splatpress")])
def test_disk_full_mid_write(tmp_path: Path, command: list[str], output: str) -> None:
    src = tmp_path / "in" / "scene.ply"
    src.parent.mkdir()
    splats = 2000
    write_ply(make_scene(0, splats, 3), src)
    # the output is several times the tmpfs: the write starts, fills the disk and fails part-way through the file
    sizes = {"o.ply": src.stat().st_size, "model": src.stat().st_size}
    if output == "o.splatpress":
        assert run(*command, "-q", "-m", src, "-o", tmp_path / "sized.splatpress").returncode == 0
        sizes[output] = (tmp_path / "sized.splatpress").stat().st_size
        (tmp_path / "sized.splatpress").unlink()
    full = tmp_path / "full"
    full.mkdir()
    before = snapshot(src)
    report, stderr = run_on_full_disk(full, [*command, "-q", "-m", src, "-o", full / output])
    free = int(report["free_before"])
    assert 0 < free < sizes[output] / 2, (free, sizes[output])
    assert report["rc"] == "2", stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    assert lines[0].startswith(f"splatpress: error: {full / output}"), lines[0]
    assert lines[0].endswith("cannot write (No space left on device)"), lines[0]
    assert report["left"].strip() == "", f"left on the full disk: {report['left']}"
    assert int(report["free_after"]) == free  # the partial temporary file was removed, not just hidden
    assert snapshot(src) == before
    assert read_ply(src).num_splats == splats
