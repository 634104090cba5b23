"""Training data: posed images, the train/test split and the resolution rule of the reference 3DGS.

A source folder is one of

- COLMAP: ``SOURCE/sparse/0/`` (or ``SOURCE/sparse/``) with ``cameras``/``images`` ``.bin`` or ``.txt``, and
  the images in ``SOURCE/images/``;
- NeRF-synthetic: ``SOURCE/transforms_train.json`` and ``SOURCE/transforms_test.json`` (the split comes from
  the files, as in the reference);
- instant-ngp / nerfstudio: ``SOURCE/transforms.json``.

COLMAP is checked first, then the split files, then ``transforms.json``, as the reference loader does.

Images are 8-bit :class:`~splatpress.cameras.Photo` objects, read as float32 (H, W, 3) in [0, 1]. EXIF
orientation tags are ignored, as in the reference and COLMAP: pixels are used as stored.

Background, alpha and masks. An image with an alpha channel is composited over the ``background`` colour of
:func:`load_dataset` (default black, the renderer's default; white is the reference's ``--white_background``),
as the reference loader does for NeRF-synthetic data: ``colour·α + background·(1 − α)``. Its original release
multiplied every RGBA training image by its alpha, which is the same thing over black. A source may also give
a mask per image, a grey image with 255 = keep and 0 = background (soft values blend):

- ``transforms*.json``: a frame's ``mask_path`` (the nerfstudio convention), relative to the json's folder;
  every frame of a file has one or none does;
- COLMAP: a ``masks/`` folder beside the images folder (``SOURCE/masks/`` for ``SOURCE/images/``); when it
  exists every image needs a mask there, looked up as the image's relative name (``IMG_1.jpg``), that name
  with ``.png`` appended (``IMG_1.jpg.png``, COLMAP's own convention) and the name with its extension
  replaced by ``.png`` (``IMG_1.png``), in that order.

A mask is a weight like α; an image with both uses their product. Everything is done in 8-bit integers at
the image's original size, before resizing, so that black with no mask gives exactly the bytes of plain
``rgb·α`` compositing: see :func:`splatpress.io.photos.composite_rgb` for the rounding and
:func:`splatpress.io.photos.mask_values` for how mask files of each Pillow mode are read.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
from PIL import Image, UnidentifiedImageError

from splatpress.cameras import Camera, Photo, View
from splatpress.errors import InputError, SplatpressError
from splatpress.io.colmap import read_colmap
from splatpress.io.photos import BLACK_BYTES, background_bytes, composite_rgb, read_mask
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


def _check_aspect(image_path: Path, camera: Camera, width: int, height: int) -> None:
    expected = camera.width / camera.height
    if abs(width / height - expected) > _ASPECT_TOLERANCE * expected:
        raise InputError(f"{image_path}: image is {width}×{height} but its camera is "
                         f"{camera.width}×{camera.height} (a different aspect ratio: a rotated or mismatched "
                         "image?)")


def _load_view(camera: Camera, resolution: int, load_images: bool,
               background: tuple[int, int, int] = BLACK_BYTES) -> View:
    """One view: the camera is rescaled to its image file's size, then by the resolution rule.

    Alpha and the mask are applied over ``background`` (bytes) at the original size, then the result is
    resized: compositing after resizing would blend the resampled colours of background pixels (often
    garbage in a masked photo) into the kept ones.
    """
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
            mask = None if camera.mask_path is None else read_mask(camera.mask_path, path, (width, height))
            rgb = composite_rgb(handle, background, mask)
            if rgb.size != size:
                rgb = rgb.resize(size, Image.Resampling.BICUBIC)
            pixels = Photo(np.asarray(rgb, dtype=np.uint8))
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


def _colmap_masks_dir(source: Source) -> Path:
    """Where a COLMAP source keeps its masks: ``masks/`` beside its images folder."""
    assert source.images_dir is not None
    return source.images_dir.parent / "masks"


def _mask_candidates(first: Path) -> list[Path]:
    """The files tried for a COLMAP mask, in order: the image's name, that name + ``.png`` (COLMAP's own
    convention), and the name with its extension replaced by ``.png`` (duplicates dropped)."""
    candidates = [first, first.with_name(first.name + ".png"), first.with_suffix(".png")]
    return list(dict.fromkeys(candidates))


def _with_colmap_masks(cameras: Sequence[Camera], images_dir: Path, masks_dir: Path) -> list[Camera]:
    """The cameras with ``mask_path`` set to their mask in ``masks_dir``: the first of
    :func:`_mask_candidates` that exists, else the first (so that the missing-mask error names it)."""
    result = []
    for camera in cameras:
        if camera.image_path is None:
            result.append(camera)
            continue
        try:
            relative = camera.image_path.relative_to(images_dir)
        except ValueError:  # an absolute COLMAP image name: look for its file name
            relative = Path(camera.image_path.name)
        candidates = _mask_candidates(masks_dir / relative)
        mask = next((candidate for candidate in candidates if candidate.is_file()), candidates[0])
        result.append(replace(camera, mask_path=mask))
    return result


def _check_masks_exist(source: Source, listed: Sequence[Sequence[Camera]]) -> None:
    """Refuse, before decoding any image, a source whose masks are not all there, naming the first missing
    mask and its image."""
    for index, cameras in enumerate(listed):
        missing = [c for c in cameras if c.mask_path is not None and not c.mask_path.is_file()]
        if not missing:
            continue
        first = missing[0]
        assert first.mask_path is not None
        if source.kind == "colmap":
            tried = ", ".join(p.name for p in _mask_candidates(first.mask_path))
            where = f"{_colmap_masks_dir(source)} exists, so every image needs a mask; tried {tried}"
        else:
            where = f"listed in {_listing_file(source, index)}"
        raise InputError(f"{first.mask_path}: mask not found (the mask of image {first.image_path}; {where}; "
                         f"{len(missing)} of its {len(cameras)} masks are missing)")


def _load_views(cameras: Sequence[Camera], resolution: int, load_images: bool, workers: int,
                background: tuple[int, int, int] = BLACK_BYTES) -> list[View]:
    if workers <= 1 or len(cameras) < 2:
        return [_load_view(camera, resolution, load_images, background) for camera in cameras]
    with ThreadPoolExecutor(max_workers=workers) as pool:  # Pillow decodes without holding the GIL
        return list(pool.map(lambda camera: _load_view(camera, resolution, load_images, background), cameras))


def load_dataset(
    source: PathLike | Source,
    resolution: int = AUTO_RESOLUTION,
    eval_split: bool = True,
    load_images: bool = True,
    images: str = "images",
    workers: int | None = None,
    background: np.ndarray | Sequence[float] | None = None,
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

    ``background`` is the RGB colour in [0, 1] (default ``None``: black) that alpha and masks composite over
    (see the module docstring); it should be the colour the renderer is trained with, or the model learns the
    wrong colour for transparent pixels. Masks (a frame's ``mask_path``, or COLMAP's ``masks/`` folder) go
    with their camera's ``mask_path`` and are read only when ``load_images`` is true; then a missing mask is
    an ``InputError`` naming it and its image, before any image is decoded, and so is a mask of another size
    than its image, or one that cannot be read.
    """
    _check_resolution(resolution)
    fill = background_bytes(background)
    src = source if isinstance(source, Source) else detect_source(source, images)
    if src.kind == "colmap":
        assert src.images_dir is not None
        cameras = read_colmap(src.files[0], src.images_dir)
        if _colmap_masks_dir(src).is_dir():
            cameras = _with_colmap_masks(cameras, src.images_dir, _colmap_masks_dir(src))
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
        _check_masks_exist(src, listed)
    if workers is None:
        workers = min(8, os.cpu_count() or 1)
    views = _load_views(train_cams + test_cams, resolution, load_images, workers, fill)
    return Dataset(views[:len(train_cams)], views[len(train_cams):], src, resolution)
