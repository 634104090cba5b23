"""The file formats the encoder can write, each with its own quantization: ``.splatpress`` (our codec), SPZ and PLY.

The encoder (:mod:`splatpress.encoder`) runs the same steps for each, but quantizes the way the chosen format
will, so that compaction and the final colour refit see what the viewer will show, and it skips the steps that
cannot make that format smaller (SH compaction leaves a PLY's size unchanged: every coefficient is a float32).

A target answers four questions: the bytes a scene would take (:meth:`Target.size`), the scene with some
attribute classes quantized and read back (:meth:`Target.quantize`; classes as :func:`splatpress.codec.quantize.
round_trip` names them), the file itself with its decoded scene (:meth:`Target.write`), and its bytes by
attribute class where the format keeps them apart (:meth:`Target.class_bytes`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from splatpress.cameras import Camera
from splatpress.codec import octree, spz
from splatpress.codec.files import class_sizes
from splatpress.codec.params import CodecParams
from splatpress.codec.quantize import round_trip
from splatpress.codec.scene_codec import FrameMemo, encode_scene, geometry_stream_bytes, splat_classes
from splatpress.codec.symmetry import nearest_identity, rewritten
from splatpress.io.ply import ply_bytes
from splatpress.scene import GaussianScene

#: Output suffix → format name; any other suffix is a ``.splatpress`` file.
SUFFIXES = {".spz": "spz", ".ply": "ply"}


@dataclass
class Written:
    """A file a target wrote: its bytes and the scene a reader will decode from them."""

    data: bytes
    decoded: GaussianScene
    class_bytes: dict[str, int] = field(default_factory=dict)


def positions_key(scene: GaussianScene) -> bytes:
    """A digest of the splats' positions (in order)."""
    return hashlib.blake2b(np.ascontiguousarray(scene.means).tobytes(), digest_size=16).digest()


def format_of(path: str | Path) -> str:
    """``spz``, ``ply`` or ``splatpress``, from the output's suffix."""
    return SUFFIXES.get(Path(path).suffix.lower(), "splatpress")


