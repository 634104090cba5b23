"""Camera readers and writers against the real datasets in ``../shared/data`` and against forged files.

The checks are independent of the reader's own arithmetic where they can be: COLMAP records are decoded here
by a separate straight-line parser (the layout of COLMAP's ``read_write_model.py``), quaternions are turned
into matrices by scipy, and the poses are checked against the scene itself (the sparse points project into
the images; the fox cameras look at a common point).
"""

from __future__ import annotations

import json
import math
import shutil
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from splatpress.cameras import Camera
from splatpress.errors import InputError
from splatpress.io.cameras_json import read_cameras_json, write_cameras_json
from splatpress.io.colmap import read_colmap, read_colmap_points
from splatpress.io.transforms_json import read_transforms_json

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SNOW = DATA / "snowmiku_plush"
FOX = DATA / "fox"
needs_snow = pytest.mark.usefixtures("snow_data")  # fails, not skips, without the dataset
needs_fox = pytest.mark.usefixtures("fox_data")

MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4}
MODEL_PARAMS = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8}


# ----------------------------------------------------------------------------------------------------------
# A test-only COLMAP model twin: raw records in, raw records out, no use of the code under test.
# ----------------------------------------------------------------------------------------------------------


def raw_cameras_bin(path: Path) -> list[tuple[int, str, int, int, list[float]]]:
    data = path.read_bytes()
    (n,) = struct.unpack_from("<Q", data, 0)
    off, out = 8, []
    for _ in range(n):
        cid, mid, w, h = struct.unpack_from("<iiQQ", data, off)
        off += 24
        k = MODEL_PARAMS[mid]
        params = list(struct.unpack_from(f"<{k}d", data, off))
        off += 8 * k
        out.append((cid, {v: k for k, v in MODEL_IDS.items()}[mid], w, h, params))
    assert off == len(data)
    return out


def raw_images_bin(path: Path) -> list[tuple[int, list[float], list[float], int, str, list[tuple]]]:
    data = path.read_bytes()
    (n,) = struct.unpack_from("<Q", data, 0)
    off, out = 8, []
    for _ in range(n):
        iid, *pose, cid = struct.unpack_from("<i7di", data, off)
        off += 64
        end = data.index(b"\0", off)
        name = data[off:end].decode()
        off = end + 1
        (npts,) = struct.unpack_from("<Q", data, off)
        off += 8
        pts = [struct.unpack_from("<ddq", data, off + 24 * i) for i in range(npts)]
        off += 24 * npts
        out.append((iid, pose[:4], pose[4:], cid, name, pts))
    assert off == len(data)
    return out


def write_cameras_bin(path: Path, cameras: list[tuple[int, str, int, int, list[float]]]) -> None:
    blob = struct.pack("<Q", len(cameras))
    for cid, model, w, h, params in cameras:
        blob += struct.pack(f"<iiQQ{len(params)}d", cid, MODEL_IDS[model], w, h, *params)
    path.write_bytes(blob)


def write_images_bin(path: Path, images: list) -> None:
    blob = struct.pack("<Q", len(images))
    for iid, q, t, cid, name, pts in images:
        blob += struct.pack("<i7di", iid, *q, *t, cid) + name.encode() + b"\0" + struct.pack("<Q", len(pts))
        blob += b"".join(struct.pack("<ddq", *p) for p in pts)
    path.write_bytes(blob)


