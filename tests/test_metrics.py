"""Image metrics against hand computations and against independent torch twins.

- PSNR: exact values for a constant offset and for a single wrong sample; ``inf`` for identical images.
- SSIM: against a twin written the way the reference 3DGS ``utils/loss_utils.py::ssim`` is (the 2D window as
  ``F.conv2d(..., padding=5, groups=C)``), in float64 to 1e-6 (observed ≤ 2e-13) on random and structured
  images of awkward sizes, and in float32 exactly as 3DGS runs it to float32 accuracy.
- LPIPS-VGG: no real weights here, so random weights are written to temporary files in the torchvision and
  lpips state-dict layouts; the module must load them, match an independent ``nn.Sequential`` at every tap and
  an independent LPIPS formula (Zhang et al. 2018) in value, give 0 for identical images, be positive and
  symmetric otherwise, and report missing torch or weights instead of returning a number.

The torch parts need torch (installed with the test extras); the rest runs on numpy and scipy alone.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from splatpress.errors import SplatpressError
from splatpress.evaluate.metrics import (
    default_lpips_backbone_path,
    default_lpips_linear_paths,
    evaluate_images,
    gaussian_window_1d,
    load_lpips_model,
    lpips,
    lpips_available,
    psnr,
    ssim,
)

# ------------------------------------------------------------------------------------------------- PSNR


def test_psnr_constant_offset_is_20_db() -> None:
    rng = np.random.default_rng(0)
    ref = rng.uniform(0.0, 0.9, size=(37, 53, 3))
    assert psnr(ref + 0.1, ref) == pytest.approx(20.0, abs=1e-9)
    assert psnr(ref - 0.1, ref) == pytest.approx(20.0, abs=1e-9)
    assert psnr(np.full((4, 4, 3), 0.1), np.zeros((4, 4, 3))) == pytest.approx(20.0, abs=1e-12)


def test_psnr_hand_computed() -> None:
    ref = np.zeros((10, 10, 3))
    img = ref.copy()
    img[3, 7, 1] = 1.0  # one wrong sample of 300: MSE = 1/300
    assert psnr(img, ref) == pytest.approx(10.0 * math.log10(300.0), abs=1e-12)
    img[0, 0, 0] = 0.5  # MSE = (1 + 0.25) / 300
    assert psnr(img, ref) == pytest.approx(10.0 * math.log10(300.0 / 1.25), abs=1e-12)
    # 3DGS's form 20·log10(1/sqrt(mse)) with the mean over all pixels and channels
    rng = np.random.default_rng(1)
    a, b = rng.random((9, 11, 3)), rng.random((9, 11, 3))
    assert psnr(a, b) == pytest.approx(20.0 * math.log10(1.0 / math.sqrt(np.mean((a - b) ** 2))), rel=1e-12)


def test_psnr_identical_is_inf() -> None:
    img = np.random.default_rng(2).random((8, 8, 3))
    assert psnr(img, img) == math.inf


def test_metrics_reject_bad_inputs() -> None:
    with pytest.raises(SplatpressError, match="differs"):
        psnr(np.zeros((4, 4, 3)), np.zeros((4, 5, 3)))
    with pytest.raises(SplatpressError, match="dtype"):
        ssim(np.zeros((4, 4, 3), dtype=np.uint8), np.zeros((4, 4, 3), dtype=np.uint8))
    with pytest.raises(SplatpressError, match="shape"):
        ssim(np.zeros(5), np.zeros(5))


# ------------------------------------------------------------------------------------------------- SSIM


def _ssim_torch_3dgs(img: np.ndarray, ref: np.ndarray, dtype: Any = None) -> float:
    """3DGS ``loss_utils.ssim`` transcribed: the 2D window g gᵀ, ``F.conv2d`` with padding 5, groups = C."""
    import torch
    import torch.nn.functional as F

    dtype = torch.float64 if dtype is None else dtype
    if img.ndim == 2:
        img, ref = img[:, :, None], ref[:, :, None]
    channel = img.shape[2]
    gauss = torch.tensor([math.exp(-((x - 5) ** 2) / float(2 * 1.5**2)) for x in range(11)], dtype=dtype)
    gauss = gauss / gauss.sum()
    window_2d = (gauss.unsqueeze(1) @ gauss.unsqueeze(1).t()).unsqueeze(0).unsqueeze(0)
    window = window_2d.expand(channel, 1, 11, 11).contiguous()
    img1 = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))).to(dtype).unsqueeze(0)
    img2 = torch.from_numpy(np.ascontiguousarray(ref.transpose(2, 0, 1))).to(dtype).unsqueeze(0)

    mu1 = F.conv2d(img1, window, padding=5, groups=channel)
    mu2 = F.conv2d(img2, window, padding=5, groups=channel)
    mu1_sq = mu1.pow(2)
    mu2_sq = mu2.pow(2)
    mu1_mu2 = mu1 * mu2
    sigma1_sq = F.conv2d(img1 * img1, window, padding=5, groups=channel) - mu1_sq
    sigma2_sq = F.conv2d(img2 * img2, window, padding=5, groups=channel) - mu2_sq
    sigma12 = F.conv2d(img1 * img2, window, padding=5, groups=channel) - mu1_mu2
    c1 = 0.01**2
    c2 = 0.03**2
    ssim_map = ((2 * mu1_mu2 + c1) * (2 * sigma12 + c2)) / (
        (mu1_sq + mu2_sq + c1) * (sigma1_sq + sigma2_sq + c2)
    )
    return float(ssim_map.mean())


def _structured(h: int, w: int, c: int, kind: str) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    if kind == "ramp":
        base = (xx / max(w - 1, 1) + yy / max(h - 1, 1)) / 2.0
    elif kind == "checker":
        base = ((xx // 4 + yy // 4) % 2).astype(np.float64)
    elif kind == "step":
        base = (xx > w / 3).astype(np.float64) * 0.8 + 0.1
    elif kind == "sine":
        base = 0.5 + 0.5 * np.sin(xx / 2.3) * np.cos(yy / 3.1)
    elif kind == "constant":
        base = np.full((h, w), 0.37)
    elif kind == "white":
        base = np.ones((h, w))  # bright right up to the border, where the zero padding bites hardest
    else:
        raise AssertionError(kind)
    return np.stack([base * (0.6 + 0.2 * k) for k in range(c)], axis=-1)


_SHAPES = [
    (64, 48, 3), (37, 53, 3), (7, 5, 3), (1, 1, 3), (16, 16, 3), (33, 17, 1), (21, 100, 2), (120, 90, 3),
]


@pytest.mark.parametrize("shape", _SHAPES)
def test_ssim_matches_torch_twin_random(shape: tuple[int, int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    a = rng.random(shape)
    b = np.clip(a + rng.normal(0.0, 0.1, size=shape), 0.0, 1.0)
    c = rng.random(shape)
    for img, ref in ((a, b), (a, c), (b, a)):
        assert abs(ssim(img, ref) - _ssim_torch_3dgs(img, ref)) <= 1e-6


@pytest.mark.parametrize("kind", ["ramp", "checker", "step", "sine", "constant", "white"])
@pytest.mark.parametrize("shape", [(64, 48, 3), (29, 71, 3), (9, 12, 3)])
def test_ssim_matches_torch_twin_structured(kind: str, shape: tuple[int, int, int]) -> None:
    rng = np.random.default_rng(7)
    a = _structured(*shape, kind)
    pairs = [
        (a, np.clip(a + rng.normal(0.0, 0.05, size=shape), 0.0, 1.0)),  # noise
        (a, np.roll(a, 3, axis=1)),  # misregistration
        (a, 0.5 * a + 0.25),  # contrast and brightness change
        (a, _structured(*shape, "ramp")),
        (a, np.zeros(shape)),  # all black: μ₂ = σ₂ = 0
    ]
    for img, ref in pairs:
        assert abs(ssim(img, ref) - _ssim_torch_3dgs(img, ref)) <= 1e-6


def test_ssim_matches_torch_twin_large_grayscale() -> None:
    rng = np.random.default_rng(11)
    a = rng.random((203, 157))
    b = np.clip(a + rng.normal(0.0, 0.2, size=a.shape), 0.0, 1.0)
    assert abs(ssim(a, b) - _ssim_torch_3dgs(a, b)) <= 1e-6


def test_ssim_matches_3dgs_float32_to_float32_accuracy() -> None:
    """The reference runs in float32 (window and images); the float64 value agrees to its rounding."""
    import torch
    rng = np.random.default_rng(5)
    a = rng.random((96, 128, 3)).astype(np.float32)
    b = np.clip(a + rng.normal(0.0, 0.1, size=a.shape), 0.0, 1.0).astype(np.float32)
    assert abs(ssim(a, b) - _ssim_torch_3dgs(a, b, dtype=torch.float32)) <= 1e-5


def test_ssim_hand_checks() -> None:
    rng = np.random.default_rng(3)
    x = rng.random((40, 30, 3))
    assert ssim(x, x) == pytest.approx(1.0, abs=1e-12)
    flat = np.full((12, 12, 1), 0.5)
    assert ssim(flat, flat) == pytest.approx(1.0, abs=1e-12)
    # symmetric in its arguments
    y = rng.random((40, 30, 3))
    assert ssim(x, y) == pytest.approx(ssim(y, x), abs=1e-14)
    # a 1×1 image: μ = w₅₅·v (the window's centre weight), σ² = w₅₅·v² − μ², σ₁₂ likewise
    g = gaussian_window_1d()
    w0 = g[5] ** 2
    u, v = 0.3, 0.8
    mu1, mu2 = w0 * u, w0 * v
    s11, s22, s12 = w0 * u * u - mu1**2, w0 * v * v - mu2**2, w0 * u * v - mu1 * mu2
    c1, c2 = 0.01**2, 0.03**2
    want = ((2 * mu1 * mu2 + c1) * (2 * s12 + c2)) / ((mu1**2 + mu2**2 + c1) * (s11 + s22 + c2))
    assert ssim(np.array([[[u]]]), np.array([[[v]]])) == pytest.approx(want, rel=1e-13)


def test_gaussian_window() -> None:
    g = gaussian_window_1d()
    assert g.shape == (11,)
    assert g.sum() == pytest.approx(1.0, abs=1e-15)
    x = np.arange(11) - 5
    np.testing.assert_allclose(g / g[5], np.exp(-(x**2) / 4.5), rtol=1e-14)


# ------------------------------------------------------------------------------------------------ LPIPS

_VGG_CFG = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]
_TAPS = (3, 8, 15, 22, 29)
_TAP_CH = (64, 128, 256, 512, 512)


def _torch() -> Any:
    import torch  # the test extras install torch: without it these tests fail, they do not skip

    return torch


def _reference_vgg(state: dict[str, Any]) -> Any:
    """torchvision's ``vgg16().features`` rebuilt here (all 31 modules, final pool included), loaded."""
    torch = _torch()
    nn = torch.nn
    layers: list[Any] = []
    c_in = 3
    for v in _VGG_CFG:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            layers += [nn.Conv2d(c_in, int(v), 3, padding=1), nn.ReLU(inplace=True)]
            c_in = int(v)
    seq = nn.Sequential(*layers)
    seq.load_state_dict({k[len("features."):]: t for k, t in state.items() if k.startswith("features.")})
    return seq.eval()


