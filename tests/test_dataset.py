"""Source detection, the resolution rule, the llffhold split and image loading, on real and small forged data."""

from __future__ import annotations

import json
import math
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from splatpress.cameras import Camera, Photo
from splatpress.errors import InputError, SplatpressError
from splatpress.io.colmap import read_colmap_points
from splatpress.io.dataset import Dataset, detect_source, llff_split, load_dataset, target_size
from tests.conftest import require_shared

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SNOW = DATA / "snowmiku_plush"
FOX = DATA / "fox"
needs_snow = pytest.mark.usefixtures("snow_data")  # fails, not skips, without the dataset
needs_fox = pytest.mark.usefixtures("fox_data")

SNOW_FX, SNOW_FY = 662.3376883227975, 662.4492681220432


@pytest.fixture(scope="module")
def snow_r8() -> Dataset:
    """snowmiku_plush at 1/8 resolution (100×75) with images, eval split."""
    require_shared("snowmiku_plush/sparse/0/images.bin")
    return load_dataset(SNOW, resolution=8)


# ----------------------------------------------------------------------------------------------------------
# The resolution rule and the split
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("size, resolution, expected", [
    ((800, 600), 1, (800, 600)),
    ((800, 600), 2, (400, 300)),
    ((800, 600), 4, (200, 150)),
    ((800, 600), 8, (100, 75)),
    ((450, 800), 8, (56, 100)),       # 56.25 → 56
    ((801, 601), 2, (400, 300)),      # 400.5 and 300.5: Python's round-half-even, as the reference
    ((803, 603), 2, (402, 302)),      # 401.5 → 402, 301.5 → 302
    ((800, 600), -1, (800, 600)),     # not wider than 1600: kept
    ((1600, 1200), -1, (1600, 1200)),
    ((3200, 2400), -1, (1600, 1200)),
    ((3958, 2968), -1, (1600, 1199)),  # int() truncation of 1199.79…
    ((1601, 1200), -1, (1599, 1199)),  # 1601 / (1601/1600) = 1599.999…: the reference truncates too
    ((2000, 1500), 1000, (1000, 750)),  # any other value is a target width
    ((800, 600), 400, (400, 300)),
    ((800, 600), 3, (3, 2)),           # 3 is a target width, not a divisor
])
def test_target_size(size: tuple[int, int], resolution: int, expected: tuple[int, int]) -> None:
    assert target_size(*size, resolution) == expected


@pytest.mark.parametrize(("size", "expected"), [
    ((1200, 2000), (960, 1600)),   # portrait, taller than 1600: the longest side (the height) becomes 1600
    ((1000, 1600), (1000, 1600)),  # the longest side is exactly 1600: kept
    ((2000, 2000), (1600, 1600)),
    ((900, 4000), (360, 1600)),    # scale 2.5: 900 / 2.5 = 360
])
def test_target_size_auto_uses_the_longest_side(size: tuple[int, int], expected: tuple[int, int]) -> None:
    """``-r -1`` bounds the longest side, as the command-line help says, not only the width."""
    assert target_size(*size, -1) == expected


@pytest.mark.parametrize("resolution", [0, -2, -8, 2.5, True, "2"])
def test_bad_resolution(resolution: object) -> None:
    with pytest.raises(SplatpressError, match="resolution"):
        target_size(800, 600, resolution)  # type: ignore[arg-type]


def test_llff_split_counts() -> None:
    train, test = llff_split(list(range(97)))  # type: ignore[arg-type]
    assert (len(train), len(test)) == (84, 13)
    assert test == list(range(0, 97, 8)) and set(train) | set(test) == set(range(97))
    assert [len(part) for part in llff_split(list(range(67)))] == [58, 9]  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------------------
# Source detection
# ----------------------------------------------------------------------------------------------------------


@needs_snow
@needs_fox
def test_detect_real_sources() -> None:
    snow = detect_source(SNOW)
    assert (snow.kind, snow.files, snow.images_dir) == ("colmap", (SNOW / "sparse" / "0",), SNOW / "images")
    fox = detect_source(FOX)
    assert (fox.kind, fox.files) == ("transforms", (FOX / "transforms.json",))


