"""A small generated example: a procedural scene, posed cameras, rendered photos and a 'trained' model.

``make_example(DIR)`` writes

- ``DIR/data/``: a COLMAP text model (``sparse/0/{cameras,images,points3D}.txt``, one PINHOLE camera) and the photos
  ``images/view_XXX.png`` rendered from the ground-truth scene;
- ``DIR/model/``: an INRIA model folder (``point_cloud/iteration_7000/point_cloud.ply``, ``cameras.json``,
  ``cfg_args``) holding the ground truth with small parameter noise, as an imperfect training run would leave it.

``make_object_example(DIR, photos)`` writes an object capture instead (the sphere and its ring, no floor), as a
COLMAP source whose photos hold the object alone: ``"rgba"`` photos with their alpha (the NeRF-synthetic kind), or
``"masked"`` photos of the object over clutter that changes from photo to photo, with binary masks of it in
``masks/`` (a turntable capture). Either needs its background handled (:mod:`splatpress.background`).

Everything is seeded, so the same call writes the same files.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from splatpress.cameras import Camera, Photo, orbit_cameras
from splatpress.io.atomic import atomic_write
from splatpress.io.colmap import write_colmap_text
from splatpress.io.images import save_png
from splatpress.io.ply import write_ply
from splatpress.scene import GaussianScene
from splatpress.sh import C0


def _frames_to_normals(normals: np.ndarray) -> np.ndarray:
    """Quaternions (w, x, y, z) rotating +z onto each unit normal."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, normals)
    sin = np.linalg.norm(axis, axis=1)
    cos = normals @ z
    angle = np.arctan2(sin, cos)
    axis = np.where(sin[:, None] > 1e-9, axis / np.maximum(sin[:, None], 1e-12), np.array([1.0, 0.0, 0.0]))
    xyzw = Rotation.from_rotvec(axis * angle[:, None]).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def example_scene(num_splats: int = 24000, seed: int = 0) -> GaussianScene:
    """A striped sphere inside a ring above a checkered disc, in flat surface splats with SH degree 3."""
    rng = np.random.default_rng(seed)
    n_sphere, n_ring = num_splats // 2, num_splats // 4
    n_disc = num_splats - n_sphere - n_ring
    # sphere of radius 0.8
    v = rng.normal(size=(n_sphere, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    sphere = 0.8 * v
    lat = np.arcsin(np.clip(v[:, 2], -1, 1))
    lon = np.arctan2(v[:, 1], v[:, 0])
    stripe = (np.floor(lat / (math.pi / 8)) + np.floor(lon / (math.pi / 6))) % 2
    sphere_rgb = np.where(stripe[:, None] > 0, [0.9, 0.35, 0.1], [0.15, 0.45, 0.85])
    # torus ring: major radius 1.25, minor 0.08, tilted
    u, w = rng.uniform(0, 2 * math.pi, (2, n_ring))
    ring = np.stack([(1.25 + 0.08 * np.cos(w)) * np.cos(u), (1.25 + 0.08 * np.cos(w)) * np.sin(u),
                     0.08 * np.sin(w)], axis=1)
    ring_n = np.stack([np.cos(w) * np.cos(u), np.cos(w) * np.sin(u), np.sin(w)], axis=1)
    tilt = Rotation.from_euler("x", 25, degrees=True).as_matrix()
    ring, ring_n = ring @ tilt.T, ring_n @ tilt.T
    ring_rgb = 0.55 + 0.35 * np.stack([np.cos(3 * u), np.cos(3 * u + 2.1), np.cos(3 * u + 4.2)], axis=1)
    # checkered disc of radius 2 at z = -1
    r = 2.0 * np.sqrt(rng.uniform(0, 1, n_disc))
    phi = rng.uniform(0, 2 * math.pi, n_disc)
    disc = np.stack([r * np.cos(phi), r * np.sin(phi), np.full(n_disc, -1.0)], axis=1)
    check = (np.floor(disc[:, 0] / 0.4) + np.floor(disc[:, 1] / 0.4)) % 2
    disc_rgb = np.where(check[:, None] > 0, [0.85, 0.85, 0.8], [0.25, 0.25, 0.3])

    means = np.concatenate([sphere, ring, disc])
    normals = np.concatenate([v, ring_n, np.tile([0.0, 0.0, 1.0], (n_disc, 1))])
    rgb = np.concatenate([sphere_rgb, ring_rgb, disc_rgb]) + rng.normal(0, 0.03, (num_splats, 3))
    spacing = np.concatenate([np.full(n_sphere, 0.8 * math.sqrt(4 * math.pi / n_sphere)),
                              np.full(n_ring, math.sqrt(2 * math.pi * 1.25 * 2 * math.pi * 0.08 / n_ring)),
                              np.full(n_disc, 2.0 * math.sqrt(math.pi / n_disc))])
    scale_xy = spacing * rng.uniform(0.7, 1.3, num_splats)
    log_scales = np.log(np.stack([scale_xy, scale_xy * rng.uniform(0.5, 1.0, num_splats),
                                  0.1 * scale_xy], axis=1))
    quats = _frames_to_normals(normals)
    opacity = rng.uniform(0.6, 0.98, num_splats)
    sh = np.zeros((num_splats, 16, 3))
    sh[:, 0] = (rgb - 0.5) / C0
    sh[:, 1:] = rng.normal(0.0, 0.04, (num_splats, 15, 3))  # mild view dependence
    sh[:n_sphere, 2] += 0.25  # the sphere brightens when seen from above
    return GaussianScene(means, log_scales, quats, np.log(opacity / (1 - opacity)), sh)


def object_scene(num_splats: int = 24000, seed: int = 0) -> GaussianScene:
    """The striped sphere and its ring of :func:`example_scene` without the disc: an object with empty space
    around it, whose silhouette shows the background."""
    scene = example_scene(num_splats, seed)
    return scene.subset(np.arange(num_splats // 2 + num_splats // 4))


def example_cameras(count: int = 24, width: int = 320, height: int = 240) -> list[Camera]:
    """Two rings of cameras around the scene, names ``view_XXX``."""
    low = orbit_cameras(np.zeros(3), 4.2, count // 2, width, height, math.radians(55), math.radians(12))
    high = orbit_cameras(np.zeros(3), 4.0, count - count // 2, width, height, math.radians(55), math.radians(38))
    cams = []
    for i, cam in enumerate(c for pair in zip(low, high, strict=False) for c in pair):
        cams.append(Camera(f"view_{i:03d}", cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, cam.R, cam.t,
                           uid=i))
    return cams


def make_example(out_dir: str | os.PathLike[str], num_splats: int = 24000, num_views: int = 24,
                 width: int = 320, height: int = 240, seed: int = 0, show_progress: bool = True) -> Path:
    """Write the example dataset and model under ``out_dir`` (see the module docstring); returns ``out_dir``."""
    from tqdm import tqdm

    from splatpress.render import render

    out = Path(out_dir)
    truth = example_scene(num_splats, seed)
    cameras = example_cameras(num_views, width, height)
    data = out / "data"
    for cam in tqdm(cameras, desc="example photos", unit="view", disable=not show_progress):
        save_png(render(truth, cam).rgb, data / "images" / f"{cam.name}.png")
    mdir = out / "model"
    _write_points_and_model(truth, cameras, np.random.default_rng(seed + 1), 2000, data, mdir,
                            f"Namespace(sh_degree=3, source_path='{data.resolve()}', model_path='{mdir.resolve()}', "
                            "images='images', resolution=-1, white_background=False, eval=True)")
    return out


def _write_points_and_model(truth: GaussianScene, cameras: list[Camera], rng: np.random.Generator, points: int,
                            data: Path, mdir: Path, cfg_args: str) -> None:
    """The COLMAP text model of ``data`` (``points`` of the truth's centres as its sparse points) and the model
    folder ``mdir``: the truth with small parameter noise, as an imperfect training run would leave it."""
    from splatpress.io.cameras_json import write_cameras_json

    pick = rng.choice(truth.num_splats, size=min(points, truth.num_splats), replace=False)
    colors = np.clip((truth.sh[pick, 0] * C0 + 0.5) * 255, 0, 255)
    write_colmap_text(cameras, truth.means[pick].astype(np.float64), colors, data / "sparse" / "0")
    model = truth.copy()
    model.means += rng.normal(0, 0.002, model.means.shape).astype(np.float32)
    model.sh[:, 0] += rng.normal(0, 0.03, model.sh[:, 0].shape).astype(np.float32)
    model.log_scales += rng.normal(0, 0.05, model.log_scales.shape).astype(np.float32)
    write_ply(model, mdir / "point_cloud" / "iteration_7000" / "point_cloud.ply")
    write_cameras_json(cameras, mdir / "cameras.json")
    with atomic_write(mdir / "cfg_args") as f:
        f.write(cfg_args.encode())


def _clutter(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A cluttered backdrop, different in every photo: a few random colour blobs on a random-grey table."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    image = np.full((height, width, 3), rng.uniform(0.2, 0.8))
    for _ in range(6):
        cy, cx = rng.uniform(0, height), rng.uniform(0, width)
        radius = rng.uniform(0.1, 0.35) * max(height, width)
        weight = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * radius ** 2))[..., None]
        image = image * (1 - weight) + rng.uniform(0, 1, 3) * weight
    return image


def make_object_example(out_dir: str | os.PathLike[str], photos: str = "rgba", num_splats: int = 4000,
                        num_views: int = 16, width: int = 96, height: int = 72, seed: int = 0,
                        white_background: bool = True, show_progress: bool = True) -> Path:
    """Write an object capture under ``out_dir`` (see the module docstring): ``data/`` (COLMAP text, photos in
    ``images/``; ``"masked"`` also ``masks/``) and ``model/`` (the object with parameter noise; its ``cfg_args``
    says ``white_background``). ``"rgba"`` photos carry the object's coverage as alpha (its straight colour where
    covered); ``"masked"`` photos show the object over :func:`_clutter`, and the mask is its coverage above one
    half. Returns ``out_dir``."""
    from tqdm import tqdm

    from splatpress.render import render

    if photos not in ("rgba", "masked"):
        raise ValueError(f"photos must be 'rgba' or 'masked', not {photos!r}")
    out = Path(out_dir)
    truth = object_scene(num_splats * 4 // 3, seed)  # the object keeps 3/4 of the example's splats
    cameras = example_cameras(num_views, width, height)
    data = out / "data"
    rng = np.random.default_rng(seed + 2)
    for cam in tqdm(cameras, desc="object photos", unit="view", disable=not show_progress):
        shot = render(truth, cam)
        alpha = np.clip(shot.alpha, 0.0, 1.0)[..., None]
        if photos == "rgba":
            straight = np.where(alpha > 0, shot.rgb / np.maximum(alpha, 1e-12), 0.0)
            save_png(np.concatenate([np.clip(straight, 0, 1), alpha], axis=2), data / "images" / f"{cam.name}.png")
        else:
            save_png(shot.rgb + (1 - alpha) * _clutter(rng, cam.height, cam.width),
                     data / "images" / f"{cam.name}.png")
            save_png((alpha[..., 0] > 0.5).astype(np.float64), data / "masks" / f"{cam.name}.png")
    _write_points_and_model(truth, cameras, rng, 1000, data, out / "model",
                            f"Namespace(sh_degree=3, images='images', resolution=-1, "
                            f"white_background={white_background}, eval=True)")
    return out


def flatten_photos(source: str | os.PathLike[str], out: str | os.PathLike[str], background: np.ndarray) -> Path:
    """A copy of the COLMAP source ``source`` at ``out`` whose photos are composited on ``background`` (their alpha
    and masks applied, :mod:`splatpress.io.dataset`) and saved as plain RGB: photos that no longer say where the
    object ends, as a capture shot on a white backdrop does. Returns ``out``."""
    import shutil

    from PIL import Image

    from splatpress.io.dataset import load_dataset

    src, dst = Path(source), Path(out)
    shutil.copytree(src / "sparse", dst / "sparse")
    for view in load_dataset(src, resolution=1, eval_split=False, background=background).train:
        assert view.camera.image_path is not None and isinstance(view.image, Photo)
        path = dst / "images" / view.camera.image_path.name
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(view.image.pixels, "RGB").save(path)  # the composited bytes, as loaded
    return dst