@pytest.fixture(scope="module")
def random_weights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Random VGG16 and linear-head weights in the torchvision / lpips layouts, saved to files."""
    torch = _torch()
    gen = torch.Generator().manual_seed(1234)
    backbone: dict[str, Any] = {}
    c_in, idx = 3, 0
    for v in _VGG_CFG:
        if v == "M":
            idx += 1
            continue
        fan_in = c_in * 9
        he = math.sqrt(2.0 / fan_in)  # keeps activations alive through 13 random layers
        backbone[f"features.{idx}.weight"] = torch.randn(int(v), c_in, 3, 3, generator=gen) * he
        backbone[f"features.{idx}.bias"] = torch.randn(int(v), generator=gen) * 0.05
        c_in, idx = int(v), idx + 2
    # torchvision's checkpoint also holds the classifier; it must be ignored
    backbone["classifier.0.weight"] = torch.randn(8, 4, generator=gen)
    backbone["classifier.0.bias"] = torch.randn(8, generator=gen)
    linear = {f"lin{k}.model.1.weight": torch.rand(1, c, 1, 1, generator=gen) for k, c in enumerate(_TAP_CH)}
    d = tmp_path_factory.mktemp("lpips_weights")
    torch.save(backbone, d / "vgg16-397923af.pth")
    torch.save(linear, d / "vgg.pth")
    return {"backbone": backbone, "linear": linear, "backbone_path": d / "vgg16-397923af.pth",
            "linear_path": d / "vgg.pth", "dir": d}


def _reference_lpips(ref_vgg: Any, linear: dict[str, Any], x: Any, y: Any) -> float:
    """LPIPS (Zhang et al. 2018) written out: scale, tap, unit-normalise, square, weight, average, sum."""
    torch = _torch()
    shift = torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1)
    scale = torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1)

    def feats(z: Any) -> list[Any]:
        z = (z - shift) / scale
        out = []
        for i, layer in enumerate(ref_vgg):
            z = layer(z)
            if i in _TAPS:
                out.append(z.clone())
        return out

    total = 0.0
    for k, (a, b) in enumerate(zip(feats(x), feats(y), strict=True)):
        na = a / (torch.sqrt((a**2).sum(dim=1, keepdim=True)) + 1e-10)
        nb = b / (torch.sqrt((b**2).sum(dim=1, keepdim=True)) + 1e-10)
        w = linear[f"lin{k}.model.1.weight"].view(-1)
        total += float((((na - nb) ** 2) * w.view(1, -1, 1, 1)).sum(dim=1).mean())
    return total


def _images(seed: int, h: int = 64, w: int = 48) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.random((h, w, 3))
    b = np.clip(a + rng.normal(0.0, 0.15, size=a.shape), 0.0, 1.0)
    return a, b


def test_lpips_vgg_taps_match_independent_sequential(random_weights: dict[str, Any]) -> None:
    torch = _torch()
    from splatpress.evaluate.lpips_vgg import TAP_NAMES, load_lpips_vgg

    model = load_lpips_vgg(random_weights["backbone_path"], random_weights["linear_path"])
    ref_vgg = _reference_vgg(random_weights["backbone"])
    z = torch.randn(2, 3, 70, 53, generator=torch.Generator().manual_seed(0)) * 2.0
    with torch.no_grad():
        got = model.taps(z)
        want = []
        h = z
        for i, layer in enumerate(ref_vgg):
            h = layer(h)
            if i in _TAPS:
                want.append(h.clone())
    assert len(got) == len(want) == len(TAP_NAMES) == 5
    for name, ch, g, w in zip(TAP_NAMES, _TAP_CH, got, want, strict=True):
        assert g.shape == w.shape and g.shape[1] == ch, name
        assert float(w.abs().max()) > 0.0, f"{name} is all zero with these weights; the test would be vacuous"
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5 * float(w.abs().max()), msg=name)


def test_lpips_value_matches_independent_formula(random_weights: dict[str, Any]) -> None:
    torch = _torch()
    ref_vgg = _reference_vgg(random_weights["backbone"])
    a, b = _images(0)
    got = lpips(a, b, random_weights["backbone_path"], random_weights["linear_path"])
    ta = torch.from_numpy(a.transpose(2, 0, 1).copy()).float()[None]
    tb = torch.from_numpy(b.transpose(2, 0, 1).copy()).float()[None]
    with torch.no_grad():
        want = _reference_lpips(ref_vgg, random_weights["linear"], ta * 2 - 1, tb * 2 - 1)
        want_3dgs = _reference_lpips(ref_vgg, random_weights["linear"], ta, tb)
    assert got > 0.0
    assert got == pytest.approx(want, rel=1e-4)
    got_3dgs = lpips(a, b, random_weights["backbone_path"], random_weights["linear_path"], convention="3dgs")
    assert got_3dgs == pytest.approx(want_3dgs, rel=1e-4)
    assert abs(got_3dgs - got) > 1e-6 * got  # the two input conventions really differ


def test_lpips_zero_positive_symmetric(random_weights: dict[str, Any]) -> None:
    paths = (random_weights["backbone_path"], random_weights["linear_path"])
    a, b = _images(1, 50, 70)
    assert lpips(a, a, *paths) == 0.0
    d_ab = lpips(a, b, *paths)
    d_ba = lpips(b, a, *paths)
    assert d_ab > 0.0
    assert d_ab == pytest.approx(d_ba, rel=1e-6)
    # more distortion, more distance (random weights, but a gross difference)
    far = lpips(a, np.random.default_rng(9).random(a.shape), *paths)
    assert far > d_ab


def test_lpips_model_is_cached_and_available(random_weights: dict[str, Any]) -> None:
    paths = (random_weights["backbone_path"], random_weights["linear_path"])
    m1 = load_lpips_model(*paths)
    m2 = load_lpips_model(str(paths[0]), str(paths[1]))
    assert m1 is m2
    ok, why = lpips_available(*paths)
    assert ok, why
    a, b = _images(2, 32, 32)
    assert lpips(a, b, model=m1) == lpips(a, b, *paths)


def test_lpips_other_layouts(random_weights: dict[str, Any], tmp_path: Path) -> None:
    """A features-only backbone and lpipsPyTorch's renamed heads (``<k>.1.weight``) load to the same model."""
    torch = _torch()
    feats = {
        k[len("features."):]: v for k, v in random_weights["backbone"].items() if k.startswith("features.")
    }
    renamed = {f"{k}.1.weight": v for k, v in enumerate(random_weights["linear"].values())}
    torch.save(feats, tmp_path / "features.pth")
    torch.save(renamed, tmp_path / "lin.pth")
    a, b = _images(3, 40, 40)
    want = lpips(a, b, random_weights["backbone_path"], random_weights["linear_path"])
    assert lpips(a, b, tmp_path / "features.pth", tmp_path / "lin.pth") == pytest.approx(want, rel=1e-6)