@dataclass
class SplatpressTarget:
    """Our codec (thesis chapter 8): octree positions, Eq. 8.2 quantization, zstd."""

    position_cameras: Sequence[Camera] | None = None
    params: CodecParams = field(default_factory=CodecParams)
    carry_cameras: Sequence[Camera] | None = None
    iteration: int | None = None
    #: The header's background flag (:mod:`splatpress.background`).
    white_background: bool = False
    name: str = "splatpress"
    compacts: bool = True
    #: Whether the format's quantization is coarse enough that, without compaction, the scene is still quantized
    #: before the final colour refit (ours: no, as the thesis's encoder; SPZ: yes, its 4-bit AC costs dB).
    coarse: bool = False
    input_step: str = "input (codec alone)"
    final_step: str = "serialize + entropy coding (positions quantized)"
    #: Each splat's importance for a scene (:mod:`splatpress.codec.precision`), or None: one precision class.
    importance: Callable[[GaussianScene], np.ndarray] | None = None
    _measured: tuple[bytes, np.ndarray] | None = field(default=None, init=False, repr=False, compare=False)
    #: With ``fundamental_zone="auto"``, what :meth:`prepare` measured: the rotation and scale bytes of each
    #: writing, and the one chosen.
    rotation_writing: dict = field(default_factory=dict, init=False, compare=False)
    #: The streams of the last encode: a step that changed a few attributes codes only those again.
    _frames: FrameMemo = field(default_factory=FrameMemo, init=False, repr=False, compare=False)

    @property
    def ac_pf(self) -> float:
        return self.params.ac_pf

    def prepare(self, scene: GaussianScene) -> GaussianScene:
        """The input scene as the encoder works on it: as given, or each splat written nearest the identity of the
        rotations that give it (:mod:`~splatpress.codec.symmetry`), the same Gaussians, as
        ``params.fundamental_zone`` says. With ``auto``, the writing whose rotation and scale streams (the integers
        the choice changes) the codec codes smaller on this scene at one precision class, as given where they tie
        (:func:`~splatpress.codec.scene_codec.geometry_stream_bytes`); :attr:`rotation_writing` keeps both sizes
        for the report."""
        choice = self.params.fundamental_zone
        if choice == "off":
            return scene
        zone = nearest_identity(scene.quats, scene.log_scales)
        if choice == "auto":
            cost = geometry_stream_bytes(scene, [(scene.quats, scene.log_scales), zone], self.position_cameras,
                                         self.params)
            self.rotation_writing = {"as given": cost[0], "nearest the identity": cost[1],
                                     "chosen": "nearest the identity" if cost[1] < cost[0] else "as given"}
            if cost[1] >= cost[0]:
                return scene
        return rewritten(scene, *zone)

    def scene_importance(self, scene: GaussianScene) -> np.ndarray | None:
        """:attr:`importance` of ``scene``, measured once per set of splat positions. Culling changes that set; the
        fits and the quantization never move a splat, so the classes stay fixed while the encoder quantizes and
        refits the culled scene, and what the final colour fit sees is what the file holds."""
        if self.importance is None or self.params.precision_classes == 1:
            return None
        key = positions_key(scene)
        if self._measured is None or self._measured[0] != key:
            self._measured = (key, np.asarray(self.importance(scene), np.float64))
        return self._measured[1]

    def size(self, scene: GaussianScene) -> int:
        return len(encode_scene(scene, self.position_cameras, self.params, carry_cameras=self.carry_cameras,
                                importance=self.scene_importance(scene), memo=self._frames).data)

    def quantize(self, scene: GaussianScene, classes: tuple[str, ...]) -> GaussianScene:
        return round_trip(scene, self.params, classes,
                          splat_classes(self.scene_importance(scene), self.params))

    def write(self, scene: GaussianScene):
        """The :class:`~splatpress.codec.scene_codec.Encoded` file (its header, bytes and decoded scene)."""
        return encode_scene(scene, self.position_cameras, self.params, iteration=self.iteration,
                            carry_cameras=self.carry_cameras, white_background=self.white_background,
                            importance=self.scene_importance(scene), memo=self._frames)

    def class_bytes(self, written) -> dict[str, int]:
        return {cls: int(sizes[1] if sizes[1] is not None else sizes[0])
                for cls, sizes in class_sizes(written.header).items()}

    def stream_coders(self, written) -> dict[str, str]:
        """Each stream's coder in the file: ``context`` or ``zstd`` (the smaller, by default)."""
        return written.header.stream_coders()


#: The SPZ target's SH bits (degrees 1, 2, 3): the reference's 5 bits of degree 1 at every degree. Its 4 bits at
#: degrees 2 and 3 cost more dB per byte saved than the positions' last bits and culling do
#: (``benchmarks/spz_precision.py`` measures each choice); 5 bits keep the zero bucket of the reference's degree 1,
#: which compaction already zeroes to, so compaction is unchanged.
SPZ_SH_BITS = (5, 5, 5)
#: The SPZ target's position rule: the largest rounding error at most this many pixels for the median splat.
SPZ_PIXEL_ERROR = 0.5


