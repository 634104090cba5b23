"""A dense brute-force twin of the renderer in PyTorch (float64), for autograd gradients.

Mirrors: :func:`splatpress.render.train_forward.forward` and :func:`splatpress.render.backward.backward` (the
gradients of the training pass).

Written from the reference semantics, not from the kernels: every drawn splat, in stable depth order, is
evaluated at every pixel of its tile rectangle; the discrete decisions (power > 0 skip, α < 1/255 skip,
T·(1 − α) < 1e-4 stop) are taken on the float64 values and held fixed, so autograd differentiates the smooth
function the renderer evaluates in that region of parameter space, the 0.99 clamp included (``torch.clamp``
passes no gradient where it clamps). Radii and tile rectangles come from the numpy twin
(:mod:`tests.twins.numpy_render`).
"""

from __future__ import annotations

import numpy as np
import torch

from splatpress.cameras import Camera
from tests.twins.numpy_render import (
    ALPHA_MAX,
    ALPHA_MIN,
    LOW_PASS,
    NEAR_Z,
    SH_C0,
    SH_C1,
    SH_C2,
    SH_C3,
    T_MIN,
    TILE,
    TwinProjection,
    depth_order,
)


def sh_color(sh: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """computeColorFromSH: SH(d)·L + 0.5 clamped at 0; sh (N, M, 3), dirs (N, 3) unit."""
    m = sh.shape[1]
    x, y, z = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
    out = SH_C0 * sh[:, 0]
    if m > 1:
        out = out - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] - SH_C1 * x * sh[:, 3]
    if m > 4:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out = (out + SH_C2[0] * xy * sh[:, 4] + SH_C2[1] * yz * sh[:, 5] + SH_C2[2] * (2 * zz - xx - yy) * sh[:, 6]
               + SH_C2[3] * xz * sh[:, 7] + SH_C2[4] * (xx - yy) * sh[:, 8])
        if m > 9:
            out = (out + SH_C3[0] * y * (3 * xx - yy) * sh[:, 9] + SH_C3[1] * xy * z * sh[:, 10]
                   + SH_C3[2] * y * (4 * zz - xx - yy) * sh[:, 11]
                   + SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[:, 12]
                   + SH_C3[4] * x * (4 * zz - xx - yy) * sh[:, 13] + SH_C3[5] * z * (xx - yy) * sh[:, 14]
                   + SH_C3[6] * x * (xx - 3 * yy) * sh[:, 15])
    return torch.clamp(out + 0.5, min=0.0)


def rotmat(q: torch.Tensor) -> torch.Tensor:
    """R(normalize(q)) for q = (w, x, y, z), (N, 3, 3)."""
    q = q / torch.linalg.norm(q, dim=1, keepdim=True)
    w, x, y, z = q.unbind(1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=1).reshape(-1, 3, 3)


