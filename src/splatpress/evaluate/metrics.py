"""Image-quality metrics for renders of a compressed scene against renders of the original (or ground truth).

Long (over 400 lines) because it is the one home of the three metrics: PSNR, the banded-matrix SSIM and the
locating of LPIPS's weights, each short, are kept in one file so no second copy of a metric can appear.

The three numbers every 3DGS paper reports, defined the way the reference 3D Gaussian Splatting code
computes them (Kerbl et al. 2023), so values are comparable with published tables:

- :func:`psnr`: ``utils/image_utils.py::psnr``, 10·log10(1 / MSE) with the MSE over all pixels and channels;
- :func:`ssim`: ``utils/loss_utils.py::ssim``, an 11×11 Gaussian window (σ = 1.5) applied per channel as a
  zero-padded "same" convolution, so the borders see zeros, C1 = 0.01², C2 = 0.03², the mean of the map;
- :func:`lpips`: LPIPS with the VGG16 backbone (Zhang et al. 2018, "The Unreasonable Effectiveness of Deep
  Features as a Perceptual Metric"), see :mod:`splatpress.evaluate.lpips_vgg`.

Images are float arrays in [0, 1] of shape (H, W, 3) (SSIM and PSNR also take (H, W) or any channel count).
Nothing is clipped: the metric sees exactly the values it is given.

Only numpy and scipy are needed at import; torch is imported when LPIPS is first asked for, and LPIPS needs
weights on disk (nothing is downloaded): torchvision's ``vgg16-397923af.pth`` for the backbone and the lpips
package's ``weights/v0.1/vgg.pth`` for the linear heads. Without them :func:`lpips_available` says why and
:func:`lpips` raises :class:`~splatpress.errors.SplatpressError`; it never returns a made-up value.
"""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from splatpress.errors import SplatpressError

if TYPE_CHECKING:
    from splatpress.evaluate.lpips_vgg import LpipsVGG

__all__ = [
    "LpipsConvention",
    "SSIM_C1",
    "SSIM_C2",
    "SSIM_SIGMA",
    "SSIM_WINDOW",
    "VGG16_CHECKPOINT",
    "default_lpips_backbone_path",
    "default_lpips_linear_paths",
    "evaluate_images",
    "gaussian_window_1d",
    "load_lpips_model",
    "lpips",
    "lpips_available",
    "psnr",
    "ssim",
]

SSIM_WINDOW = 11
"""Edge of the SSIM window in pixels (3DGS ``ssim(..., window_size=11)``)."""
SSIM_SIGMA = 1.5
"""Standard deviation of the SSIM Gaussian window in pixels (3DGS ``create_window``)."""
SSIM_C1 = 0.01**2
"""SSIM luminance stabiliser (K1·L)² with K1 = 0.01, L = 1."""
SSIM_C2 = 0.03**2
"""SSIM contrast stabiliser (K2·L)² with K2 = 0.03, L = 1."""

VGG16_CHECKPOINT = "vgg16-397923af.pth"
"""File name of torchvision's ImageNet VGG16 weights (``VGG16_Weights.IMAGENET1K_V1``) in the hub cache."""

LpipsConvention = Literal["lpips", "3dgs"]
"""How [0, 1] images are fed to LPIPS.

- ``"lpips"``: mapped to [-1, 1] first (x ↦ 2x − 1), the input range the LPIPS network and its linear heads
  were calibrated for; this is ``lpips.LPIPS(net='vgg')(x, y, normalize=True)``.
- ``"3dgs"``: passed as they are, in [0, 1], which is what the reference 3DGS ``metrics.py`` does (it calls
  its bundled ``lpipsPyTorch.lpips(render, gt, net_type='vgg')`` on [0, 1] tensors). The two conventions give
  different numbers; use this one only to reproduce values published with the 3DGS evaluation script.
"""

_STRIP = 16
"""Rows per strip and columns per block of the banded matrix products in :func:`ssim`."""
_GEMM_ONE_THREAD = 4 * 65536
"""Largest m·n·k that OpenBLAS computes on one thread (``SMP_THRESHOLD_MIN · GEMM_MULTITHREAD_THRESHOLD``)."""


# --------------------------------------------------------------------------------------------- validation


