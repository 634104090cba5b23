"""Real spherical harmonics with the reference 3DGS constants and sign convention (thesis 3.3, Eq. 3.7–3.8).

The basis order and signs follow the reference rasterizer's ``computeColorFromSH``; colour = SH(d)·L + 0.5,
clamped at 0, with d = normalize(μ − camera centre).
"""

from __future__ import annotations

import numpy as np

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def sh_basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """Evaluate the (degree+1)² basis functions at unit directions ``dirs`` (..., 3) → (..., M), float64."""
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = [np.full(x.shape, C0)]
    if degree >= 1:
        out += [-C1 * y, C1 * z, -C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [
            C2[0] * xy,
            C2[1] * yz,
            C2[2] * (2.0 * zz - xx - yy),
            C2[3] * xz,
            C2[4] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            C3[0] * y * (3.0 * xx - yy),
            C3[1] * xy * z,
            C3[2] * y * (4.0 * zz - xx - yy),
            C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            C3[4] * x * (4.0 * zz - xx - yy),
            C3[5] * z * (xx - yy),
            C3[6] * x * (xx - 3.0 * yy),
        ]
    return np.stack(out, axis=-1)


def rgb_to_ycocg(rgb: np.ndarray) -> np.ndarray:
    """RGB → YCoCg (last axis), the colour model of the thesis's energy compaction (7.4)."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return np.stack([0.25 * r + 0.5 * g + 0.25 * b, 0.5 * r - 0.5 * b, -0.25 * r + 0.5 * g - 0.25 * b], axis=-1)


def ycocg_to_rgb(ycocg: np.ndarray) -> np.ndarray:
    """YCoCg → RGB (last axis), the exact inverse of :func:`rgb_to_ycocg`."""
    y, co, cg = ycocg[..., 0], ycocg[..., 1], ycocg[..., 2]
    tmp = y - cg
    return np.stack([tmp + co, y + cg, tmp - co], axis=-1)
