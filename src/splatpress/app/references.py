"""Which views a command works from: the one rule for cameras and reference images.

"Reference" means one thing in this project: the images a stage is fitted to (culling's ΔSE, the scale and colour
fits, the encoder's PSNR) together with their cameras. :func:`choose_views` is the rule every command follows
(``cull``, ``compact``, ``sh``, ``compress``, ``render`` and ``evaluate``):

1. with a source (``-s``), its photos (or only their cameras, where no pixels are needed) at the ``-r``
   resolution, the split the command asks for;
2. else the model's ``cameras.json``, resized by the same ``-r`` rule
   (:func:`splatpress.io.dataset.target_size`);
3. else :func:`cameras_around` the scene.

Without photos (2 and 3) the references are self-referenced: the uncompressed scene's own renders
(:func:`self_reference`), so culling and compaction keep the renders as close as possible to the original. Most
shared scenes are a bare ``.ply``, which takes rule 3.

The background is part of the references (:mod:`splatpress.background`): :func:`choose_background` takes the
command line's ``-w`` / ``--black-background``, else the model folder's ``cfg_args``, else black; photos are
composited on it (alpha and masks) and self-references rendered on it, and every stage renders on
``References.background``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from splatpress.background import background_rgb
from splatpress.cameras import Camera, View, look_at
from splatpress.errors import InputError
from splatpress.io.dataset import AUTO_RESOLUTION, load_dataset, target_size
from splatpress.io.model_folder import Model
from splatpress.render import render
from splatpress.scene import GaussianScene

AROUND_COUNT = 48
AROUND_SIZE = (640, 480)
AROUND_FOV = math.radians(60.0)


def cameras_around(scene: GaussianScene, count: int = AROUND_COUNT, width: int = AROUND_SIZE[0],
                   height: int = AROUND_SIZE[1], fov_x: float = AROUND_FOV) -> list[Camera]:
    """``count`` cameras on a Fibonacci sphere around the scene, looking at its centre.

    Centre: the per-axis median of the splat centres (robust to far-away background splats). Radius: the distance
    at which a sphere holding 90 % of the centres fills the narrower field of view, so the bulk of the scene is in
    frame from every side. Up is +z for the look-at frame (any direction works; it only rolls the image).
    """
    centre = np.median(scene.means.astype(np.float64), axis=0)
    extent = float(np.percentile(np.linalg.norm(scene.means - centre, axis=1), 90))
    fov_y = 2.0 * math.atan(math.tan(fov_x / 2.0) * height / width)
    radius = max(extent, 1e-6) / math.sin(min(fov_x, fov_y) / 2.0)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    cams = []
    for i in range(count):
        z = 1.0 - 2.0 * (i + 0.5) / count
        r = math.sqrt(max(0.0, 1.0 - z * z))
        direction = np.array([r * math.cos(golden * i), r * math.sin(golden * i), z])
        up = np.array([0.0, 0.0, 1.0]) if abs(z) < 0.99 else np.array([0.0, 1.0, 0.0])
        cams.append(look_at(centre + radius * direction, centre, up, width, height, fov_x, name=f"around_{i:03d}",
                            uid=i))
    return cams


def self_reference(scene: GaussianScene, cameras: list[Camera],
                   progress: bool = True, background: np.ndarray | None = None) -> list[View]:
    """A view per camera holding the render of ``scene`` on ``background``: the scene itself as ground truth."""
    return [View(cam, np.clip(render(scene, cam, background).rgb, 0.0, 1.0))
            for cam in tqdm(cameras, desc="reference renders", unit="view", disable=not progress, leave=False)]


SOURCE_PHOTOS = "source photos"
SOURCE_CAMERAS = "source cameras (train split)"
SELF_CAMERAS_JSON = "self: cameras.json"
SELF_AROUND = "self: cameras around the scene"


@dataclass
class References:
    """The views a command works from and where they came from (``kind``: one of the four names above).

    ``test`` holds a source's held-out test views (with ``split="train"``), else nothing. ``images`` is
    ``None`` on every view until loaded or rendered. ``background`` is what the images are composited on (black
    unless :func:`choose_background` says otherwise).
    """

    views: list[View]
    kind: str
    test: list[View] = field(default_factory=list)
    background: np.ndarray = field(default_factory=lambda: background_rgb(False))

    @property
    def self_referenced(self) -> bool:
        """Whether the views come from the model (their images are then its own renders)."""
        return self.kind in (SELF_CAMERAS_JSON, SELF_AROUND)


def choose_background(model: Model | None, white: bool | None) -> tuple[np.ndarray, str]:
    """The background a command works on and why: ``white`` (the command line's ``-w`` True, ``--black-background``
    False) when given, else what the model folder's ``cfg_args`` records, else black (3DGS's default)."""
    if white is not None:
        return background_rgb(white), f"{'white' if white else 'black'} (command line)"
    if model is not None and model.white_background is not None:
        return background_rgb(model.white_background), (f"{'white' if model.white_background else 'black'} "
                                                        f"({model.cfg_args} says white_background="
                                                        f"{model.white_background})")
    return background_rgb(False), "black (the default)"


def choose_views(model: Model, source: str | os.PathLike[str] | None, resolution: int = AUTO_RESOLUTION,
                 split: str = "train", load_images: bool = True, around: bool = True,
                 background: np.ndarray | None = None) -> References:
    """The rule of this module: a source's views, else the model's cameras.json resized, else cameras around.

    ``split`` (``"train"``, ``"test"`` or ``"all"``) picks a source's views; every 8th image is a test view
    (``"all"`` keeps them in one list, training first, without splitting). ``load_images`` decodes the source's
    photos (else only their sizes are read). Without ``around`` a model with no ``cameras.json`` is an error
    instead of rule 3. Self-referenced views carry no images: see :func:`with_self_references`. Photos are
    composited on ``background`` (None: black; see :func:`choose_background`), which the references keep.
    """
    bg = background_rgb(False) if background is None else np.asarray(background, np.float32).reshape(3)
    if source is not None:
        ds = load_dataset(source, resolution=resolution, eval_split=split != "all", load_images=load_images,
                          background=bg)
        if split == "train":
            if not ds.train:
                raise InputError(f"{source}: no training views")
            return References(ds.train, SOURCE_PHOTOS if load_images else SOURCE_CAMERAS, ds.test, bg)
        if split == "test":
            if not ds.test:
                raise InputError(f"{source}: the source has no test views")
            return References(ds.test, SOURCE_PHOTOS if load_images else "source cameras (test split)", [], bg)
        return References(ds.train + ds.test, SOURCE_PHOTOS if load_images else "source cameras", [], bg)
    if model.cameras:
        cams = [c.resized(*target_size(c.width, c.height, resolution)) for c in model.cameras]
        return References([View(c) for c in cams], SELF_CAMERAS_JSON, [], bg)
    if not around:
        raise InputError(f"{model.ply_path}: no cameras.json in the model; pass -s SOURCE for cameras")
    return References([View(c) for c in cameras_around(model.scene)], SELF_AROUND, [], bg)


def with_self_references(refs: References, scene: GaussianScene, progress: bool = True) -> References:
    """``refs`` with every view's image: the source's photos as they are, else the renders of ``scene`` on the
    references' background."""
    if not refs.self_referenced:
        return refs
    return References(self_reference(scene, [v.camera for v in refs.views], progress, refs.background), refs.kind,
                      refs.test, refs.background)