def _as_float_pair(img: Any, ref: Any, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """``img`` and ``ref`` as float64 (H, W, C) arrays of one shape; (H, W) becomes (H, W, 1)."""
    a = np.asarray(img)
    b = np.asarray(ref)
    for name, arr in (("image", a), ("reference", b)):
        if not np.issubdtype(arr.dtype, np.floating):
            raise SplatpressError(
                f"{metric}: the {name} has dtype {arr.dtype}; expected floats in [0, 1] "
                "(divide 8-bit images by 255)"
            )
        if arr.ndim not in (2, 3) or 0 in arr.shape:
            raise SplatpressError(f"{metric}: the {name} has shape {arr.shape}; expected (H, W, C) or (H, W)")
    if a.shape != b.shape:
        raise SplatpressError(f"{metric}: image shape {a.shape} differs from reference shape {b.shape}")
    a = a.astype(np.float64, copy=False)
    b = b.astype(np.float64, copy=False)
    if a.ndim == 2:
        a = a[:, :, None]
        b = b[:, :, None]
    return a, b


# ------------------------------------------------------------------------------------------------- PSNR


def psnr(img: np.ndarray, ref: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB for images in [0, 1]: 10·log10(1 / MSE).

    As the reference 3DGS ``utils/image_utils.py::psnr`` (``20·log10(1 / sqrt(mse))`` with the MSE the mean
    over all pixels and channels of one image), computed in float64. Averaging over a test set is the caller's
    job (3DGS averages the per-image dB values).

    Identical images have MSE 0 and give ``math.inf`` (no epsilon is added, so no finite cap is invented).
    """
    a, b = _as_float_pair(img, ref, "psnr")
    mse = float(np.mean(np.square(a - b)))
    if mse == 0.0:
        return math.inf
    return 10.0 * math.log10(1.0 / mse)


# ------------------------------------------------------------------------------------------------- SSIM


def gaussian_window_1d(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> np.ndarray:
    """The normalised 1D Gaussian g of 3DGS ``loss_utils.gaussian``: g[i] ∝ exp(−(i − size//2)² / (2σ²)).

    The 2D SSIM window of 3DGS ``create_window`` is the outer product g gᵀ, so filtering with it is separable.
    """
    x = np.arange(size, dtype=np.float64) - size // 2
    g = np.exp(-(x**2) / (2.0 * sigma**2))
    return g / g.sum()


def _band_block(g: np.ndarray, block: int) -> np.ndarray:
    """The (block, block + len(g) − 1) matrix whose row i holds g in columns i … i + len(g) − 1.

    Multiplying it with ``block + len(g) − 1`` consecutive zero-padded samples gives ``block`` consecutive
    outputs of the "same" correlation with g; every block of a long signal uses the same matrix.
    """
    k = g.shape[0]
    m = np.zeros((block, block + k - 1))
    for i in range(block):
        m[i, i : i + k] = g
    return m


def _matmul_small(a: np.ndarray, b: np.ndarray, out: np.ndarray, split_rows: bool) -> None:
    """``out[...] = a @ b`` as products of at most ``_GEMM_ONE_THREAD`` multiply-adds each.

    Splits the rows of ``a`` (``split_rows``) or the columns of ``b``. Products this small run on one thread
    in OpenBLAS, which is as fast here and does not slow down when other processes share the cores.
    """
    m, k = a.shape
    n = b.shape[1]
    if split_rows:
        step = max(1, _GEMM_ONE_THREAD // (n * k))
        for i in range(0, m, step):
            np.matmul(a[i : i + step], b, out=out[i : i + step])
    else:
        step = max(1, _GEMM_ONE_THREAD // (m * k))
        for j in range(0, n, step):
            np.matmul(a, b[:, j : j + step], out=out[:, j : j + step])


def _ssim_map_sum(x: np.ndarray, y: np.ndarray) -> float:
    """Sum of the 3DGS SSIM map over all pixels and channels of float64 (C, H, W) arrays.

    Works on strips of ``_STRIP`` rows so every intermediate stays in cache. Per strip and channel, the four
    planes x, y, x² + y², x·y (σ₁² + σ₂² only ever appears as a sum) are filtered with the separable window as
    two matrix products against banded block matrices (``_band_block``): one along the rows of the strip,
    with the 5 rows above and below it (zeros outside the image), and one along the columns in blocks of
    ``_STRIP``, where each block takes its last 10 inputs from the next block. Columns are zero-padded, so
    both passes are exactly the zero-padded "same" convolution of the reference.
    """
    g = gaussian_window_1d()
    r = SSIM_WINDOW // 2
    n_ch, h, w = x.shape
    b = _STRIP
    if b < 2 * r:
        raise ValueError(f"_STRIP = {b} must be at least the window width minus one ({2 * r})")
    nb = -(-w // b)
    wp = (nb + 1) * b  # r zero columns on the left, the data, zeros up to one spare block on the right
    band = _band_block(g, b)  # (b, b + 2r)
    cols_main = np.ascontiguousarray(band[:, :b].T)  # the inputs of an output block from its own block
    cols_next = np.ascontiguousarray(band[:, b:].T)  # ... and the 2r from the next block
    stack = np.zeros((b + 2 * r, 4, wp))
    stack2 = stack.reshape(b + 2 * r, 4 * wp)
    vert = np.empty((b, 4 * wp))
    v = vert.reshape(-1, b)  # rows: (strip row, plane, column block)
    f = np.empty_like(v)
    f_next = np.empty_like(v)
    planes = f.reshape(b, 4, wp)
    c1, c2 = SSIM_C1, SSIM_C2
    total = 0.0
    for r0 in range(0, h, b):
        rows = min(b, h - r0)
        lo = r0 - r
        a0, a1 = max(lo, 0), min(r0 + b + r, h)
        for c in range(n_ch):
            if a0 > lo or a1 < r0 + b + r:
                stack.fill(0.0)
            s = stack[a0 - lo : a1 - lo]
            xs = s[:, 0, r : r + w]
            ys = s[:, 1, r : r + w]
            xs[...] = x[c, a0:a1]
            ys[...] = y[c, a0:a1]
            sq = s[:, 2, r : r + w]
            np.multiply(xs, xs, out=sq)
            sq += ys * ys
            np.multiply(xs, ys, out=s[:, 3, r : r + w])
            _matmul_small(band, stack2, vert, split_rows=False)
            _matmul_small(v, cols_main, f, split_rows=True)
            _matmul_small(v[1:, : 2 * r], cols_next, f_next[:-1], split_rows=True)
            f[:-1] += f_next[:-1]  # the spare block of each row absorbs the wrap into the next row
            p = planes[:rows, :, :w]
            mu1, mu2, e_sq, e_xy = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
            mu12 = mu1 * mu2
            mu_sq = mu1 * mu1
            mu_sq += mu2 * mu2
            num = 2.0 * mu12
            num += c1
            t = e_xy - mu12  # σ₁₂
            t *= 2.0
            t += c2
            num *= t
            den = mu_sq + c1
            t = e_sq - mu_sq  # σ₁² + σ₂²
            t += c2
            den *= t
            num /= den
            total += float(num.sum())
    return total


def ssim(img: np.ndarray, ref: np.ndarray) -> float:
    """Structural similarity, exactly as the reference 3DGS ``utils/loss_utils.py::ssim`` defines it.

    With the 11×11 window w = g gᵀ (g the normalised Gaussian of σ = 1.5, :func:`gaussian_window_1d`) and ∗
    the per-channel 2D convolution with zero padding 5 (``F.conv2d(..., padding=5, groups=C)``, "same" size,
    so pixels near the border average in zeros)::

        μ₁ = w ∗ x,  μ₂ = w ∗ y,  σ₁² = w ∗ x² − μ₁²,  σ₂² = w ∗ y² − μ₂²,  σ₁₂ = w ∗ (x·y) − μ₁μ₂
        SSIM = mean over pixels and channels of
               (2μ₁μ₂ + C1)(2σ₁₂ + C2) / ((μ₁² + μ₂² + C1)(σ₁² + σ₂² + C2)),  C1 = 0.01², C2 = 0.03².

    This is not the cropped ("valid") SSIM of scikit-image or Wang et al.'s MATLAB code: the zero-padded
    border pixels count too, which changes the value near the edges; it is the number the 3DGS evaluation
    script reports.
    Computed in float64 with the separable window (see ``_ssim_map_sum``); ``ssim(x, x) == 1`` up to rounding.
    """
    a, b = _as_float_pair(img, ref, "ssim")
    x = np.ascontiguousarray(a.transpose(2, 0, 1))
    y = np.ascontiguousarray(b.transpose(2, 0, 1))
    return _ssim_map_sum(x, y) / x.size


# ------------------------------------------------------------------------------------------------ LPIPS


def _cache_home() -> Path:
    """``$XDG_CACHE_HOME`` or ``~/.cache``."""
    return Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache").expanduser()


def default_lpips_backbone_path() -> Path:
    """Where torch hub keeps torchvision's VGG16 weights: ``<torch home>/hub/checkpoints/vgg16-397923af.pth``.

    The torch home is ``$TORCH_HOME``, else ``$XDG_CACHE_HOME/torch``, else ``~/.cache/torch`` (the rule of
    ``torch.hub.get_dir``), worked out without importing torch.
    """
    torch_home = os.environ.get("TORCH_HOME")
    home = Path(torch_home).expanduser() if torch_home else _cache_home() / "torch"
    return home / "hub" / "checkpoints" / VGG16_CHECKPOINT


def default_lpips_linear_paths() -> list[Path]:
    """Candidate files for the LPIPS VGG linear heads, in the order they are tried.

    1. ``$XDG_CACHE_HOME/splatpress/lpips/vgg.pth`` (``~/.cache/splatpress/lpips/vgg.pth``);
    2. ``weights/v0.1/vgg.pth`` inside an installed ``lpips`` package, located with
       ``importlib.util.find_spec`` without importing the package.
    """
    paths = [_cache_home() / "splatpress" / "lpips" / "vgg.pth"]
    try:
        spec = importlib.util.find_spec("lpips")
    except (ImportError, ValueError):
        spec = None
    if spec is not None:
        for location in spec.submodule_search_locations or []:
            paths.append(Path(location) / "weights" / "v0.1" / "vgg.pth")
    return paths


def _resolve_lpips_paths(
    backbone_path: str | os.PathLike[str] | None, linear_path: str | os.PathLike[str] | None
) -> tuple[Path, Path]:
    """The backbone and linear-head files to use, or SplatpressError saying which one is missing where."""
    if backbone_path is None:
        backbone = default_lpips_backbone_path()
        if not backbone.is_file():
            raise SplatpressError(
                f"LPIPS: VGG16 backbone weights not found at {backbone} (torchvision's {VGG16_CHECKPOINT}; "
                "copy it there, set TORCH_HOME, or pass backbone_path)"
            )
    else:
        backbone = Path(backbone_path).expanduser()
        if not backbone.is_file():
            raise SplatpressError(f"LPIPS: VGG16 backbone weights not found at {backbone}")
    if linear_path is None:
        candidates = default_lpips_linear_paths()
        found = [p for p in candidates if p.is_file()]
        if not found:
            raise SplatpressError(
                "LPIPS: VGG linear-head weights (the lpips package's weights/v0.1/vgg.pth) not found; "
                "looked in "
                + ", ".join(str(p) for p in candidates)
                + " (copy vgg.pth to the first, or pass linear_path)"
            )
        linear = found[0]
    else:
        linear = Path(linear_path).expanduser()
        if not linear.is_file():
            raise SplatpressError(f"LPIPS: VGG linear-head weights not found at {linear}")
    return backbone, linear


_MODEL_CACHE: dict[tuple[Any, ...], LpipsVGG] = {}


def load_lpips_model(
    backbone_path: str | os.PathLike[str] | None = None,
    linear_path: str | os.PathLike[str] | None = None,
    device: str = "cpu",
) -> LpipsVGG:
    """The LPIPS-VGG network with the given (or default) weights on ``device``, cached per files and device.

    The cache key holds each file's resolved path, size and modification time, so a replaced file is reloaded.
    Raises :class:`SplatpressError` when torch is missing, a file is missing, or a file is not a state dict
    of the expected layout.
    """
    try:
        import torch  # noqa: F401
    except ImportError as exc:
        raise SplatpressError(
            f"LPIPS: needs torch, which cannot be imported ({exc}); "
            "install it (pip install 'splatpress[lpips]')"
        ) from exc
    backbone, linear = _resolve_lpips_paths(backbone_path, linear_path)
    key_parts: list[Any] = []
    for p in (backbone, linear):
        st = p.stat()
        key_parts += [str(p.resolve()), st.st_size, st.st_mtime_ns]
    key = (*key_parts, str(device))
    model = _MODEL_CACHE.get(key)
    if model is None:
        from splatpress.evaluate.lpips_vgg import load_lpips_vgg

        model = load_lpips_vgg(backbone, linear, device=device)
        _MODEL_CACHE[key] = model
    return model


def lpips_available(
    backbone_path: str | os.PathLike[str] | None = None,
    linear_path: str | os.PathLike[str] | None = None,
) -> tuple[bool, str]:
    """Whether :func:`lpips` can run with these (or the default) weight files, and why not.

    Returns ``(True, description)`` or ``(False, reason)``. The check loads the model (on the CPU, into the
    cache :func:`lpips` uses), so ``True`` means the files are there and have the right layout; the first call
    therefore takes a moment (the VGG16 file is about 530 MB).
    """
    try:
        load_lpips_model(backbone_path, linear_path)
        backbone, linear = _resolve_lpips_paths(backbone_path, linear_path)
    except SplatpressError as exc:
        return False, str(exc)
    return True, f"LPIPS-VGG with backbone {backbone} and linear heads {linear}"


def _to_nchw(arr: np.ndarray, torch: Any, device: str) -> Any:
    """A float64 (H, W, 3) array as a float32 (1, 3, H, W) tensor on ``device``."""
    t = torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1), dtype=np.float32))
    return t[None].to(device)


def lpips(
    img: np.ndarray,
    ref: np.ndarray,
    backbone_path: str | os.PathLike[str] | None = None,
    linear_path: str | os.PathLike[str] | None = None,
    *,
    model: LpipsVGG | None = None,
    convention: LpipsConvention = "lpips",
    device: str = "cpu",
) -> float:
    """LPIPS-VGG distance (Zhang et al. 2018) between two (H, W, 3) images in [0, 1]; 0 for identical images.

    The network is :class:`splatpress.evaluate.lpips_vgg.LpipsVGG`: the lpips v0.1 scaling layer, VGG16 features up to
    relu5_3, unit-normalised features at relu1_2, relu2_2, relu3_3, relu4_3 and relu5_3, squared differences
    weighted by the learned 1×1 linear heads, spatial means summed over the five layers. It runs in float32.

    ``model`` is a network from :func:`load_lpips_model` (then the paths are ignored); otherwise the cached
    model for ``backbone_path`` / ``linear_path`` (defaults: :func:`default_lpips_backbone_path`,
    :func:`default_lpips_linear_paths`) on ``device`` is used. ``convention`` says how [0, 1] is fed to the
    network, see :data:`LpipsConvention`. Raises :class:`SplatpressError` (with the reason
    :func:`lpips_available` gives) when torch or the weights are missing.
    """
    a, b = _as_float_pair(img, ref, "lpips")
    if a.shape[2] != 3:
        raise SplatpressError(f"lpips: images have {a.shape[2]} channels; LPIPS-VGG needs RGB (H, W, 3)")
    if convention not in ("lpips", "3dgs"):
        raise SplatpressError(f"lpips: unknown convention {convention!r}; expected 'lpips' or '3dgs'")
    if model is None:
        model = load_lpips_model(backbone_path, linear_path, device)
    import torch

    dev = next(model.parameters()).device
    x = _to_nchw(a, torch, dev)
    y = _to_nchw(b, torch, dev)
    if convention == "lpips":
        x = x * 2.0 - 1.0
        y = y * 2.0 - 1.0
    with torch.inference_mode():
        return float(model(x, y)[0])


# ---------------------------------------------------------------------------------------------- together


def evaluate_images(
    img: np.ndarray,
    ref: np.ndarray,
    lpips_model: LpipsVGG | None = None,
    *,
    with_lpips: bool = True,
    lpips_convention: LpipsConvention = "lpips",
) -> dict[str, float | None]:
    """PSNR, SSIM and LPIPS of ``img`` against ``ref`` (both (H, W, 3) in [0, 1]) in one dict.

    Keys ``"psnr"``, ``"ssim"``, ``"lpips"``. LPIPS uses ``lpips_model`` when given, else the default weights
    if :func:`lpips_available` says they work; it is ``None`` when they do not (or ``with_lpips`` is false),
    never a placeholder number. Failures of a given ``lpips_model`` are raised, not hidden.
    """
    out: dict[str, float | None] = {"psnr": psnr(img, ref), "ssim": ssim(img, ref), "lpips": None}
    if not with_lpips:
        return out
    if lpips_model is None:
        ok, _ = lpips_available()
        if not ok:
            return out
        lpips_model = load_lpips_model()
    out["lpips"] = lpips(img, ref, model=lpips_model, convention=lpips_convention)
    return out
