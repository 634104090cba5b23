"""The training loss of 3DGS and its gradient: L = (1 − λ)·L1 + λ·(1 − SSIM), λ = 0.2 (Kerbl et al. 2023, Eq. 7).

- L1 = mean |x − y| over all pixels and channels; ∂L1/∂x = sign(x − y)/n.
- SSIM as the reference ``utils/loss_utils.py::ssim`` (as :func:`splatpress.evaluate.metrics.ssim`): per channel an
  11×11 Gaussian window (σ = 1.5) as a zero-padded "same" filter G, μx = G∗x, σx² = G∗x² − μx², σxy = G∗(xy) − μx·μy,

      S = (2μxμy + C1)(2σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2)),   SSIM = mean S,  C1 = 0.01², C2 = 0.03².

  Its gradient with respect to the rendered image x, with A1 = 2μxμy + C1, A2 = 2σxy + C2, B1 = μx² + μy² + C1,
  B2 = σx² + σy² + C2 (the filter is symmetric, so its adjoint is the same zero-padded filter):

      ∂S/∂μx = 2μy·A2/(B1B2) − 2μx·S/B1,   ∂S/∂σx² = −S/B2,   ∂S/∂σxy = 2A1/(B1B2),
      ∂SSIM/∂x = (G∗(∂S/∂μx − 2μx·∂S/∂σx² − μy·∂S/∂σxy) + 2x·G∗(∂S/∂σx²) + y·G∗(∂S/∂σxy)) / n.

The filters are separable (g gᵀ) and run in numba in float32 (the reference's precision; sums of a row in float64),
parallel over channels and rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numba import prange

from splatpress.evaluate.metrics import SSIM_C1, SSIM_C2, gaussian_window_1d

LAMBDA_DSSIM = 0.2

_G = gaussian_window_1d().astype(np.float32)
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_F2 = np.float32(2.0)


@numba.njit(cache=True, inline="always")
def _plane_value(q, a, b, k, y, x):
    """Pixel (y, x) of channel k of the plane ``q`` filtered for SSIM: a, b, a², b² or a·b for q = 0 … 4."""
    if q == 0:
        return a[k, y, x]
    if q == 1:
        return b[k, y, x]
    if q == 2:
        v = a[k, y, x]
        return v * v
    if q == 3:
        v = b[k, y, x]
        return v * v
    return a[k, y, x] * b[k, y, x]


@numba.njit(cache=True, inline="always")
def _vertical(a, b, q, k, y, g, out_row, r):
    """out_row[r + x] = Σ_i g[i]·P[k, y + i − r, x] for the plane P = :func:`_plane_value` ``q`` of (a, b) (rows
    outside the image are zero). The products are formed here, so they are never stored as planes."""
    h = a.shape[1]
    w = a.shape[2]
    for x in range(w):
        out_row[r + x] = _F0
    for i in range(g.shape[0]):
        yy = y + i - r
        if yy < 0 or yy >= h:
            continue
        gi = g[i]
        for x in range(w):
            out_row[r + x] += gi * _plane_value(q, a, b, k, yy, x)


@numba.njit(cache=True, inline="always")
def _horizontal(row, g, out, w):
    """out[x] = Σ_i g[i]·row[x + i] for a row zero-padded by len(g)//2 on each side."""
    for x in range(w):
        out[x] = _F0
    for i in range(g.shape[0]):
        gi = g[i]
        for x in range(w):
            out[x] += gi * row[x + i]


@numba.njit(parallel=True, cache=True)
def _ssim_forward(x, y, g, c1, c2, row_sums, d_mu, d_s11, d_s12):
    """Per channel and row: the five filtered planes, the SSIM map's row sum and ∂S/∂(μx, σx², σxy) folded into
    the three planes the adjoint filter needs (see the module docstring)."""
    n_c, h, w = x.shape
    r = g.shape[0] // 2
    for job in prange(n_c * h):  # one job per channel and row
        c, yy = job // h, job % h
        pad = np.zeros(w + 2 * r, np.float32)  # the vertical pass's row, zero-padded for the horizontal one
        f = np.empty((5, w), np.float32)
        for q in range(5):
            _vertical(x, y, q, c, yy, g, pad, r)
            _horizontal(pad, g, f[q], w)
        total = 0.0
        for xx in range(w):
            mu1 = f[0, xx]
            mu2 = f[1, xx]
            s11 = f[2, xx] - mu1 * mu1
            s22 = f[3, xx] - mu2 * mu2
            s12 = f[4, xx] - mu1 * mu2
            a1 = _F2 * mu1 * mu2 + c1
            a2 = _F2 * s12 + c2
            b1 = mu1 * mu1 + mu2 * mu2 + c1
            b2 = s11 + s22 + c2
            den = b1 * b2
            s = a1 * a2 / den
            total += s
            ds_dmu = _F2 * mu2 * a2 / den - _F2 * mu1 * s / b1
            ds_ds11 = -s / b2
            ds_ds12 = _F2 * a1 / den
            d_mu[c, yy, xx] = ds_dmu - _F2 * mu1 * ds_ds11 - mu2 * ds_ds12
            d_s11[c, yy, xx] = ds_ds11
            d_s12[c, yy, xx] = ds_ds12
        row_sums[job] = total


