"""The trainer: loss gradient, Adam, density control, and a short real training run on a tiny subset.

- the training loss 0.8·L1 + 0.2·(1 − SSIM) (Kerbl et al. 2023, Eq. 7) and its gradient against PyTorch autograd
  through the reference ``utils/loss_utils.py`` SSIM (conv2d, 11×11 Gaussian, zero padding), and its SSIM
  against :func:`splatpress.evaluate.metrics.ssim`;
- Adam against ``torch.optim.Adam`` (ε = 1e-15, as the reference sets it);
- clone / split / prune / opacity reset by the rules of the reference ``densify_and_prune``;
- a few hundred iterations on 8 views of the real snowmiku capture at 1/8 resolution, and a random-init run on
  fox: the loss falls, densification acts, and the INRIA folder written reads back through ``splatpress render``
  and ``evaluate``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from splatpress.cli import main
from splatpress.io.model_folder import load_model
from splatpress.train import Schedule, train
from splatpress.train.densify import DensifyStats, densify_and_prune, inverse_sigmoid, reset_opacity
from splatpress.train.loss import ssim_with_grad, training_loss
from splatpress.train.optim import Adam

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SNOW = DATA / "snowmiku_plush"
FOX = DATA / "fox"


def _torch_ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The reference ``ssim`` on (1, C, H, W) tensors."""
    g = torch.exp(-((torch.arange(11, dtype=torch.float64) - 5) ** 2) / (2 * 1.5**2))
    g = g / g.sum()
    w = (g[:, None] @ g[None, :])[None, None].repeat(x.shape[1], 1, 1, 1)

    def filt(t: torch.Tensor) -> torch.Tensor:
        return F.conv2d(t, w, padding=5, groups=x.shape[1])

    mu1, mu2 = filt(x), filt(y)
    s11 = filt(x * x) - mu1 * mu1
    s22 = filt(y * y) - mu2 * mu2
    s12 = filt(x * y) - mu1 * mu2
    c1, c2 = 0.01**2, 0.03**2
    return (((2 * mu1 * mu2 + c1) * (2 * s12 + c2)) / ((mu1 * mu1 + mu2 * mu2 + c1) * (s11 + s22 + c2))).mean()


def test_loss_and_gradient_match_autograd() -> None:
    from splatpress.evaluate import metrics

    rng = np.random.default_rng(0)
    ref = rng.random((37, 53, 3)).astype(np.float32)
    img = np.clip(ref + rng.normal(0, 0.15, ref.shape), -0.1, 1.2).astype(np.float32)
    res = training_loss(img, ref)
    x = torch.tensor(np.moveaxis(img.astype(np.float64), -1, 0)[None], requires_grad=True)
    y = torch.tensor(np.moveaxis(ref.astype(np.float64), -1, 0)[None])
    loss = 0.8 * (x - y).abs().mean() + 0.2 * (1.0 - _torch_ssim(x, y))
    loss.backward()
    expected = np.moveaxis(x.grad[0].numpy(), 0, -1)
    assert res.loss == pytest.approx(float(loss.detach()), rel=1e-6)
    assert np.linalg.norm(res.grad - expected) / np.linalg.norm(expected) < 1e-5
    assert ssim_with_grad(img, ref, want_grad=False)[0] == pytest.approx(metrics.ssim(img, ref), abs=1e-6)


