"""INRIA ``cameras.json``: read and write (the file the reference 3DGS trainer's ``camera_to_JSON`` writes).

Every reader returns ``list[Camera]`` in the conventions of :mod:`splatpress.cameras` (world → camera
``x_c = R·x_w + t``, OpenCV axes: x right, y down, z forward; principal point measured from the image's
top-left corner). Every malformed input raises :class:`~splatpress.errors.InputError` with a one-line message
``"<path>: <problem>"``; no parser exception (``struct.error``, ``KeyError``, ``json.JSONDecodeError``, …)
escapes.

A list of ``{"id", "img_name", "width", "height", "position", "rotation", "fy", "fx"}``; ``position`` is
the camera centre C in world coordinates and ``rotation`` the 3×3 camera → world rotation, so
``R = rotation.T`` and ``t = −R·C``. The format stores no principal point: the image centre (W/2, H/2) is
used. :func:`write_cameras_json` adds ``"cx"``/``"cy"`` keys only for a camera whose principal point is
off-centre (readers that look keys up by name ignore them), so such cameras survive a round trip too.
"""

from __future__ import annotations

import decimal
import json
from collections.abc import Sequence
from decimal import Decimal
from fractions import Fraction
from typing import Any

import numpy as np

from splatpress.cameras import Camera
from splatpress.io.atomic import atomic_write
from splatpress.io.camera_parsing import (
    PathLike,
    check_rotation,
    exact_fraction,
    fail,
    load_json,
    parse_json,
    parse_matrix,
    parse_number,
    parse_positive_int,
    translation_of,
)

__all__ = ["cameras_json_bytes", "parse_cameras_json", "read_cameras_json", "write_cameras_json"]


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
        if np.array_equal(translation_of(R, [Fraction(Decimal(text)) for text in texts]), t):
            return texts
    return candidates[-1]


def read_cameras_json(path: PathLike) -> list[Camera]:
    """Read an INRIA 3DGS ``cameras.json``; cameras keep the file's order.

    ``uid`` is the entry's ``id``, ``name`` its ``img_name``; ``image_path`` is ``None`` (the file does not
    say where the images are). The principal point is the image centre unless the entry has ``cx``/``cy``.
    """
    return _cameras_from_json(path, load_json(path, exact=True))


def parse_cameras_json(data: bytes, name: PathLike = "cameras.json") -> list[Camera]:
    """:func:`read_cameras_json` of the bytes of a ``cameras.json`` (errors name ``name``)."""
    return _cameras_from_json(name, parse_json(name, data, exact=True))


def _cameras_from_json(path: PathLike, data: Any) -> list[Camera]:
    if not isinstance(data, list):
        raise fail(path, f"expected a JSON list of cameras, got {type(data).__name__}")
    cameras = []
    for index, entry in enumerate(data):
        where = f"camera {index}"
        if not isinstance(entry, dict):
            raise fail(path, f"{where} is a {type(entry).__name__}, expected an object")
        missing = [key for key in ("id", "img_name", "width", "height", "position", "rotation", "fx", "fy")
                   if key not in entry]
        if missing:
            raise fail(path, f"{where} lacks key(s) {', '.join(missing)}")
        uid = entry["id"]
        if isinstance(uid, bool) or not isinstance(uid, int):
            raise fail(path, f"{where}: id must be an integer, got {uid!r}")
        name = entry["img_name"]
        if not isinstance(name, str):
            raise fail(path, f"{where}: img_name must be a string, got {type(name).__name__}")
        width = parse_positive_int(path, f"{where}: width", entry["width"])
        height = parse_positive_int(path, f"{where}: height", entry["height"])
        fx = parse_number(path, f"{where}: fx", entry["fx"])
        fy = parse_number(path, f"{where}: fy", entry["fy"])
        if fx <= 0 or fy <= 0:
            raise fail(path, f"{where}: focal lengths must be positive, got fx={fx}, fy={fy}")
        cx = parse_number(path, f"{where}: cx", entry["cx"]) if "cx" in entry else width / 2.0
        cy = parse_number(path, f"{where}: cy", entry["cy"]) if "cy" in entry else height / 2.0
        position = parse_matrix(path, f"{where}: position", entry["position"], 3)  # validates shape and values
        rotation = parse_matrix(path, f"{where}: rotation", entry["rotation"], 3, 3)
        check_rotation(path, where, rotation)
        R = np.ascontiguousarray(rotation.T)
        exact_position = [exact_fraction(value, float(approx))
                          for value, approx in zip(entry["position"], position, strict=True)]
        t = translation_of(R, exact_position)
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
