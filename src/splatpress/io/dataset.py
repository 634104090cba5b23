"""Training data: posed images, the train/test split and the resolution rule of the reference 3DGS.

A source folder is one of

- COLMAP: ``SOURCE/sparse/0/`` (or ``SOURCE/sparse/``) with ``cameras``/``images`` ``.bin`` or ``.txt``, and
  the images in ``SOURCE/images/``;
- NeRF-synthetic: ``SOURCE/transforms_train.json`` and ``SOURCE/transforms_test.json`` (the split comes from
  the files, as in the reference);
- instant-ngp / nerfstudio: ``SOURCE/transforms.json``.

COLMAP is checked first, then the split files, then ``transforms.json``, as the reference loader does.

Images are float32 (H, W, 3) in [0, 1]. An image with an alpha channel is composited over black (the
renderer's default background): ``rgb·α``, rounded to 8 bits, before resizing. The reference does this for
NeRF-synthetic data (with its default black background), and its original release multiplied every RGBA
training image by its alpha, which is the same thing. EXIF orientation tags are ignored, as in the reference
and COLMAP: pixels are used as stored.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from PIL import Image, UnidentifiedImageError

from splatpress.cameras import Camera, View
from splatpress.errors import InputError, SplatpressError
from splatpress.io.colmap import read_colmap
from splatpress.io.transforms_json import read_transforms_json

__all__ = [
    "AUTO_RESOLUTION",
    "LLFF_HOLD",
    "MAX_AUTO_SIDE",
    "Dataset",
    "Source",
    "detect_source",
    "llff_split",
    "load_dataset",
    "target_size",
]

PathLike = str | os.PathLike[str]
SourceKind = Literal["colmap", "transforms", "transforms_split"]

#: ``-r -1``: the reference 3DGS rule, the longest side bounded by :data:`MAX_AUTO_SIDE` (see :func:`target_size`).
AUTO_RESOLUTION = -1
#: Every ``LLFF_HOLD``-th camera (index 0, 8, 16, … after sorting by name) is a test view.
LLFF_HOLD = 8
#: With ``resolution=-1``, an image whose longest side exceeds this is downscaled so that side is this long.
MAX_AUTO_SIDE = 1600
# Largest tolerated relative difference between an image's aspect ratio and its camera's.
_ASPECT_TOLERANCE = 0.01


@dataclass(frozen=True)
class Source:
    """A detected source folder: its layout and the files that define its cameras."""

    kind: SourceKind
    root: Path
    #: COLMAP: the sparse model folder; transforms: the json file(s) (train first, then test, for a split).
    files: tuple[Path, ...]
    #: COLMAP only: the folder holding the images.
    images_dir: Path | None = None


@dataclass(frozen=True, eq=False)
class Dataset:
    """The views of a source folder, split into training and held-out test views."""

    train: list[View]
    test: list[View]
    source: Source
    resolution: int

    @property
    def views(self) -> list[View]:
        """All views, training first."""
        return self.train + self.test


def detect_source(path: PathLike, images: str = "images") -> Source:
    """Find which layout ``path`` holds; an ``InputError`` naming what was looked for if none.

    ``images`` is the image folder of a COLMAP source, relative to ``path`` (the reference's ``-i``).
    """
    root = Path(path)
    if not root.exists():
        raise InputError(f"{root}: source folder not found")
    if not root.is_dir():
        raise InputError(f"{root}: not a folder (expected a COLMAP or transforms.json source folder)")
    for sparse in (root / "sparse" / "0", root / "sparse"):
        if any((sparse / f"cameras{suffix}").is_file() for suffix in (".bin", ".txt")):
            return Source("colmap", root, (sparse,), root / images)
    train, test = root / "transforms_train.json", root / "transforms_test.json"
    if train.is_file():
        if not test.is_file():
            raise InputError(f"{test}: file not found (a source with transforms_train.json needs it)")
        return Source("transforms_split", root, (train, test))
    single = root / "transforms.json"
    if single.is_file():
        return Source("transforms", root, (single,))
    raise InputError(f"{root}: no COLMAP model (sparse/0/cameras.bin|txt), transforms_train.json or "
                     "transforms.json found")


def target_size(width: int, height: int, resolution: int = AUTO_RESOLUTION) -> tuple[int, int]:
    """The loaded image size for an original ``width``×``height`` image, by the reference 3DGS rule.

    - ``resolution`` in 1, 2, 4, 8: divide by it, ``(round(W/r), round(H/r))`` (Python's round-half-even);
    - ``-1``: with L = max(W, H) the longest side, if ``L > 1600``, scale = L/1600, else 1; then
      ``(int(W/scale), int(H/scale))`` (the reference tests the width alone; the two agree on landscape images);
    - any other positive value is a target width: scale = W/resolution, then ``(int(W/scale), int(H/scale))``.

    As in the reference, the last two truncate: e.g. W = 1601 gives 1601/(1601/1600) = 1599.99… → 1599.
    """
    _check_resolution(resolution)
    if resolution in (1, 2, 4, 8):
        new_width, new_height = round(width / resolution), round(height / resolution)
    else:
        if resolution == -1:
            longest = max(width, height)
            scale = longest / MAX_AUTO_SIDE if longest > MAX_AUTO_SIDE else 1.0
        else:
            scale = width / resolution
        new_width, new_height = int(width / float(scale)), int(height / float(scale))
    if new_width < 1 or new_height < 1:
        raise SplatpressError(f"resolution {resolution} turns a {width}×{height} image into "
                              f"{new_width}×{new_height}")
    return new_width, new_height


def _check_resolution(resolution: int) -> None:
    if isinstance(resolution, bool) or not isinstance(resolution, int | np.integer):
        raise SplatpressError(f"resolution must be an integer, got {resolution!r}")
    if resolution != -1 and resolution <= 0:
        raise SplatpressError(f"resolution must be 1, 2, 4, 8, -1 (auto) or a target width, got {resolution}")


def llff_split(cameras: Sequence[Camera], hold: int = LLFF_HOLD) -> tuple[list[Camera], list[Camera]]:
    """(train, test): test holds the cameras whose index is a multiple of ``hold``, in the given order."""
    train = [camera for index, camera in enumerate(cameras) if index % hold != 0]
    test = [camera for index, camera in enumerate(cameras) if index % hold == 0]
    return train, test


# Pillow's 16-bit grayscale modes; its convert("RGB") clips them at 255 instead of scaling.
_GRAY16_MODES = ("I;16", "I;16L", "I;16B", "I;16N")


def _composite_rgb(image: Image.Image) -> Image.Image:
    """An RGB image: alpha (if any) composited over black, ``(rgb·α + 127) // 255`` in 8 bits.

    16-bit grayscale is scaled to 8 bits, ``(v·255 + 32767) // 65535`` (Pillow's own conversion clips it, which
    turns almost every pixel white); 32-bit integer and float images have no fixed range and are refused.
    """
    if image.mode in _GRAY16_MODES:
        gray = np.asarray(image, dtype=np.uint32)
        gray8 = ((gray * 255 + 32767) // 65535).astype(np.uint8)
        return Image.fromarray(np.repeat(gray8[..., None], 3, axis=2), "RGB")
    if image.mode in ("I", "F"):
        raise ValueError(f"{'32-bit integer' if image.mode == 'I' else 'floating-point'} pixels (Pillow mode "
                         f"{image.mode}) have no fixed range; convert the image to 8-bit RGB")
    has_alpha = image.mode in ("RGBA", "LA", "PA", "RGBa", "La") or (
        image.mode == "P" and "transparency" in image.info)
    if not has_alpha:
        return image if image.mode == "RGB" else image.convert("RGB")
    rgba = np.asarray(image.convert("RGBA"), dtype=np.uint16)
    rgb = (rgba[..., :3] * rgba[..., 3:4] + 127) // 255
    return Image.fromarray(rgb.astype(np.uint8), "RGB")


def _check_aspect(image_path: Path, camera: Camera, width: int, height: int) -> None:
    expected = camera.width / camera.height
    if abs(width / height - expected) > _ASPECT_TOLERANCE * expected:
        raise InputError(f"{image_path}: image is {width}×{height} but its camera is "
                         f"{camera.width}×{camera.height} (a different aspect ratio: a rotated or mismatched "
                         "image?)")


def _load_view(camera: Camera, resolution: int, load_images: bool) -> View:
    """One view: the camera is rescaled to its image file's size, then by the resolution rule."""
    path = camera.image_path
    if path is None or (not load_images and not path.is_file()):
        width, height = camera.width, camera.height
        size = target_size(width, height, resolution)
        return View(camera.resized(*size), None)
    try:
        with Image.open(path) as handle:
            width, height = handle.size
            _check_aspect(path, camera, width, height)
            try:
                size = target_size(width, height, resolution)
            except SplatpressError as error:
                raise InputError(f"{path}: {error}") from None
            if not load_images:
                return View(camera.resized(*size), None)
            rgb = _composite_rgb(handle)
            if rgb.size != size:
                rgb = rgb.resize(size, Image.Resampling.BICUBIC)
            pixels = np.asarray(rgb, dtype=np.float32) / np.float32(255.0)
    except FileNotFoundError:
        raise InputError(f"{path}: image not found (listed for camera {camera.name!r})") from None
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as error:
        raise InputError(f"{path}: cannot read image ({' '.join(str(error).split())})") from None
    return View(camera.resized(*size), pixels)


def _listing_file(source: Source, index: int) -> Path:
    """The file that lists the images of ``source`` (COLMAP's images.bin/txt, or the index-th json)."""
    if source.kind == "colmap":
        sparse = source.files[0]
        return next((sparse / f"images{s}" for s in (".bin", ".txt") if (sparse / f"images{s}").is_file()),
                    sparse / "images.bin")
    return source.files[min(index, len(source.files) - 1)]


def _check_images_exist(source: Source, listed: Sequence[Sequence[Camera]]) -> None:
    """Refuse, before decoding any image, a source that names images it does not have, saying how many."""
    for index, cameras in enumerate(listed):
        missing = [c.image_path for c in cameras if c.image_path is not None and not c.image_path.is_file()]
        if missing:
            shown = ", ".join(p.name for p in missing[:3]) + (", …" if len(missing) > 3 else "")
            raise InputError(f"{missing[0]}: image not found (listed in {_listing_file(source, index)}; "
                             f"{len(missing)} of its {len(cameras)} images are missing: {shown})")


def _load_views(cameras: Sequence[Camera], resolution: int, load_images: bool, workers: int) -> list[View]:
    if workers <= 1 or len(cameras) < 2:
        return [_load_view(camera, resolution, load_images) for camera in cameras]
    with ThreadPoolExecutor(max_workers=workers) as pool:  # Pillow decodes without holding the GIL
        return list(pool.map(lambda camera: _load_view(camera, resolution, load_images), cameras))


def load_dataset(
    source: PathLike | Source,
    resolution: int = AUTO_RESOLUTION,
    eval_split: bool = True,
    load_images: bool = True,
    images: str = "images",
    workers: int | None = None,
) -> Dataset:
    """Load the cameras (and images) of a source folder, resized by :func:`target_size`, split for evaluation.

    - COLMAP and ``transforms.json`` sources: cameras sorted by name; with ``eval_split`` every 8th (index 0,
      8, …) is a test view (llffhold = 8), otherwise all are training views.
    - ``transforms_train.json``/``transforms_test.json``: the files give the split, in file order; without
      ``eval_split`` the test views join the training views, as in the reference.

    Each camera is first rescaled to its image file's actual size (keeping its field of view, so a downscaled
    image folder works), then to the loaded resolution. Images are resized with Pillow's
    ``Image.Resampling.BICUBIC`` (the default filter of the reference's ``image.resize``). With
    ``load_images`` false no pixels are decoded: ``View.image`` is ``None``, sizes come from the image
    headers, or from the camera files where an image is absent. When ``load_images`` is true, images the
    source lists but lacks are an ``InputError`` naming the first, the listing file, how many are missing and
    the first few, before any image is decoded; an unreadable image is one naming it.
    """
    _check_resolution(resolution)
    src = source if isinstance(source, Source) else detect_source(source, images)
    if src.kind == "colmap":
        assert src.images_dir is not None
        cameras = read_colmap(src.files[0], src.images_dir)
        listed = [cameras]
        train_cams, test_cams = llff_split(cameras) if eval_split else (cameras, [])
    elif src.kind == "transforms":
        cameras = read_transforms_json(src.files[0])
        cameras.sort(key=lambda camera: (camera.name, str(camera.image_path)))
        listed = [cameras]
        train_cams, test_cams = llff_split(cameras) if eval_split else (cameras, [])
    else:
        train_cams = read_transforms_json(src.files[0])
        test_cams = read_transforms_json(src.files[1])
        listed = [train_cams, test_cams]
        if not eval_split:
            train_cams, test_cams = train_cams + test_cams, []
    if load_images:
        _check_images_exist(src, listed)
    if workers is None:
        workers = min(8, os.cpu_count() or 1)
    views = _load_views(train_cams + test_cams, resolution, load_images, workers)
    return Dataset(views[:len(train_cams)], views[len(train_cams):], src, resolution)