@dataclass
class SpzTarget:
    """Niantic's SPZ (:mod:`splatpress.codec.spz`): what Spark, SuperSplat and splat-transform read.

    Two quantizations are the writer's to choose (every reader honours them), and the target chooses them for the
    scene: the positions' fractional bits from ``position_cameras`` (:meth:`fractional_bits`: at most
    ``pixel_error`` pixels of error for the median splat, at the cameras' focal length and that splat's distance
    to its nearest camera; the reference's 12 bits without cameras or with ``pixel_error`` None) and the SH bits
    of each degree (``sh_bits``). :meth:`reference` writes as the reference library does.
    """

    version: int = spz.DEFAULT_VERSION
    position_cameras: Sequence[Camera] | None = None
    sh_bits: tuple[int, int, int] = SPZ_SH_BITS
    pixel_error: float | None = SPZ_PIXEL_ERROR
    name: str = "spz"
    compacts: bool = True
    coarse: bool = True
    input_step: str = "input (written as SPZ)"

    @classmethod
    def reference(cls, version: int = spz.DEFAULT_VERSION) -> SpzTarget:
        """The reference library's quantization: 12 fractional bits, SH at 5, 4 and 4 bits."""
        return cls(version, None, spz.REFERENCE_SH_BITS, None)

    @property
    def ac_pf(self) -> float:
        """The PF whose zero bucket compaction forces to zero: the largest |v| that every degree writes as the
        zero byte (:func:`splatpress.codec.spz.sh_zero_threshold`) is 0.5/PF."""
        return 0.5 / spz.sh_zero_threshold(self.sh_bits)

    @property
    def final_step(self) -> str:
        return f"write SPZ v{self.version} (positions quantized)"

    def median_view(self, scene: GaussianScene) -> tuple[float, float] | None:
        """(distance, focal): the median splat's distance to its nearest camera and the cameras' median focal
        length in pixels, what the position rule sees; None without cameras or splats."""
        if not self.position_cameras or scene.num_splats == 0:
            return None
        centres = np.array([cam.center for cam in self.position_cameras], dtype=np.float64)
        distance = float(np.median(octree.nearest_camera_distance(scene.means, centres)))
        return distance, float(np.median([0.5 * (cam.fx + cam.fy) for cam in self.position_cameras]))

    def fractional_bits(self, scene: GaussianScene) -> int:
        """The positions' fractional bits for ``scene`` (:func:`splatpress.codec.spz.pixel_bits` at
        :meth:`median_view`)."""
        view = self.median_view(scene) if self.pixel_error is not None else None
        return spz.FRACTIONAL_BITS if view is None else spz.pixel_bits(*view, self.pixel_error)

    def prepare(self, scene: GaussianScene) -> GaussianScene:
        """The scene as given (SPZ's quaternion code is its own)."""
        return scene

    def size(self, scene: GaussianScene) -> int:
        return spz.encoded_size(scene, self.version, self.fractional_bits(scene), self.sh_bits)

    def quantize(self, scene: GaussianScene, classes: tuple[str, ...]) -> GaussianScene:
        """``scene`` with the named classes as SPZ stores them (positions stay: they are quantized once, at the
        end, as the octree does for our codec)."""
        q = spz.spz_round_trip(scene, self.version, self.sh_bits)
        log_scales, quats, logits, sh = scene.log_scales, scene.quats, scene.opacity_logits, scene.sh.copy()
        for cls in classes:
            if cls == "scale":
                log_scales = q.log_scales
            elif cls == "opacity":
                logits = q.opacity_logits
            elif cls == "rotation":
                quats = q.quats
            elif cls == "dc":
                sh[:, 0] = q.sh[:, 0]
            elif cls == "ac":
                sh[:, 1:] = q.sh[:, 1:]
            else:
                raise ValueError(f"unknown attribute class {cls!r}")
        return GaussianScene(scene.means, log_scales, quats, logits, sh)

    def write(self, scene: GaussianScene) -> Written:
        data = spz.encode_spz(scene, self.version, fractional_bits=self.fractional_bits(scene), sh_bits=self.sh_bits)
        return Written(data, spz.decode_spz(data)[0])

    def class_bytes(self, written: Written) -> dict[str, int]:
        return {}  # one gzip stream (v2, v3); v4's streams are listed by ``splatpress info``


@dataclass
class PlyTarget:
    """The INRIA ``point_cloud.ply``: float32, read by every viewer; culling is what makes it smaller."""

    name: str = "ply"
    compacts: bool = False
    coarse: bool = False
    ac_pf: float = 0.0
    input_step: str = "input (written as PLY)"
    final_step: str = "write PLY (float32)"

    def prepare(self, scene: GaussianScene) -> GaussianScene:
        """The scene as given: a ``.ply`` keeps the model's own values."""
        return scene

    def size(self, scene: GaussianScene) -> int:
        return len(ply_bytes(scene))

    def quantize(self, scene: GaussianScene, classes: tuple[str, ...]) -> GaussianScene:
        return scene

    def write(self, scene: GaussianScene) -> Written:
        return Written(ply_bytes(scene), scene)

    def class_bytes(self, written: Written) -> dict[str, int]:
        return {}