def test_detect_source_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        detect_source(tmp_path / "missing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        detect_source(tmp_path / "file")
    with pytest.raises(InputError, match="transforms.json"):
        detect_source(tmp_path)
    (tmp_path / "transforms_train.json").write_text("{}")
    with pytest.raises(InputError, match="transforms_test.json"):
        detect_source(tmp_path)
    (tmp_path / "transforms_test.json").write_text("{}")
    assert detect_source(tmp_path).kind == "transforms_split"
    (tmp_path / "sparse" / "0").mkdir(parents=True)
    (tmp_path / "sparse" / "0" / "cameras.txt").write_text("")
    assert detect_source(tmp_path).kind == "colmap"  # COLMAP wins, as in the reference


# ----------------------------------------------------------------------------------------------------------
# Real datasets
# ----------------------------------------------------------------------------------------------------------


def test_photos_are_held_as_bytes_and_read_as_the_reference_float_image(snow_r8: Dataset) -> None:
    """A loaded photo keeps its 8-bit pixels (a quarter of the float32 image) and reads, through every numpy
    entry point the passes use, as exactly the reference loader's float32 ``pixels / 255``."""
    view = snow_r8.views[0]
    assert isinstance(view.image, Photo)
    photo = view.image
    with Image.open(view.camera.image_path) as handle:
        decoded = np.asarray(handle.convert("RGB").resize((100, 75), Image.Resampling.BICUBIC))
    np.testing.assert_array_equal(photo.pixels, decoded)
    reference = decoded.astype(np.float32) / np.float32(255.0)  # the float image as it was held before
    for read in (np.asarray(photo), np.ascontiguousarray(photo, dtype=np.float32), np.array(photo)):
        assert read.dtype == np.float32 and read.shape == (75, 100, 3)
        np.testing.assert_array_equal(read, reference)
    np.testing.assert_array_equal(np.asarray(photo, dtype=np.float64), reference.astype(np.float64))
    residual = np.zeros(reference.shape) - photo  # an operator against an array converts it too
    np.testing.assert_array_equal(residual, -reference.astype(np.float64))
    assert type(photo - photo) is np.ndarray and not (photo - photo).any()
    assert photo.pixels.nbytes * 4 == reference.nbytes
    again = pickle.loads(pickle.dumps(photo))  # as a cluster's workers receive it
    np.testing.assert_array_equal(np.asarray(again), reference)
    with pytest.raises(ValueError, match="uint8"):
        Photo(reference)


def test_snowmiku_split_and_sizes(snow_r8: Dataset) -> None:
    assert (len(snow_r8.train), len(snow_r8.test)) == (84, 13)
    names = sorted(v.name for v in snow_r8.views)
    assert [v.name for v in snow_r8.test] == names[::8]
    assert [v.name for v in snow_r8.train] == [n for i, n in enumerate(names) if i % 8]
    for view in snow_r8.views:
        cam = view.camera
        assert (cam.width, cam.height) == (100, 75)
        assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((SNOW_FX / 8, SNOW_FY / 8, 50.0, 37.5))
        assert view.image is not None and view.image.shape == (75, 100, 3) and view.image.dtype == np.float32
        image = np.asarray(view.image)
        assert 0.0 <= image.min() and image.max() <= 1.0


def test_snowmiku_pixels_are_the_downscaled_photo(snow_r8: Dataset) -> None:
    """Independent decode at full size: the 1/8 image keeps the photo's mean colour and coarse layout."""
    view = snow_r8.test[1]
    assert view.camera.image_path is not None
    full = np.asarray(Image.open(view.camera.image_path).convert("RGB"), dtype=np.float64) / 255.0
    blocks = full.reshape(75, 8, 100, 8, 3).mean(axis=(1, 3))
    assert np.abs(np.asarray(view.image).mean(axis=(0, 1)) - full.mean(axis=(0, 1))).max() < 2 / 255
    assert np.abs(view.image - blocks).mean() < 0.03
    other = snow_r8.test[5].image
    assert np.abs(other - blocks).mean() > 3 * np.abs(view.image - blocks).mean()


def test_snowmiku_points_match_the_pixels(snow_r8: Dataset) -> None:
    """Photometric check of poses, intrinsics, resizing and image ↔ camera pairing: the sparse points' colours
    agree better with their own image than with an image three cameras away."""
    xyz, rgb = read_colmap_points(SNOW / "sparse" / "0")
    views = sorted(snow_r8.views, key=lambda v: v.name)

    def colour_error(image: np.ndarray, cam: Camera) -> float:
        pc = xyz @ cam.R.T + cam.t
        z = np.maximum(pc[:, 2], 1e-9)
        u = np.floor(cam.fx * pc[:, 0] / z + cam.cx).astype(int)
        v = np.floor(cam.fy * pc[:, 1] / z + cam.cy).astype(int)
        ok = (pc[:, 2] > 0.1) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        return float(np.median(np.abs(np.asarray(image)[v[ok], u[ok]] * 255.0 - rgb[ok])))

    own = np.array([colour_error(views[i].image, views[i].camera) for i in range(0, 97, 4)])
    other = np.array([colour_error(views[i].image, views[(i + 3) % 97].camera) for i in range(0, 97, 4)])
    assert np.mean(own < other) >= 0.9
    assert np.median(own) < 0.8 * np.median(other)


@needs_snow
def test_snowmiku_without_eval_and_without_images() -> None:
    data = load_dataset(SNOW, resolution=2, eval_split=False, load_images=False)
    assert (len(data.train), len(data.test)) == (97, 0)
    assert all(v.image is None and (v.camera.width, v.camera.height) == (400, 300) for v in data.train)
    assert data.train[0].camera.fx == pytest.approx(SNOW_FX / 2)
    auto = load_dataset(SNOW, load_images=False)  # -1: 800 wide is kept
    assert (auto.train[0].camera.width, auto.train[0].camera.height, auto.resolution) == (800, 600, -1)
    assert auto.train[0].camera.fx == SNOW_FX


@needs_fox
def test_fox_loads() -> None:
    data = load_dataset(FOX, resolution=8)
    assert (len(data.train), len(data.test)) == (58, 9)
    names = sorted(v.name for v in data.views)
    assert [v.name for v in data.test] == names[::8]
    for view in data.views:
        assert (view.camera.width, view.camera.height) == (56, 100)
        assert view.image is not None and view.image.shape == (100, 56, 3)
        assert view.camera.fx == pytest.approx(595.8529641384994 * 56 / 450)
        assert view.camera.fy == pytest.approx(595.4067848368079 * 100 / 800)
    full = load_dataset(FOX, eval_split=False, load_images=False)
    assert all((v.camera.width, v.camera.height) == (450, 800) for v in full.train)


# ----------------------------------------------------------------------------------------------------------
# Forged sources
# ----------------------------------------------------------------------------------------------------------


def _frame(file_path: str, x: float) -> dict:
    c2w = np.eye(4)
    c2w[:3, 3] = [x, 0.0, 4.0]
    return {"file_path": file_path, "transform_matrix": c2w.tolist()}


def test_nerf_synthetic_split_and_alpha(tmp_path: Path) -> None:
    """The split comes from the files (in file order); RGBA is composited over black."""
    rng = np.random.default_rng(7)
    pixels = {}
    for split, names in (("train", ["r_2", "r_0", "r_1"]), ("test", ["r_1", "r_0"])):
        (tmp_path / split).mkdir()
        for name in names:
            rgba = rng.integers(0, 256, size=(12, 16, 4), dtype=np.uint8)
            rgba[0, 0, 3], rgba[0, 1, 3] = 0, 255
            Image.fromarray(rgba, "RGBA").save(tmp_path / split / f"{name}.png")
            pixels[f"{split}/{name}"] = rgba
        angle = 0.69
        frames = [_frame(f"./{split}/{name}", i) for i, name in enumerate(names)]
        (tmp_path / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": angle, "frames": frames}))
    data = load_dataset(tmp_path, resolution=1)
    assert data.source.kind == "transforms_split"
    assert [v.name for v in data.train] == ["r_2", "r_0", "r_1"] and [v.name for v in data.test] == ["r_1", "r_0"]
    view = data.test[0]
    rgba = pixels["test/r_1"].astype(np.float64)
    expected = np.floor((rgba[..., :3] * rgba[..., 3:] + 127) / 255) / 255
    np.testing.assert_allclose(view.image, expected, atol=1e-7)
    assert np.asarray(view.image)[0, 0].tolist() == [0.0, 0.0, 0.0]
    assert view.camera.fx == pytest.approx(16 / (2 * math.tan(angle / 2)))
    merged = load_dataset(tmp_path, resolution=1, eval_split=False, load_images=False)
    assert [v.name for v in merged.train] == ["r_2", "r_0", "r_1", "r_1", "r_0"] and merged.test == []


def test_auto_resolution_on_a_wide_image(tmp_path: Path) -> None:
    Image.new("RGB", (3200, 2400), (200, 100, 50)).save(tmp_path / "big.jpg", quality=90)
    (tmp_path / "transforms.json").write_text(json.dumps({"fl_x": 2000.0, "frames": [_frame("big.jpg", 0.0)]}))
    (view,) = load_dataset(tmp_path, eval_split=False).train
    assert view.image is not None and view.image.shape == (1200, 1600, 3)
    assert (view.camera.width, view.camera.fx, view.camera.cx) == (1600, 1000.0, 800.0)
    np.testing.assert_allclose(np.asarray(view.image).mean(axis=(0, 1)), np.array([200, 100, 50]) / 255, atol=2 / 255)


@pytest.fixture
def colmap_copy(tmp_path: Path) -> Path:
    """snowmiku's sparse model with 97 small generated 200×150 images (a 1/4-size image folder)."""
    require_shared("snowmiku_plush/sparse/0/images.bin")
    shutil.copytree(SNOW / "sparse", tmp_path / "sparse")
    (tmp_path / "images").mkdir()
    for i, image in enumerate(sorted((SNOW / "images").iterdir())):
        Image.new("RGB", (200, 150), (i, 2 * i, 255 - i)).save(tmp_path / "images" / image.name)
    return tmp_path


def test_camera_follows_the_image_size(colmap_copy: Path) -> None:
    """Images smaller than the COLMAP camera (a downscaled folder): the camera is rescaled, field of view kept."""
    data = load_dataset(colmap_copy, resolution=2)
    view = data.test[0]
    assert view.image is not None and view.image.shape == (75, 100, 3)
    assert (view.camera.width, view.camera.height) == (100, 75)
    assert view.camera.fx == pytest.approx(SNOW_FX / 8) and view.camera.fy == pytest.approx(SNOW_FY / 8)
    assert np.allclose(view.image, np.array([0, 0, 255]) / 255, atol=1 / 255)  # image 0 of the sorted names


def test_missing_and_broken_images(colmap_copy: Path) -> None:
    images = sorted((colmap_copy / "images").iterdir())
    images[40].unlink()
    with pytest.raises(InputError) as excinfo:
        load_dataset(colmap_copy, resolution=8)
    message = str(excinfo.value)
    assert message.startswith(str(images[40])) and "not found" in message and "\n" not in message
    # Without pixels a missing image is no error: the camera file's size is used.
    cameras_only = load_dataset(colmap_copy, resolution=8, load_images=False)
    assert {(v.camera.width, v.camera.height) for v in cameras_only.views} == {(25, 19), (100, 75)}
    images[40].write_bytes(b"\x89PNG broken")
    with pytest.raises(InputError, match="cannot read image"):
        load_dataset(colmap_copy, resolution=8)
    Image.new("RGB", (150, 200)).save(images[40], format="JPEG")  # portrait: rotated or wrong image
    with pytest.raises(InputError, match="aspect ratio"):
        load_dataset(colmap_copy, resolution=8, load_images=False)
