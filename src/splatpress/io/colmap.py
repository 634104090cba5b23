"""Camera file formats: INRIA ``cameras.json``, COLMAP sparse models and NeRF ``transforms*.json``.

Every reader returns ``list[Camera]`` in the conventions of :mod:`splatpress.cameras` (world → camera
``x_c = R·x_w + t``, OpenCV axes: x right, y down, z forward; principal point measured from the image's
top-left corner). Every malformed input raises :class:`~splatpress.errors.InputError` with a one-line message
``"<path>: <problem>"``; no parser exception (``struct.error``, ``KeyError``, ``json.JSONDecodeError``, …)
escapes.

Formats
-------
``cameras.json`` (written by the reference 3DGS trainer's ``camera_to_JSON``)
    A list of ``{"id", "img_name", "width", "height", "position", "rotation", "fy", "fx"}``; ``position`` is
    the camera centre C in world coordinates and ``rotation`` the 3×3 camera → world rotation, so
    ``R = rotation.T`` and ``t = −R·C``. The format stores no principal point: the image centre (W/2, H/2) is
    used.
    :func:`write_cameras_json` adds ``"cx"``/``"cy"`` keys only for a camera whose principal point is
    off-centre (readers that look keys up by name ignore them), so such cameras survive a round trip too.
COLMAP (``cameras.bin``/``images.bin``/``points3D.bin`` or the ``.txt`` twins)
    The layout of COLMAP's ``read_write_model.py``, little-endian. Only ``PINHOLE`` and ``SIMPLE_PINHOLE``
    cameras are accepted; distorted models must be undistorted first (``colmap image_undistorter``).
    ``qvec`` = (w, x, y, z) and ``tvec`` are world → camera.
NeRF / instant-ngp / nerfstudio ``transforms*.json``
    ``transform_matrix`` is camera → world in OpenGL camera axes (y up, z backward); the y and z camera axes
    are flipped to reach OpenCV axes, as the reference 3DGS ``readCamerasFromTransforms`` does.
"""

from __future__ import annotations

import decimal
import json
import math
import os
import struct
from collections.abc import Mapping, Sequence
from decimal import Decimal
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from splatpress.cameras import Camera
from splatpress.errors import InputError
from splatpress.io.atomic import atomic_write

__all__ = [
    "COLMAP_CAMERA_MODELS",
    "IMAGE_EXTENSIONS",
    "read_cameras_json",
    "read_colmap",
    "read_colmap_points",
    "read_transforms_json",
    "write_cameras_json",
]

PathLike = str | os.PathLike[str]

#: COLMAP camera models: model id → (name, number of parameters), as in COLMAP's ``read_write_model.py``.
COLMAP_CAMERA_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8),
    6: ("FULL_OPENCV", 12),
    7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5),
    10: ("THIN_PRISM_FISHEYE", 12),
    11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
_COLMAP_MODEL_PARAMS = {name: count for name, count in COLMAP_CAMERA_MODELS.values()}

#: Extensions tried, in order, for a ``transforms.json`` ``file_path`` whose file does not exist as written.
IMAGE_EXTENSIONS: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".JPG", ".PNG", ".JPEG")

# Distortion keys of instant-ngp / nerfstudio transforms files; a non-zero value means a distorted camera.
_TRANSFORMS_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
_TRANSFORMS_PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV")

# A camera rotation read from a file must be orthonormal to this tolerance (max |RᵀR − I|).
_ROTATION_TOLERANCE = 1e-4


def _fail(path: PathLike, problem: str) -> InputError:
    """The one-line error for ``path``."""
    return InputError(f"{path}: {' '.join(str(problem).split())}")


# ----------------------------------------------------------------------------------------------------------
# Shared geometry helpers
# ----------------------------------------------------------------------------------------------------------


