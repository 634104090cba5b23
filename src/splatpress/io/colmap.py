"""COLMAP sparse models: ``cameras``/``images``/``points3D`` in ``.bin`` or ``.txt``, read; text, written.

Every reader returns ``list[Camera]`` in the conventions of :mod:`splatpress.cameras` (world → camera
``x_c = R·x_w + t``, OpenCV axes: x right, y down, z forward; principal point measured from the image's
top-left corner). Every malformed input raises :class:`~splatpress.errors.InputError` with a one-line message
``"<path>: <problem>"``; no parser exception (``struct.error``, ``KeyError``, ``json.JSONDecodeError``, …)
escapes.

The layout of COLMAP's ``read_write_model.py``, little-endian. ``PINHOLE`` and ``SIMPLE_PINHOLE`` cameras
are accepted, and ``SIMPLE_RADIAL``/``RADIAL``/``OPENCV``/``FULL_OPENCV`` with all distortion coefficients
zero; distorted models must be undistorted first (``colmap image_undistorter``).
``qvec`` = (w, x, y, z) and ``tvec`` are world → camera.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from splatpress.cameras import Camera
from splatpress.io.atomic import atomic_write
from splatpress.io.camera_parsing import PathLike, fail, name_without_extension, quat_to_rotation, read_input

__all__ = ["COLMAP_CAMERA_MODELS", "read_colmap", "read_colmap_points", "write_colmap_text"]

#: COLMAP camera models: model id → (name, number of parameters), as in COLMAP's ``read_write_model.py`` (the id
#: is the position in this list).
COLMAP_CAMERA_MODELS: dict[int, tuple[str, int]] = dict(enumerate([
    ("SIMPLE_PINHOLE", 3), ("PINHOLE", 4), ("SIMPLE_RADIAL", 4), ("RADIAL", 5),
    ("OPENCV", 8), ("OPENCV_FISHEYE", 8), ("FULL_OPENCV", 12), ("FOV", 5),
    ("SIMPLE_RADIAL_FISHEYE", 4), ("RADIAL_FISHEYE", 5), ("THIN_PRISM_FISHEYE", 12), ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
]))
_COLMAP_MODEL_PARAMS = {name: count for name, count in COLMAP_CAMERA_MODELS.values()}


class _BinaryReader:
    """Bounds-checked little-endian reads from a whole file in memory."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.data = read_input(path, "a COLMAP binary file")
        self.offset = 0

    @property
    def remaining(self) -> int:
        return len(self.data) - self.offset

    def unpack(self, fmt: str, what: str) -> tuple[Any, ...]:
        size = struct.calcsize(fmt)
        if size > self.remaining:
            raise fail(self.path, f"truncated: file ends inside {what} (byte {len(self.data)})")
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset += size
        return values

    def skip(self, size: int, what: str) -> None:
        if size > self.remaining:
            raise fail(self.path, f"truncated: file ends inside {what} (byte {len(self.data)})")
        self.offset += size

    def cstring(self, what: str) -> str:
        end = self.data.find(b"\x00", self.offset)
        if end < 0:
            raise fail(self.path, f"truncated: file ends inside {what}")
        raw = self.data[self.offset:end]
        self.offset = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise fail(self.path, f"{what} is not UTF-8") from None

    def count(self, record_size: int, what: str) -> int:
        """A uint64 record count, rejected if the file cannot hold that many records of ``record_size``."""
        (n,) = self.unpack("<Q", f"the {what} count")
        if n * record_size > self.remaining:
            raise fail(self.path, f"wrong count: {n} {what} cannot fit in the remaining {self.remaining}"
                                   " bytes")
        return n

    def finish(self, what: str) -> None:
        if self.remaining:
            raise fail(self.path, f"wrong count: {self.remaining} bytes left over after the last {what}")


def _text_lines(path: Path) -> list[str]:
    data = read_input(path, "a COLMAP text file")
    try:
        return data.decode("utf-8").splitlines()
    except UnicodeDecodeError:
        raise fail(path, "not a text file (not UTF-8)") from None


def _tokens(path: Path, line_no: int, line: str, minimum: int, layout: str) -> list[str] | None:
    """The tokens of a data line of a COLMAP text file, ``None`` for a blank or comment line; a clear error naming
    the ``layout`` when there are fewer than ``minimum``."""
    line = line.strip()
    if not line or line.startswith("#"):
        return None
    tokens = line.split()
    if len(tokens) < minimum:
        raise fail(path, f"line {line_no}: expected {layout}")
    return tokens


def _parse(path: Path, line_no: int, convert: type, token: str, what: str) -> Any:
    try:
        value = convert(token)
    except ValueError:
        raise fail(path, f"line {line_no}: {what} {token!r} is not a valid {convert.__name__}") from None
    if convert is float and not math.isfinite(value):
        raise fail(path, f"line {line_no}: {what} is not finite")
    return value