def test_adam_matches_torch() -> None:
    rng = np.random.default_rng(1)
    params = {"a": rng.normal(size=(50, 3)).astype(np.float32), "b": rng.normal(size=(50, 4, 3)).astype(np.float32)}
    lr_b = np.full((4, 3), 2e-3, np.float32)
    lr_b[0] = 5e-2
    tp = {"a": params["a"].copy(), "b_dc": params["b"][:, 0].copy(), "b_rest": params["b"][:, 1:].copy()}
    tp = {k: torch.nn.Parameter(torch.tensor(v)) for k, v in tp.items()}
    opt = torch.optim.Adam([{"params": [tp["a"]], "lr": 1e-2}, {"params": [tp["b_dc"]], "lr": 5e-2},
                            {"params": [tp["b_rest"]], "lr": 2e-3}], eps=1e-15)
    adam = Adam(params)
    for _ in range(5):
        grads = {k: rng.normal(size=v.shape).astype(np.float32) for k, v in params.items()}
        adam.step(params, grads, {"a": 1e-2, "b": lr_b})
        tp["a"].grad = torch.tensor(grads["a"])
        tp["b_dc"].grad = torch.tensor(grads["b"][:, 0].copy())
        tp["b_rest"].grad = torch.tensor(grads["b"][:, 1:].copy())
        opt.step()
    np.testing.assert_allclose(params["a"], tp["a"].detach().numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(params["b"][:, 0], tp["b_dc"].detach().numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(params["b"][:, 1:], tp["b_rest"].detach().numpy(), rtol=1e-5, atol=1e-6)


def _params(n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(2)
    q = rng.normal(size=(n, 4))
    return {
        "means": rng.normal(size=(n, 3)).astype(np.float32),
        "log_scales": np.full((n, 3), math.log(0.005), np.float32),
        "quats": q.astype(np.float32),
        "opacity_logits": np.zeros(n, np.float32),
        "sh": rng.normal(size=(n, 16, 3)).astype(np.float32),
    }


def test_densify_clone_split_prune() -> None:
    """Extent 1: splat 0 (small, hot) is cloned, 1 (large, hot) split in two at scale/1.6, 2 (transparent)
    pruned, 3 (hot but invisible views: mean gradient 0) kept; Adam rows follow."""
    p = _params(5)
    p["log_scales"][1] = math.log(0.05)
    p["opacity_logits"][2] = float(inverse_sigmoid(0.001))
    p["log_scales"][4] = math.log(0.2)  # larger than 0.1 × extent: pruned by world size
    stats = DensifyStats.zeros(5)
    for _ in range(3):
        stats.add(np.array([[4e-4, 0.0], [0.0, 5e-4], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]], np.float32),
                  np.array([3, 3, 3, 0, 3]), 2, 2)
    adam = Adam(p)
    adam.m["means"][:] = np.arange(5, dtype=np.float32)[:, None]
    out, report = densify_and_prune(p, adam, stats, 2e-4, 0.005, 1.0, 0.01, prune_world_size=True,
                                    rng=np.random.default_rng(0))
    assert (report.cloned, report.split, report.pruned) == (1, 1, 2)
    n = out["means"].shape[0]
    assert n == report.total == 5 - 1 - 2 + 1 + 2  # originals 0, 3 kept; a clone of 0; two halves of 1
    np.testing.assert_array_equal(out["means"][0], p["means"][0])
    np.testing.assert_array_equal(out["means"][2], p["means"][0])  # the clone, identical
    np.testing.assert_allclose(out["log_scales"][3:], math.log(0.05 / 1.6), rtol=1e-6)
    assert np.all(np.linalg.norm(out["means"][3:] - p["means"][1], axis=1) < 0.05 * 5)
    assert adam.m["means"].shape[0] == n
    np.testing.assert_array_equal(adam.m["means"][:2, 0], [0.0, 3.0])
    assert np.all(adam.m["means"][2:] == 0.0)


def test_reset_opacity_caps_at_one_percent() -> None:
    p = _params(4)
    p["opacity_logits"][:] = [-6.0, -4.0, 0.0, 3.0]
    adam = Adam(p)
    adam.v["opacity_logits"][:] = 1.0
    reset_opacity(p, adam)
    opac = 1.0 / (1.0 + np.exp(-p["opacity_logits"].astype(np.float64)))
    np.testing.assert_allclose(opac, [1.0 / (1.0 + math.exp(6.0)), 0.01, 0.01, 0.01], rtol=1e-5)
    assert np.all(adam.v["opacity_logits"] == 0.0)


def test_schedule_scaling() -> None:
    s = Schedule.scaled(7000)
    assert s.position_lr_max_steps == 7000 and s.densify_until == 3500 and s.opacity_reset_interval == 3000
    assert s.position_lr(0, 2.0) == pytest.approx(3.2e-4)
    assert s.position_lr(7000, 2.0) == pytest.approx(3.2e-6)
    assert s.position_lr(3500, 1.0) == pytest.approx(1.6e-5)
    assert [i for i in range(1, 7001) if s.resets_opacity(i)] == [3000]
    assert [i for i in range(1, 30_001) if Schedule.scaled(30_000).resets_opacity(i)] == [3000, 6000, 9000, 12000]


needs_data = pytest.mark.usefixtures("snow_data", "fox_data")  # fails, not skips, without the datasets


@needs_data
def test_short_training_run_writes_a_readable_model(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sched = Schedule.scaled(240, densify_from=40, densify_interval=40, opacity_reset_interval=120,
                            sh_interval=60)
    sched = replace(sched, densify_until=200)
    out = tmp_path / "model"
    result = train(SNOW, out, resolution=8, eval_split=True, seed=3, schedule=sched, progress=False,
                   max_train_views=8, log_every=40)
    first, final = result.log[0], result.log[-1]
    assert final["loss"] < 0.8 * first["loss"]
    assert final["train_psnr"] > first["train_psnr"] + 1.0
    assert final["sh_degree"] == 3
    assert result.num_splats != 25_784  # densification and pruning acted
    assert result.test_psnr is not None and result.test_psnr > 12.0
    # INRIA layout, read back by the model loader and the CLI
    model = load_model(out)
    assert model.iteration == 240 and model.scene.num_splats == result.num_splats
    assert model.cameras is not None and len(model.cameras) == 97 and model.cameras[0].width == 800
    cfg = eval((out / "cfg_args").read_text(), {"Namespace": argparse.Namespace})
    assert cfg.resolution == 8 and cfg.eval and cfg.sh_degree == 3
    assert main(["render", "-q", "-m", str(out), "-s", str(SNOW), "-r", "8", "--split", "test",
                 "-o", str(tmp_path / "renders")]) == 0
    assert len(list((tmp_path / "renders").glob("*.png"))) == 13
    assert main(["evaluate", "-q", "--no-lpips", "-m", str(out), "-s", str(SNOW), "-r", "8"]) == 0
    assert "mean (13 views)" in capsys.readouterr().out


@needs_data
def test_random_initialisation_without_points(tmp_path: Path) -> None:
    """transforms.json has no points: the run starts from random points inside the bounds the cameras see."""
    result = train(FOX, tmp_path / "fox", resolution=8, eval_split=True, seed=0, schedule=Schedule.scaled(60),
                   progress=False, max_train_views=6, random_init_points=5000, log_every=30)
    assert result.num_splats == 5000
    assert result.log[-1]["loss"] < result.log[0]["loss"]
    assert (tmp_path / "fox" / "point_cloud" / "iteration_60" / "point_cloud.ply").is_file()


def test_cli_train_arguments() -> None:
    from splatpress.cli import build_parser

    args = build_parser().parse_args(["train", "-s", "S", "-m", "M", "-r", "2", "--iterations", "50", "--eval",
                                      "--seed", "4"])
    assert (args.source, args.model, args.resolution, args.iterations, args.eval, args.seed) == \
        ("S", "M", 2, 50, True, 4)