def _translation(R: np.ndarray, center: Sequence[float | Fraction | int]) -> np.ndarray:
    """``t = −R·C`` computed exactly and rounded once to float64 (correctly rounded, reproducible anywhere).

    ``center`` may hold floats, ints or exact :class:`~fractions.Fraction` values (a cameras.json position is
    read exactly, digit for digit).
    """
    exact = [Fraction(value) for value in center]
    return np.array([float(-sum(Fraction(float(R[i, j])) * exact[j] for j in range(3))) for i in range(3)])


def _exact_center(R: np.ndarray, t: np.ndarray) -> list[Fraction]:
    """The exact solution C of ``−R·C = t`` in rational arithmetic (Cramer's rule on the float entries)."""
    m = [[Fraction(float(R[i, j])) for j in range(3)] for i in range(3)]
    b = [-Fraction(float(v)) for v in t]

    def det(a: list[list[Fraction]]) -> Fraction:
        return (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
                - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
                + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]))

    d = det(m)
    if d == 0:
        raise ValueError("camera rotation is singular")
    center = []
    for k in range(3):
        column_replaced = [[b[i] if j == k else m[i][j] for j in range(3)] for i in range(3)]
        center.append(det(column_replaced) / d)
    return center


def _decimal_text(value: Fraction, digits: int) -> str:
    """``value`` rounded to ``digits`` significant decimal digits, as a JSON number."""
    with decimal.localcontext() as context:
        context.prec = digits
        context.Emax, context.Emin = 999_999, -999_999
        return str(Decimal(value.numerator) / Decimal(value.denominator))


def _position_text(R: np.ndarray, t: np.ndarray) -> list[str]:
    """The shortest decimal camera centre from which :func:`read_cameras_json` recovers ``t`` exactly.

    Usually the nearest float64 to the exact centre (17 digits) already does; when a component of ``t`` is tiny
    against the centre's magnitude, more digits are written (JSON numbers may have any number of digits; other
    readers just round them to the nearest float).
    """
    center = _exact_center(R, t)
    candidates: list[list[str]] = [[repr(float(c)) for c in center]]
    candidates += [[_decimal_text(c, digits) for c in center] for digits in (20, 25, 32, 50, 100, 200, 400, 800)]
    for texts in candidates:
        if np.array_equal(_translation(R, [Fraction(Decimal(text)) for text in texts]), t):
            return texts
    return candidates[-1]


def _check_rotation(path: PathLike, what: str, R: np.ndarray) -> None:
    """Reject a matrix that is not a proper rotation (non-finite, scaled, sheared or mirrored)."""
    if not np.all(np.isfinite(R)):
        raise _fail(path, f"{what}: rotation has non-finite entries")
    error = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if error > _ROTATION_TOLERANCE:
        raise _fail(path, f"{what}: rotation is not orthonormal (max |RᵀR − I| = {error:.2g})")
    if np.linalg.det(R) < 0:
        raise _fail(path, f"{what}: rotation is a reflection (determinant < 0)")


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to ``M`` in the Frobenius norm (polar decomposition, ``U·Vᵀ`` of its SVD)."""
    u, _, vt = np.linalg.svd(M)
    return u @ vt


def _quat_to_rotation(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of the unit quaternion (w, x, y, z) (COLMAP's ``qvec2rotmat``)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * y * y - 2 * z * z, 2 * x * y - 2 * w * z, 2 * z * x + 2 * w * y],
        [2 * x * y + 2 * w * z, 1 - 2 * x * x - 2 * z * z, 2 * y * z - 2 * w * x],
        [2 * z * x - 2 * w * y, 2 * y * z + 2 * w * x, 1 - 2 * x * x - 2 * y * y],
    ])


def _name_without_extension(name: str) -> str:
    """An image's name as the reference writes it in cameras.json: the file name without its extension."""
    return Path(name).stem


# ----------------------------------------------------------------------------------------------------------
# cameras.json
# ----------------------------------------------------------------------------------------------------------


