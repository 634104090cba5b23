"""Plain float64 numpy twins of the rasterizer, written straight from the reference semantics.

Mirrors: :func:`splatpress.render.project.project` (``twin_project``), :func:`splatpress.render.binning.bin_tiles`
(``tile_rect``, ``depth_order``) and :func:`splatpress.render.composite.composite` (``twin_composite``).

Nothing here is fast or clever: every step is the textbook formula, so a reader can hold it against the thesis
and the reference 3DGS rasterizer (``preprocessCUDA``, ``computeCov2D``, ``computeColorFromSH``, ``getRect``,
``renderCUDA``):

- activations, Σ = R S Sᵀ Rᵀ (Eq. 4.1);
- EWA projection Σ' = J W Σ Wᵀ Jᵀ (Eq. 3.2) with the Jacobian at the clamped point, +0.3 on the 2D diagonal;
- the 2D Gaussian (Eq. 3.3) as a conic, α = o·G (Eq. 3.4), transmittance (Eq. 3.5) and the composite (Eq. 3.6)
  with the reference's thresholds (α ≤ 0.99, skip α < 1/255, stop before T·(1 − α) < 1e-4);
- colour from real SH with the reference basis order and signs, +0.5, clamped at 0.

The compositing twin is dense: every pixel visits every drawn splat whose tile rect covers the pixel's
tile, in stable depth order. It also records, per pixel, how close any of its threshold decisions came to
flipping, so a float32 implementation can be compared exactly everywhere except where float32 rounding can
legitimately flip a decision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from splatpress.cameras import Camera
from splatpress.scene import GaussianScene

TILE = 16
"""Tile edge in pixels (BLOCK_X = BLOCK_Y = 16)."""
NEAR_Z = 0.2
"""Near cull: a splat with view-space z ≤ 0.2 is not drawn (reference ``in_frustum``)."""
LOW_PASS = 0.3
"""Added to the diagonal of the 2D covariance (reference ``computeCov2D``)."""
ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_MIN = 1e-4

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (
    1.0925484305920792,
    -1.0925484305920792,
    0.31539156525252005,
    -1.0925484305920792,
    0.5462742152960396,
)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)

F32_EPS = float(np.finfo(np.float32).eps)


@dataclass
class TwinProjection:
    """Per-splat screen-space quantities, float64 (int64 for radii and rects).

    ``means2d`` are in the pixel-centre-at-integer frame: μ = f·x/z + c − 0.5. ``conics`` (a, b, c) are the
    inverse 2D covariance with power = −½(a·dx² + c·dy²) − b·dx·dy. ``radii`` is 0 for a splat that is not
    drawn. ``rects`` are tile rects (xmin, ymin, xmax, ymax), max exclusive. ``cov2d`` (Σxx, Σxy, Σyy,
    after the +0.3), ``lambda_max`` and ``valid`` (in front of the near plane with det ≠ 0, whether or not
    the rect is empty) and ``view`` (view-space centres, (N, 3)) are kept for diagnostics.
    """

    means2d: np.ndarray
    conics: np.ndarray
    radii: np.ndarray
    depths: np.ndarray
    colors: np.ndarray
    opacities: np.ndarray
    rects: np.ndarray
    cov2d: np.ndarray
    lambda_max: np.ndarray
    valid: np.ndarray
    view: np.ndarray
    width: int
    height: int


@dataclass
class TwinImage:
    """A composited image, float64: ``rgb`` (H, W, 3) = C + T·bg, ``alpha`` = 1 − T, ``depth`` = Σ T·α·z.

    ``margin`` (H, W) is, per pixel, the smallest relative distance of any threshold decision taken
    there (|255·o·G − 1| for the α test, |T·(1 − α)/1e-4 − 1| for the stop test); ``inf`` where no
    decision was taken.
    """

    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    margin: np.ndarray


# ----------------------------------------------------------------------------------------------------------
# Projection (Eq. 4.1, Eq. 3.2; DESIGN §3)
# ----------------------------------------------------------------------------------------------------------


def quat_to_rotmat(quats: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) from raw quaternions q = (w, x, y, z), normalised first."""
    q = np.asarray(quats, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    rot = np.empty((q.shape[0], 3, 3))
    rot[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    rot[:, 0, 1] = 2.0 * (x * y - w * z)
    rot[:, 0, 2] = 2.0 * (x * z + w * y)
    rot[:, 1, 0] = 2.0 * (x * y + w * z)
    rot[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    rot[:, 1, 2] = 2.0 * (y * z - w * x)
    rot[:, 2, 0] = 2.0 * (x * z - w * y)
    rot[:, 2, 1] = 2.0 * (y * z + w * x)
    rot[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return rot


def covariance_3d(log_scales: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """Σ = R S Sᵀ Rᵀ with S = diag(exp(s)) and R = rot(normalize(q)) (Eq. 4.1), (N, 3, 3)."""
    m = quat_to_rotmat(quats) * np.exp(np.asarray(log_scales, dtype=np.float64))[:, None, :]  # R S
    return m @ np.transpose(m, (0, 2, 1))


def sh_to_color(sh: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """The reference ``computeColorFromSH``: SH(d)·L + 0.5, clamped at 0 (not at 1).

    ``sh`` (N, M, 3), ``dirs`` (N, 3) unit vectors; the degree follows from M.
    """
    sh = np.asarray(sh, dtype=np.float64)
    m = sh.shape[1]
    x, y, z = (dirs[:, i : i + 1] for i in range(3))  # (N, 1) so they broadcast against (N, 3) coefficients
    result = SH_C0 * sh[:, 0]
    if m > 1:
        result = result - SH_C1 * y * sh[:, 1] + SH_C1 * z * sh[:, 2] - SH_C1 * x * sh[:, 3]
    if m > 4:
        xx, yy, zz = x * x, y * y, z * z
        xy, yz, xz = x * y, y * z, x * z
        result = (
            result
            + SH_C2[0] * xy * sh[:, 4]
            + SH_C2[1] * yz * sh[:, 5]
            + SH_C2[2] * (2.0 * zz - xx - yy) * sh[:, 6]
            + SH_C2[3] * xz * sh[:, 7]
            + SH_C2[4] * (xx - yy) * sh[:, 8]
        )
        if m > 9:
            result = (
                result
                + SH_C3[0] * y * (3.0 * xx - yy) * sh[:, 9]
                + SH_C3[1] * xy * z * sh[:, 10]
                + SH_C3[2] * y * (4.0 * zz - xx - yy) * sh[:, 11]
                + SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[:, 12]
                + SH_C3[4] * x * (4.0 * zz - xx - yy) * sh[:, 13]
                + SH_C3[5] * z * (xx - yy) * sh[:, 14]
                + SH_C3[6] * x * (xx - 3.0 * yy) * sh[:, 15]
            )
    return np.maximum(result + 0.5, 0.0)


def tile_grid(width: int, height: int) -> tuple[int, int]:
    """Number of tiles across and down: ((W + 15)/16, (H + 15)/16)."""
    return (width + TILE - 1) // TILE, (height + TILE - 1) // TILE


def tile_rect(means2d: np.ndarray, radii: np.ndarray, width: int, height: int) -> np.ndarray:
    """The reference ``getRect``: (int)((μ − r)/16) ≤ t < (int)((μ + r + 15)/16), each bound clamped to
    [0, grid]. ``(int)`` truncates toward zero, as a C cast does.

    Returns (N, 4) int64 (xmin, ymin, xmax, ymax).
    """
    gx, gy = tile_grid(width, height)
    mu = np.asarray(means2d, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    grid = np.array([gx, gy], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        lo = np.trunc((mu - r[:, None]) / TILE)
        hi = np.trunc((mu + r[:, None] + TILE - 1) / TILE)
    lo = np.clip(np.nan_to_num(lo), 0.0, grid).astype(np.int64)
    hi = np.clip(np.nan_to_num(hi), 0.0, grid).astype(np.int64)
    return np.concatenate([lo, hi], axis=1)


def twin_project(scene: GaussianScene, camera: Camera) -> TwinProjection:
    """Project every splat of ``scene`` for ``camera`` (DESIGN §3; Eq. 3.2).

    - view space p = R·μ + t; not drawn if p.z ≤ 0.2;
    - J at the clamped point: x/z clamped to [−(cx/fx + 0.3·tan_x), (W − cx)/fx + 0.3·tan_x] with
      tan_x = 0.5·W/fx (and likewise for y), i.e. 1.3·tan(fov/2) for a centred camera;
    - Σ2D = J W Σ Wᵀ Jᵀ + 0.3·I; not drawn if det = 0; conic = Σ2D⁻¹;
    - r = ceil(3·sqrt(λ_max)), λ_max = mid + sqrt(max(0.1, mid² − det)), mid = ½(Σxx + Σyy);
    - μ2D = (fx·x/z + cx − 0.5, fy·y/z + cy − 0.5); tile rect by :func:`tile_rect`; not drawn if it is empty;
    - colour from SH at d = normalize(μ − camera centre).
    """
    width, height = int(camera.width), int(camera.height)
    fx, fy, cx, cy = float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)
    view_r = np.asarray(camera.R, dtype=np.float64)
    view_t = np.asarray(camera.t, dtype=np.float64)
    means = scene.means.astype(np.float64)
    n = means.shape[0]

    p = means @ view_r.T + view_t
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    in_front = z > NEAR_Z
    zs = np.where(in_front, z, 1.0)  # culled splats get a harmless depth for the arithmetic below

    tan_x = 0.5 * width / fx
    tan_y = 0.5 * height / fy
    lim_x_pos = (width - cx) / fx + 0.3 * tan_x
    lim_x_neg = cx / fx + 0.3 * tan_x
    lim_y_pos = (height - cy) / fy + 0.3 * tan_y
    lim_y_neg = cy / fy + 0.3 * tan_y
    tx = zs * np.clip(x / zs, -lim_x_neg, lim_x_pos)
    ty = zs * np.clip(y / zs, -lim_y_neg, lim_y_pos)

    jac = np.zeros((n, 2, 3))
    jac[:, 0, 0] = fx / zs
    jac[:, 0, 2] = -fx * tx / (zs * zs)
    jac[:, 1, 1] = fy / zs
    jac[:, 1, 2] = -fy * ty / (zs * zs)

    sigma = covariance_3d(scene.log_scales, scene.quats)
    sigma_view = view_r @ sigma @ view_r.T  # W Σ Wᵀ
    cov = jac @ sigma_view @ np.transpose(jac, (0, 2, 1))  # J W Σ Wᵀ Jᵀ (Eq. 3.2)
    a = cov[:, 0, 0] + LOW_PASS
    b = cov[:, 0, 1]
    c = cov[:, 1, 1] + LOW_PASS

    det = a * c - b * b
    ok = in_front & (det != 0.0)
    det_safe = np.where(ok, det, 1.0)
    conics = np.stack([c / det_safe, -b / det_safe, a / det_safe], axis=1)
    mid = 0.5 * (a + c)
    lambda_max = mid + np.sqrt(np.maximum(0.1, mid * mid - det))
    radii = np.ceil(3.0 * np.sqrt(lambda_max))

    means2d = np.stack([fx * x / zs + cx - 0.5, fy * y / zs + cy - 0.5], axis=1)
    rects = tile_rect(means2d, np.where(ok, radii, 0.0), width, height)
    area = (rects[:, 2] - rects[:, 0]) * (rects[:, 3] - rects[:, 1])
    drawn = ok & (area > 0)
    radii = np.where(drawn, radii, 0.0).astype(np.int64)
    rects[~drawn] = 0

    dirs = means - camera.center[None, :]
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    colors = sh_to_color(scene.sh, dirs)
    opacities = 1.0 / (1.0 + np.exp(-scene.opacity_logits.astype(np.float64)))

    return TwinProjection(
        means2d=means2d,
        conics=conics,
        radii=radii,
        depths=z.copy(),
        colors=colors,
        opacities=opacities,
        rects=rects,
        cov2d=np.stack([a, b, c], axis=1),
        lambda_max=lambda_max,
        valid=ok,
        view=p,
        width=width,
        height=height,
    )


# ----------------------------------------------------------------------------------------------------------
# Compositing (Eq. 3.3–3.6; DESIGN §3)
# ----------------------------------------------------------------------------------------------------------


def depth_order(proj) -> np.ndarray:
    """Indices of the drawn splats (radius > 0) front to back. The reference sorts float32 depth keys with a
    stable sort, so equal keys keep splat-index order; so do we."""
    radii = np.asarray(proj.radii)
    keys = np.asarray(proj.depths).astype(np.float32)
    index = np.arange(radii.shape[0])
    order = np.lexsort((index, keys))
    return order[radii[order] > 0]


def twin_composite(
    proj, width: int, height: int, background: np.ndarray | None = None, dtype: type = np.float64
) -> TwinImage:
    """Dense front-to-back compositing (Eq. 3.4–3.6) of a projection (a :class:`TwinProjection` or
    anything with the same fields: means2d, conics, opacities, colors, depths, radii, rects).

    Per pixel (px, py), over the drawn splats whose tile rect covers the pixel's tile, in :func:`depth_order`:
    dx = μx − px, dy = μy − py; power = −½(a·dx² + c·dy²) − b·dx·dy; skip if power > 0;
    α = min(0.99, o·exp(power)); skip if α < 1/255; stop (before this splat) if T·(1 − α) < 1e-4;
    else C += T·α·c, D += T·α·z, T ← T·(1 − α). Result: rgb = C + T·bg, alpha = 1 − T, depth = D.

    Vectorised over the pixels of each splat's rect, which is the same set of (pixel, splat) pairs.
    ``dtype=np.float32`` evaluates the same steps in single precision (to size the float32 rounding bands);
    the reference semantics are float64.
    """
    f = np.dtype(dtype).type
    bg = np.zeros(3, dtype=f) if background is None else np.asarray(background, dtype=f).reshape(3)
    means2d = np.asarray(proj.means2d, dtype=f)
    conics = np.asarray(proj.conics, dtype=f)
    opac = np.asarray(proj.opacities, dtype=f)
    colors = np.asarray(proj.colors, dtype=f)
    depths = np.asarray(proj.depths, dtype=f)
    rects = np.asarray(proj.rects, dtype=np.int64)
    alpha_max, alpha_min, t_min = f(ALPHA_MAX), f(ALPHA_MIN), f(T_MIN)

    color = np.zeros((height, width, 3), dtype=f)
    depth = np.zeros((height, width), dtype=f)
    trans = np.ones((height, width), dtype=f)
    done = np.zeros((height, width), dtype=bool)
    margin = np.full((height, width), np.inf)

    for k in depth_order(proj):
        x0, y0 = rects[k, 0] * TILE, rects[k, 1] * TILE
        x1, y1 = min(rects[k, 2] * TILE, width), min(rects[k, 3] * TILE, height)
        if x1 <= x0 or y1 <= y0:
            continue
        dx = means2d[k, 0] - np.arange(x0, x1).astype(f)[None, :]
        dy = means2d[k, 1] - np.arange(y0, y1).astype(f)[:, None]
        ca, cb, cc = conics[k]
        power = f(-0.5) * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
        raw = opac[k] * np.exp(np.minimum(power, f(0.0)))
        alpha = np.minimum(alpha_max, raw)

        sl = (slice(y0, y1), slice(x0, x1))
        t_reg = trans[sl]
        considered = ~done[sl] & (power <= 0.0)
        passes = considered & (alpha >= alpha_min)
        test_t = t_reg * (f(1.0) - alpha)
        stop = passes & (test_t < t_min)
        add = passes & ~stop

        m_reg = margin[sl]
        np.minimum(m_reg, np.where(considered, np.abs(raw / ALPHA_MIN - 1.0), np.inf), out=m_reg)
        np.minimum(m_reg, np.where(passes, np.abs(test_t / T_MIN - 1.0), np.inf), out=m_reg)

        weight = np.where(add, t_reg * alpha, f(0.0))
        color[sl] += weight[:, :, None] * colors[k][None, None, :]
        depth[sl] += weight * depths[k]
        trans[sl] = np.where(add, test_t, t_reg)
        done[sl] |= stop

    return TwinImage(rgb=color + trans[:, :, None] * bg, alpha=f(1.0) - trans, depth=depth, margin=margin)


def trace_pixel(proj, px: int, py: int, limit: int = 40) -> list[str]:
    """The compositing decisions at pixel (px, py), for failure messages: one line per splat that passes the
    α test (added, or the one compositing stops at), in depth order, and a count of those skipped."""
    lines: list[str] = []
    skipped = 0
    trans = 1.0
    tx, ty = px // TILE, py // TILE
    rects = np.asarray(proj.rects)
    for k in depth_order(proj):
        r = rects[k]
        if not (r[0] <= tx < r[2] and r[1] <= ty < r[3]):
            continue
        dx = float(proj.means2d[k, 0]) - px
        dy = float(proj.means2d[k, 1]) - py
        ca, cb, cc = (float(v) for v in proj.conics[k])
        power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
        alpha = min(ALPHA_MAX, float(proj.opacities[k]) * math.exp(min(power, 0.0)))
        if power > 0.0 or alpha < ALPHA_MIN:
            skipped += 1
            continue
        action = "stop" if trans * (1.0 - alpha) < T_MIN else "add"
        if len(lines) < limit:
            lines.append(f"splat {k}: z={float(proj.depths[k]):.9g} power={power:.9g} alpha={alpha:.9g} "
                         f"T={trans:.9g} -> {action}")
        if action == "stop":
            break
        trans *= 1.0 - alpha
    lines.append(f"({skipped} binned splats skipped by power > 0 or alpha < 1/255; final T={trans:.9g})")
    return lines


# ----------------------------------------------------------------------------------------------------------
# Where float32 may legitimately disagree
# ----------------------------------------------------------------------------------------------------------


@dataclass
class Float32Bounds:
    """Per-splat bounds on how far a float32 evaluation of :func:`twin_project` can drift from float64.

    ``mean`` (N, 2) and ``depth`` (N,) are absolute (pixels, view units); ``conic`` (N,) is relative to
    max(|a|, |c|); ``radius_ambiguous`` and ``rect_ambiguous`` mark splats whose integer radius or tile rect
    lies within such a drift of a rounding boundary, where float32 and float64 may legitimately differ.
    """

    mean: np.ndarray
    depth: np.ndarray
    conic: np.ndarray
    radius_ambiguous: np.ndarray
    rect_ambiguous: np.ndarray


def float32_bounds(proj: TwinProjection, scene: GaussianScene, camera: Camera, safety: float = 8.0
                   ) -> Float32Bounds:
    """First-order float32 error bounds (ε = 2⁻²³), times ``safety`` for the number of rounded steps.

    - view space p = R·μ + t carries ~ε·(|μ| + |t|); it reaches μ2D = f·x/z + c − 0.5 magnified by
      f·(1 + |x/z| + |y/z|)/z, plus ~ε·(|c| + |μ2D|) for the last additions;
    - the conic inherits the 2D covariance's absolute error ~ε·λ_max, i.e. a relative error ~ε·κ with
      κ = λ_max/λ_min the covariance's condition number;
    - v = 3·sqrt(λ_max): mid² − det loses ~ε·mid² to cancellation, which sqrt(max(0.1, ·)) turns into
      ~ε·mid²/sqrt(max(0.1, mid² − det)); a radius is ambiguous if v is that close to an integer;
    - a rect is ambiguous if its radius is, or if (μ − r)/16 or (μ + r + 15)/16 is within the μ bound
      (over 16) of an integer in [0, grid].
    """
    eps = F32_EPS
    p = proj.view
    z = np.where(proj.valid, p[:, 2], 1.0)
    reach = np.linalg.norm(scene.means.astype(np.float64), axis=1) + float(np.linalg.norm(camera.t))
    slope = 1.0 + np.abs(p[:, 0] / z) + np.abs(p[:, 1] / z)
    mean = np.empty((p.shape[0], 2))
    for axis, f, c0 in ((0, float(camera.fx), float(camera.cx)), (1, float(camera.fy), float(camera.cy))):
        mean[:, axis] = safety * eps * (f * reach * slope / z + abs(c0) + np.abs(proj.means2d[:, axis]) + 1.0)
    depth = safety * eps * (reach + np.abs(p[:, 2]))

    a, b, c = proj.cov2d[:, 0], proj.cov2d[:, 1], proj.cov2d[:, 2]
    mid = 0.5 * (a + c)
    det = a * c - b * b
    lambda_min = np.maximum(mid - np.sqrt(np.maximum(mid * mid - det, 0.0)), 1e-300)
    kappa = proj.lambda_max / lambda_min
    conic = safety * eps * kappa

    disc = np.maximum(0.1, mid * mid - det)
    d_lambda = safety * eps * (proj.lambda_max + (mid * mid + np.abs(det)) / (2.0 * np.sqrt(disc)))
    v = 3.0 * np.sqrt(proj.lambda_max)
    dv = 3.0 * d_lambda / (2.0 * np.sqrt(proj.lambda_max)) + safety * eps * v
    radius_amb = proj.valid & (np.abs(v - np.round(v)) <= dv)

    gx, gy = tile_grid(proj.width, proj.height)
    r = np.ceil(v)
    rect_amb = radius_amb.copy()
    for axis, grid in ((0, gx), (1, gy)):
        mu = proj.means2d[:, axis]
        for bound in ((mu - r) / TILE, (mu + r + TILE - 1) / TILE):
            nearest = np.round(bound)
            rect_amb |= (np.abs(bound - nearest) <= mean[:, axis] / TILE) & (nearest >= 0) & (nearest <= grid)
    rect_amb &= proj.valid
    return Float32Bounds(
        mean=mean, depth=depth, conic=conic, radius_ambiguous=radius_amb, rect_ambiguous=rect_amb
    )
