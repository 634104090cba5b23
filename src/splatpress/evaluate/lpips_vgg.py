"""LPIPS with a VGG16 backbone in plain PyTorch, loading the published weights from local files.

LPIPS (Zhang et al. 2018, "The Unreasonable Effectiveness of Deep Features as a Perceptual Metric", v0.1 of
the ``lpips`` package, ``lpips.LPIPS(net='vgg')``) compares two images x, y through a fixed network:

1. the scaling layer: (x − shift) / scale per channel, shift = (−0.030, −0.088, −0.188),
   scale = (0.458, 0.448, 0.450), for inputs in [−1, 1];
2. VGG16 ``features`` up to relu5_3 (Simonyan & Zisserman 2015), tapped after relu1_2, relu2_2, relu3_3,
   relu4_3 and relu5_3 (indices 3, 8, 15, 22, 29 of torchvision's ``vgg16().features``);
3. per tap k, unit-normalised features f̂ = f / (‖f‖₂ over channels + 1e-10), the squared difference
   (f̂ₓ − f̂ᵧ)², a learned 1×1 convolution to one channel (the "linear head" wₖ ≥ 0), a spatial mean;
4. the sum over the five taps.

torchvision does not import here, so the backbone is rebuilt layer by layer with the same module indices:
torchvision's ``vgg16-397923af.pth`` (keys ``features.0.weight`` … ``features.28.bias``, the classifier
keys are ignored) loads directly, and so do the lpips package's ``weights/v0.1/vgg.pth`` linear heads (keys
``lin0.model.1.weight`` … ``lin4.model.1.weight``). This module imports torch; :mod:`splatpress.evaluate.metrics`
imports it only when LPIPS is asked for.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from splatpress.errors import SplatpressError

__all__ = [
    "LPIPS_SCALE",
    "LPIPS_SHIFT",
    "TAP_CHANNELS",
    "TAP_INDICES",
    "TAP_NAMES",
    "VGG16_CONFIG",
    "LinearHead",
    "LpipsVGG",
    "load_backbone_state",
    "load_linear_state",
    "load_lpips_vgg",
    "normalize_channels",
    "vgg16_features",
]

VGG16_CONFIG: tuple[int | str, ...] = (
    64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512,
)
"""VGG16 ("configuration D") convolution widths and max-pools, up to conv5_3 (the last pool is not needed)."""
TAP_INDICES = (3, 8, 15, 22, 29)
"""Indices in ``features`` of the ReLUs LPIPS taps (its ``vgg16`` slices end at 4, 9, 16, 23, 30)."""
TAP_NAMES = ("relu1_2", "relu2_2", "relu3_3", "relu4_3", "relu5_3")
TAP_CHANNELS = (64, 128, 256, 512, 512)
LPIPS_SHIFT = (-0.030, -0.088, -0.188)
"""``lpips.ScalingLayer.shift``."""
LPIPS_SCALE = (0.458, 0.448, 0.450)
"""``lpips.ScalingLayer.scale``."""
EPS = 1e-10
"""``lpips.normalize_tensor`` epsilon, added to the channel norm."""


def vgg16_features() -> nn.Sequential:
    """VGG16 ``features`` up to relu5_3 (30 modules), numbered as in torchvision so state-dict keys match.

    3×3 convolutions with padding 1 and bias, each followed by a ReLU; 2×2 max-pools with stride 2. The ReLUs
    are not in-place, so every tap keeps its own tensor.
    """
    layers: list[nn.Module] = []
    in_ch = 3
    for item in VGG16_CONFIG:
        if item == "M":
            layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
        else:
            out_ch = int(item)
            layers.append(nn.Conv2d(in_ch, out_ch, kernel_size=3, padding=1))
            layers.append(nn.ReLU(inplace=False))
            in_ch = out_ch
    return nn.Sequential(*layers)


def normalize_channels(feat: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """f / (sqrt(Σ_c f²) + eps) over the channels of an (N, C, H, W) tensor (``lpips.normalize_tensor``)."""
    norm = torch.sqrt(torch.sum(feat * feat, dim=1, keepdim=True))
    return feat / (norm + eps)


class LinearHead(nn.Module):
    """One LPIPS linear head: a bias-free 1×1 convolution from ``channels`` to 1.

    Laid out as lpips' ``NetLinLayer`` (``model = Sequential(Dropout, Conv2d)``) so its weight is
    ``model.1.weight``; the dropout of that layout is inactive at evaluation and is an identity here.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.model = nn.Sequential(nn.Identity(), nn.Conv2d(channels, 1, kernel_size=1, bias=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


class LpipsVGG(nn.Module):
    """LPIPS v0.1 with the VGG16 backbone (Zhang et al. 2018), evaluation only.

    ``forward(x, y)`` takes two (N, 3, H, W) batches in the network's input range ([−1, 1] for images) and
    returns the (N,) distances. State-dict keys: ``features.<i>.weight|bias`` (torchvision VGG16) and
    ``lin<k>.model.1.weight`` (lpips linear heads); the scaling constants are fixed buffers, not saved.
    """

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("shift", torch.tensor(LPIPS_SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(LPIPS_SCALE).view(1, 3, 1, 1), persistent=False)
        self.features = vgg16_features()
        self.lin0 = LinearHead(TAP_CHANNELS[0])
        self.lin1 = LinearHead(TAP_CHANNELS[1])
        self.lin2 = LinearHead(TAP_CHANNELS[2])
        self.lin3 = LinearHead(TAP_CHANNELS[3])
        self.lin4 = LinearHead(TAP_CHANNELS[4])
        self.eval()
        self.requires_grad_(False)

    @property
    def heads(self) -> tuple[LinearHead, ...]:
        return (self.lin0, self.lin1, self.lin2, self.lin3, self.lin4)

    def taps(self, z: torch.Tensor) -> list[torch.Tensor]:
        """The raw (not normalised) VGG16 activations at relu1_2 … relu5_3 for a backbone input ``z``.

        ``z`` is what enters ``features`` (already through the scaling layer).
        """
        out: list[torch.Tensor] = []
        last = TAP_INDICES[-1]
        for i, layer in enumerate(self.features):
            z = layer(z)
            if i in TAP_INDICES:
                out.append(z)
            if i == last:
                break
        return out

    def scaling(self, x: torch.Tensor) -> torch.Tensor:
        """The lpips scaling layer: (x − shift) / scale per channel."""
        return (x - self.shift) / self.scale

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """LPIPS distance per batch item: Σₖ mean_hw(wₖ · (f̂ₖ(x) − f̂ₖ(y))²)."""
        fx = self.taps(self.scaling(x))
        fy = self.taps(self.scaling(y))
        total = None
        for head, a, b in zip(self.heads, fx, fy, strict=True):
            d = (normalize_channels(a) - normalize_channels(b)) ** 2
            v = head(d).mean(dim=(2, 3), keepdim=True)
            total = v if total is None else total + v
        assert total is not None
        return total.reshape(total.shape[0])


def _load_state(path: Path, what: str) -> Mapping[str, torch.Tensor]:
    """``torch.load`` of a state dict (tensors only, on the CPU), or SplatpressError naming the file."""
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling and zip errors come in many types
        raise SplatpressError(
            f"LPIPS: cannot read {what} weights from {path}: {type(exc).__name__}: {exc}"
        ) from exc
    if isinstance(obj, Mapping) and "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        obj = obj["state_dict"]
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise SplatpressError(f"LPIPS: {path} is not a state dict of tensors ({what} weights expected)")
    return obj


def load_backbone_state(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """VGG16 ``features`` weights from a file, keyed ``<i>.weight`` / ``<i>.bias`` for :func:`vgg16_features`.

    Takes a torchvision VGG16 state dict (``features.<i>.…``; ``classifier.*`` is ignored) or one of the
    features alone (``<i>.…``).
    """
    path = Path(path)
    sd = _load_state(path, "VGG16 backbone")
    if any(k.startswith("features.") for k in sd):
        out = {k[len("features."):]: v for k, v in sd.items() if k.startswith("features.")}
    else:
        out = dict(sd)
    expected = vgg16_features().state_dict()
    missing = [k for k in expected if k not in out]
    if missing:
        raise SplatpressError(
            f"LPIPS: {path} is not a VGG16 state dict "
            f"(missing {', '.join('features.' + k for k in missing[:4])}"
            + (", …" if len(missing) > 4 else "")
            + ")"
        )
    out = {k: out[k] for k in expected}
    for k, v in out.items():
        if tuple(v.shape) != tuple(expected[k].shape):
            raise SplatpressError(
                f"LPIPS: {path}: features.{k} has shape {tuple(v.shape)}, expected {tuple(expected[k].shape)}"
            )
    return out


_LIN_KEY = re.compile(r"^(?:lin(\d)\.model\.1|(\d)\.1)\.weight$")


def load_linear_state(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The five LPIPS-VGG linear-head weights from a file, keyed ``lin<k>.model.1.weight``.

    Takes the lpips package's ``weights/v0.1/vgg.pth`` layout (``lin<k>.model.1.weight``) or the renamed one
    of lpipsPyTorch (``<k>.1.weight``); each weight has shape (1, C_k, 1, 1) with C = 64, 128, 256, 512, 512.
    """
    path = Path(path)
    sd = _load_state(path, "LPIPS linear-head")
    found: dict[int, torch.Tensor] = {}
    for k, v in sd.items():
        m = _LIN_KEY.match(k)
        if m:
            found[int(m.group(1) or m.group(2))] = v
    out: dict[str, torch.Tensor] = {}
    for k, ch in enumerate(TAP_CHANNELS):
        if k not in found:
            raise SplatpressError(
                f"LPIPS: {path} has no lin{k}.model.1.weight; "
                "not the lpips VGG linear heads (weights/v0.1/vgg.pth)"
            )
        w = found[k]
        if tuple(w.shape) != (1, ch, 1, 1):
            raise SplatpressError(
                f"LPIPS: {path}: lin{k}.model.1.weight has shape {tuple(w.shape)}, expected (1, {ch}, 1, 1) "
                "(VGG heads, not AlexNet or SqueezeNet ones?)"
            )
        out[f"lin{k}.model.1.weight"] = w
    return out


def load_lpips_vgg(
    backbone_path: str | os.PathLike[str], linear_path: str | os.PathLike[str], device: str = "cpu"
) -> LpipsVGG:
    """An :class:`LpipsVGG` in evaluation mode with weights from the two files, moved to ``device``."""
    model = LpipsVGG()
    model.features.load_state_dict(load_backbone_state(backbone_path), strict=True)
    lin = load_linear_state(linear_path)
    for k, head in enumerate(model.heads):
        head.load_state_dict({"model.1.weight": lin[f"lin{k}.model.1.weight"]}, strict=True)
    try:
        model = model.to(device)
    except (RuntimeError, AssertionError) as exc:
        raise SplatpressError(f"LPIPS: cannot use device {device!r}: {exc}") from exc
    return model.eval()