def test_lpips_bad_weight_files(random_weights: dict[str, Any], tmp_path: Path) -> None:
    torch = _torch()
    junk = tmp_path / "junk.pth"
    junk.write_text("not a checkpoint")
    ok, why = lpips_available(junk, random_weights["linear_path"])
    assert not ok and str(junk) in why
    with pytest.raises(SplatpressError, match="cannot read"):
        lpips(np.zeros((8, 8, 3)), np.zeros((8, 8, 3)), junk, random_weights["linear_path"])
    # the backbone file given as the linear heads and vice versa
    with pytest.raises(SplatpressError, match="lin0"):
        load_lpips_model(random_weights["backbone_path"], random_weights["backbone_path"])
    with pytest.raises(SplatpressError, match="not a VGG16 state dict"):
        load_lpips_model(random_weights["linear_path"], random_weights["linear_path"])
    alex = {f"lin{k}.model.1.weight": torch.rand(1, c, 1, 1) for k, c in enumerate((64, 192, 384, 256, 256))}
    torch.save(alex, tmp_path / "alex.pth")
    with pytest.raises(SplatpressError, match="shape"):
        load_lpips_model(random_weights["backbone_path"], tmp_path / "alex.pth")


def test_lpips_default_paths(random_weights: dict[str, Any], tmp_path: Path,
                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Defaults: torch hub's cache for the backbone; splatpress's cache, then an installed lpips, for heads.

    The fake lpips package raises on import, so finding its weights must not import it.
    """
    import shutil

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert default_lpips_backbone_path() == tmp_path / "torch" / "hub" / "checkpoints" / "vgg16-397923af.pth"
    ok, why = lpips_available()
    assert not ok and "vgg16-397923af.pth" in why

    default_lpips_backbone_path().parent.mkdir(parents=True)
    shutil.copy(random_weights["backbone_path"], default_lpips_backbone_path())
    # an "installed lpips package", found without being imported (importing it raises)
    site = tmp_path / "site"
    (site / "lpips" / "weights" / "v0.1").mkdir(parents=True)
    (site / "lpips" / "__init__.py").write_text("raise RuntimeError('lpips must not be imported')\n")
    monkeypatch.syspath_prepend(str(site))
    ok, why = lpips_available()
    assert not ok and "vgg.pth" in why
    shutil.copy(random_weights["linear_path"], site / "lpips" / "weights" / "v0.1" / "vgg.pth")
    assert site / "lpips" / "weights" / "v0.1" / "vgg.pth" in default_lpips_linear_paths()
    ok, why = lpips_available()
    assert ok, why
    cache_copy = tmp_path / "cache" / "splatpress" / "lpips" / "vgg.pth"
    assert default_lpips_linear_paths()[0] == cache_copy

    a, b = _images(4, 32, 32)
    want = lpips(a, b, random_weights["backbone_path"], random_weights["linear_path"])
    assert lpips(a, b) == pytest.approx(want, rel=1e-6)
    res = evaluate_images(a, b)
    assert res["lpips"] == pytest.approx(want, rel=1e-6)


# -------------------------------------------------------------------- unavailable LPIPS (no torch needed)


def test_lpips_unavailable_with_missing_files(tmp_path: Path) -> None:
    missing_b, missing_l = tmp_path / "nope" / "vgg16.pth", tmp_path / "nope" / "vgg.pth"
    ok, why = lpips_available(missing_b, missing_l)
    assert ok is False
    assert why
    with pytest.raises(SplatpressError) as err:
        lpips(np.zeros((8, 8, 3)), np.zeros((8, 8, 3)), missing_b, missing_l)
    assert str(err.value) == why


def test_lpips_unavailable_without_torch(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "torch", None)  # makes ``import torch`` fail
    ok, why = lpips_available(tmp_path / "a.pth", tmp_path / "b.pth")
    assert ok is False and "torch" in why
    with pytest.raises(SplatpressError, match="torch"):
        lpips(np.zeros((8, 8, 3)), np.zeros((8, 8, 3)))


def test_evaluate_images_without_lpips(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr("splatpress.evaluate.metrics.default_lpips_linear_paths", lambda: [tmp_path / "none.pth"])
    rng = np.random.default_rng(6)
    ref = rng.uniform(0.0, 0.9, size=(24, 20, 3))
    img = ref + 0.1
    res = evaluate_images(img, ref)
    assert set(res) == {"psnr", "ssim", "lpips"}
    assert res["psnr"] == pytest.approx(20.0, abs=1e-9)
    assert res["ssim"] == pytest.approx(ssim(img, ref), abs=0.0)
    assert res["lpips"] is None
    assert evaluate_images(img, ref, with_lpips=False)["lpips"] is None
