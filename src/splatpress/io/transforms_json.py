"""NeRF / instant-ngp / nerfstudio ``transforms*.json``, read.

Every reader returns ``list[Camera]`` in the conventions of :mod:`splatpress.cameras` (world → camera
``x_c = R·x_w + t``, OpenCV axes: x right, y down, z forward; principal point measured from the image's
top-left corner). Every malformed input raises :class:`~splatpress.errors.InputError` with a one-line message
``"<path>: <problem>"``; no parser exception (``struct.error``, ``KeyError``, ``json.JSONDecodeError``, …)
escapes.

``transform_matrix`` is camera → world in OpenGL camera axes (y up, z backward); the y and z camera axes
are flipped to reach OpenCV axes, as the reference 3DGS ``readCamerasFromTransforms`` does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from splatpress.cameras import Camera
from splatpress.io.camera_parsing import (
    PathLike,
    check_rotation,
    fail,
    load_json,
    name_without_extension,
    nearest_rotation,
    parse_matrix,
    parse_number,
    parse_positive_int,
    translation_of,
)

__all__ = ["IMAGE_EXTENSIONS", "read_transforms_json"]

#: Extensions tried, in order, for a ``transforms.json`` ``file_path`` whose file does not exist as written.
IMAGE_EXTENSIONS: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".JPG", ".PNG", ".JPEG")

# Distortion keys of instant-ngp / nerfstudio transforms files; a non-zero value means a distorted camera.
_TRANSFORMS_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
_TRANSFORMS_PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV")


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
        raise fail(path, f"image {image} not found") from None
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise fail(path, f"cannot read image {image}: {error}") from None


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

    A frame's ``mask_path`` (the nerfstudio convention: a grey image, 255 = keep, 0 = background) becomes the
    camera's ``mask_path``, relative to the same folder as ``file_path`` and used as written (a mask file has
    no reason to lack its extension). Either every frame of a file has one or none does: a file where only
    some do is refused, naming the first frame without one, since training on a mix of masked and unmasked
    photos of one capture is almost certainly a broken file. The masks are not opened here; the dataset
    loader checks and reads them.
    """
    path = Path(path)
    root = path.parent if images_root is None else Path(images_root)
    data = load_json(path)
    if not isinstance(data, dict):
        raise fail(path, f"expected a JSON object, got {type(data).__name__}")
    frames = data.get("frames")
    if not isinstance(frames, list):
        raise fail(path, "lacks a 'frames' list")
    cameras = []
    for index, frame in enumerate(frames):
        where = f"frame {index}"
        if not isinstance(frame, dict):
            raise fail(path, f"{where} is a {type(frame).__name__}, expected an object")

        def value(key: str, frame: Mapping[str, Any] = frame) -> Any:
            return frame.get(key, data.get(key))

        file_path = frame.get("file_path")
        if not isinstance(file_path, str) or not file_path:
            raise fail(path, f"{where} lacks a 'file_path' string")
        if "transform_matrix" not in frame:
            raise fail(path, f"{where} lacks 'transform_matrix'")
        matrix = frame["transform_matrix"]
        rows = len(matrix) if isinstance(matrix, list) else 0
        c2w = parse_matrix(path, f"{where}: transform_matrix", matrix, 4 if rows == 4 else 3, 4)
        where = f"{where} ({file_path})"
        model = value("camera_model")
        if model is not None and model not in _TRANSFORMS_PINHOLE_MODELS:
            raise fail(path, f"{where}: camera_model {model!r} is not a pinhole camera: undistort the "
                              "images first")
        for key in _TRANSFORMS_DISTORTION_KEYS:
            coefficient = value(key)
            if coefficient is not None and parse_number(path, f"{where}: {key}", coefficient) != 0.0:
                raise fail(path, f"{where}: distortion {key}={coefficient} is not supported: undistort the "
                                  "images first (e.g. with `colmap image_undistorter`)")

        image_path, exists = _resolve_image(root, file_path)
        mask_value = frame.get("mask_path")
        if mask_value is not None and (not isinstance(mask_value, str) or not mask_value):
            raise fail(path, f"{where}: 'mask_path' must be a non-empty string, got {mask_value!r}")
        mask_path = None if mask_value is None else root / mask_value
        if value("w") is not None and value("h") is not None:
            width = parse_positive_int(path, f"{where}: w", value("w"))
            height = parse_positive_int(path, f"{where}: h", value("h"))
        else:
            if not exists:
                raise fail(path, f"{where}: image not found (tried {image_path} and common extensions) and "
                                  "the file gives no 'w'/'h'")
            width, height = _image_size(path, image_path)

        fl_x, fl_y = value("fl_x"), value("fl_y")
        if fl_x is not None or fl_y is not None:
            fx = parse_number(path, f"{where}: fl_x", fl_x if fl_x is not None else fl_y)
            fy = parse_number(path, f"{where}: fl_y", fl_y) if fl_y is not None else fx
        elif value("camera_angle_x") is not None:
            angle_x = parse_number(path, f"{where}: camera_angle_x", value("camera_angle_x"))
            if not 0 < angle_x < math.pi:
                raise fail(path, f"{where}: camera_angle_x={angle_x} is not in (0, π)")
            fx = width / (2.0 * math.tan(angle_x / 2.0))
            fy = fx
            if value("camera_angle_y") is not None:
                angle_y = parse_number(path, f"{where}: camera_angle_y", value("camera_angle_y"))
                if not 0 < angle_y < math.pi:
                    raise fail(path, f"{where}: camera_angle_y={angle_y} is not in (0, π)")
                fy = height / (2.0 * math.tan(angle_y / 2.0))
        else:
            raise fail(path, f"{where}: no focal length (needs 'fl_x' or 'camera_angle_x')")
        if fx <= 0 or fy <= 0:
            raise fail(path, f"{where}: focal lengths must be positive, got fx={fx}, fy={fy}")
        cx = parse_number(path, f"{where}: cx", value("cx")) if value("cx") is not None else width / 2.0
        cy = parse_number(path, f"{where}: cy", value("cy")) if value("cy") is not None else height / 2.0

        c2w = c2w[:3].copy()
        c2w[:, 1:3] *= -1.0  # OpenGL camera axes (y up, z back) → OpenCV (y down, z forward)
        rotation = c2w[:, :3]
        check_rotation(path, where, rotation)
        # Files written in float32 drift from orthonormal by up to ~1e-6: use the nearest rotation, so that
        # the camera centre −Rᵀt is the file's translation column.
        R = np.ascontiguousarray(nearest_rotation(rotation).T)
        cameras.append(Camera(name_without_extension(image_path.name), width, height, fx, fy, cx, cy, R,
                              translation_of(R, c2w[:, 3]), image_path=image_path, uid=index,
                              mask_path=mask_path))
    _check_masks_all_or_none(path, frames, cameras)
    return cameras


def _check_masks_all_or_none(path: Path, frames: list[Any], cameras: list[Camera]) -> None:
    """Refuse a file where some frames have a ``mask_path`` and others do not, naming the first without."""
    with_mask = [index for index, camera in enumerate(cameras) if camera.mask_path is not None]
    if not with_mask or len(with_mask) == len(cameras):
        return
    first = next(index for index, camera in enumerate(cameras) if camera.mask_path is None)
    raise fail(path, f"frame {first} ({frames[first]['file_path']}) has no 'mask_path' but {len(with_mask)} of "
                     f"the {len(cameras)} frames have one (first: frame {with_mask[0]}): give every frame a mask "
                     "or none")
