"""The training loop of 3DGS on the CPU (Kerbl et al. 2023, §5 and §7.1), scaled to an iteration budget.

Per iteration: one training view (a random permutation per epoch, as the reference's ``viewpoint_stack``),
render with the active SH degree, L = 0.8·L1 + 0.2·(1 − SSIM), the exact backward of
:mod:`splatpress.render.backward`, densification statistics, then one Adam step.

The reference recipe (30,000 iterations) and how it is scaled to a budget of N iterations (:class:`Schedule`):

================================  ==========================  ==========================================
what                              reference (N = 30,000)      here
================================  ==========================  ==========================================
position lr                       1.6e-4·E → 1.6e-6·E,        the same, log-linear over the N iterations
                                  log-linear over 30,000
features lr (DC / rest)           2.5e-3 / 2.5e-3 / 20        the same
opacity lr                        0.05 (2023), 0.025 (2024)   0.025 (the current reference default)
scaling / rotation lr             5e-3 / 1e-3                 the same
SH degree                         +1 every 1,000 up to 3      the same
densification                     every 100 from 500 to       every 100 from 500 to N/2
                                  15,000 (= N/2)
opacity reset                     every 3,000 while           the same (so none for N ≤ 6,000)
                                  densifying
grad threshold / percent dense    0.0002 / 0.01               the same
size pruning                      > 0.1·E once past the       the same (so only for N > 6,000, whose
                                  first reset (iter. 3,000)   densification runs past iteration 3,000)
Adam                              β = (0.9, 0.999), ε = 1e-15 the same, every row every step
================================  ==========================  ==========================================

E is the scene extent (:func:`splatpress.train.init.scene_extent`). Only the two phase lengths tied to the
whole run (the position-lr decay and the end of densification) scale with N; the per-step rules keep the
reference's values, because they are tied to optimiser dynamics (how fast opacity recovers after a reset, how
many views a densification window averages), not to the length of the run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from splatpress.background import background_rgb
from splatpress.cameras import Camera, View
from splatpress.errors import InputError
from splatpress.evaluate.metrics import psnr
from splatpress.io.atomic import atomic_write_bytes
from splatpress.io.colmap import read_colmap_points
from splatpress.io.dataset import AUTO_RESOLUTION, Dataset, load_dataset
from splatpress.io.model_folder import write_model
from splatpress.render.backward import backward
from splatpress.render.train_forward import forward
from splatpress.scene import GaussianScene
from splatpress.train.densify import (
    DensifyStats,
    densify_and_prune,
    morton_order,
    reset_opacity,
)
from splatpress.train.init import random_points, scene_extent, splats_from_points
from splatpress.train.loss import LAMBDA_DSSIM, training_loss
from splatpress.train.optim import Adam

#: The iteration budget of ``splatpress train``; the reference schedule (30,000 iterations) is scaled to it.
DEFAULT_ITERATIONS = 4000
#: The random seed of initialisation, view order and splits.
DEFAULT_SEED = 0


@dataclass
class Schedule:
    """The reference recipe's numbers (see the module docstring); :meth:`scaled` fits it to a budget."""

    iterations: int = 30_000
    position_lr_init: float = 1.6e-4
    position_lr_final: float = 1.6e-6
    position_lr_delay_mult: float = 0.01
    position_lr_max_steps: int = 30_000
    feature_lr: float = 2.5e-3
    feature_rest_divisor: float = 20.0
    opacity_lr: float = 0.025
    scaling_lr: float = 5e-3
    rotation_lr: float = 1e-3
    sh_degree: int = 3
    sh_interval: int = 1000
    densify_from: int = 500
    densify_until: int = 15_000
    densify_interval: int = 100
    opacity_reset_interval: int = 3000
    grad_threshold: float = 2e-4
    percent_dense: float = 0.01
    min_opacity: float = 0.005
    lambda_dssim: float = LAMBDA_DSSIM
    max_screen_size: float | None = None

    @classmethod
    def scaled(cls, iterations: int, **overrides: object) -> Schedule:
        """The reference schedule for a budget of ``iterations``: position-lr decay over the whole run and
        densification until half of it; everything else as in the reference."""
        base = cls(iterations=int(iterations), position_lr_max_steps=int(iterations),
                   densify_until=int(iterations) // 2)
        return replace(base, **overrides)

    def position_lr(self, step: int, extent: float) -> float:
        """The reference ``get_expon_lr_func`` (no delay steps): log-linear from init to final × extent."""
        t = min(max(step / max(1, self.position_lr_max_steps), 0.0), 1.0)
        log_lerp = math.exp(math.log(self.position_lr_init) * (1 - t) + math.log(self.position_lr_final) * t)
        return log_lerp * extent

    def resets_opacity(self, iteration: int) -> bool:
        """The reference rule: every ``opacity_reset_interval`` iterations while densifying."""
        return iteration % self.opacity_reset_interval == 0 and iteration < self.densify_until


@dataclass
class TrainResult:
    """What a run produced: the scene, where it was written, the test metrics and the timing."""

    scene: GaussianScene
    model_dir: Path | None
    iterations: int
    wall_seconds: float
    train_seconds: float
    test_psnr: float | None
    test_ssim: float | None
    num_splats: int
    log: list[dict] = field(default_factory=list)


def _load_points(data: Dataset) -> tuple[np.ndarray, np.ndarray] | None:
    """COLMAP's sparse points (xyz, rgb in [0, 1]) or None for a source without points."""
    if data.source.kind != "colmap":
        return None
    try:
        xyz, rgb = read_colmap_points(data.source.files[0])
    except InputError:
        return None
    if xyz.shape[0] == 0:
        return None
    return xyz, rgb.astype(np.float64) / 255.0


def initial_params(data: Dataset, random_count: int, rng: np.random.Generator, sh_degree: int = 3
                   ) -> tuple[dict[str, np.ndarray], str]:
    """The initial splats: COLMAP points, else ``random_count`` random points in the scene bounds."""
    points = _load_points(data)
    cams = [v.camera for v in data.train]
    if points is not None:
        return splats_from_points(points[0], points[1], sh_degree), f"{points[0].shape[0]:,} SfM points"
    xyz, rgb = random_points(cams, random_count, rng)
    return splats_from_points(xyz, rgb, sh_degree), f"{xyz.shape[0]:,} random points in the scene bounds"


def _scene(params: dict[str, np.ndarray]) -> GaussianScene:
    return GaussianScene(params["means"], params["log_scales"], params["quats"], params["opacity_logits"],
                         params["sh"])


def evaluate_views(scene: GaussianScene, views: list[View], progress: bool = False,
                   background: np.ndarray | None = None) -> tuple[float, float]:
    """Mean PSNR and SSIM of ``scene`` over ``views`` (renders on ``background``, None: black, clamped to [0, 1],
    as the reference evaluates)."""
    from splatpress.evaluate import metrics
    from splatpress.render import render

    ps, ss = [], []
    for view in tqdm(views, desc="test views", unit="view", disable=not progress, leave=False):
        img = np.clip(render(scene, view.camera, background).rgb, 0.0, 1.0)
        ps.append(metrics.psnr(img, view.image))
        ss.append(metrics.ssim(img, view.image))
    return float(np.mean(ps)), float(np.mean(ss))


def write_trained_model(model_dir: str | os.PathLike[str], scene: GaussianScene, iteration: int,
                        source: str | Path, resolution: int, eval_split: bool, cameras: list[Camera],
                        extra: dict | None = None, white_background: bool = False) -> Path:
    """The INRIA layout through :func:`splatpress.io.model_folder.write_model`: ``cameras.json`` holds the test
    then train cameras at the source images' full size, as the reference's ``camera_to_JSON``, and ``cfg_args``
    the trainer's options; ``extra`` goes to ``train_log.json``. Returns the folder."""
    out = Path(model_dir)
    cfg = argparse.Namespace(data_device="cpu", eval=bool(eval_split), images="images",
                             model_path=str(out.resolve()), resolution=int(resolution), sh_degree=3,
                             source_path=str(Path(source).resolve()), white_background=bool(white_background))
    write_model(scene, out, [replace(c, uid=i) for i, c in enumerate(cameras)], iteration, cfg_args=str(cfg))
    if extra is not None:
        atomic_write_bytes(out / "train_log.json", (json.dumps(extra, indent=1) + "\n").encode())
    return out


def train(
    source: str | os.PathLike[str], model_dir: str | os.PathLike[str] | None = None,
    resolution: int = AUTO_RESOLUTION, iterations: int = DEFAULT_ITERATIONS, eval_split: bool = False,
    seed: int = DEFAULT_SEED, schedule: Schedule | None = None,
    random_init_points: int = 100_000, progress: bool = True, max_train_views: int | None = None,
    log_every: int = 100, white_background: bool = False,
) -> TrainResult:
    """Train a 3DGS scene from the posed photos in ``source`` and write it to ``model_dir`` (INRIA layout).

    ``eval_split`` holds out every 8th image (the reference ``--eval``); the returned result then carries the
    test-view PSNR/SSIM. ``max_train_views`` limits the training views (for quick tests).

    ``white_background`` (the reference's ``-w``): photos (their alpha, their masks) are composited on white, every
    render is, and ``cfg_args`` records it; as the reference, opacities are also reset once when densification
    starts, so that splats grown dark against the early white do not stay.
    """
    start_wall = time.perf_counter()
    sched = schedule if schedule is not None else Schedule.scaled(iterations)
    iterations = sched.iterations
    rng = np.random.default_rng(seed)
    bg = background_rgb(white_background)
    data = load_dataset(source, resolution=resolution, eval_split=eval_split, background=bg)
    train_views = data.train if max_train_views is None else data.train[:max_train_views]
    if not train_views:
        raise InputError(f"{source}: no training views")
    extent = scene_extent([v.camera for v in train_views])
    params, init_note = initial_params(data, random_init_points, rng, sched.sh_degree)
    adam = Adam(params)
    stats = DensifyStats.zeros(params["means"].shape[0])
    feature_lr = np.full(((sched.sh_degree + 1) ** 2, 3), sched.feature_lr / sched.feature_rest_divisor, np.float32)
    feature_lr[0] = sched.feature_lr
    log: list[dict] = []
    order: list[int] = []
    active_degree = 0
    ema_loss = ema_psnr = None
    start_train = time.perf_counter()
    cpu_start = time.process_time()
    last_log_time = start_train
    phase = dict.fromkeys(("forward", "loss", "backward", "densify", "adam"), 0.0)
    bar = tqdm(range(1, iterations + 1), desc="train", unit="it", disable=not progress, dynamic_ncols=True,
               mininterval=0.5 if sys.stderr.isatty() else 30.0)
    if progress:
        bar.write(f"init: {init_note}; {len(train_views)} training views, {len(data.test)} test views, "
                  f"extent {extent:.3f}")
    for iteration in bar:
        if iteration % sched.sh_interval == 0 and active_degree < sched.sh_degree:
            active_degree += 1
        if not order:
            order = list(rng.permutation(len(train_views))[::-1])
        view = train_views[order.pop()]
        scene = _scene(params)
        t0 = time.perf_counter()
        state = forward(scene, view.camera, bg, sh_degree=active_degree)
        t1 = time.perf_counter()
        result = training_loss(state.rgb, view.image, sched.lambda_dssim)
        t2 = time.perf_counter()
        grads = backward(state, scene, result.grad)
        t3 = time.perf_counter()
        phase["forward"] += t1 - t0
        phase["loss"] += t2 - t1
        phase["backward"] += t3 - t2
        ema_loss = result.loss if ema_loss is None else 0.4 * result.loss + 0.6 * ema_loss
        p = psnr(np.clip(state.rgb, 0.0, 1.0), view.image)
        ema_psnr = p if ema_psnr is None else 0.4 * p + 0.6 * ema_psnr

        t4 = time.perf_counter()
        if iteration < sched.densify_until:
            stats.add(grads.means2d, state.proj.radii, view.camera.width, view.camera.height)
            if iteration > sched.densify_from and iteration % sched.densify_interval == 0:
                params, report = densify_and_prune(
                    params, adam, stats, sched.grad_threshold, sched.min_opacity, extent, sched.percent_dense,
                    prune_world_size=iteration > sched.opacity_reset_interval, rng=rng,
                    max_screen_size=sched.max_screen_size if iteration > sched.opacity_reset_interval else None,
                )
                perm = morton_order(params["means"])
                params = {k: np.ascontiguousarray(v[perm]) for k, v in params.items()}
                adam.keep(perm)
                stats = DensifyStats.zeros(params["means"].shape[0])
            if sched.resets_opacity(iteration) or (white_background and iteration == sched.densify_from):
                reset_opacity(params, adam)
                grads.opacity_logits[...] = 0.0  # the reference replaces the tensor: no opacity step this time
        t5 = time.perf_counter()
        phase["densify"] += t5 - t4
        # densification changed the rows: the gradients of this step belong to the old rows
        if grads.means.shape[0] == params["means"].shape[0]:
            lrs = {"means": sched.position_lr(iteration, extent), "log_scales": sched.scaling_lr,
                   "quats": sched.rotation_lr, "opacity_logits": sched.opacity_lr, "sh": feature_lr}
            adam.step(params, {"means": grads.means, "log_scales": grads.log_scales, "quats": grads.quats,
                               "opacity_logits": grads.opacity_logits, "sh": grads.sh}, lrs)
        phase["adam"] += time.perf_counter() - t5
        n = params["means"].shape[0]
        if iteration % 10 == 0:
            bar.set_postfix(loss=f"{ema_loss:.4f}", psnr=f"{ema_psnr:.2f}", splats=f"{n:,}", refresh=False)
        if iteration % log_every == 0 or iteration == iterations:
            now = time.perf_counter()
            log.append({"iteration": iteration, "splats": n, "loss": round(ema_loss, 6),
                        "train_psnr": round(ema_psnr, 3), "seconds": round(now - start_train, 2),
                        "seconds_per_it": round((now - last_log_time) / log_every, 4), "sh_degree": active_degree,
                        "cpu_seconds": round(time.process_time() - cpu_start, 1),
                        **{f"ms_{k}": round(1000 * v / log_every, 1) for k, v in phase.items()}})
            phase = dict.fromkeys(phase, 0.0)
            last_log_time = now
    bar.close()
    train_seconds = time.perf_counter() - start_train
    scene = _scene(params)
    test_psnr = test_ssim = None
    if data.test:
        test_psnr, test_ssim = evaluate_views(scene, data.test, progress, bg)
    wall = time.perf_counter() - start_wall
    out = None
    if model_dir is not None:
        full = load_dataset(source, resolution=1, eval_split=eval_split, load_images=False)
        extra = {"source": str(source), "resolution": resolution, "iterations": iterations, "seed": seed,
                 "eval": eval_split, "init": init_note, "extent": extent, "schedule": asdict(sched),
                 "train_seconds": round(train_seconds, 1), "wall_seconds": round(wall, 1),
                 "test_psnr": test_psnr, "test_ssim": test_ssim, "splats": scene.num_splats, "log": log}
        out = write_trained_model(model_dir, scene, iterations, source, resolution, eval_split,
                          [v.camera for v in full.test + full.train], extra, white_background)
    return TrainResult(scene, out, iterations, wall, train_seconds, test_psnr, test_ssim, scene.num_splats, log)