def _model_file(sparse_dir: PathLike, stem: str) -> Path:
    """The model file ``stem.bin`` in ``sparse_dir``, else ``stem.txt``; an ``InputError`` if neither."""
    directory = Path(sparse_dir)
    for suffix in (".bin", ".txt"):
        candidate = directory / f"{stem}{suffix}"
        if candidate.is_file():
            return candidate
    raise fail(directory, f"no COLMAP {stem}.bin or {stem}.txt")


# Pinhole-family COLMAP models: the index of the first distortion parameter (those after it must be zero, which
# makes the model an undistorted pinhole). Fisheye models are not pinholes even with zero coefficients.
_PINHOLE_FAMILY = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 3, "RADIAL": 3, "OPENCV": 4,
                   "FULL_OPENCV": 4}
_UNDISTORT = ("undistort the images first (`colmap image_undistorter --image_path IMAGES --input_path SPARSE "
              "--output_path OUT --output_type COLMAP`) and pass its output folder as the source")


def _intrinsics(path: Path, camera_id: int, model: str, width: int, height: int,
                params: Sequence[float]) -> tuple[int, int, float, float, float, float]:
    """(width, height, fx, fy, cx, cy) of a COLMAP camera.

    PINHOLE and SIMPLE_PINHOLE are read as they are; SIMPLE_RADIAL, RADIAL, OPENCV and FULL_OPENCV only when all
    their distortion coefficients are zero (they are then the same pinhole, as a ``transforms.json`` with
    ``camera_model`` OPENCV and zero coefficients is). Anything else is refused naming the model: the renderer is a
    pinhole camera, and distorted photos must be undistorted first.
    """
    if model not in _PINHOLE_FAMILY:
        raise fail(path, f"camera {camera_id} uses the {model} camera model, which is not a pinhole camera; "
                          f"only PINHOLE and SIMPLE_PINHOLE (or a model with zero distortion) are supported: "
                          f"{_UNDISTORT}")
    if not all(math.isfinite(p) for p in params):
        raise fail(path, f"camera {camera_id} has non-finite parameters")
    distortion = list(params[_PINHOLE_FAMILY[model]:])
    if any(distortion):
        raise fail(path, f"camera {camera_id} uses the {model} camera model with distortion "
                          f"({', '.join(f'{v:g}' for v in distortion)}); only PINHOLE and SIMPLE_PINHOLE are "
                          f"supported: {_UNDISTORT}")
    if width <= 0 or height <= 0:
        raise fail(path, f"camera {camera_id} has an invalid size {width}×{height}")
    if _PINHOLE_FAMILY[model] == 3:
        f, cx, cy = params[:3]
        fx = fy = f
    else:
        fx, fy, cx, cy = params[:4]
    if fx <= 0 or fy <= 0:
        raise fail(path, f"camera {camera_id} has non-positive focal lengths fx={fx}, fy={fy}")
    return width, height, fx, fy, cx, cy


def _read_colmap_cameras_bin(path: Path) -> dict[int, tuple[int, int, float, float, float, float]]:
    reader = _BinaryReader(path)
    n = reader.count(24, "cameras")
    cameras = {}
    for index in range(n):
        camera_id, model_id, width, height = reader.unpack("<iiQQ", f"camera {index}")
        if model_id not in COLMAP_CAMERA_MODELS:
            raise fail(path, f"camera {camera_id} has unknown camera model id {model_id}")
        model, n_params = COLMAP_CAMERA_MODELS[model_id]
        params = reader.unpack(f"<{n_params}d", f"the parameters of camera {camera_id}")
        cameras[camera_id] = _intrinsics(path, camera_id, model, width, height, params)
    reader.finish("camera")
    return cameras


def _read_colmap_cameras_txt(path: Path) -> dict[int, tuple[int, int, float, float, float, float]]:
    cameras = {}
    for line_no, line in enumerate(_text_lines(path), 1):
        tokens = _tokens(path, line_no, line, 4, "CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")
        if tokens is None:
            continue
        camera_id = _parse(path, line_no, int, tokens[0], "camera id")
        model = tokens[1]
        if model not in _COLMAP_MODEL_PARAMS:
            raise fail(path, f"line {line_no}: unknown camera model {model!r}")
        width = _parse(path, line_no, int, tokens[2], "width")
        height = _parse(path, line_no, int, tokens[3], "height")
        expected = _COLMAP_MODEL_PARAMS[model]
        if len(tokens) - 4 != expected:
            raise fail(path, f"line {line_no}: {model} takes {expected} parameters, got {len(tokens) - 4}")
        params = [_parse(path, line_no, float, token, "parameter") for token in tokens[4:]]
        cameras[camera_id] = _intrinsics(path, camera_id, model, width, height, params)
    return cameras


