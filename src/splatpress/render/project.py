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
from splatpress.kernels.schedule import claim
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


@numba.njit(cache=True, inline="always")
def _sh_color(sh: np.ndarray, i: int, m: int, x: float, y: float, z: float, out: np.ndarray) -> None:
    """computeColorFromSH for splat i at unit direction (x, y, z); writes SH(d)·L + 0.5, clamped at 0, to out[i]."""
    xx, yy, zz = x * x, y * y, z * z
    xy, yz, xz = x * y, y * z, x * z
    for c in range(3):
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
        v += 0.5
        out[i, c] = v if v > 0.0 else 0.0


@numba.njit(parallel=True, cache=True)
def _project_kernel(
    means, log_scales, quats, opacity_logits, sh, R, t, campos, fx, fy, cx, cy, width, height,
    means2d, conics, radii, depths, colors, opacities, rects, lanes,
):
    n = means.shape[0]
    m = sh.shape[1]
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    # Jacobian clamp (reference: |x/z| <= 1.3 tan(fov/2); the general form for an off-centre principal point)
    lim_x_pos = (width - cx) / fx + 0.3 * tan_fovx
    lim_x_neg = cx / fx + 0.3 * tan_fovx
    lim_y_pos = (height - cy) / fy + 0.3 * tan_fovy
    lim_y_neg = cy / fy + 0.3 * tan_fovy
    # blocks of splats claimed one at a time by each thread (:mod:`.schedule`): the threads finish together
    n_blocks = (n + _BLOCK - 1) // _BLOCK
    next_block = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            b = claim(next_block)
            if b >= n_blocks:
                break
            for i in range(b * _BLOCK, min(n, (b + 1) * _BLOCK)):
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
                px = R[0, 0] * mx + R[0, 1] * my + R[0, 2] * mz + t[0]
                py = R[1, 0] * mx + R[1, 1] * my + R[1, 2] * mz + t[1]
                pz = R[2, 0] * mx + R[2, 1] * my + R[2, 2] * mz + t[2]
                depths[i] = pz
                if pz <= NEAR_PLANE:
                    continue
                # 3D covariance Σ = R S Sᵀ Rᵀ (Eq. 4.1)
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
                m00, m01, m02 = r00 * s0, r01 * s1, r02 * s2
                m10, m11, m12 = r10 * s0, r11 * s1, r12 * s2
                m20, m21, m22 = r20 * s0, r21 * s1, r22 * s2
                c00 = m00 * m00 + m01 * m01 + m02 * m02
                c01 = m00 * m10 + m01 * m11 + m02 * m12
                c02 = m00 * m20 + m01 * m21 + m02 * m22
                c11 = m10 * m10 + m11 * m11 + m12 * m12
                c12 = m10 * m20 + m11 * m21 + m12 * m22
                c22 = m20 * m20 + m21 * m21 + m22 * m22
                # EWA (Eq. 3.2): Jacobian at the clamped point
                txz = min(lim_x_pos, max(-lim_x_neg, px / pz))
                tyz = min(lim_y_pos, max(-lim_y_neg, py / pz))
                j00 = fx / pz
                j02 = -fx * txz / pz
                j11 = fy / pz
                j12 = -fy * tyz / pz
                # T = J W (2x3)
                t00 = j00 * R[0, 0] + j02 * R[2, 0]
                t01 = j00 * R[0, 1] + j02 * R[2, 1]
                t02 = j00 * R[0, 2] + j02 * R[2, 2]
                t10 = j11 * R[1, 0] + j12 * R[2, 0]
                t11 = j11 * R[1, 1] + j12 * R[2, 1]
                t12 = j11 * R[1, 2] + j12 * R[2, 2]
                # cov2d = T Σ Tᵀ
                u0 = t00 * c00 + t01 * c01 + t02 * c02
                u1 = t00 * c01 + t01 * c11 + t02 * c12
                u2 = t00 * c02 + t01 * c12 + t02 * c22
                v0 = t10 * c00 + t11 * c01 + t12 * c02
                v1 = t10 * c01 + t11 * c11 + t12 * c12
                v2 = t10 * c02 + t11 * c12 + t12 * c22
                a = u0 * t00 + u1 * t01 + u2 * t02 + COV2D_DILATION
                b = u0 * t10 + u1 * t11 + u2 * t12
                c = v0 * t10 + v1 * t11 + v2 * t12 + COV2D_DILATION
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
                rects[i, 0] = xmin
                rects[i, 1] = ymin
                rects[i, 2] = xmax
                rects[i, 3] = ymax
                means2d[i, 0] = u
                means2d[i, 1] = v
                conics[i, 0] = c / det
                conics[i, 1] = -b / det
                conics[i, 2] = a / det
                opacities[i] = 1.0 / (1.0 + math.exp(-float(opacity_logits[i])))
                dx, dy, dz = mx - campos[0], my - campos[1], mz - campos[2]
                dn = math.sqrt(dx * dx + dy * dy + dz * dz)
                if dn > 0.0:
                    dx, dy, dz = dx / dn, dy / dn, dz / dn
                _sh_color(sh, i, m, dx, dy, dz, colors)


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
