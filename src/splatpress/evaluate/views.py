"""Rendering views and measuring quality against reference photos (PSNR, SSIM, LPIPS)."""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from splatpress.cameras import Camera, View
from splatpress.io.images import save_png
from splatpress.render import render
from splatpress.scene import GaussianScene


@dataclass
class ViewScore:
    name: str
    psnr: float
    ssim: float
    lpips: float | None
    render_ms: float


@dataclass
class EvaluationReport:
    """Per-view and mean metrics; ``lpips`` is None when the LPIPS network is unavailable (see ``lpips_note``)."""

    views: list[ViewScore] = field(default_factory=list)
    lpips_note: str | None = None

    def mean(self, key: str) -> float | None:
        values = [getattr(v, key) for v in self.views]
        if not values or any(v is None for v in values):
            return None
        return float(np.mean(values))

    def summary(self) -> dict:
        return {
            "views": len(self.views),
            "psnr": self.mean("psnr"),
            "ssim": self.mean("ssim"),
            "lpips": self.mean("lpips"),
            "lpips_note": self.lpips_note,
            "render_ms_per_frame": self.mean("render_ms"),
        }

    def to_json(self) -> dict:
        return {"mean": self.summary(), "per_view": [asdict(v) for v in self.views]}


def evaluate_scene(scene: GaussianScene, views: list[View], use_lpips: bool = True, progress: bool = True,
                   lpips_backbone: str | None = None, lpips_linear: str | None = None,
                   background: np.ndarray | None = None) -> EvaluationReport:
    """Render ``scene`` from every view on ``background`` (None: black, the images' own) and score it against the
    view's image."""
    from splatpress.evaluate import metrics

    report = EvaluationReport()
    lp_ok = False
    if use_lpips:
        lp_ok, reason = metrics.lpips_available(lpips_backbone, lpips_linear)
        if not lp_ok:
            report.lpips_note = f"LPIPS unavailable: {reason}"
    else:
        report.lpips_note = "LPIPS not requested"
    if views:
        render(scene, views[0].camera, background)  # warm-up, so the first view's time is not the kernels' loading
    for view in tqdm(views, desc="evaluate", unit="view", disable=not progress):
        if view.image is None:
            raise ValueError(f"view {view.camera.name} has no image")
        start = time.perf_counter()
        rgb = render(scene, view.camera, background).rgb
        ms = (time.perf_counter() - start) * 1000.0
        img = np.clip(rgb, 0.0, 1.0)
        lp = metrics.lpips(img, view.image, lpips_backbone, lpips_linear, convention="3dgs") if lp_ok else None
        report.views.append(ViewScore(view.camera.name, metrics.psnr(img, view.image),
                                      metrics.ssim(img, view.image), lp, ms))
    return report


_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".exr"}


def image_stem(name: str) -> str:
    """An image name without its image-file extension (names such as ``frame.001`` keep their dot)."""
    path = Path(name)
    return path.stem if path.suffix.lower() in _IMAGE_SUFFIXES else path.name


def render_to_dir(scene: GaussianScene, cameras: list[Camera], out_dir: str | os.PathLike[str],
                  progress: bool = True, background: np.ndarray | None = None) -> list[Path]:
    """Render every camera (on ``background``, None: black) to ``out_dir/<name without extension>.png``, all or none
    (:func:`splatpress.io.atomic.atomic_folder`).

    Two cameras whose names give the same file name (``cam0/0001.png`` and ``cam1/0001.png``, or a name with a
    folder) are refused before anything is rendered: one view would silently overwrite the other.
    """
    from splatpress.errors import InputError
    from splatpress.io.atomic import atomic_folder

    out = Path(out_dir)
    names: dict[str, str] = {}
    for cam in cameras:
        stem = image_stem(cam.name)
        if stem in names:
            raise InputError(f"{out}: cameras {names[stem]!r} and {cam.name!r} would both be rendered to "
                             f"{stem}.png")
        names[stem] = cam.name
    with atomic_folder(out) as stage:
        for cam in tqdm(cameras, desc="render", unit="view", disable=not progress):
            save_png(render(scene, cam, background).rgb, stage / f"{image_stem(cam.name)}.png")
    return [out / f"{image_stem(cam.name)}.png" for cam in cameras]
