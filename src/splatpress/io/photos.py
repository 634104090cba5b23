"""One photo's pixels: composited on the background with its alpha and its mask, in 8 bits.

The rule of :mod:`splatpress.io.dataset` (its docstring lists where masks come from): colour·w + background·(1 − w)
with w the alpha, the mask, or their product, rounded once in integers at the image's original size, so that black
with no mask gives exactly plain ``rgb·α`` compositing. 16-bit grayscale is scaled to 8 bits; 32-bit integer and
float images have no fixed range and are refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from splatpress.errors import InputError, SplatpressError

# Pillow's 16-bit grayscale modes; its convert("RGB") clips them at 255 instead of scaling.
_GRAY16_MODES = ("I;16", "I;16L", "I;16B", "I;16N")
# Pillow modes with an alpha channel ("P" has one too when its palette has a transparent entry).
_ALPHA_MODES = ("RGBA", "LA", "PA", "RGBa", "La")
BLACK_BYTES = (0, 0, 0)


def _has_alpha(image: Image.Image) -> bool:
    return image.mode in _ALPHA_MODES or (image.mode == "P" and "transparency" in image.info)


def _gray16_to_8(image: Image.Image) -> np.ndarray:
    """16-bit grey as 8 bits, ``(v·255 + 32767) // 65535`` (Pillow's own conversion clips at 255, which turns
    almost every pixel white)."""
    gray = np.asarray(image, dtype=np.uint32)
    return ((gray * 255 + 32767) // 65535).astype(np.uint8)


def _refuse_unbounded(image: Image.Image, target: str) -> None:
    """32-bit integer and float pixels have no fixed range: refuse them rather than guess a scale."""
    if image.mode in ("I", "F"):
        raise ValueError(f"{'32-bit integer' if image.mode == 'I' else 'floating-point'} pixels (Pillow mode "
                         f"{image.mode}) have no fixed range; convert the {target}")


def background_bytes(background: np.ndarray | Sequence[float] | None) -> tuple[int, int, int]:
    """The 8-bit background ``B = round(255·b)`` per channel (black for ``None``); a ``SplatpressError`` unless
    ``background`` is three finite values in [0, 1]."""
    if background is None:
        return BLACK_BYTES
    try:
        values = np.asarray(background, dtype=np.float64)
    except (TypeError, ValueError):
        values = np.empty(0)
    if values.shape != (3,) or not np.all(np.isfinite(values)) or values.min() < 0.0 or values.max() > 1.0:
        raise SplatpressError(f"background must be an RGB colour of three values in [0, 1], got {background!r}")
    red, green, blue = (int(round(255.0 * float(v))) for v in values)
    return red, green, blue


def composite_rgb(image: Image.Image, background: tuple[int, int, int] = BLACK_BYTES,
                   mask: np.ndarray | None = None) -> Image.Image:
    """An RGB image: its alpha (if any) and ``mask`` (if given) composited over ``background``, in 8 bits.

    With one weight ``w`` (the alpha a, or the mask m), each channel is ``(c·w + B·(255 − w) + 127) // 255``,
    ``B`` the background byte: ``c·w/255 + B·(1 − w/255)`` rounded to nearest, halves up. Over black that is
    ``(c·a + 127) // 255``, the bytes of plain alpha multiplication. With both, the weight is their product
    a·m/255², rounded once: ``(c·a·m + B·(255² − a·m) + 32512) // 65025`` (one rounding, not two, so the
    result is the nearest byte; with m = 255 or a = 255 it equals the one-weight formula exactly). Sums stay
    below 2¹⁶ with one weight (c·w + B·(255 − w) ≤ 255²), so uint16 suffices there.

    ``mask`` is (H, W) uint8 at the image's size. An image with neither alpha nor mask is returned as RGB,
    untouched by the background. 16-bit grayscale is scaled to 8 bits, ``(v·255 + 32767) // 65535``; 32-bit
    integer and float images have no fixed range and are refused.
    """
    alpha: np.ndarray | None = None
    if image.mode in _GRAY16_MODES:
        rgb = np.repeat(_gray16_to_8(image)[..., None], 3, axis=2)
    else:
        _refuse_unbounded(image, "image to 8-bit RGB")
        if _has_alpha(image):
            rgba = np.asarray(image.convert("RGBA"))
            rgb, alpha = rgba[..., :3], rgba[..., 3]
        elif mask is None:
            return image if image.mode == "RGB" else image.convert("RGB")
        else:
            rgb = np.asarray(image if image.mode == "RGB" else image.convert("RGB"))
    if alpha is None and mask is None:
        return Image.fromarray(rgb, "RGB")
    if alpha is not None and mask is not None:
        dtype, full = np.uint32, 255 * 255
        weight = alpha.astype(np.uint32) * mask.astype(np.uint32)
    else:
        single = alpha if alpha is not None else mask
        assert single is not None
        dtype, full = np.uint16, 255
        weight = single.astype(np.uint16)
    weight = weight[..., None]
    back = np.asarray(background, dtype=dtype)
    out = (rgb.astype(dtype) * weight + back * (full - weight) + full // 2) // full
    return Image.fromarray(out.astype(np.uint8), "RGB")


def mask_values(mask: Image.Image) -> np.ndarray:
    """A mask file's weights, (H, W) uint8 (255 = keep, 0 = background).

    "L" is used as stored; 16-bit grey is scaled to 8 bits as images are; a mask with alpha ("LA", "RGBA",
    "PA", a "P" with a transparent entry) is its grey level composited over black, ``(L·α + 127) // 255``, so
    that opaque pixels give their grey level and transparent ones count as background, whichever of the two
    a mask tool used to mark it; any other mode ("1", "P", "RGB", …) goes through Pillow's ``convert("L")``
    (its ITU-R 601 luma, which keeps black and white). 32-bit integer and float masks are refused.
    """
    if mask.mode == "L":
        return np.asarray(mask, dtype=np.uint8)
    if mask.mode in _GRAY16_MODES:
        return _gray16_to_8(mask)
    _refuse_unbounded(mask, "mask to 8-bit grey")
    if _has_alpha(mask):
        grey_alpha = np.asarray(mask.convert("LA"), dtype=np.uint16)
        return ((grey_alpha[..., 0] * grey_alpha[..., 1] + 127) // 255).astype(np.uint8)
    return np.asarray(mask.convert("L"), dtype=np.uint8)


def read_mask(mask_path: Path, image_path: Path, size: tuple[int, int]) -> np.ndarray:
    """The weights of ``mask_path``, which must be ``size`` (its image's original size, as alpha is)."""
    try:
        with Image.open(mask_path) as handle:
            if handle.size != size:
                raise InputError(f"{mask_path}: mask is {handle.size[0]}×{handle.size[1]} but its image "
                                 f"{image_path} is {size[0]}×{size[1]}")
            return mask_values(handle)
    except FileNotFoundError:
        raise InputError(f"{mask_path}: mask not found (the mask of image {image_path})") from None
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as error:
        raise InputError(f"{mask_path}: cannot read mask of image {image_path} "
                         f"({' '.join(str(error).split())})") from None
