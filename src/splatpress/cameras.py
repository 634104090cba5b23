"""Pinhole cameras, their constructors, and a view (a camera with its image).

Conventions (as COLMAP and the reference 3DGS): world → camera is x_c = R·x_w + t, camera axes x right, y down,
z forward. ``cx, cy`` is the principal point in pixels, measured from the top-left corner of the image (COLMAP's
convention), so a centred principal point is (W/2, H/2); the renderer maps it to its pixel-centre-at-integer frame.
File readers live in :mod:`splatpress.io` (``cameras_json``, ``colmap``, ``transforms_json``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True)
class Camera:
    """One posed pinhole camera."""

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R: np.ndarray = field(repr=False)
    t: np.ndarray = field(repr=False)
    image_path: Path | None = None
    uid: int = 0
    #: The image's mask (grey, 255 = keep, 0 = background), if its source has masks; the last field so that
    #: positional constructors keep working.
    mask_path: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).reshape(3))

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, −Rᵀt."""
        return -self.R.T @ self.t

    @property
    def world_to_camera(self) -> np.ndarray:
        """4×4 world → camera matrix."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    @property
    def fov_x(self) -> float:
        return 2.0 * math.atan(self.width / (2.0 * self.fx))

    @property
    def fov_y(self) -> float:
        return 2.0 * math.atan(self.height / (2.0 * self.fy))

    @property
    def K(self) -> np.ndarray:
        """3×3 intrinsic matrix (principal point in the corner-origin convention of this class)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def resized(self, width: int, height: int) -> Camera:
        """The same camera at another image size: the field of view is kept, as in the reference loader."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=int(width), height=int(height), fx=self.fx * sx, fy=self.fy * sy,
                       cx=self.cx * sx, cy=self.cy * sy)


def look_at(
    eye: np.ndarray, target: np.ndarray, up: np.ndarray, width: int, height: int, fov_x: float, name: str = "view",
    uid: int = 0,
) -> Camera:
    """A centred pinhole camera at ``eye`` looking at ``target``; ``up`` is the world's up direction."""
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(right) < 1e-9:  # looking along `up`: pick any perpendicular
        right = np.cross(forward, np.array([1.0, 0.0, 0.0]) if abs(forward[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    fx = width / (2.0 * math.tan(fov_x / 2.0))
    return Camera(name, width, height, fx, fx, width / 2.0, height / 2.0, R, -R @ eye, uid=uid)


def orbit_cameras(
    center: np.ndarray, radius: float, count: int, width: int, height: int, fov_x: float = math.radians(60.0),
    elevation: float = math.radians(20.0), up: np.ndarray | None = None, prefix: str = "orbit",
) -> list[Camera]:
    """``count`` cameras evenly spaced on a circle of ``radius`` around ``center`` at ``elevation``, looking in.

    The circle lies in the plane perpendicular to ``up`` (default +z).
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    a = np.cross(up, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    center = np.asarray(center, dtype=np.float64)
    cams = []
    for i in range(count):
        phi = 2.0 * math.pi * i / count
        direction = math.cos(elevation) * (math.cos(phi) * a + math.sin(phi) * b) + math.sin(elevation) * up
        eye = center + radius * direction
        cams.append(look_at(eye, center, up, width, height, fov_x, name=f"{prefix}_{i:03d}", uid=i))
    return cams


@dataclass(frozen=True, eq=False)
class Photo(np.lib.mixins.NDArrayOperatorsMixin):
    """An 8-bit photo kept as its bytes, read as the float32 image (H, W, 3) in [0, 1] wherever an array is asked
    for (``np.asarray``, a kernel's ``np.ascontiguousarray``, an arithmetic operator or ufunc, which return
    arrays).

    The conversion is the one the reference 3DGS loader makes, ``pixels / 255`` in float32, done afresh on each
    read: the encoder holds every reference photo for the whole run, and a quarter of the float32 image's memory is
    what lets a few hundred megapixel photos sit beside millions of splats (and moves a quarter of the bytes to a
    cluster's workers). A pass converts one view at a time and lets it go.
    """

    pixels: np.ndarray  # (H, W, 3) uint8

    def __post_init__(self) -> None:
        if self.pixels.dtype != np.uint8 or self.pixels.ndim != 3 or self.pixels.shape[2] != 3:
            raise ValueError(f"a photo is (H, W, 3) uint8, got {self.pixels.shape} {self.pixels.dtype}")

    def __array__(self, dtype: np.dtype | type | None = None, copy: bool | None = None) -> np.ndarray:
        image = self.pixels.astype(np.float32) / np.float32(255.0)
        return image if dtype is None else image.astype(dtype, copy=False)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.pixels.shape

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.float32)


class View(NamedTuple):
    """One posed image: its camera and, once loaded or rendered, its pixels: (H, W, 3) float32 in [0, 1], or a
    :class:`Photo` that reads as such.

    The one type for "a camera with its image" everywhere (source photos, self-referenced renders, evaluation
    views). A named pair, so ``for camera, image in views`` unpacks it.
    """

    camera: Camera
    image: np.ndarray | Photo | None = None

    @property
    def name(self) -> str:
        """The image's name (file name without extension)."""
        return self.camera.name
