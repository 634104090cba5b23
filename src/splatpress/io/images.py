"""Image files: rendered views written as 8-bit PNG.

Reading a source's photos (alpha over black, the resolution rule, Pillow's bicubic resize) is
:mod:`splatpress.io.dataset`'s job, beside the cameras they belong to.
"""

from __future__ import annotations

import os

import numpy as np
from PIL import Image

from splatpress.io.atomic import atomic_write


def save_png(rgb: np.ndarray, path: str | os.PathLike[str]) -> None:
    """Save a float image in [0, 1] as 8-bit PNG, rounding as the reference's ``save_image`` (x·255 + 0.5)."""
    data = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    with atomic_write(path) as f:
        Image.fromarray(data).save(f, format="PNG")
