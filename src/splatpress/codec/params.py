"""The codec's hyperparameters: one precision factor PF per attribute (thesis 8.1, Eq. 8.1 and 8.2).

The factors spread the file's bits over the attributes by equal slope: a set of quantizers spends its bits best
when the last bit saved in each costs the images the same distortion (the Lagrangian condition of Shoham and
Gersho, "Efficient bit allocation for an arbitrary set of quantizers"). ``benchmarks/bit_allocation.py`` measures
the bits each attribute's step saves against the test dB it costs, on the trained fixtures' culled scenes and on
the codec alone: the positions and the DC save bits most cheaply, opacity and rotation least, so the positions and
the DC are coarser and the opacity finer than each attribute's quantization alone would suggest
(``benchmarks/codec.py``), and the benchmark's whole encodes hold the test PSNR at the factors below. The position
PF, 4·10⁻⁴, is coarser than the thesis's 3·10⁻⁵: a leaf centre is within γ_j = PF·l_j of the splat, which a
camera of focal length f pixels sees as at most f·PF pixels (0.67 px for a 1920-pixel-wide view with a 60° field
of view), and the thesis's value spends more bytes per splat on an error the cameras do not resolve. Rotation PF
64 and scale PF 16 (the thesis does not give its values) are chosen the same way. The lighting coefficients are
coded in YCoCg, the colour model of the energy compaction, in which more AC coefficients quantize to zero at a
matched error. Their AC PF depends on whether the encoder compacted them (:meth:`CodecParams.for_lighting`):
compaction zeroes most exactly and fits the rest knowing the step, where the training's dense coefficients each
carry their rounding into the images, so lighting that is not compacted takes a finer step. The opacity boost
defaults to 0: the thesis's b = 0.33 was tuned after culling, and on an unculled scene it costs more than it saves
(``benchmarks/codec.py``).

Importance-aware precision (:mod:`splatpress.codec.precision`) coarsens every attribute of the splats that show
least, in three further classes, each doubling the step (and γ_j of the positions); the splats whose importance
reaches 0.4 of the mean splat's keep the full precision. The fraction and the attributes are chosen with
``benchmarks/precision.py`` and ``benchmarks/bit_allocation.py`` on the fixtures' test views. The classes need an
importance per splat, so they apply where the encoder has cameras to measure it; elsewhere every splat is in
class 0.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from splatpress.codec.precision import MAX_CLASSES
from splatpress.defaults import AC_PF, DENSE_AC_PF

COLOUR_SPACES = ("rgb", "ycocg")
#: Stream coders (:func:`splatpress.codec.scene_codec.encode_scene`): per stream the smaller of zstd and the
#: context coder (a version 3 file), zstd only (what decoders before version 3 read), or the context coder
#: wherever its code is shorter than the stream's bytes.
CODERS = ("auto", "zstd", "context")
#: How the encoder writes the rotations (:attr:`CodecParams.fundamental_zone`): as given, nearest the identity of the
#: 24 writings (:mod:`.symmetry`), or whichever codes the input's rotation and scale streams smaller.
ZONE_CHOICES = ("off", "on", "auto")
#: The attributes whose precision a splat's class may coarsen. ``position`` doubles γ_j of Eq. 8.1 per class: the
#: octree's leaves carry it, so the file needs no class for it.
PRECISION_ATTRIBUTES = ("position", "scale", "opacity", "rotation", "dc", "ac")

#: No cameras: the distance l_j^min of Eq. 8.1 is replaced by max(R, |μ_j − m|), with m the per-axis median of
#: the centres and R this percentile of the centres' distances to m (see :func:`splatpress.codec.octree.gamma`).
EXTENT_PERCENTILE = 90.0


@dataclass(frozen=True)
class CodecParams:
    """Precision factors and switches of the quantizer.

    - ``position_pf``: PF of Eq. 8.1, γ_j = PF·l_j^min, l_j^min the distance of splat j to its nearest camera;
    - ``scale_pf``, ``opacity_pf``, ``rotation_pf``, ``dc_pf``, ``ac_pf``: PF of Eq. 8.2, q(x) = ⌊½ + x·PF⌋, for the
      log-scales, the opacity sigmoid(o), the quaternion's x, y, z (w ≥ 0 dropped), the DC and the AC lighting
      coefficients (in ``colour_space``); ``ac_pf`` is for compacted lighting, ``dense_ac_pf`` for lighting the
      encoder does not compact (:meth:`for_lighting`);
    - ``opacity_boost``: b of 8.2.3, opacity reconstructed as (q + b)/PF;
    - ``dc_differential``: DC coefficients coded as differences along the octree order (8.2.1);
    - ``precision_classes``: K of :mod:`.precision` (1: every splat at the PFs above), applied to the attributes in
      ``precision_attributes``, the splats whose importance reaches ``full_precision_fraction`` of the mean
      splat's in class 0;
    - ``coder``: one of :data:`CODERS`, how the streams are entropy-coded (the decoded scene is the same);
    - ``fundamental_zone``: one of :data:`ZONE_CHOICES`, how the encoder writes each splat's rotation before it
      quantizes anything: as given (``off``), nearest the identity of the 24 writings of the same Gaussian, its
      scales permuted to match (``on``, :mod:`.symmetry`), or whichever of the two codes the input's rotation and
      scale streams smaller (``auto``, the default). The rewrite saves rotation bits on the trained fixtures, but
      where neighbouring splats are written alike (surfaces of aligned discs, as the generated example's) it tells
      them apart and the context models lose more in rotation and scale than the smaller values save
      (``benchmarks/bit_allocation.py``; docs/results.md): which one wins is a property of the scene, so the
      encoder measures it.
    """

    position_pf: float = 4e-4
    scale_pf: float = 16.0
    opacity_pf: float = 181.0
    opacity_boost: float = 0.0
    rotation_pf: float = 64.0
    dc_pf: float = 32.0
    ac_pf: float = AC_PF
    dense_ac_pf: float = DENSE_AC_PF
    colour_space: str = "ycocg"
    dc_differential: bool = True
    precision_classes: int = 4
    full_precision_fraction: float = 0.4
    precision_attributes: tuple[str, ...] = PRECISION_ATTRIBUTES
    coder: str = "auto"
    fundamental_zone: str = "auto"

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("_pf") and not (isinstance(value, (int, float)) and 0.0 < value < 2.0**24):
                raise ValueError(f"{f.name} must be a positive number below 2^24, got {value!r}")
        if not 0.0 <= self.opacity_boost < 1.0:
            raise ValueError(f"opacity_boost must lie in [0, 1), got {self.opacity_boost!r}")
        if not (isinstance(self.precision_classes, int) and 1 <= self.precision_classes <= MAX_CLASSES):
            raise ValueError(f"precision_classes must be an integer in 1..{MAX_CLASSES}, "
                             f"got {self.precision_classes!r}")
        if not (isinstance(self.full_precision_fraction, (int, float)) and 0.0 < self.full_precision_fraction < 1e6):
            raise ValueError(f"full_precision_fraction must be a positive number below 10^6, "
                             f"got {self.full_precision_fraction!r}")
        unknown = set(self.precision_attributes) - set(PRECISION_ATTRIBUTES)
        if unknown:
            raise ValueError(f"unknown precision attributes {sorted(unknown)}; expected some of "
                             f"{PRECISION_ATTRIBUTES}")
        if self.coder not in CODERS:
            raise ValueError(f"coder must be one of {CODERS}, got {self.coder!r}")
        if self.fundamental_zone not in ZONE_CHOICES:
            raise ValueError(f"fundamental_zone must be one of {ZONE_CHOICES}, got {self.fundamental_zone!r}")
        if self.colour_space not in COLOUR_SPACES:
            raise ValueError(f"colour_space must be one of {COLOUR_SPACES}, got {self.colour_space!r}")

    def for_lighting(self, compacted: bool) -> CodecParams:
        """These parameters as the codec applies them to a scene whose lighting the encoder compacted or not: the
        AC coefficients quantize at ``ac_pf`` after compaction and at ``dense_ac_pf`` without it (the reason is at
        :data:`splatpress.defaults.DENSE_AC_PF`)."""
        return self if compacted else replace(self, ac_pf=self.dense_ac_pf)