def _number(path: PathLike, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | Decimal):
        raise _fail(path, f"{where} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise _fail(path, f"{where} must be finite, got {value}")
    return value


def _positive_int(path: PathLike, where: str, value: Any) -> int:
    number = _number(path, where, value)
    if number <= 0 or number != int(number):
        raise _fail(path, f"{where} must be a positive integer, got {value}")
    return int(number)


def _is_list_of_lists(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(row, list) for row in value)


def _matrix(path: PathLike, where: str, value: Any, rows: int, cols: int | None = None) -> np.ndarray:
    """A list (cols None) or list of lists of numbers of the given shape, as float64."""
    shape = (rows,) if cols is None else (rows, cols)
    text = "×".join(map(str, shape))
    leaves = value if cols is None else [x for row in value for x in row] if _is_list_of_lists(value) else None
    if not isinstance(leaves, list) or not all(
            isinstance(x, int | float | Decimal) and not isinstance(x, bool) for x in leaves):
        raise _fail(path, f"{where} must be a {text} array of numbers")
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise _fail(path, f"{where} must be a {text} array of numbers") from None
    if array.shape != shape:
        raise _fail(path, f"{where} must have shape {text}, got {'×'.join(map(str, array.shape))}")
    if not np.all(np.isfinite(array)):
        raise _fail(path, f"{where} has non-finite entries")
    return array


def _exact(value: int | Decimal, approx: float) -> Fraction:
    """The exact value of a JSON number (``approx`` where it has an absurd exponent or length)."""
    if isinstance(value, Decimal):
        sign, digits, exponent = value.as_tuple()
        if not isinstance(exponent, int) or abs(exponent) > 1000 or len(digits) > 1000:
            return Fraction(approx)
    return Fraction(value)


def _parse_json(path: PathLike, data: bytes, exact: bool = False) -> Any:
    """``data`` parsed as JSON (errors name ``path``); with ``exact`` non-integer numbers are Decimal."""
    try:
        return json.loads(data.decode("utf-8"), parse_float=Decimal if exact else float)
    except UnicodeDecodeError:
        raise _fail(path, "not valid JSON (not UTF-8 text)") from None
    except (json.JSONDecodeError, RecursionError) as error:
        raise _fail(path, f"not valid JSON ({error})") from None
    except ArithmeticError:  # decimal.InvalidOperation: an exponent beyond Decimal's range, such as 1e99999999999
        raise _fail(path, "not valid JSON (a number out of range)") from None


def _load_json(path: PathLike, exact: bool = False) -> Any:
    """The parsed JSON file; with ``exact`` its non-integer numbers are :class:`~decimal.Decimal`."""
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except FileNotFoundError:
        raise _fail(path, "file not found") from None
    except IsADirectoryError:
        raise _fail(path, "is a directory, expected a JSON file") from None
    except OSError as error:
        raise _fail(path, f"cannot read: {error.strerror or error}") from None
    return _parse_json(path, data, exact)


def read_cameras_json(path: PathLike) -> list[Camera]:
    """Read an INRIA 3DGS ``cameras.json``; cameras keep the file's order.

    ``uid`` is the entry's ``id``, ``name`` its ``img_name``; ``image_path`` is ``None`` (the file does not
    say where the images are). The principal point is the image centre unless the entry has ``cx``/``cy``.
    """
    return _cameras_from_json(path, _load_json(path, exact=True))


def parse_cameras_json(data: bytes, name: PathLike = "cameras.json") -> list[Camera]:
    """:func:`read_cameras_json` of the bytes of a ``cameras.json`` (errors name ``name``)."""
    return _cameras_from_json(name, _parse_json(name, data, exact=True))


def _cameras_from_json(path: PathLike, data: Any) -> list[Camera]:
    if not isinstance(data, list):
        raise _fail(path, f"expected a JSON list of cameras, got {type(data).__name__}")
    cameras = []
    for index, entry in enumerate(data):
        where = f"camera {index}"
        if not isinstance(entry, dict):
            raise _fail(path, f"{where} is a {type(entry).__name__}, expected an object")
        missing = [key for key in ("id", "img_name", "width", "height", "position", "rotation", "fx", "fy")
                   if key not in entry]
        if missing:
            raise _fail(path, f"{where} lacks key(s) {', '.join(missing)}")
        uid = entry["id"]
        if isinstance(uid, bool) or not isinstance(uid, int):
            raise _fail(path, f"{where}: id must be an integer, got {uid!r}")
        name = entry["img_name"]
        if not isinstance(name, str):
            raise _fail(path, f"{where}: img_name must be a string, got {type(name).__name__}")
        width = _positive_int(path, f"{where}: width", entry["width"])
        height = _positive_int(path, f"{where}: height", entry["height"])
        fx = _number(path, f"{where}: fx", entry["fx"])
        fy = _number(path, f"{where}: fy", entry["fy"])
        if fx <= 0 or fy <= 0:
            raise _fail(path, f"{where}: focal lengths must be positive, got fx={fx}, fy={fy}")
        cx = _number(path, f"{where}: cx", entry["cx"]) if "cx" in entry else width / 2.0
        cy = _number(path, f"{where}: cy", entry["cy"]) if "cy" in entry else height / 2.0
        position = _matrix(path, f"{where}: position", entry["position"], 3)  # validates shape and values
        rotation = _matrix(path, f"{where}: rotation", entry["rotation"], 3, 3)
        _check_rotation(path, where, rotation)
        R = np.ascontiguousarray(rotation.T)
        exact_position = [_exact(value, float(approx))
                          for value, approx in zip(entry["position"], position, strict=True)]
        t = _translation(R, exact_position)
        cameras.append(Camera(name, width, height, fx, fy, cx, cy, R, t, uid=uid))
    return cameras


def write_cameras_json(cameras: Sequence[Camera], path: PathLike) -> None:
    """Write ``cameras`` as an INRIA 3DGS ``cameras.json``, atomically, in the given order.

    Entries are those of the reference ``camera_to_JSON``; ``cx``/``cy`` are added only where the principal
    point is not the image centre. Floats are written with their shortest exact representation; the centre,
    which the camera only holds implicitly (C = −Rᵀt), is written with as many digits as it takes for
    :func:`read_cameras_json` to give back the same ``t``. So write → read returns equal cameras, and
    read → write → read is exact.
    """
    data = cameras_json_bytes(cameras)
    with atomic_write(path) as handle:
        handle.write(data)


def cameras_json_bytes(cameras: Sequence[Camera]) -> bytes:
    """The bytes :func:`write_cameras_json` writes for ``cameras``."""
    entries = []
    for camera in cameras:
        values = np.concatenate([camera.R.ravel(), camera.t, [camera.fx, camera.fy, camera.cx, camera.cy]])
        if not np.all(np.isfinite(values)):
            raise ValueError(f"camera {camera.name!r} has non-finite parameters")
        fields = [
            f'"id": {int(camera.uid)}',
            f'"img_name": {json.dumps(camera.name)}',
            f'"width": {int(camera.width)}',
            f'"height": {int(camera.height)}',
            f'"position": [{", ".join(_position_text(camera.R, camera.t))}]',
            f'"rotation": {json.dumps([[float(v) for v in row] for row in camera.R.T])}',
            f'"fy": {float(camera.fy)!r}',
            f'"fx": {float(camera.fx)!r}',
        ]
        if camera.cx != camera.width / 2.0 or camera.cy != camera.height / 2.0:
            fields += [f'"cx": {float(camera.cx)!r}', f'"cy": {float(camera.cy)!r}']
        entries.append("{" + ", ".join(fields) + "}")
    return ("[" + ", ".join(entries) + "]").encode("utf-8")


# ----------------------------------------------------------------------------------------------------------
# COLMAP
# ----------------------------------------------------------------------------------------------------------


class _BinaryReader:
    """Bounds-checked little-endian reads from a whole file in memory."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.data = path.read_bytes()
        except FileNotFoundError:
            raise _fail(path, "file not found") from None
        except OSError as error:
            raise _fail(path, f"cannot read: {error.strerror or error}") from None
        self.offset = 0

    @property
    def remaining(self) -> int:
        return len(self.data) - self.offset

    def unpack(self, fmt: str, what: str) -> tuple[Any, ...]:
        size = struct.calcsize(fmt)
        if size > self.remaining:
            raise _fail(self.path, f"truncated: file ends inside {what} (byte {len(self.data)})")
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset += size
        return values

    def skip(self, size: int, what: str) -> None:
        if size > self.remaining:
            raise _fail(self.path, f"truncated: file ends inside {what} (byte {len(self.data)})")
        self.offset += size

    def cstring(self, what: str) -> str:
        end = self.data.find(b"\x00", self.offset)
        if end < 0:
            raise _fail(self.path, f"truncated: file ends inside {what}")
        raw = self.data[self.offset:end]
        self.offset = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise _fail(self.path, f"{what} is not UTF-8") from None

    def count(self, record_size: int, what: str) -> int:
        """A uint64 record count, rejected if the file cannot hold that many records of ``record_size``."""
        (n,) = self.unpack("<Q", f"the {what} count")
        if n * record_size > self.remaining:
            raise _fail(self.path, f"wrong count: {n} {what} cannot fit in the remaining {self.remaining}"
                                   " bytes")
        return n

    def finish(self, what: str) -> None:
        if self.remaining:
            raise _fail(self.path, f"wrong count: {self.remaining} bytes left over after the last {what}")


def _text_lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise _fail(path, "file not found") from None
    except UnicodeDecodeError:
        raise _fail(path, "not a text file (not UTF-8)") from None
    except OSError as error:
        raise _fail(path, f"cannot read: {error.strerror or error}") from None


def _parse(path: Path, line_no: int, convert: type, token: str, what: str) -> Any:
    try:
        value = convert(token)
    except ValueError:
        raise _fail(path, f"line {line_no}: {what} {token!r} is not a valid {convert.__name__}") from None
    if convert is float and not math.isfinite(value):
        raise _fail(path, f"line {line_no}: {what} is not finite")
    return value


def _model_file(sparse_dir: PathLike, stem: str) -> Path:
    """The model file ``stem.bin`` in ``sparse_dir``, else ``stem.txt``; an ``InputError`` if neither."""
    directory = Path(sparse_dir)
    for suffix in (".bin", ".txt"):
        candidate = directory / f"{stem}{suffix}"
        if candidate.is_file():
            return candidate
    raise _fail(directory, f"no COLMAP {stem}.bin or {stem}.txt")


def _intrinsics(path: Path, camera_id: int, model: str, width: int, height: int,
                params: Sequence[float]) -> tuple[int, int, float, float, float, float]:
    """(width, height, fx, fy, cx, cy) of a COLMAP camera; distorted models are rejected."""
    if model not in ("PINHOLE", "SIMPLE_PINHOLE"):
        raise _fail(path, f"camera {camera_id} uses the distorted {model} model; only PINHOLE and "
                          "SIMPLE_PINHOLE are supported: undistort the images first (e.g. with "
                          "`colmap image_undistorter`)")
    if not all(math.isfinite(p) for p in params):
        raise _fail(path, f"camera {camera_id} has non-finite parameters")
    if width <= 0 or height <= 0:
        raise _fail(path, f"camera {camera_id} has an invalid size {width}×{height}")
    if model == "SIMPLE_PINHOLE":
        f, cx, cy = params
        fx = fy = f
    else:
        fx, fy, cx, cy = params
    if fx <= 0 or fy <= 0:
        raise _fail(path, f"camera {camera_id} has non-positive focal lengths fx={fx}, fy={fy}")
    return width, height, fx, fy, cx, cy


def _read_colmap_cameras_bin(path: Path) -> dict[int, tuple[int, int, float, float, float, float]]:
    reader = _BinaryReader(path)
    n = reader.count(24, "cameras")
    cameras = {}
    for index in range(n):
        camera_id, model_id, width, height = reader.unpack("<iiQQ", f"camera {index}")
        if model_id not in COLMAP_CAMERA_MODELS:
            raise _fail(path, f"camera {camera_id} has unknown camera model id {model_id}")
        model, n_params = COLMAP_CAMERA_MODELS[model_id]
        params = reader.unpack(f"<{n_params}d", f"the parameters of camera {camera_id}")
        cameras[camera_id] = _intrinsics(path, camera_id, model, width, height, params)
    reader.finish("camera")
    return cameras


def _read_colmap_cameras_txt(path: Path) -> dict[int, tuple[int, int, float, float, float, float]]:
    cameras = {}
    for line_no, line in enumerate(_text_lines(path), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        tokens = line.split()
        if len(tokens) < 4:
            raise _fail(path, f"line {line_no}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")
        camera_id = _parse(path, line_no, int, tokens[0], "camera id")
        model = tokens[1]
        if model not in _COLMAP_MODEL_PARAMS:
            raise _fail(path, f"line {line_no}: unknown camera model {model!r}")
        width = _parse(path, line_no, int, tokens[2], "width")
        height = _parse(path, line_no, int, tokens[3], "height")
        expected = _COLMAP_MODEL_PARAMS[model]
        if len(tokens) - 4 != expected:
            raise _fail(path, f"line {line_no}: {model} takes {expected} parameters, got {len(tokens) - 4}")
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
            raise _fail(path, f"wrong count: image {image_id} claims {n_points} 2D points, more than the "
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
        line = lines[line_no].strip()
        line_no += 1
        if not line or line.startswith("#"):
            continue
        tokens = line.split()
        if len(tokens) < 10:
            raise _fail(path, f"line {line_no}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        image_id = _parse(path, line_no, int, tokens[0], "image id")
        values = [_parse(path, line_no, float, token, "pose value") for token in tokens[1:8]]
        camera_id = _parse(path, line_no, int, tokens[8], "camera id")
        name = " ".join(tokens[9:])
        # The next line holds the image's 2D points (X Y POINT3D_ID triples); COLMAP writes it even when
        # empty.
        if line_no < len(lines):
            points = lines[line_no].split()
            if len(points) % 3:
                raise _fail(path, f"line {line_no + 1}: 2D points of image {image_id} are not "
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
            raise _fail(images_file, f"{where} refers to camera {camera_id}, which {cameras_file.name} lacks")
        if colmap_name in seen:
            raise _fail(images_file, f"{where} is listed twice")
        seen.add(colmap_name)
        if not all(math.isfinite(v) for v in (*qvec, *tvec)):
            raise _fail(images_file, f"{where} has a non-finite pose")
        norm = math.sqrt(sum(v * v for v in qvec))
        if not norm > 1e-8:
            raise _fail(images_file, f"{where} has a zero quaternion")
        R = _quat_to_rotation([v / norm for v in qvec])
        width, height, fx, fy, cx, cy = intrinsics[camera_id]
        image_path = None if images_root is None else Path(images_root) / colmap_name
        camera = Camera(_name_without_extension(colmap_name), width, height, fx, fy, cx, cy, R,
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
                raise _fail(path, "non-finite point coordinates")
            return xyz, rgb
    xyz = np.empty((n, 3), dtype=np.float64)
    rgb = np.empty((n, 3), dtype=np.uint8)
    for index in range(n):
        values = reader.unpack("<Q3d3BdQ", f"point {index}")
        xyz[index] = values[1:4]
        rgb[index] = values[4:7]
        track_length = values[8]
        if track_length * 8 > reader.remaining:
            raise _fail(path, f"wrong count: point {values[0]} claims a track of {track_length}, more than "
                              "the file holds")
        reader.skip(8 * track_length, f"the track of point {values[0]}")
    reader.finish("point")
    if not np.all(np.isfinite(xyz)):
        raise _fail(path, "non-finite point coordinates")
    return xyz, rgb


def _read_colmap_points_txt(path: Path) -> tuple[np.ndarray, np.ndarray]:
    xyz_rows: list[list[float]] = []
    rgb_rows: list[list[int]] = []
    for line_no, line in enumerate(_text_lines(path), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        tokens = line.split()
        if len(tokens) < 8 or (len(tokens) - 8) % 2:
            raise _fail(path, f"line {line_no}: expected POINT3D_ID X Y Z R G B ERROR TRACK[] "
                              "(IMAGE_ID, POINT2D_IDX pairs)")
        xyz_rows.append([_parse(path, line_no, float, token, "coordinate") for token in tokens[1:4]])
        colour = [_parse(path, line_no, int, token, "colour") for token in tokens[4:7]]
        if not all(0 <= c <= 255 for c in colour):
            raise _fail(path, f"line {line_no}: colour {colour} is outside 0..255")
        rgb_rows.append(colour)
    xyz = np.array(xyz_rows, dtype=np.float64).reshape(-1, 3)
    return xyz, np.array(rgb_rows, dtype=np.uint8).reshape(-1, 3)


def read_colmap_points(sparse_dir: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """The sparse point cloud of a COLMAP model: xyz float64 (P, 3) and rgb uint8 (P, 3), in file order.

    Reads ``points3D.bin`` (preferred) or ``points3D.txt``; tracks are skipped (they may be empty).
    """
    path = _model_file(sparse_dir, "points3D")
    return _read_colmap_points_bin(path) if path.suffix == ".bin" else _read_colmap_points_txt(path)


# ----------------------------------------------------------------------------------------------------------
# transforms.json
# ----------------------------------------------------------------------------------------------------------


def _resolve_image(images_root: Path, file_path: str) -> tuple[Path, bool]:
    """The image a ``file_path`` names, and whether it exists.

    ``file_path`` as written if that file exists, else with each of :data:`IMAGE_EXTENSIONS` appended; if none
    exists, the path as written (or with ``.png`` appended when it has no extension, as the reference
    assumes).
    """
    listed = images_root / file_path
    if listed.is_file():
        return listed, True
    for extension in IMAGE_EXTENSIONS:
        candidate = listed.with_name(listed.name + extension)
        if candidate.is_file():
            return candidate, True
    return (listed if listed.suffix else listed.with_name(listed.name + ".png")), False


def _image_size(path: PathLike, image: Path) -> tuple[int, int]:
    """(width, height) from an image header, without decoding the pixels."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(image) as handle:
            return handle.size
    except FileNotFoundError:
        raise _fail(path, f"image {image} not found") from None
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise _fail(path, f"cannot read image {image}: {error}") from None


def read_transforms_json(path: PathLike, images_root: PathLike | None = None) -> list[Camera]:
    """Read a NeRF / instant-ngp / nerfstudio ``transforms*.json``; cameras keep the file's frame order.

    Intrinsics may be global or per frame (a frame's value wins): ``fl_x``/``fl_y``/``cx``/``cy``/``w``/``h``,
    or ``camera_angle_x`` (and optional ``camera_angle_y``) with ``fx = W / (2 tan(angle_x / 2))`` and ``fy =
    fx`` unless ``camera_angle_y`` is given. Without ``w``/``h`` the size is read from the image header. The
    principal point defaults to the image centre. Non-zero distortion coefficients (``k1``…``p2``) or a
    non-pinhole ``camera_model`` are rejected: undistort first.

    The rotation part of ``transform_matrix`` is replaced by the nearest rotation (files written in float32
    are off by up to ~1e-6), and the camera centre is its translation column.

    ``file_path`` is relative to ``images_root`` (default: the json's folder), with or without an extension
    (:data:`IMAGE_EXTENSIONS` are tried). ``name`` is the image's file name without extension, ``uid`` the
    frame index.
    """
    path = Path(path)
    root = path.parent if images_root is None else Path(images_root)
    data = _load_json(path)
    if not isinstance(data, dict):
        raise _fail(path, f"expected a JSON object, got {type(data).__name__}")
    frames = data.get("frames")
    if not isinstance(frames, list):
        raise _fail(path, "lacks a 'frames' list")
    cameras = []
    for index, frame in enumerate(frames):
        where = f"frame {index}"
        if not isinstance(frame, dict):
            raise _fail(path, f"{where} is a {type(frame).__name__}, expected an object")

        def value(key: str, frame: Mapping[str, Any] = frame) -> Any:
            return frame.get(key, data.get(key))

        file_path = frame.get("file_path")
        if not isinstance(file_path, str) or not file_path:
            raise _fail(path, f"{where} lacks a 'file_path' string")
        if "transform_matrix" not in frame:
            raise _fail(path, f"{where} lacks 'transform_matrix'")
        matrix = frame["transform_matrix"]
        rows = len(matrix) if isinstance(matrix, list) else 0
        c2w = _matrix(path, f"{where}: transform_matrix", matrix, 4 if rows == 4 else 3, 4)
        where = f"{where} ({file_path})"
        model = value("camera_model")
        if model is not None and model not in _TRANSFORMS_PINHOLE_MODELS:
            raise _fail(path, f"{where}: camera_model {model!r} is not a pinhole camera: undistort the "
                              "images first")
        for key in _TRANSFORMS_DISTORTION_KEYS:
            coefficient = value(key)
            if coefficient is not None and _number(path, f"{where}: {key}", coefficient) != 0.0:
                raise _fail(path, f"{where}: distortion {key}={coefficient} is not supported: undistort the "
                                  "images first (e.g. with `colmap image_undistorter`)")

        image_path, exists = _resolve_image(root, file_path)
        if value("w") is not None and value("h") is not None:
            width = _positive_int(path, f"{where}: w", value("w"))
            height = _positive_int(path, f"{where}: h", value("h"))
        else:
            if not exists:
                raise _fail(path, f"{where}: image not found (tried {image_path} and common extensions) and "
                                  "the file gives no 'w'/'h'")
            width, height = _image_size(path, image_path)

        fl_x, fl_y = value("fl_x"), value("fl_y")
        if fl_x is not None or fl_y is not None:
            fx = _number(path, f"{where}: fl_x", fl_x if fl_x is not None else fl_y)
            fy = _number(path, f"{where}: fl_y", fl_y) if fl_y is not None else fx
        elif value("camera_angle_x") is not None:
            angle_x = _number(path, f"{where}: camera_angle_x", value("camera_angle_x"))
            if not 0 < angle_x < math.pi:
                raise _fail(path, f"{where}: camera_angle_x={angle_x} is not in (0, π)")
            fx = width / (2.0 * math.tan(angle_x / 2.0))
            fy = fx
            if value("camera_angle_y") is not None:
                angle_y = _number(path, f"{where}: camera_angle_y", value("camera_angle_y"))
                if not 0 < angle_y < math.pi:
                    raise _fail(path, f"{where}: camera_angle_y={angle_y} is not in (0, π)")
                fy = height / (2.0 * math.tan(angle_y / 2.0))
        else:
            raise _fail(path, f"{where}: no focal length (needs 'fl_x' or 'camera_angle_x')")
        if fx <= 0 or fy <= 0:
            raise _fail(path, f"{where}: focal lengths must be positive, got fx={fx}, fy={fy}")
        cx = _number(path, f"{where}: cx", value("cx")) if value("cx") is not None else width / 2.0
        cy = _number(path, f"{where}: cy", value("cy")) if value("cy") is not None else height / 2.0

        c2w = c2w[:3].copy()
        c2w[:, 1:3] *= -1.0  # OpenGL camera axes (y up, z back) → OpenCV (y down, z forward)
        rotation = c2w[:, :3]
        _check_rotation(path, where, rotation)
        # Files written in float32 drift from orthonormal by up to ~1e-6: use the nearest rotation, so that
        # the camera centre −Rᵀt is the file's translation column.
        R = np.ascontiguousarray(_nearest_rotation(rotation).T)
        cameras.append(Camera(_name_without_extension(image_path.name), width, height, fx, fy, cx, cy, R,
                              _translation(R, c2w[:, 3]), image_path=image_path, uid=index))
    return cameras
