"""Projection of 3D Gaussians to screen space (thesis Eq. 3.2–3.4; conventions in docs/rendering.md).

Per splat: activations (Eq. 4.1), EWA splatting Σ' = J W Σ Wᵀ Jᵀ with the Jacobian taken at the point clamped
to 1.3·tan(fov/2), +0.3 on the 2D diagonal, the conic (inverse 2D covariance), the screen radius
ceil(3·sqrt(λ_max)), the tile rectangle of the reference ``getRect`` and the view-dependent SH colour of the
reference ``computeColorFromSH``. Computed in float64 and stored as float32, the precision the compositor uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import prange

from splatpress.cameras import Camera
from splatpress.kernels.schedule import block_count, block_range, claimed
from splatpress.scene import GaussianScene
from splatpress.sh import C0, C1, C2, C3

TILE = 16
NEAR_PLANE = 0.2
COV2D_DILATION = 0.3
_BLOCK = 1024  # splats per claimed block


@dataclass
class Projection:
    """Screen-space splats for one camera; splats with ``radii == 0`` are not drawn."""

    means2d: np.ndarray  # (N, 2) float32, pixel centres at integer coordinates
    conics: np.ndarray  # (N, 3) float32 (a, b, c): power = -(a dx² + c dy²)/2 - b dx dy
    radii: np.ndarray  # (N,) int32
    depths: np.ndarray  # (N,) float32, view-space z
    colors: np.ndarray  # (N, 3) float32, SH colour + 0.5 clamped at 0
    opacities: np.ndarray  # (N,) float32
    rects: np.ndarray  # (N, 4) int32 tile rectangle (xmin, ymin, xmax, ymax), max exclusive
    width: int
    height: int

    @property
    def tiles_x(self) -> int:
        return (self.width + TILE - 1) // TILE

    @property
    def tiles_y(self) -> int:
        return (self.height + TILE - 1) // TILE


# The steps of the projection, each an ``inline="always"`` helper that returns its intermediate values: the
# forward kernel here and the backward of :mod:`splatpress.render.project_backward` (which needs those intermediates for
# the chain rule) both call them, so the backward differentiates exactly what is drawn. They take and return flat
# tuples of scalars: nested tuples unpacked in a parallel kernel trip numba's array analysis ("Dimension mismatch").


@numba.njit(cache=True, inline="always")
def sh_value(sh, i, m, c, x, y, z):
    """SH(d)·L of splat i's channel c at the unit direction d = (x, y, z), in the basis order and signs of the
    reference ``computeColorFromSH`` (before its + 0.5 and the clamp at 0)."""
    xx, yy, zz = x * x, y * y, z * z
    xy, yz, xz = x * y, y * z, x * z
    v = C0 * sh[i, 0, c]
    if m > 1:
        v += -C1 * y * sh[i, 1, c] + C1 * z * sh[i, 2, c] - C1 * x * sh[i, 3, c]
    if m > 4:
        v += (
            C2[0] * xy * sh[i, 4, c]
            + C2[1] * yz * sh[i, 5, c]
            + C2[2] * (2.0 * zz - xx - yy) * sh[i, 6, c]
            + C2[3] * xz * sh[i, 7, c]
            + C2[4] * (xx - yy) * sh[i, 8, c]
        )
    if m > 9:
        v += (
            C3[0] * y * (3.0 * xx - yy) * sh[i, 9, c]
            + C3[1] * xy * z * sh[i, 10, c]
            + C3[2] * y * (4.0 * zz - xx - yy) * sh[i, 11, c]
            + C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[i, 12, c]
            + C3[4] * x * (4.0 * zz - xx - yy) * sh[i, 13, c]
            + C3[5] * z * (xx - yy) * sh[i, 14, c]
            + C3[6] * x * (xx - 3.0 * yy) * sh[i, 15, c]
        )
    return v


@numba.njit(cache=True, inline="always")
def sh_color(sh: np.ndarray, i: int, m: int, x: float, y: float, z: float, out: np.ndarray) -> None:
    """computeColorFromSH for splat i at unit direction (x, y, z); writes SH(d)·L + 0.5, clamped at 0, to out[i]."""
    for c in range(3):
        v = sh_value(sh, i, m, c, x, y, z)
        v += 0.5
        out[i, c] = v if v > 0.0 else 0.0


@numba.njit(cache=True, inline="always")
def opacity_of(logit):
    """The activated opacity sigmoid(o)."""
    return 1.0 / (1.0 + math.exp(-float(logit)))


@numba.njit(cache=True, inline="always")
def view_point(R, t, mx, my, mz):
    """The world point (mx, my, mz) in camera coordinates, p = R μ + t."""
    px = R[0, 0] * mx + R[0, 1] * my + R[0, 2] * mz + t[0]
    py = R[1, 0] * mx + R[1, 1] * my + R[1, 2] * mz + t[1]
    pz = R[2, 0] * mx + R[2, 1] * my + R[2, 2] * mz + t[2]
    return px, py, pz


@numba.njit(cache=True, inline="always")
def rotation_scale(quats, log_scales, i):
    """Splat i's factors of Σ = R S Sᵀ Rᵀ (Eq. 4.1): the unit quaternion q̂ = q/|q| (w, x, y, z), |q|, the 9
    entries of R(q̂) row by row and the scales exp(s) (3)."""
    qw, qx, qy, qz = float(quats[i, 0]), float(quats[i, 1]), float(quats[i, 2]), float(quats[i, 3])
    qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    s0 = math.exp(float(log_scales[i, 0]))
    s1 = math.exp(float(log_scales[i, 1]))
    s2 = math.exp(float(log_scales[i, 2]))
    return qw, qx, qy, qz, qn, r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2


@numba.njit(cache=True, inline="always")
def covariance_3d(r00, r01, r02, r10, r11, r12, r20, r21, r22, s0, s1, s2):
    """M = R S (9 entries, row by row) and the six entries (00, 01, 02, 11, 12, 22) of Σ = M Mᵀ."""
    m00, m01, m02 = r00 * s0, r01 * s1, r02 * s2
    m10, m11, m12 = r10 * s0, r11 * s1, r12 * s2
    m20, m21, m22 = r20 * s0, r21 * s1, r22 * s2
    c00 = m00 * m00 + m01 * m01 + m02 * m02
    c01 = m00 * m10 + m01 * m11 + m02 * m12
    c02 = m00 * m20 + m01 * m21 + m02 * m22
    c11 = m10 * m10 + m11 * m11 + m12 * m12
    c12 = m10 * m20 + m11 * m21 + m12 * m22
    c22 = m20 * m20 + m21 * m21 + m22 * m22
    return m00, m01, m02, m10, m11, m12, m20, m21, m22, c00, c01, c02, c11, c12, c22


@numba.njit(cache=True, inline="always")
def jacobian_limits(fx, fy, cx, cy, width, height):
    """The clamp of the Jacobian's point: x/z in [−lim_x_neg, lim_x_pos], y/z in [−lim_y_neg, lim_y_pos]
    (reference: |x/z| ≤ 1.3·tan(fov/2); this is its general form for an off-centre principal point)."""
    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    lim_x_pos = (width - cx) / fx + 0.3 * tan_fovx
    lim_x_neg = cx / fx + 0.3 * tan_fovx
    lim_y_pos = (height - cy) / fy + 0.3 * tan_fovy
    lim_y_neg = cy / fy + 0.3 * tan_fovy
    return lim_x_pos, lim_x_neg, lim_y_pos, lim_y_neg


@numba.njit(cache=True, inline="always")
def ewa_jacobian(px, py, pz, fx, fy, lim_x_pos, lim_x_neg, lim_y_pos, lim_y_neg):
    """The clamped tangents (x/z, y/z) and the non-zero entries (00, 02, 11, 12) of the projection's Jacobian J
    taken at the clamped point (Eq. 3.2)."""
    txz = min(lim_x_pos, max(-lim_x_neg, px / pz))
    tyz = min(lim_y_pos, max(-lim_y_neg, py / pz))
    j00 = fx / pz
    j02 = -fx * txz / pz
    j11 = fy / pz
    j12 = -fy * tyz / pz
    return txz, tyz, j00, j02, j11, j12


@numba.njit(cache=True, inline="always")
def _row_times_covariance(t0, t1, t2, c00, c01, c02, c11, c12, c22):
    """The row (t0, t1, t2) times the symmetric Σ (its entries 00, 01, 02, 11, 12, 22)."""
    return t0 * c00 + t1 * c01 + t2 * c02, t0 * c01 + t1 * c11 + t2 * c12, t0 * c02 + t1 * c12 + t2 * c22


@numba.njit(cache=True, inline="always")
def screen_covariance(R, j00, j02, j11, j12, c00, c01, c02, c11, c12, c22):
    """EWA splatting (Eq. 3.2): T = J W (2×3, 6 entries row by row), the rows U = T₀Σ and V = T₁Σ (3 each), and the
    2D covariance Σ' = T Σ Tᵀ + 0.3·I as (a, b, c) = (Σ'₀₀, Σ'₀₁, Σ'₁₁)."""
    t00 = j00 * R[0, 0] + j02 * R[2, 0]
    t01 = j00 * R[0, 1] + j02 * R[2, 1]
    t02 = j00 * R[0, 2] + j02 * R[2, 2]
    t10 = j11 * R[1, 0] + j12 * R[2, 0]
    t11 = j11 * R[1, 1] + j12 * R[2, 1]
    t12 = j11 * R[1, 2] + j12 * R[2, 2]
    u0, u1, u2 = _row_times_covariance(t00, t01, t02, c00, c01, c02, c11, c12, c22)
    v0, v1, v2 = _row_times_covariance(t10, t11, t12, c00, c01, c02, c11, c12, c22)
    a = u0 * t00 + u1 * t01 + u2 * t02 + COV2D_DILATION
    b = u0 * t10 + u1 * t11 + u2 * t12
    c = v0 * t10 + v1 * t11 + v2 * t12 + COV2D_DILATION
    return t00, t01, t02, t10, t11, t12, u0, u1, u2, v0, v1, v2, a, b, c


@numba.njit(cache=True, inline="always")
def projection_chain(quats, log_scales, i, R, px, py, pz, fx, fy, limits):
    """Splat i's whole chain from its parameters to its 2D covariance, for the camera point (px, py, pz):
    :func:`rotation_scale` → :func:`covariance_3d` (Eq. 4.1) → :func:`ewa_jacobian` → :func:`screen_covariance`
    (Eq. 3.2), their tuples joined into one of 17 + 15 + 6 + 15 values (flat: numba's parallel array analysis
    rejects nested tuples inside ``prange``). The projection keeps (a, b, c), the last three; the backward pass
    (:mod:`splatpress.render.project_backward`) every intermediate, so both use the same operations."""
    rs = rotation_scale(quats, log_scales, i)
    cov = covariance_3d(rs[5], rs[6], rs[7], rs[8], rs[9], rs[10], rs[11], rs[12], rs[13], rs[14], rs[15], rs[16])
    jac = ewa_jacobian(px, py, pz, fx, fy, limits[0], limits[1], limits[2], limits[3])
    screen = screen_covariance(R, jac[2], jac[3], jac[4], jac[5], cov[9], cov[10], cov[11], cov[12], cov[13], cov[14])
    return rs + cov + jac + screen


@numba.njit(parallel=True, cache=True)
def _project_kernel(
    means, log_scales, quats, opacity_logits, sh, R, t, campos, fx, fy, cx, cy, width, height,
    means2d, conics, radii, depths, colors, opacities, rects, lanes,
):
    n = means.shape[0]
    m = sh.shape[1]
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    limits = jacobian_limits(fx, fy, cx, cy, width, height)
    # blocks of splats claimed one at a time by each thread (:mod:`.schedule`): the threads finish together
    next_block = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for b in claimed(next_block, block_count(n, _BLOCK)):
            for i in block_range(b, _BLOCK, n):
                # every output is written here (zeros for a splat that is not drawn), so the caller's arrays
                # need no serial zero-fill
                radii[i] = 0
                opacities[i] = 0.0
                for q in range(4):
                    rects[i, q] = 0
                for q in range(2):
                    means2d[i, q] = 0.0
                for q in range(3):
                    conics[i, q] = 0.0
                    colors[i, q] = 0.0
                mx, my, mz = float(means[i, 0]), float(means[i, 1]), float(means[i, 2])
                px, py, pz = view_point(R, t, mx, my, mz)
                depths[i] = pz
                if pz <= NEAR_PLANE:
                    continue
                # Σ = R S Sᵀ Rᵀ (Eq. 4.1), then EWA (Eq. 3.2) with the Jacobian at the clamped point
                chain = projection_chain(quats, log_scales, i, R, px, py, pz, fx, fy, limits)
                a, b, c = chain[-3], chain[-2], chain[-1]
                det = a * c - b * b
                if det == 0.0:
                    continue
                mid = 0.5 * (a + c)
                lam = mid + math.sqrt(max(0.1, mid * mid - det))
                radius = math.ceil(3.0 * math.sqrt(lam))
                u = fx * px / pz + cx - 0.5
                v = fy * py / pz + cy - 0.5
                xmin = min(tiles_x, max(0, int((u - radius) / TILE)))
                ymin = min(tiles_y, max(0, int((v - radius) / TILE)))
                xmax = min(tiles_x, max(0, int((u + radius + TILE - 1) / TILE)))
                ymax = min(tiles_y, max(0, int((v + radius + TILE - 1) / TILE)))
                if (xmax - xmin) * (ymax - ymin) == 0:
                    continue
                radii[i] = radius
                rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3] = xmin, ymin, xmax, ymax
                means2d[i, 0], means2d[i, 1] = u, v
                conics[i, 0], conics[i, 1], conics[i, 2] = c / det, -b / det, a / det
                opacities[i] = opacity_of(opacity_logits[i])
                dx, dy, dz = mx - campos[0], my - campos[1], mz - campos[2]
                dn = math.sqrt(dx * dx + dy * dy + dz * dz)
                if dn > 0.0:
                    dx, dy, dz = dx / dn, dy / dn, dz / dn
                sh_color(sh, i, m, dx, dy, dz, colors)


def project(scene: GaussianScene, camera: Camera) -> Projection:
    """Project every splat of ``scene`` into ``camera`` (thesis Eq. 3.2–3.4)."""
    n = scene.num_splats
    out = Projection(
        means2d=np.empty((n, 2), np.float32),
        conics=np.empty((n, 3), np.float32),
        radii=np.empty(n, np.int32),
        depths=np.empty(n, np.float32),
        colors=np.empty((n, 3), np.float32),
        opacities=np.empty(n, np.float32),
        rects=np.empty((n, 4), np.int32),
        width=int(camera.width),
        height=int(camera.height),
    )
    _project_kernel(
        scene.means, scene.log_scales, scene.quats, scene.opacity_logits, scene.sh,
        np.ascontiguousarray(camera.R, np.float64), np.ascontiguousarray(camera.t, np.float64),
        np.ascontiguousarray(camera.center, np.float64), float(camera.fx), float(camera.fy), float(camera.cx),
        float(camera.cy), int(camera.width), int(camera.height),
        out.means2d, out.conics, out.radii, out.depths, out.colors, out.opacities, out.rects,
        numba.get_num_threads(),
    )
    return out