@numba.njit(parallel=True, cache=True)
def _loss_backward(x, y, g, d_mu, d_s11, d_s12, w_l1, w_ssim, out):
    """∂L/∂x (H, W, C) = w_l1·sign(x − y) − w_ssim·(G∗d_mu + 2x·G∗d_s11 + y·G∗d_s12), float32."""
    n_c, h, w = x.shape
    r = g.shape[0] // 2
    for job in prange(n_c * h):
        c, yy = job // h, job % h
        pad = np.zeros(w + 2 * r, np.float32)
        f0, f1, f2 = np.empty(w, np.float32), np.empty(w, np.float32), np.empty(w, np.float32)
        _vertical(d_mu, d_mu, 0, c, yy, g, pad, r)
        _horizontal(pad, g, f0, w)
        _vertical(d_s11, d_s11, 0, c, yy, g, pad, r)
        _horizontal(pad, g, f1, w)
        _vertical(d_s12, d_s12, 0, c, yy, g, pad, r)
        _horizontal(pad, g, f2, w)
        for xx in range(w):
            xv = x[c, yy, xx]
            yv = y[c, yy, xx]
            diff = xv - yv
            sg = _F1 if diff > _F0 else (-_F1 if diff < _F0 else _F0)
            out[yy, xx, c] = w_l1 * sg - w_ssim * (f0[xx] + _F2 * xv * f1[xx] + yv * f2[xx])


@numba.njit(parallel=True, cache=True)
def _l1_rows(x, y, row_sums):
    n_c, h, w = x.shape
    for job in prange(n_c * h):
        c = job // h
        yy = job % h
        s = 0.0
        for xx in range(w):
            s += abs(float(x[c, yy, xx]) - float(y[c, yy, xx]))
        row_sums[job] = s


def _planar(img: np.ndarray) -> np.ndarray:
    """(H, W, C) → contiguous (C, H, W) float32."""
    return np.ascontiguousarray(np.asarray(img).transpose(2, 0, 1), dtype=np.float32)


@dataclass
class LossResult:
    """The loss, its parts and ∂loss/∂image (H, W, 3) float32."""

    loss: float
    l1: float
    ssim: float
    grad: np.ndarray


def _ssim_parts(x: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
    c, h, w = x.shape
    d = np.empty((3, c, h, w), np.float32)
    row_sums = np.empty(c * h)
    _ssim_forward(x, y, _G, np.float32(SSIM_C1), np.float32(SSIM_C2), row_sums, d[0], d[1], d[2])
    return float(row_sums.sum() / x.size), d


def ssim_with_grad(img: np.ndarray, ref: np.ndarray, want_grad: bool = True) -> tuple[float, np.ndarray | None]:
    """SSIM(img, ref) of (H, W, C) images and, if ``want_grad``, ∂SSIM/∂img (H, W, C) float32."""
    x, y = _planar(img), _planar(ref)
    value, d = _ssim_parts(x, y)
    if not want_grad:
        return value, None
    grad = np.empty(np.asarray(img).shape, np.float32)
    _loss_backward(x, y, _G, d[0], d[1], d[2], np.float32(0.0), np.float32(-1.0 / x.size), grad)
    return value, grad


def training_loss(img: np.ndarray, ref: np.ndarray, lambda_dssim: float = LAMBDA_DSSIM) -> LossResult:
    """(1 − λ)·L1 + λ·(1 − SSIM) of a render against its photo, with ∂/∂render (Kerbl et al. 2023, Eq. 7)."""
    x, y = _planar(img), _planar(ref)
    n = x.size
    ssim, d = _ssim_parts(x, y)
    rows = np.empty(x.shape[0] * x.shape[1])
    _l1_rows(x, y, rows)
    l1 = float(rows.sum() / n)
    grad = np.empty(np.asarray(img).shape, np.float32)
    _loss_backward(x, y, _G, d[0], d[1], d[2], np.float32((1.0 - lambda_dssim) / n), np.float32(lambda_dssim / n),
                   grad)
    loss = (1.0 - lambda_dssim) * l1 + lambda_dssim * (1.0 - ssim)
    return LossResult(loss, l1, ssim, grad)
