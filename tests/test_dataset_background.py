"""Compositing over a background: RGBA alpha and per-image masks (``mask_path``, COLMAP ``masks/``), on small
sources written here with Pillow.

Expected pixels are computed independently in float (``c·w + B·(1 − w)``, allowing the 1/255 of 8-bit
rounding) or, where the loader promises exact bytes, from the documented integer formula evaluated here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from splatpress.cameras import Camera
from splatpress.errors import InputError, SplatpressError
from splatpress.io.dataset import load_dataset

W, H = 16, 12
ONE_BYTE = 1 / 255 + 1e-6  # 8-bit rounding of the loader, with float32 slack


def _frame(file_path: str, x: float, mask_path: str | None = None) -> dict:
    c2w = np.eye(4)
    c2w[:3, 3] = [x, 0.0, 4.0]
    frame: dict = {"file_path": file_path, "transform_matrix": c2w.tolist()}
    if mask_path is not None:
        frame["mask_path"] = mask_path
    return frame


def _write_transforms(root: Path, frames: list[dict], name: str = "transforms.json") -> Path:
    path = root / name
    path.write_text(json.dumps({"fl_x": 20.0, "frames": frames}))
    return path


def _rgb(seed: int, width: int = W, height: int = H) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(height, width, 3), dtype=np.uint8)


def _soft_mask(seed: int, width: int = W, height: int = H) -> np.ndarray:
    """Random weights with some exact 0 (background), 255 (keep) and mid values."""
    mask = np.random.default_rng(seed).integers(0, 256, size=(height, width), dtype=np.uint8)
    mask[0, :4] = 0
    mask[1, :4] = 255
    mask[2, :4] = [1, 100, 128, 254]
    return mask


def _float_composite(colour: np.ndarray, weight: np.ndarray, background: tuple[float, float, float]) -> np.ndarray:
    """c·w + B·(1 − w) in float, in [0, 1]; ``weight`` in [0, 1] of shape (H, W), B = round(255·b)/255."""
    back = np.round(255.0 * np.asarray(background)) / 255.0
    w = weight[..., None]
    return colour.astype(np.float64) / 255.0 * w + back * (1.0 - w)


def _only_view(root: Path, **kwargs: object) -> np.ndarray:
    (view,) = load_dataset(root, resolution=1, eval_split=False, **kwargs).train  # type: ignore[arg-type]
    assert view.image is not None
    return np.asarray(view.image)


# ----------------------------------------------------------------------------------------------------------
# RGBA alpha over a background
# ----------------------------------------------------------------------------------------------------------


@pytest.fixture
def rgba_source(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    """A transforms.json source with one RGBA image (a_0) and one RGB image (b_1); returns their pixels."""
    rgba = np.random.default_rng(3).integers(0, 256, size=(H, W, 4), dtype=np.uint8)
    rgba[0, 0, 3], rgba[0, 1, 3], rgba[0, 2, 3] = 0, 255, 128
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a_0.png")
    rgb = _rgb(4)
    Image.fromarray(rgb, "RGB").save(tmp_path / "b_1.png")
    _write_transforms(tmp_path, [_frame("a_0.png", 0.0), _frame("b_1.png", 1.0)])
    return tmp_path, rgba, rgb


@pytest.mark.parametrize("background", [(0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.2, 0.5, 0.9)])
def test_rgba_over_a_background(rgba_source: tuple[Path, np.ndarray, np.ndarray],
                                background: tuple[float, float, float]) -> None:
    root, rgba, rgb = rgba_source
    data = load_dataset(root, resolution=1, eval_split=False, background=background)
    images = {view.name: np.asarray(view.image) for view in data.train}
    expected = _float_composite(rgba[..., :3], rgba[..., 3] / 255.0, background)
    assert np.abs(images["a_0"] - expected).max() <= ONE_BYTE
    back = np.round(255.0 * np.asarray(background)) / 255.0
    np.testing.assert_allclose(images["a_0"][0, 0], back, atol=1e-7)  # α = 0: the background, exactly
    np.testing.assert_allclose(images["a_0"][0, 1], rgba[0, 1, :3] / 255.0, atol=1e-7)  # α = 255: the colour
    # An image without alpha (and no mask) is never touched by the background.
    np.testing.assert_array_equal(images["b_1"], rgb.astype(np.float32) / np.float32(255.0))


def test_black_background_is_plain_alpha_multiplication(rgba_source: tuple[Path, np.ndarray, np.ndarray]) -> None:
    """Black (explicit, as an array, or the default) gives exactly the bytes of (c·α + 127) // 255."""
    root, rgba, _ = rgba_source
    c, a = rgba[..., :3].astype(np.int64), rgba[..., 3:].astype(np.int64)
    old = ((c * a + 127) // 255).astype(np.float32) / np.float32(255.0)
    default = _only_view_named(root, "a_0")
    np.testing.assert_array_equal(default, old)
    np.testing.assert_array_equal(_only_view_named(root, "a_0", background=np.zeros(3)), old)
    np.testing.assert_array_equal(_only_view_named(root, "a_0", background=[0, 0, 0]), old)


def test_white_background_rounds_to_nearest(rgba_source: tuple[Path, np.ndarray, np.ndarray]) -> None:
    """Over white, each byte is the nearest to c·a/255 + 255·(1 − a/255) (no half-way cases exist here)."""
    root, rgba, _ = rgba_source
    c, a = rgba[..., :3].astype(np.float64), rgba[..., 3:].astype(np.float64)
    nearest = np.floor(c * a / 255.0 + 255.0 * (1.0 - a / 255.0) + 0.5) / 255.0
    np.testing.assert_allclose(_only_view_named(root, "a_0", background=(1, 1, 1)), nearest, atol=1e-6)


def _only_view_named(root: Path, name: str, **kwargs: object) -> np.ndarray:
    data = load_dataset(root, resolution=1, eval_split=False, **kwargs)  # type: ignore[arg-type]
    (image,) = [view.image for view in data.train if view.name == name]
    assert image is not None
    return np.asarray(image)


@pytest.mark.parametrize("background", [(1.0, 1.0), (0.0, 0.0, 1.5), (0.0, float("nan"), 0.0), "white", 1.0])
def test_bad_background(rgba_source: tuple[Path, np.ndarray, np.ndarray], background: object) -> None:
    with pytest.raises(SplatpressError, match="background"):
        load_dataset(rgba_source[0], background=background)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------------------
# Masks from transforms.json mask_path
# ----------------------------------------------------------------------------------------------------------


def _save_mask(mask: np.ndarray, path: Path, mode: str) -> None:
    """Write the weights ``mask`` as a mask file of Pillow ``mode`` holding the same weights."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if mode == "L":
        Image.fromarray(mask, "L").save(path)
    elif mode == "RGB":  # grey triplets: Pillow's luma of (m, m, m) is m
        Image.fromarray(np.repeat(mask[..., None], 3, axis=2), "RGB").save(path)
    elif mode == "I;16":  # m·257 scales back to m exactly
        Image.fromarray(mask.astype("<u2") * 257).save(path)
    elif mode == "LA":  # white, transparent where background: the documented rule gives L·α/255 = m
        Image.fromarray(np.stack([np.full_like(mask, 255), mask], axis=2), "LA").save(path)
    elif mode == "RGBA":  # opaque grey: the alpha channel does not change the weight
        grey = np.repeat(mask[..., None], 3, axis=2)
        Image.fromarray(np.concatenate([grey, np.full_like(grey[..., :1], 255)], axis=2), "RGBA").save(path)
    elif mode == "1":
        Image.fromarray(mask >= 128).convert("1").save(path)
    else:
        raise AssertionError(mode)
    with Image.open(path) as written:
        assert written.mode == mode


@pytest.mark.parametrize("mode", ["L", "RGB", "I;16", "LA", "RGBA", "1"])
@pytest.mark.parametrize("background", [(0.0, 0.0, 0.0), (1.0, 1.0, 1.0)])
def test_mask_path_from_transforms(tmp_path: Path, mode: str, background: tuple[float, float, float]) -> None:
    rgb = _rgb(11)
    mask = _soft_mask(12)
    if mode == "1":
        mask = np.where(mask >= 128, 255, 0).astype(np.uint8)
    Image.fromarray(rgb, "RGB").save(tmp_path / "r_0.png")
    _save_mask(mask, tmp_path / "masks" / "r_0.png", mode)
    _write_transforms(tmp_path, [_frame("r_0", 0.0, "masks/r_0.png")])  # file_path without extension
    (view,) = load_dataset(tmp_path, resolution=1, eval_split=False, background=background).train
    assert view.camera.mask_path == tmp_path / "masks" / "r_0.png"
    assert view.image is not None
    image = np.asarray(view.image)
    back = np.round(255.0 * np.asarray(background)) / 255.0
    keep, drop = mask == 255, mask == 0
    np.testing.assert_allclose(image[keep], rgb[keep] / 255.0, atol=1e-7)  # kept: unchanged
    np.testing.assert_allclose(image[drop], np.broadcast_to(back, image[drop].shape), atol=1e-7)  # background
    assert np.abs(image - _float_composite(rgb, mask / 255.0, background)).max() <= ONE_BYTE  # soft: blended
    if mode != "1":
        assert np.count_nonzero((mask > 0) & (mask < 255)) > 100


def test_rgba_and_mask_combine(tmp_path: Path) -> None:
    """The weight of an RGBA image with a mask is a·m/255²; where the mask keeps all, the alpha result stays."""
    rgba = np.random.default_rng(21).integers(0, 256, size=(H, W, 4), dtype=np.uint8)
    mask = _soft_mask(22)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "r_0.png")
    Image.fromarray(mask, "L").save(tmp_path / "r_0_mask.png")
    _write_transforms(tmp_path, [_frame("r_0.png", 0.0, "r_0_mask.png")])
    white = (1.0, 1.0, 1.0)
    image = _only_view(tmp_path, background=white)
    weight = rgba[..., 3] / 255.0 * (mask / 255.0)
    assert np.abs(image - _float_composite(rgba[..., :3], weight, white)).max() <= ONE_BYTE
    np.testing.assert_allclose(image[mask == 0], 1.0, atol=1e-7)
    (tmp_path / "alpha_only").mkdir()
    Image.fromarray(rgba, "RGBA").save(tmp_path / "alpha_only" / "r_0.png")
    _write_transforms(tmp_path / "alpha_only", [_frame("r_0.png", 0.0)])
    alpha_only = _only_view(tmp_path / "alpha_only", background=white)
    np.testing.assert_array_equal(image[mask == 255], alpha_only[mask == 255])
    assert np.abs(image - alpha_only).max() > 0.5  # the mask did change the others


def test_gray16_image_with_a_mask(tmp_path: Path) -> None:
    grey16 = np.random.default_rng(5).integers(0, 65536, size=(H, W), dtype=np.uint16)
    mask = _soft_mask(6)
    Image.fromarray(grey16.astype("<u2")).save(tmp_path / "g.png")
    Image.fromarray(mask, "L").save(tmp_path / "g_mask.png")
    _write_transforms(tmp_path, [_frame("g.png", 0.0, "g_mask.png")])
    image = _only_view(tmp_path, background=(1, 1, 1))
    grey = np.repeat((grey16 / 65535.0)[..., None], 3, axis=2)
    w = mask[..., None] / 255.0
    assert np.abs(image - (grey * w + (1.0 - w))).max() <= 1.5 / 255  # two 8-bit roundings


def test_camera_resized_keeps_the_mask(tmp_path: Path) -> None:
    camera = Camera("c", 40, 30, 50.0, 50.0, 20.0, 15.0, np.eye(3), np.zeros(3), image_path=tmp_path / "c.png",
                    uid=3, mask_path=tmp_path / "m.png")
    assert camera.resized(20, 15).mask_path == tmp_path / "m.png"
    positional = Camera("c", 40, 30, 50.0, 50.0, 20.0, 15.0, np.eye(3), np.zeros(3), tmp_path / "c.png", 3)
    assert positional.mask_path is None and positional.uid == 3


def test_split_files_carry_their_masks(tmp_path: Path) -> None:
    """transforms_train.json / transforms_test.json: each frame's mask_path, relative to the json's folder."""
    for split in ("train", "test"):
        (tmp_path / split).mkdir()
        Image.fromarray(_rgb(30), "RGB").save(tmp_path / split / "r_0.png")
        Image.fromarray(np.zeros((H, W), np.uint8), "L").save(tmp_path / split / "r_0_mask.png")
        _write_transforms(tmp_path, [_frame(f"./{split}/r_0.png", 0.0, f"./{split}/r_0_mask.png")],
                          f"transforms_{split}.json")
    data = load_dataset(tmp_path, resolution=1, background=(1, 1, 1))
    assert [v.camera.mask_path for v in data.views] == [tmp_path / "train" / "r_0_mask.png",
                                                        tmp_path / "test" / "r_0_mask.png"]
    for view in data.views:
        np.testing.assert_array_equal(view.image, np.ones((H, W, 3), np.float32))  # all masked out: white


# ----------------------------------------------------------------------------------------------------------
# Masks from a COLMAP masks/ folder
# ----------------------------------------------------------------------------------------------------------


def _write_colmap(root: Path, names: list[str], width: int = W, height: int = H) -> None:
    """A COLMAP text model (one PINHOLE camera, identity rotations) and JPEG images of ``names``."""
    sparse = root / "sparse" / "0"
    sparse.mkdir(parents=True)
    (sparse / "cameras.txt").write_text(f"1 PINHOLE {width} {height} 20.0 20.0 {width / 2} {height / 2}\n")
    lines = [f"{i + 1} 1 0 0 0 {0.1 * i} 0 4 1 {name}\n\n" for i, name in enumerate(names)]
    (sparse / "images.txt").write_text("".join(lines))
    (sparse / "points3D.txt").write_text("")
    (root / "images").mkdir()
    for i, name in enumerate(names):
        Image.fromarray(_rgb(40 + i, width, height), "RGB").save(root / "images" / name, format="JPEG", quality=95)


def _decoded(path: Path) -> np.ndarray:
    with Image.open(path) as handle:
        return np.asarray(handle.convert("RGB"))


def test_colmap_masks_folder_and_lookup_order(tmp_path: Path) -> None:
    """masks/ beside images/: NAME, then NAME.png, then STEM.png; masked pixels become the background."""
    _write_colmap(tmp_path, ["IMG_1.jpg", "IMG_2.jpg", "IMG_3.jpg"])
    masks = tmp_path / "masks"
    weights = {name: _soft_mask(50 + i) for i, name in enumerate(["IMG_1", "IMG_2", "IMG_3"])}
    decoy = np.zeros((H, W), np.uint8)  # a lower-priority name: must not be used
    masks.mkdir()
    Image.fromarray(weights["IMG_1"], "L").save(masks / "IMG_1.jpg", format="PNG")  # lossless, under the image's name
    Image.fromarray(decoy, "L").save(masks / "IMG_1.jpg.png")
    Image.fromarray(weights["IMG_2"], "L").save(masks / "IMG_2.jpg.png")
    Image.fromarray(decoy, "L").save(masks / "IMG_2.png")
    Image.fromarray(weights["IMG_3"], "L").save(masks / "IMG_3.png")
    background = (1.0, 1.0, 1.0)
    data = load_dataset(tmp_path, resolution=1, eval_split=False, background=background)
    found = {view.name: view.camera.mask_path for view in data.views}
    assert found == {"IMG_1": masks / "IMG_1.jpg", "IMG_2": masks / "IMG_2.jpg.png", "IMG_3": masks / "IMG_3.png"}
    for view in data.views:
        rgb, mask = _decoded(tmp_path / "images" / f"{view.name}.jpg"), weights[view.name]
        assert view.image is not None
        image = np.asarray(view.image)
        np.testing.assert_allclose(image[mask == 255], rgb[mask == 255] / 255.0, atol=1e-7)
        np.testing.assert_allclose(image[mask == 0], 1.0, atol=1e-7)
        assert np.abs(view.image - _float_composite(rgb, mask / 255.0, background)).max() <= ONE_BYTE


def test_colmap_without_masks_folder_has_no_masks(tmp_path: Path) -> None:
    _write_colmap(tmp_path, ["IMG_1.jpg"])
    (view,) = load_dataset(tmp_path, resolution=1, eval_split=False, background=(1, 1, 1)).train
    assert view.camera.mask_path is None
    np.testing.assert_array_equal(view.image, _decoded(tmp_path / "images" / "IMG_1.jpg") / np.float32(255.0))


def test_colmap_missing_mask(tmp_path: Path) -> None:
    """When masks/ exists every image needs a mask: the error names the mask looked for and its image, before
    any image is decoded (image 1 is unreadable and would fail otherwise)."""
    _write_colmap(tmp_path, ["IMG_1.jpg", "IMG_2.jpg"])
    (tmp_path / "masks").mkdir()
    Image.fromarray(_soft_mask(1), "L").save(tmp_path / "masks" / "IMG_1.jpg.png")
    (tmp_path / "images" / "IMG_1.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(InputError) as excinfo:
        load_dataset(tmp_path, resolution=1)
    message = str(excinfo.value)
    assert message.startswith(str(tmp_path / "masks" / "IMG_2.jpg")) and "mask not found" in message
    assert str(tmp_path / "images" / "IMG_2.jpg") in message and "IMG_2.png" in message and "\n" not in message
    # Without pixels, masks are neither required nor read (image headers still are: mend image 1).
    Image.fromarray(_rgb(1), "RGB").save(tmp_path / "images" / "IMG_1.jpg", format="JPEG")
    data = load_dataset(tmp_path, resolution=1, eval_split=False, load_images=False)
    assert [v.camera.mask_path for v in data.train] == [tmp_path / "masks" / "IMG_1.jpg.png",
                                                        tmp_path / "masks" / "IMG_2.jpg"]


# ----------------------------------------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------------------------------------


def test_missing_mask_from_transforms(tmp_path: Path) -> None:
    Image.fromarray(_rgb(1), "RGB").save(tmp_path / "a.png")
    Image.fromarray(_rgb(2), "RGB").save(tmp_path / "b.png")
    Image.fromarray(_soft_mask(3), "L").save(tmp_path / "a_mask.png")
    json_path = _write_transforms(tmp_path, [_frame("a.png", 0.0, "a_mask.png"), _frame("b.png", 1.0, "b_mask.png")])
    with pytest.raises(InputError) as excinfo:
        load_dataset(tmp_path, resolution=1)
    message = str(excinfo.value)
    assert message.startswith(f"{tmp_path / 'b_mask.png'}: mask not found") and "\n" not in message
    assert str(tmp_path / "b.png") in message and str(json_path) in message
    views = load_dataset(tmp_path, resolution=1, eval_split=False, load_images=False).train
    assert [(v.camera.width, v.camera.height, v.image) for v in views] == [(W, H, None), (W, H, None)]


def test_mask_of_the_wrong_size(tmp_path: Path) -> None:
    Image.fromarray(_rgb(1), "RGB").save(tmp_path / "a.png")
    Image.fromarray(np.full((H // 2, W // 2), 255, np.uint8), "L").save(tmp_path / "a_mask.png")
    _write_transforms(tmp_path, [_frame("a.png", 0.0, "a_mask.png")])
    with pytest.raises(InputError) as excinfo:
        load_dataset(tmp_path, resolution=1)
    message = str(excinfo.value)
    assert message.startswith(str(tmp_path / "a_mask.png"))
    assert f"{W // 2}×{H // 2}" in message and f"{W}×{H}" in message and str(tmp_path / "a.png") in message
    # Without pixels the mask is not read, so its size is not checked.
    (view,) = load_dataset(tmp_path, resolution=2, eval_split=False, load_images=False).train
    assert (view.camera.width, view.camera.height, view.image) == (W // 2, H // 2, None)


def test_unreadable_mask(tmp_path: Path) -> None:
    Image.fromarray(_rgb(1), "RGB").save(tmp_path / "a.png")
    (tmp_path / "a_mask.png").write_bytes(b"\x89PNG broken")
    _write_transforms(tmp_path, [_frame("a.png", 0.0, "a_mask.png")])
    with pytest.raises(InputError) as excinfo:
        load_dataset(tmp_path, resolution=1)
    message = str(excinfo.value)
    assert message.startswith(f"{tmp_path / 'a_mask.png'}: cannot read mask") and "\n" not in message
    assert load_dataset(tmp_path, resolution=1, eval_split=False, load_images=False).train[0].image is None


def test_mixed_mask_paths(tmp_path: Path) -> None:
    for name in ("a", "b", "c"):
        Image.fromarray(_rgb(1), "RGB").save(tmp_path / f"{name}.png")
        Image.fromarray(_soft_mask(2), "L").save(tmp_path / f"{name}_mask.png")
    json_path = _write_transforms(tmp_path, [_frame("a.png", 0.0, "a_mask.png"), _frame("b.png", 1.0),
                                             _frame("c.png", 2.0, "c_mask.png")])
    for load_images in (True, False):
        with pytest.raises(InputError) as excinfo:
            load_dataset(tmp_path, resolution=1, load_images=load_images)
        message = str(excinfo.value)
        assert message.startswith(f"{json_path}: frame 1 (b.png)") and "mask_path" in message
        assert "\n" not in message


@pytest.mark.parametrize("value", ["", 3, ["m.png"]])
def test_bad_mask_path_value(tmp_path: Path, value: object) -> None:
    Image.fromarray(_rgb(1), "RGB").save(tmp_path / "a.png")
    frame = _frame("a.png", 0.0)
    frame["mask_path"] = value
    json_path = _write_transforms(tmp_path, [frame])
    with pytest.raises(InputError, match="mask_path") as excinfo:
        load_dataset(tmp_path, resolution=1, load_images=False)
    assert str(excinfo.value).startswith(str(json_path))


# ----------------------------------------------------------------------------------------------------------
# Masks are applied at full size, before resizing
# ----------------------------------------------------------------------------------------------------------


def test_mask_applied_before_resizing(tmp_path: Path) -> None:
    width, height = 32, 24
    rgb = _rgb(60, width, height)
    mask = _soft_mask(61, width, height)
    Image.fromarray(rgb, "RGB").save(tmp_path / "a.png")
    Image.fromarray(mask, "L").save(tmp_path / "a_mask.png")
    _write_transforms(tmp_path, [_frame("a.png", 0.0, "a_mask.png")])
    (view,) = load_dataset(tmp_path, resolution=2, eval_split=False, background=(1, 1, 1)).train
    assert view.image is not None and view.image.shape == (height // 2, width // 2, 3)
    # Full-size composite over white, rounded to the nearest byte (halves up), then Pillow's BICUBIC.
    c, m = rgb.astype(np.int64), mask[..., None].astype(np.int64)
    full = ((c * m + 255 * (255 - m) + 127) // 255).astype(np.uint8)
    expected = Image.fromarray(full, "RGB").resize((width // 2, height // 2), Image.Resampling.BICUBIC)
    np.testing.assert_array_equal(view.image, np.asarray(expected, dtype=np.float32) / np.float32(255.0))
    # The other order (resize, then mask with a resized mask) gives a visibly different image.
    small_rgb = np.asarray(Image.fromarray(rgb).resize((width // 2, height // 2), Image.Resampling.BICUBIC))
    small_m = np.asarray(Image.fromarray(mask).resize((width // 2, height // 2), Image.Resampling.BICUBIC))
    after = _float_composite(small_rgb, small_m / 255.0, (1.0, 1.0, 1.0))
    assert np.abs(view.image - after).max() > 10 / 255