# (image id, qvec, tvec, camera id, name) per registered image.
_ImageRecord = tuple[int, tuple[float, ...], tuple[float, ...], int, str]


def _read_colmap_images_bin(path: Path) -> list[_ImageRecord]:
    reader = _BinaryReader(path)
    n = reader.count(73, "images")  # 4 + 32 + 24 + 4 + 1 (empty name) + 8 bytes at the least
    images = []
    for index in range(n):
        image_id, qw, qx, qy, qz, tx, ty, tz, camera_id = reader.unpack("<i7di", f"image {index}")
        name = reader.cstring(f"the name of image {image_id}")
        (n_points,) = reader.unpack("<Q", f"the 2D point count of image {image_id}")
        if n_points * 24 > reader.remaining:
            raise fail(path, f"wrong count: image {image_id} claims {n_points} 2D points, more than the "
                              "file holds")
        reader.skip(24 * n_points, f"the 2D points of image {image_id}")
        images.append((image_id, (qw, qx, qy, qz), (tx, ty, tz), camera_id, name))
    reader.finish("image")
    return images


def _read_colmap_images_txt(path: Path) -> list[_ImageRecord]:
    lines = _text_lines(path)
    images = []
    line_no = 0
    while line_no < len(lines):
        line = lines[line_no]
        line_no += 1
        tokens = _tokens(path, line_no, line, 10, "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        if tokens is None:
            continue
        image_id = _parse(path, line_no, int, tokens[0], "image id")
        values = [_parse(path, line_no, float, token, "pose value") for token in tokens[1:8]]
        camera_id = _parse(path, line_no, int, tokens[8], "camera id")
        name = " ".join(tokens[9:])
        # The next line holds the image's 2D points (X Y POINT3D_ID triples); COLMAP writes it even when
        # empty.
        if line_no < len(lines):
            points = lines[line_no].split()
            if len(points) % 3:
                raise fail(path, f"line {line_no + 1}: 2D points of image {image_id} are not "
                                  "(X, Y, POINT3D_ID) triples")
            line_no += 1
        images.append((image_id, tuple(values[:4]), tuple(values[4:]), camera_id, name))
    return images


def read_colmap(sparse_dir: PathLike, images_root: PathLike | None = None) -> list[Camera]:
    """Read the cameras of a COLMAP sparse model (``cameras``/``images``, ``.bin`` preferred over ``.txt``).

    Cameras are sorted by image name (then by the full COLMAP name), as the reference loader does. ``name`` is
    the image's file name without extension, ``uid`` the COLMAP image id and ``image_path`` is
    ``images_root / <COLMAP image name>`` (``None`` without ``images_root``).
    """
    cameras_file = _model_file(sparse_dir, "cameras")
    images_file = _model_file(sparse_dir, "images")
    read_cameras = _read_colmap_cameras_bin if cameras_file.suffix == ".bin" else _read_colmap_cameras_txt
    read_images = _read_colmap_images_bin if images_file.suffix == ".bin" else _read_colmap_images_txt
    intrinsics = read_cameras(cameras_file)
    records = read_images(images_file)
    cameras = []
    seen: set[str] = set()
    for image_id, qvec, tvec, camera_id, colmap_name in records:
        where = f"image {image_id} ({colmap_name})"
        if camera_id not in intrinsics:
            raise fail(images_file, f"{where} refers to camera {camera_id}, which {cameras_file.name} lacks")
        if colmap_name in seen:
            raise fail(images_file, f"{where} is listed twice")
        seen.add(colmap_name)
        if not all(math.isfinite(v) for v in (*qvec, *tvec)):
            raise fail(images_file, f"{where} has a non-finite pose")
        norm = math.sqrt(sum(v * v for v in qvec))
        if not norm > 1e-8:
            raise fail(images_file, f"{where} has a zero quaternion")
        R = quat_to_rotation([v / norm for v in qvec])
        width, height, fx, fy, cx, cy = intrinsics[camera_id]
        image_path = None if images_root is None else Path(images_root) / colmap_name
        camera = Camera(name_without_extension(colmap_name), width, height, fx, fy, cx, cy, R,
                        np.array(tvec), image_path=image_path, uid=image_id)
        cameras.append((colmap_name, camera))
    cameras.sort(key=lambda item: (item[1].name, item[0]))
    return [camera for _, camera in cameras]


_POINT_RECORD = np.dtype([("id", "<u8"), ("xyz", "<f8", 3), ("rgb", "u1", 3), ("error", "<f8"),
                          ("track_length", "<u8")])  # 51 bytes, packed


def _read_colmap_points_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    reader = _BinaryReader(path)
    n = reader.count(_POINT_RECORD.itemsize, "points")
    if reader.remaining == n * _POINT_RECORD.itemsize:  # no tracks at all: parse in one go
        records = np.frombuffer(reader.data, dtype=_POINT_RECORD, count=n, offset=reader.offset)
        if not records["track_length"].any():
            xyz, rgb = records["xyz"].astype(np.float64), records["rgb"].astype(np.uint8)
            if not np.all(np.isfinite(xyz)):
                raise fail(path, "non-finite point coordinates")
            return xyz, rgb
    xyz = np.empty((n, 3), dtype=np.float64)
    rgb = np.empty((n, 3), dtype=np.uint8)
    for index in range(n):
        values = reader.unpack("<Q3d3BdQ", f"point {index}")
        xyz[index] = values[1:4]
        rgb[index] = values[4:7]
        track_length = values[8]
        if track_length * 8 > reader.remaining:
            raise fail(path, f"wrong count: point {values[0]} claims a track of {track_length}, more than "
                              "the file holds")
        reader.skip(8 * track_length, f"the track of point {values[0]}")
    reader.finish("point")
    if not np.all(np.isfinite(xyz)):
        raise fail(path, "non-finite point coordinates")
    return xyz, rgb


def _read_colmap_points_txt(path: Path) -> tuple[np.ndarray, np.ndarray]:
    xyz_rows: list[list[float]] = []
    rgb_rows: list[list[int]] = []
    for line_no, line in enumerate(_text_lines(path), 1):
        layout = "POINT3D_ID X Y Z R G B ERROR TRACK[] (IMAGE_ID, POINT2D_IDX pairs)"
        tokens = _tokens(path, line_no, line, 8, layout)
        if tokens is None:
            continue
        if (len(tokens) - 8) % 2:
            raise fail(path, f"line {line_no}: expected {layout}")
        xyz_rows.append([_parse(path, line_no, float, token, "coordinate") for token in tokens[1:4]])
        colour = [_parse(path, line_no, int, token, "colour") for token in tokens[4:7]]
        if not all(0 <= c <= 255 for c in colour):
            raise fail(path, f"line {line_no}: colour {colour} is outside 0..255")
        rgb_rows.append(colour)
    xyz = np.array(xyz_rows, dtype=np.float64).reshape(-1, 3)
    return xyz, np.array(rgb_rows, dtype=np.uint8).reshape(-1, 3)


def read_colmap_points(sparse_dir: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """The sparse point cloud of a COLMAP model: xyz float64 (P, 3) and rgb uint8 (P, 3), in file order.

    Reads ``points3D.bin`` (preferred) or ``points3D.txt``; tracks are skipped (they may be empty).
    """
    path = _model_file(sparse_dir, "points3D")
    return _read_colmap_points_bin(path) if path.suffix == ".bin" else _read_colmap_points_txt(path)


def write_colmap_text(cameras: list[Camera], points: np.ndarray, colors: np.ndarray, sparse_dir: Path,
                      image_ext: str = ".png") -> None:
    """Write a COLMAP text model with one shared PINHOLE camera (all ``cameras`` share its intrinsics)."""
    from scipy.spatial.transform import Rotation

    sparse_dir.mkdir(parents=True, exist_ok=True)
    c0 = cameras[0]
    with atomic_write(sparse_dir / "cameras.txt") as f:
        f.write(b"# Camera list with one line of data per camera:\n")
        fx, fy, cx, cy = (float(v) for v in (c0.fx, c0.fy, c0.cx, c0.cy))
        f.write(f"1 PINHOLE {c0.width} {c0.height} {fx!r} {fy!r} {cx!r} {cy!r}\n".encode())
    lines = ["# Image list with two lines of data per image:"]
    for i, cam in enumerate(cameras):
        x, y, z, w = (float(v) for v in Rotation.from_matrix(cam.R).as_quat())
        tx, ty, tz = (float(v) for v in cam.t)
        lines.append(f"{i + 1} {w!r} {x!r} {y!r} {z!r} {tx!r} {ty!r} {tz!r} 1 {cam.name}{image_ext}")
        lines.append("")
    with atomic_write(sparse_dir / "images.txt") as f:
        f.write(("\n".join(lines) + "\n").encode())
    rows = ["# 3D point list with one line of data per point:"]
    for i, (p, c) in enumerate(zip(points, colors, strict=True)):
        x, y, z = (float(v) for v in p)
        rows.append(f"{i + 1} {x!r} {y!r} {z!r} {int(c[0])} {int(c[1])} {int(c[2])} 0.0")
    with atomic_write(sparse_dir / "points3D.txt") as f:
        f.write(("\n".join(rows) + "\n").encode())
