"""The INRIA ``point_cloud.ply`` format: read and write a :class:`~splatpress.scene.GaussianScene`.

Vertex properties in the reference trainer's order: ``x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2
rot_0..3``. ``f_rest`` is channel-major: the R channel's M−1 AC coefficients first, then G, then B.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from splatpress.errors import InputError
from splatpress.io.atomic import atomic_write
from splatpress.scene import GaussianScene

_REQUIRED = (
    ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    + [f"scale_{i}" for i in range(3)]
    + [f"rot_{i}" for i in range(4)]
)


def ply_property_names(sh_degree: int) -> list[str]:
    """Vertex property names in the order the reference trainer writes them."""
    m = (sh_degree + 1) ** 2
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (m - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    return names


def read_ply(path: str | os.PathLike[str]) -> GaussianScene:
    """Read an INRIA 3DGS ``point_cloud.ply`` (SH degree 0–3).

    Raises :class:`InputError` with a one-line message naming the file for every malformed input.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        ply = PlyData.read(str(path))
    except Exception as exc:  # plyfile raises many types on malformed headers and short data
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: not a readable PLY file ({msg})") from None
    try:
        vertex = ply["vertex"]
    except KeyError:
        raise InputError(f"{path}: PLY has no 'vertex' element") from None
    data = vertex.data
    names = list(data.dtype.names or ())
    missing = [p for p in _REQUIRED if p not in names]
    if missing:
        raise InputError(f"{path}: missing vertex properties {', '.join(missing)} (not a 3DGS point_cloud.ply?)")
    rest = sorted(
        (n for n in names if n.startswith("f_rest_")),
        key=lambda n: int(n[7:]) if n[7:].isdigit() else -1,
    )
    if any(not n[7:].isdigit() for n in rest) or [int(n[7:]) for n in rest] != list(range(len(rest))):
        raise InputError(f"{path}: f_rest_* properties are not numbered 0..{len(rest) - 1}")
    m = len(rest) // 3 + 1
    degree = int(round(math.sqrt(m))) - 1
    if len(rest) % 3 or (degree + 1) ** 2 != m or degree > 3:
        raise InputError(f"{path}: {len(rest)} f_rest properties do not match SH degree 0-3 (0, 9, 24 or 45)")
    used = _REQUIRED + rest
    for name in used:
        kind = data.dtype[name]
        if kind.kind != "f" or kind.subdtype is not None:
            raise InputError(f"{path}: property '{name}' has type {kind}, expected float")
    n = len(data)
    if n == 0:
        raise InputError(f"{path}: scene has zero splats")

    def col(name: str) -> np.ndarray:
        return np.asarray(data[name], dtype=np.float32)

    means = np.stack([col("x"), col("y"), col("z")], axis=1)
    log_scales = np.stack([col(f"scale_{i}") for i in range(3)], axis=1)
    quats = np.stack([col(f"rot_{i}") for i in range(4)], axis=1)
    opacity = col("opacity")
    sh = np.empty((n, m, 3), dtype=np.float32)
    for c in range(3):
        sh[:, 0, c] = col(f"f_dc_{c}")
        for k in range(m - 1):
            sh[:, 1 + k, c] = col(f"f_rest_{c * (m - 1) + k}")
    for name, arr in (("position", means), ("scale", log_scales), ("rotation", quats), ("opacity", opacity),
                      ("SH coefficient", sh)):
        bad = ~np.isfinite(arr)
        if bad.any():
            first = int(np.argwhere(bad.reshape(n, -1).any(axis=1))[0, 0])
            raise InputError(f"{path}: non-finite {name} value (NaN or Inf) at splat {first}")
    if np.any(np.all(quats == 0.0, axis=1)):
        first = int(np.argwhere(np.all(quats == 0.0, axis=1))[0, 0])
        raise InputError(f"{path}: zero-length rotation quaternion at splat {first}")
    return GaussianScene(means, log_scales, quats, opacity, sh)


def scene_to_ply_array(scene: GaussianScene) -> np.ndarray:
    """The scene as the structured vertex array the reference trainer writes (normals zero)."""
    names = ply_property_names(scene.sh_degree)
    arr = np.zeros(scene.num_splats, dtype=[(name, "<f4") for name in names])
    m = scene.sh.shape[1]
    for i, axis in enumerate("xyz"):
        arr[axis] = scene.means[:, i]
    for c in range(3):
        arr[f"f_dc_{c}"] = scene.sh[:, 0, c]
        for k in range(m - 1):
            arr[f"f_rest_{c * (m - 1) + k}"] = scene.sh[:, 1 + k, c]
    arr["opacity"] = scene.opacity_logits
    for i in range(3):
        arr[f"scale_{i}"] = scene.log_scales[:, i]
    for i in range(4):
        arr[f"rot_{i}"] = scene.quats[:, i]
    return arr


def write_ply(scene: GaussianScene, path: str | os.PathLike[str]) -> None:
    """Write ``scene`` as a binary little-endian INRIA ``point_cloud.ply``, atomically."""
    element = PlyElement.describe(scene_to_ply_array(scene), "vertex")
    with atomic_write(path) as handle:
        PlyData([element], text=False, byte_order="<").write(handle)
