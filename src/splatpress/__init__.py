"""splatpress: post-training compression of 3D Gaussian Splatting scenes (Ramlot 2024)."""

from splatpress.cameras import Camera, look_at, orbit_cameras
from splatpress.errors import InputError, SplatpressError
from splatpress.io.ply import read_ply, write_ply
from splatpress.scene import GaussianScene

__version__ = "0.1.0"

__all__ = [
    "Camera",
    "GaussianScene",
    "InputError",
    "SplatpressError",
    "look_at",
    "orbit_cameras",
    "read_ply",
    "write_ply",
    "__version__",
]