def write_colmap_txt(directory: Path, cameras: list, images: list, points: tuple[np.ndarray, np.ndarray]) -> None:
    """COLMAP's text layout (as ``read_write_model.write_*_text``), floats written exactly (repr)."""
    directory.mkdir(parents=True, exist_ok=True)
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(cameras)}"]
    lines += [" ".join([str(cid), model, str(w), str(h), *map(repr, params)]) for cid, model, w, h, params in cameras]
    (directory / "cameras.txt").write_text("\n".join(lines) + "\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for iid, q, t, cid, name, pts in images:
        lines.append(" ".join([str(iid), *map(repr, q), *map(repr, t), str(cid), name]))
        lines.append(" ".join(f"{x!r} {y!r} {pid}" for x, y, pid in pts))  # empty when there are none
    (directory / "images.txt").write_text("\n".join(lines) + "\n")
    xyz, rgb = points
    lines = ["# 3D point list with one line of data per point:"]
    lines += [f"{i + 1} {p[0]!r} {p[1]!r} {p[2]!r} {c[0]} {c[1]} {c[2]} 0.5" + (" 1 0 2 5" if i % 3 else "")
              for i, (p, c) in enumerate(zip(xyz.tolist(), rgb.tolist(), strict=True))]
    (directory / "points3D.txt").write_text("\n".join(lines) + "\n")


def assert_same_cameras(a: list[Camera], b: list[Camera], exact: bool = True) -> None:
    assert [c.name for c in a] == [c.name for c in b]
    for x, y in zip(a, b, strict=True):
        assert (x.width, x.height, x.uid) == (y.width, y.height, y.uid)
        assert (x.fx, x.fy, x.cx, x.cy) == (y.fx, y.fy, y.cx, y.cy)
        if exact:
            assert np.array_equal(x.R, y.R) and np.array_equal(x.t, y.t), x.name
        else:
            np.testing.assert_allclose(x.R, y.R, atol=1e-12)
            np.testing.assert_allclose(x.t, y.t, atol=1e-12)


def assert_one_line_error(excinfo: pytest.ExceptionInfo[InputError], path: Path, *words: str) -> None:
    message = str(excinfo.value)
    assert "\n" not in message and message.startswith(str(path)), message
    for word in words:
        assert word in message, message


# ----------------------------------------------------------------------------------------------------------
# COLMAP
# ----------------------------------------------------------------------------------------------------------


@needs_snow
def test_colmap_snowmiku_intrinsics_and_order() -> None:
    cams = read_colmap(SNOW / "sparse" / "0", SNOW / "images")
    assert len(cams) == 97
    assert [c.name for c in cams] == sorted(c.name for c in cams)
    assert all((c.width, c.height) == (800, 600) for c in cams)
    assert cams[0].fx == pytest.approx(662.338, abs=1e-3) and cams[0].fy == pytest.approx(662.449, abs=1e-3)
    assert (cams[0].cx, cams[0].cy) == (400.0, 300.0)
    assert all(c.image_path is not None and c.image_path.is_file() for c in cams)
    assert cams[0].image_path == SNOW / "images" / "20240212_003919.jpg"


@needs_snow
def test_colmap_poses_match_scipy_quaternions() -> None:
    """Our (w, x, y, z) world→camera convention against scipy's scalar-last quaternion → matrix."""
    raw = {name: (q, t) for _, q, t, _, name, _ in raw_images_bin(SNOW / "sparse" / "0" / "images.bin")}
    for cam in read_colmap(SNOW / "sparse" / "0"):
        q, t = raw[cam.name + ".jpg"]
        expected = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        np.testing.assert_allclose(cam.R, expected, atol=1e-12)
        assert np.array_equal(cam.t, t)


def _fraction_in_view(xyz: np.ndarray, R: np.ndarray, t: np.ndarray, cam: Camera) -> tuple[float, float]:
    """(fraction in front of the camera, fraction projecting inside the image) of the points ``xyz``."""
    pc = xyz @ R.T + t
    front = pc[:, 2] > 0
    uv = pc[front, :2] / pc[front, 2:] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    return float(front.mean()), float(inside.sum() / len(xyz))


@needs_snow
def test_colmap_points_project_into_the_images() -> None:
    """A real posed dataset: most sparse points land inside each image, in front of the camera."""
    xyz, rgb = read_colmap_points(SNOW / "sparse" / "0")
    assert xyz.shape == (25784, 3) and xyz.dtype == np.float64
    assert rgb.shape == (25784, 3) and rgb.dtype == np.uint8
    cams = read_colmap(SNOW / "sparse" / "0")
    views = np.array([_fraction_in_view(xyz, cam.R, cam.t, cam) for cam in cams])
    assert views[:, 0].min() > 0.8 and views[:, 1].min() > 0.2 and np.median(views[:, 1]) > 0.7
    # Control: reading qvec as camera→world instead (R transposed) loses most of the points.
    wrong = np.array([_fraction_in_view(xyz, cam.R.T, cam.t, cam)[1] for cam in cams])
    assert np.median(wrong) < 0.4


@needs_snow
def test_colmap_matches_the_reference_cameras_json() -> None:
    """The source's 3DGS ``cameras.json`` (at 3958×2968) describes the same poses as our COLMAP reading."""
    reference = {c.name: c for c in read_cameras_json(SNOW / "original_colmap" / "cameras.json")}
    cams = read_colmap(SNOW / "sparse" / "0")
    assert set(reference) == {c.name for c in cams}
    for cam in cams:
        ref = reference[cam.name]
        np.testing.assert_allclose(cam.R, ref.R, atol=1e-12)
        np.testing.assert_allclose(cam.center, ref.center, atol=1e-12)
        assert cam.fov_x == pytest.approx(ref.fov_x, rel=1e-12)


@needs_snow
def test_colmap_points_with_tracks_equal_points_without() -> None:
    """The original points3D.bin keeps its tracks (107,235 observations); xyz and rgb must not change."""
    xyz, rgb = read_colmap_points(SNOW / "sparse" / "0")
    xyz2, rgb2 = read_colmap_points(SNOW / "original_colmap" / "sparse" / "0")
    assert np.array_equal(xyz, xyz2) and np.array_equal(rgb, rgb2)


@needs_snow
def test_colmap_bin_and_txt_give_identical_cameras(tmp_path: Path) -> None:
    sparse = SNOW / "sparse" / "0"
    cameras = raw_cameras_bin(sparse / "cameras.bin")
    images = raw_images_bin(sparse / "images.bin")
    points = read_colmap_points(sparse)
    write_colmap_txt(tmp_path, cameras, images, points)
    assert_same_cameras(read_colmap(tmp_path, SNOW / "images"), read_colmap(sparse, SNOW / "images"))
    xyz, rgb = read_colmap_points(tmp_path)
    assert np.array_equal(xyz, points[0]) and np.array_equal(rgb, points[1])


@needs_snow
def test_colmap_2d_points_are_skipped(tmp_path: Path) -> None:
    """images.bin with real 2D-point blocks (random counts, some zero) reads as the one without."""
    sparse = SNOW / "sparse" / "0"
    rng = np.random.default_rng(3)
    images = [(iid, q, t, cid, name, [(float(x), float(y), int(p)) for x, y, p in
                                      zip(rng.uniform(0, 800, k), rng.uniform(0, 600, k), rng.integers(-1, 9, k),
                                          strict=True)])
              for (iid, q, t, cid, name, _), k in zip(raw_images_bin(sparse / "images.bin"),
                                                      rng.integers(0, 4, 97) * rng.integers(0, 40, 97),
                                                      strict=True)]
    assert sum(len(i[5]) == 0 for i in images) > 10 and sum(len(i[5]) for i in images) > 500
    write_images_bin(tmp_path / "images.bin", images)
    shutil.copy(sparse / "cameras.bin", tmp_path / "cameras.bin")
    assert_same_cameras(read_colmap(tmp_path), read_colmap(sparse))
    write_colmap_txt(tmp_path / "txt", raw_cameras_bin(sparse / "cameras.bin"), images, read_colmap_points(sparse))
    assert_same_cameras(read_colmap(tmp_path / "txt"), read_colmap(sparse))


def _forged_model(directory: Path, model: str, params: list[float]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    write_cameras_bin(directory / "cameras.bin", [(1, model, 64, 48, params)])
    write_images_bin(directory / "images.bin", [(1, [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 1, "a.png", [])])
    return directory


def test_simple_pinhole_and_pinhole(tmp_path: Path) -> None:
    (cam,) = read_colmap(_forged_model(tmp_path / "s", "SIMPLE_PINHOLE", [50.0, 31.0, 23.0]))
    assert (cam.name, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == ("a", 64, 48, 50, 50, 31, 23)
    np.testing.assert_array_equal(cam.R, np.eye(3))
    np.testing.assert_array_equal(cam.center, [0.0, 0.0, -1.0])
    (cam,) = read_colmap(_forged_model(tmp_path / "p", "PINHOLE", [50.0, 51.0, 31.0, 23.0]))
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (50, 51, 31, 23)


@pytest.mark.parametrize("model, params", [("SIMPLE_RADIAL", [50.0, 32.0, 24.0, 0.01]),
                                           ("RADIAL", [50.0, 32.0, 24.0, 0.01, 0.0]),
                                           ("OPENCV", [50.0, 50.0, 32.0, 24.0, 0.01, 0.0, 0.0, 0.0])])
def test_distorted_models_ask_to_undistort(tmp_path: Path, model: str, params: list[float]) -> None:
    sparse = _forged_model(tmp_path, model, params)
    with pytest.raises(InputError) as excinfo:
        read_colmap(sparse)
    assert_one_line_error(excinfo, sparse / "cameras.bin", model, "undistort", "colmap image_undistorter")
    # The text model says the same.
    raw = raw_cameras_bin(sparse / "cameras.bin")
    write_colmap_txt(tmp_path / "txt", raw, raw_images_bin(sparse / "images.bin"), (np.zeros((0, 3)),) * 2)
    with pytest.raises(InputError) as excinfo:
        read_colmap(tmp_path / "txt")
    assert_one_line_error(excinfo, tmp_path / "txt" / "cameras.txt", model, "undistort")


@needs_snow
def test_real_simple_radial_camera_is_rejected(tmp_path: Path) -> None:
    """The source's own distorted model (before ``convert.py`` undistorted it)."""
    shutil.copy(SNOW / "original_colmap" / "distorted" / "sparse" / "0" / "cameras.bin", tmp_path / "cameras.bin")
    shutil.copy(SNOW / "sparse" / "0" / "images.bin", tmp_path / "images.bin")
    with pytest.raises(InputError) as excinfo:
        read_colmap(tmp_path)
    assert_one_line_error(excinfo, tmp_path / "cameras.bin", "SIMPLE_RADIAL", "undistort")


@needs_snow
@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin"])
def test_truncated_bin_files(tmp_path: Path, name: str) -> None:
    original = (SNOW / "sparse" / "0" / name).read_bytes()
    for other in ("cameras.bin", "images.bin", "points3D.bin"):
        shutil.copy(SNOW / "sparse" / "0" / other, tmp_path / other)
    reader = read_colmap_points if name == "points3D.bin" else read_colmap
    rng = np.random.default_rng(0)
    cuts = {0, 1, 7, 8, 12, 20, 30, len(original) - 1, len(original) - 9} | set(rng.integers(9, len(original), 20))
    for cut in sorted(cuts):
        (tmp_path / name).write_bytes(original[:cut])
        with pytest.raises(InputError) as excinfo:
            reader(tmp_path)
        assert_one_line_error(excinfo, tmp_path / name)
    # Trailing bytes after the last record are a wrong count too.
    (tmp_path / name).write_bytes(original + b"\0" * 5)
    with pytest.raises(InputError, match="left over"):
        reader(tmp_path)


@needs_snow
@pytest.mark.parametrize("count", [0, 96, 98, 2**40, 2**64 - 1])
def test_wrong_counts_in_images_bin(tmp_path: Path, count: int) -> None:
    original = (SNOW / "sparse" / "0" / "images.bin").read_bytes()
    shutil.copy(SNOW / "sparse" / "0" / "cameras.bin", tmp_path / "cameras.bin")
    (tmp_path / "images.bin").write_bytes(struct.pack("<Q", count) + original[8:])
    with pytest.raises(InputError) as excinfo:
        read_colmap(tmp_path)
    assert_one_line_error(excinfo, tmp_path / "images.bin", "count")


def test_forged_2d_point_count(tmp_path: Path) -> None:
    sparse = _forged_model(tmp_path, "PINHOLE", [50.0, 50.0, 32.0, 24.0])
    data = bytearray((sparse / "images.bin").read_bytes())
    data[-8:] = struct.pack("<Q", 2**62)
    (sparse / "images.bin").write_bytes(bytes(data))
    with pytest.raises(InputError) as excinfo:
        read_colmap(sparse)
    assert_one_line_error(excinfo, sparse / "images.bin", "2D points")


def test_colmap_structural_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError) as excinfo:
        read_colmap(tmp_path)
    assert_one_line_error(excinfo, tmp_path, "cameras.bin")
    sparse = _forged_model(tmp_path / "m", "PINHOLE", [50.0, 50.0, 32.0, 24.0])
    write_images_bin(sparse / "images.bin", [(1, [1.0, 0, 0, 0], [0, 0, 1.0], 7, "a.png", [])])
    with pytest.raises(InputError, match="camera 7"):
        read_colmap(sparse)
    write_images_bin(sparse / "images.bin", [(1, [0.0, 0, 0, 0], [0, 0, 1.0], 1, "a.png", [])])
    with pytest.raises(InputError, match="zero quaternion"):
        read_colmap(sparse)
    write_cameras_bin(sparse / "cameras.bin", [(1, "PINHOLE", 64, 48, [50.0, 50.0, 32.0, 24.0])])
    blob = bytearray((sparse / "cameras.bin").read_bytes())
    blob[12:16] = struct.pack("<i", 99)  # model id
    (sparse / "cameras.bin").write_bytes(bytes(blob))
    with pytest.raises(InputError, match="unknown camera model id 99"):
        read_colmap(sparse)
    text = tmp_path / "t"
    text.mkdir()
    (text / "cameras.txt").write_text("1 PINHOLE 64 48 50 50 32\n")
    (text / "images.txt").write_text("")
    with pytest.raises(InputError, match="4 parameters"):
        read_colmap(text)
    (text / "cameras.txt").write_text("1 PINHOLE 64 forty-eight 50 50 32 24\n")
    with pytest.raises(InputError, match="line 1"):
        read_colmap(text)
    (text / "cameras.txt").write_text("1 PINHOLE 64 48 50 50 32 24\n")
    (text / "images.txt").write_text("1 1 0 0 0 0 0 1 1 a.png\n1 2\n")
    with pytest.raises(InputError, match="triples"):
        read_colmap(text)
    (text / "points3D.txt").write_text("1 0.5 0.5 nope 1 2 3 0.1\n")
    with pytest.raises(InputError, match="points3D.txt: line 1"):
        read_colmap_points(text)


# ----------------------------------------------------------------------------------------------------------
# cameras.json
# ----------------------------------------------------------------------------------------------------------


@needs_snow
def test_cameras_json_reads_the_reference_layout() -> None:
    path = SNOW / "original_colmap" / "cameras.json"
    entries = json.loads(path.read_text())
    cams = read_cameras_json(path)
    assert len(cams) == len(entries) == 97
    for cam, entry in zip(cams, entries, strict=True):
        assert (cam.uid, cam.name, cam.width, cam.height) == (entry["id"], entry["img_name"], 3958, 2968)
        assert (cam.fx, cam.fy) == (entry["fx"], entry["fy"])
        assert (cam.cx, cam.cy) == (3958 / 2, 2968 / 2)
        assert np.array_equal(cam.R, np.array(entry["rotation"]).T)
        np.testing.assert_allclose(cam.center, entry["position"], atol=1e-13)
        # The camera's optical axis (third row of R) is the third column of the camera-to-world rotation.
        assert np.array_equal(cam.R[2], np.array(entry["rotation"])[:, 2])


@needs_snow
def test_cameras_json_round_trips_exactly(tmp_path: Path) -> None:
    first = read_cameras_json(SNOW / "original_colmap" / "cameras.json")
    write_cameras_json(first, tmp_path / "a.json")
    second = read_cameras_json(tmp_path / "a.json")
    assert_same_cameras(first, second)
    write_cameras_json(second, tmp_path / "b.json")
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    # Cameras from another format (arbitrary t) survive too, and the file is the reference layout.
    colmap = read_colmap(SNOW / "sparse" / "0")
    write_cameras_json(colmap, tmp_path / "a.json")
    assert_same_cameras([replace(c, image_path=None) for c in colmap], read_cameras_json(tmp_path / "a.json"))
    entries = json.loads((tmp_path / "a.json").read_text())
    assert list(entries[0]) == ["id", "img_name", "width", "height", "position", "rotation", "fy", "fx"]
    for cam, entry in zip(colmap, entries, strict=True):
        np.testing.assert_allclose(entry["position"], cam.center, atol=1e-12)
    assert [p.name for p in tmp_path.iterdir()] and not list(tmp_path.glob(".*tmp"))


def test_cameras_json_off_centre_and_awkward_values(tmp_path: Path) -> None:
    """An off-centre principal point survives (extra cx/cy keys); tiny, huge and zero t components are exact."""
    R = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    cams = [Camera("a", 640, 480, 500.0, 510.0, 300.5, 250.25, R, [1e-300, 0.0, 1e6], uid=3),
            Camera("b/c", 641, 481, 500.0, 500.0, 320.5, 240.5, np.eye(3), [-0.0, 5e-324, 1.0], uid=4),
            Camera("ünï", 100, 100, 80.0, 80.0, 50.0, 50.0, R, [0.1, 0.2, 0.3], uid=5)]
    write_cameras_json(cams, tmp_path / "c.json")
    back = read_cameras_json(tmp_path / "c.json")
    assert_same_cameras(cams, back)
    entries = json.loads((tmp_path / "c.json").read_text())
    assert "cx" in entries[0] and "cx" not in entries[1] and "cx" not in entries[2]


@pytest.mark.parametrize("text, words", [
    ("", "not valid JSON"),
    ('[{"id": 0, "img_name": "a"', "not valid JSON"),
    ('[{"id": 0, "img_name": "a", "fx": 1e9999999999999999999999}]', "number out of range"),
    ('{"id": 0}', "list"),
    ("[1]", "camera 0"),
    ('[{"id": 0, "img_name": "a", "width": 4, "height": 3, "position": [0, 0, 0], "fx": 1, "fy": 1}]',
     "rotation"),
    ('[{"id": 0, "img_name": "a", "width": "4", "height": 3, "position": [0, 0, 0], '
     '"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "fx": 1, "fy": 1}]', "width"),
    ('[{"id": 0, "img_name": "a", "width": 4, "height": 3, "position": [0, 0], '
     '"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "fx": 1, "fy": 1}]', "position"),
    ('[{"id": 0, "img_name": "a", "width": 4, "height": 3, "position": [0, "0", 0], '
     '"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "fx": 1, "fy": 1}]', "position"),
    ('[{"id": 0, "img_name": "a", "width": 4, "height": 3, "position": [0, 0, NaN], '
     '"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "fx": 1, "fy": 1}]', "non-finite"),
    ('[{"id": 0, "img_name": "a", "width": 4, "height": 3, "position": [0, 0, 0], '
     '"rotation": [[2, 0, 0], [0, 1, 0], [0, 0, 1]], "fx": 1, "fy": 1}]', "orthonormal"),
    ('[{"id": 0, "img_name": "a", "width": 4, "height": 3, "position": [0, 0, 0], '
     '"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "fx": 1, "fy": 1}]', "reflection"),
    ('[{"id": 0, "img_name": "a", "width": 4, "height": 3, "position": [0, 0, 0], '
     '"rotation": [[1, 0, 0], [0, 1, 0]], "fx": 1, "fy": 1}]', "rotation"),
])
def test_cameras_json_malformed(tmp_path: Path, text: str, words: str) -> None:
    path = tmp_path / "cameras.json"
    path.write_text(text)
    with pytest.raises(InputError) as excinfo:
        read_cameras_json(path)
    assert_one_line_error(excinfo, path, words)


def test_cameras_json_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError) as excinfo:
        read_cameras_json(tmp_path / "nope.json")
    assert_one_line_error(excinfo, tmp_path / "nope.json", "not found")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match="not valid JSON"):
        read_cameras_json(tmp_path / "bin.json")


# ----------------------------------------------------------------------------------------------------------
# transforms.json
# ----------------------------------------------------------------------------------------------------------


@needs_fox
def test_transforms_fox_axes() -> None:
    """Centres are the matrix's translation column; the camera looks along −z of the OpenGL camera frame."""
    frames = json.loads((FOX / "transforms.json").read_text())["frames"]
    cams = read_transforms_json(FOX / "transforms.json")
    assert len(cams) == 67
    for cam, frame in zip(cams, frames, strict=True):
        c2w = np.array(frame["transform_matrix"])
        assert (cam.width, cam.height) == (450, 800)
        assert (cam.fx, cam.fy, cam.cx, cam.cy) == (595.8529641384994, 595.4067848368079, 225.0, 400.0)
        assert cam.name == Path(frame["file_path"]).stem
        assert cam.image_path == FOX / frame["file_path"] and cam.image_path.is_file()
        np.testing.assert_allclose(cam.center, c2w[:3, 3], atol=1e-12)
        # The file's rotations are orthonormal only to ~1e-6 (float32 round-off); ours is the nearest rotation.
        np.testing.assert_allclose(cam.R[2], -c2w[:3, 2], atol=5e-6)  # forward = −z_gl
        np.testing.assert_allclose(cam.R[1], -c2w[:3, 1], atol=5e-6)  # down = −y_gl
        np.testing.assert_allclose(cam.R[0], c2w[:3, 0], atol=5e-6)   # right = x_gl
        np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(cam.R) == pytest.approx(1.0)


@needs_fox
def test_transforms_fox_cameras_look_at_the_figure() -> None:
    """The point nearest to all optical axes (the fox) projects inside every image, in front of the camera."""
    cams = read_transforms_json(FOX / "transforms.json")
    a, b = np.zeros((3, 3)), np.zeros(3)
    for cam in cams:
        d = cam.R[2]
        proj = np.eye(3) - np.outer(d, d)
        a += proj
        b += proj @ cam.center
    target = np.linalg.solve(a, b)
    for cam in cams:
        pc = cam.R @ target + cam.t
        assert pc[2] > 0
        u, v = cam.fx * pc[0] / pc[2] + cam.cx, cam.fy * pc[1] / pc[2] + cam.cy
        assert 0 <= u < cam.width and 0 <= v < cam.height, cam.name


@needs_fox
def test_transforms_fox_distorted_original_is_rejected() -> None:
    path = FOX / "transforms_original_fullres_distorted.json"
    with pytest.raises(InputError) as excinfo:
        read_transforms_json(path)
    assert_one_line_error(excinfo, path, "k1", "undistort")


def _png(path: Path, size: tuple[int, int], mode: str = "RGB") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new(mode, size, (10, 20, 30, 128)[: len(mode)]).save(path)


def _frame(file_path: str, **extra: object) -> dict:
    c2w = np.eye(4)
    c2w[:3, 3] = [0.5, -1.0, 4.0]
    return {"file_path": file_path, "transform_matrix": c2w.tolist(), **extra}


def test_transforms_camera_angle_and_extensions(tmp_path: Path) -> None:
    """NeRF-synthetic style: no extension, size from the image header, only camera_angle_x."""
    _png(tmp_path / "train" / "r_0.png", (40, 30))
    _png(tmp_path / "train" / "r_1.jpg", (40, 30))
    _png(tmp_path / "train" / "r_2.png", (40, 30))
    angle = 0.6911112070083618
    path = tmp_path / "transforms_train.json"
    path.write_text(json.dumps({"camera_angle_x": angle, "frames": [
        _frame("./train/r_0"), _frame("train/r_1"), _frame("./train/r_2.png", camera_angle_y=0.5)]}))
    cams = read_transforms_json(path)
    assert [c.image_path for c in cams] == [tmp_path / "train" / n for n in ("r_0.png", "r_1.jpg", "r_2.png")]
    assert [c.name for c in cams] == ["r_0", "r_1", "r_2"]
    fx = 40 / (2 * math.tan(angle / 2))
    assert (cams[0].width, cams[0].height, cams[0].fx, cams[0].fy, cams[0].cx, cams[0].cy) == (40, 30, fx, fx, 20, 15)
    assert cams[2].fy == pytest.approx(30 / (2 * math.tan(0.25))) and cams[2].fx == fx
    assert cams[0].fov_x == pytest.approx(angle)
    # Identity OpenGL pose: the camera looks down −z with y up, i.e. R = diag(1, −1, −1).
    np.testing.assert_array_equal(cams[0].R, np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(cams[0].center, [0.5, -1.0, 4.0])


def test_transforms_per_frame_intrinsics(tmp_path: Path) -> None:
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps({"fl_x": 100.0, "w": 64, "h": 48, "frames": [
        _frame("a.png"), _frame("b.png", fl_x=90.0, fl_y=91.0, cx=30.0, cy=20.0, w=60, h=40)]}))
    a, b = read_transforms_json(path)  # no image files needed: w/h are given
    assert (a.width, a.height, a.fx, a.fy, a.cx, a.cy) == (64, 48, 100.0, 100.0, 32.0, 24.0)
    assert (b.width, b.height, b.fx, b.fy, b.cx, b.cy) == (60, 40, 90.0, 91.0, 30.0, 20.0)


@pytest.mark.parametrize("document, words", [
    ("{", "not valid JSON"),
    ("[]", "JSON object"),
    ('{"camera_angle_x": 0.7}', "frames"),
    ('{"camera_angle_x": 0.7, "w": 4, "h": 3, "frames": [{"file_path": "a.png"}]}', "transform_matrix"),
    ('{"camera_angle_x": 0.7, "w": 4, "h": 3, "frames": [{"transform_matrix": [[1, 0, 0, 0]]}]}', "file_path"),
    ('{"camera_angle_x": 0.7, "w": 4, "h": 3, "frames": [{"file_path": "a.png", "transform_matrix": '
     '[[1, 0, 0, 0], [0, 1, 0, 0]]}]}', "transform_matrix"),
    ('{"w": 4, "h": 3, "frames": [{"file_path": "a.png", "transform_matrix": '
     '[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]}', "focal"),
    ('{"camera_angle_x": 0.7, "frames": [{"file_path": "missing", "transform_matrix": '
     '[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]}', "not found"),
    ('{"fl_x": 5, "w": 4, "h": 3, "k1": 0.1, "frames": [{"file_path": "a.png", "transform_matrix": '
     '[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]}', "undistort"),
    ('{"fl_x": 5, "w": 4, "h": 3, "camera_model": "OPENCV_FISHEYE", "frames": [{"file_path": "a.png", '
     '"transform_matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]}', "undistort"),
    ('{"fl_x": 5, "w": 4, "h": 3, "frames": [{"file_path": "a.png", "transform_matrix": '
     '[[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]}]}', "orthonormal"),
])
def test_transforms_malformed(tmp_path: Path, document: str, words: str) -> None:
    path = tmp_path / "transforms.json"
    path.write_text(document)
    with pytest.raises(InputError) as excinfo:
        read_transforms_json(path)
    assert_one_line_error(excinfo, path, words)


def test_transforms_unreadable_image(tmp_path: Path) -> None:
    (tmp_path / "a.png").write_bytes(b"not an image")
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps({"camera_angle_x": 0.7, "frames": [_frame("a.png")]}))
    with pytest.raises(InputError) as excinfo:
        read_transforms_json(path)
    assert_one_line_error(excinfo, path, "a.png")