def render(params: dict[str, torch.Tensor], camera: Camera, twin: TwinProjection,
           background: np.ndarray | None = None, stats: dict[str, int] | None = None) -> torch.Tensor:
    """The image (H, W, 3) as a differentiable function of the raw parameters (Eq. 3.2–3.6, 4.1); ``twin`` (the
    numpy twin's projection of the same scene) gives the drawn splats, their tile rectangles and depth order.
    ``stats``, if given, receives how often each rule acted: contributions with α clamped at 0.99, pixels that
    stopped, (pixel, splat) pairs skipped for α < 1/255, colour channels clamped at 0 and splats whose Jacobian
    was taken at the clamped point."""
    w_img, h_img = int(camera.width), int(camera.height)
    fx, fy, cx, cy = float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)
    rot_w = torch.tensor(camera.R, dtype=torch.float64)
    t_w = torch.tensor(camera.t, dtype=torch.float64)
    means = params["means"]
    p = means @ rot_w.T + t_w
    z = torch.where(p[:, 2] > NEAR_Z, p[:, 2], torch.ones_like(p[:, 2]))
    tan_x, tan_y = 0.5 * w_img / fx, 0.5 * h_img / fy
    lim_xp, lim_xn = (w_img - cx) / fx + 0.3 * tan_x, cx / fx + 0.3 * tan_x
    lim_yp, lim_yn = (h_img - cy) / fy + 0.3 * tan_y, cy / fy + 0.3 * tan_y
    tx = z * torch.clamp(p[:, 0] / z, -lim_xn, lim_xp)
    ty = z * torch.clamp(p[:, 1] / z, -lim_yn, lim_yp)
    drawn = torch.tensor(twin.radii > 0)
    counts = {"alpha_clamped": 0, "stopped": 0, "alpha_skipped": 0, "colour_clamped": 0, "jacobian_clamped": 0}
    with torch.no_grad():
        off = (p[:, 0] / z < -lim_xn) | (p[:, 0] / z > lim_xp) | (p[:, 1] / z < -lim_yn) | (p[:, 1] / z > lim_yp)
        counts["jacobian_clamped"] = int((off & drawn).sum())
    zero = torch.zeros_like(z)
    jac = torch.stack([torch.stack([fx / z, zero, -fx * tx / (z * z)], 1),
                       torch.stack([zero, fy / z, -fy * ty / (z * z)], 1)], 1)  # (N, 2, 3)
    m = rotmat(params["quats"]) * torch.exp(params["log_scales"])[:, None, :]
    sigma = m @ m.transpose(1, 2)
    t_mat = jac @ rot_w
    cov = t_mat @ sigma @ t_mat.transpose(1, 2)
    a = cov[:, 0, 0] + LOW_PASS
    b = cov[:, 0, 1]
    c = cov[:, 1, 1] + LOW_PASS
    det = a * c - b * b
    conic = torch.stack([c / det, -b / det, a / det], 1)
    mean2d = torch.stack([fx * p[:, 0] / z + cx - 0.5, fy * p[:, 1] / z + cy - 0.5], 1)
    centre = torch.tensor(camera.center, dtype=torch.float64)
    dirs = means - centre
    dirs = dirs / torch.linalg.norm(dirs, dim=1, keepdim=True)
    colors = sh_color(params["sh"], dirs)
    with torch.no_grad():
        counts["colour_clamped"] = int(((colors == 0.0) & drawn[:, None]).sum())
    opac = torch.sigmoid(params["opacity_logits"])

    ys, xs = torch.meshgrid(torch.arange(h_img, dtype=torch.float64), torch.arange(w_img, dtype=torch.float64),
                            indexing="ij")
    tile_x = (torch.arange(w_img) // TILE)[None, :]
    tile_y = (torch.arange(h_img) // TILE)[:, None]
    trans = torch.ones(h_img, w_img, dtype=torch.float64)
    done = torch.zeros(h_img, w_img, dtype=torch.bool)
    img = torch.zeros(h_img, w_img, 3, dtype=torch.float64)
    for k in depth_order(twin):
        r = twin.rects[k]
        in_rect = (tile_x >= int(r[0])) & (tile_x < int(r[2])) & (tile_y >= int(r[1])) & (tile_y < int(r[3]))
        dx = mean2d[k, 0] - xs
        dy = mean2d[k, 1] - ys
        power = -0.5 * (conic[k, 0] * dx * dx + conic[k, 2] * dy * dy) - conic[k, 1] * dx * dy
        alpha = torch.clamp(opac[k] * torch.exp(torch.clamp(power, max=0.0)), max=ALPHA_MAX)
        with torch.no_grad():
            considered = in_rect & ~done & (power <= 0.0)
            passes = considered & (alpha >= ALPHA_MIN)
            stop = passes & (trans * (1.0 - alpha) < T_MIN)
            add = passes & ~stop
            counts["alpha_skipped"] += int((considered & ~passes).sum())
            counts["alpha_clamped"] += int((add & (opac[k] * torch.exp(torch.clamp(power, max=0.0)) > ALPHA_MAX)).sum())
            counts["stopped"] += int(stop.sum())
        weight = torch.where(add, trans * alpha, torch.zeros_like(alpha))
        img = img + weight[:, :, None] * colors[k][None, None, :]
        trans = torch.where(add, trans * (1.0 - alpha), trans)
        done = done | stop
    if stats is not None:
        stats.update(counts)
    if background is not None:
        img = img + trans[:, :, None] * torch.tensor(np.asarray(background, np.float64))[None, None, :]
    return img
