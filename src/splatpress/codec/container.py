"""The container: header, stream table and zstd frames of a compressed scene (thesis 8.2, 8.3).

Layout, all little-endian (``python -m splatpress info FILE`` prints it for a file)::

    offset  size  field
    0       8     magic b"\\x89SPLATP\\n"
    8       2     version (1; 2 for a file with precision classes; 3 for one with a context-coded stream)
    10      2     header size H (fixed part + stream table + frame table)
    12      4     CRC-32 of every byte from offset 16 to the end of the file
    16      4     N, number of splats
    20      4     number of octree nodes (= bytes of the octree stream)
    24      4     number of octree leaves
    28      1     SH degree (0–3)
    29      1     colour space of the lighting coefficients (0 RGB, 1 YCoCg)
    30      1     colour channels (3)
    31      1     frame mode (0: one zstd frame for all streams, 1: one frame per stream)
    32      1     flags (bit 0: DC coefficients differentially coded; bit 1: the file carries cameras; bit 2: the
                  scene was trained on a white background, 3DGS's ``-w``; clear: black)
    33      1     position rule of Eq. 8.1 (0: nearest camera, 1: scene extent, no cameras)
    34      1     precision classes K (version 1: 0; version 2: 2–4; version 3: 0 or 2–4; see :mod:`.precision`)
    35      1     attributes the classes coarsen (0 without classes; bits 0–4: scale, opacity, rotation, DC, AC)
    36      24    octree root corner (3 × f64)
    60      8     octree root side (f64)
    68      8     position PF (Eq. 8.1; informative, the tree carries the positions)
    76      8     R of the camera-free position rule (0 with cameras; informative)
    84      48    PF of scale, opacity, opacity boost b, PF of rotation, DC, AC (6 × f64; Eq. 8.2)
    132     4     training iteration of the source model (0xFFFFFFFF: unknown)
    136     1     number of streams S (7; 8 with precision classes)
    137     1     number of frames F (1 or S, plus 1 with cameras)
    138     2     reserved (0)
    140     2·S   per stream: value width in bytes (1, 2, 4), layout bits (1 component-major, 2 byte planes,
                  4 sparse; the octree's: 8 level order; 16 alone: context-coded, version 3 with one frame per
                  stream; see :mod:`.streams`)
    …       8·F   per frame: compressed length
    H       …     the frames, back to back, to the end of the file

A frame is one zstd frame of its stream's serialized bytes, or for a context-coded stream the range coder's
bytes of its values (:mod:`.context_coding`).

With flag bit 1 the last frame is the cameras the scene was made from, as the bytes of an INRIA ``cameras.json``:
a little-endian u32 length (at most :data:`MAX_CAMERAS_JSON`, and at most :data:`CAMERAS_MAX_RATIO` times the
frame beyond :data:`CAMERAS_FREE_BYTES`) and one zstd frame of that many bytes.

Streams, in this order, each contiguous: octree occupancy bytes (u8, depth first or level by level), splats per
leaf minus one,
log-scales (N × 3), opacity (N), quaternion x, y, z (N × 3), DC (N × 3), AC (N × 3(M−1)), and with classes the
precision class of every splat (N bytes, octree order). Attribute streams are zigzag-coded signed integers; an
attribute the classes coarsen holds its rows class by class (every class-0 splat in octree order, then class 1, …;
DC differences run along that order) and its integers at the class's step (:mod:`.quantize`). Element counts are
never read from the file: they follow from N, the node and leaf
counts and the SH degree, and every length is checked against the real bytes before anything is allocated. Beyond
65,536 splats a file must hold at least one byte per splat (real scenes take 5–25), so that a small file cannot make
the decoder allocate for a huge scene; the encoder refuses scenes that would compress below that.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field

from splatpress.codec import entropy, streams
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.octree import MAX_DEPTH
from splatpress.codec.precision import MAX_CLASSES

MAGIC = b"\x89SPLATP\n"
VERSION = 3
#: Versions this build reads: 1 (no precision classes), 2 (precision classes) and 3 (context-coded streams, with
#: or without classes). The writer writes the lowest version that holds the file, so that a file without the
#: newer features stays readable by every earlier decoder.
VERSIONS = (1, 2, 3)
MAX_SPLATS = 1 << 30
#: Decoder memory grows with the splat count, so a file must hold at least one byte per splat beyond this many
#: splats (real scenes take 5–25): a small file cannot make the decoder allocate for a huge scene.
FREE_SPLATS = 1 << 16
#: Frame modes: the streams in one zstd frame, or one frame per stream.
SINGLE_FRAME, PER_STREAM = 0, 1
#: Header flag bits.
FLAG_DC_DIFFERENTIAL, FLAG_CAMERAS, FLAG_WHITE_BACKGROUND = 1, 2, 4
#: Largest ``cameras.json`` a file may carry (10,000 cameras take about 4 MiB). Beyond ``CAMERAS_FREE_BYTES`` it
#: must also take at least 1/``CAMERAS_MAX_RATIO`` of its size in the file (JSON cameras compress well), so
#: that a small forged file cannot make the decoder parse megabytes of numbers into Python objects.
MAX_CAMERAS_JSON = 1 << 22
CAMERAS_FREE_BYTES = 1 << 16
CAMERAS_MAX_RATIO = 64
#: Position precision rules: γ_j from the nearest camera, or one step from the scene's extent.
RULE_CAMERAS, RULE_EXTENT = 0, 1
UNKNOWN_ITERATION = 0xFFFFFFFF
COLOUR_SPACE_IDS = {"rgb": 0, "ycocg": 1}

_FIXED = struct.Struct("<8sHHIIIIBBBBBBBB12dIBBH")
_PREFIX = 16  # magic, version, header size, CRC

#: (name, attribute class of Table 8.2, signed)
STREAMS = (
    ("octree", "position", False),
    ("leaf_counts", "position", False),
    ("scale", "scale", True),
    ("opacity", "opacity", True),
    ("rotation", "rotation", True),
    ("dc", "dc", True),
    ("ac", "ac", True),
)
#: The stream of the splats' precision classes, last, in files with classes only.
PRECISION_STREAM = ("precision", "precision", False)
CLASSES = ("position", "scale", "opacity", "rotation", "dc", "ac")
#: Attribute → bit of the header's precision mask.
PRECISION_BITS = {"scale": 1, "opacity": 2, "rotation": 4, "dc": 8, "ac": 16}
#: float32 values per splat of each class in an INRIA ply (positions 3, quaternion 4, …); AC per (M − 1).
PLY_FLOATS = {"position": 3, "scale": 3, "opacity": 1, "rotation": 4, "dc": 3, "ac": 3}


@dataclass
class Header:
    """Everything the decoder needs, as read from or written to the file."""

    num_splats: int
    num_nodes: int
    num_leaves: int
    sh_degree: int
    colour_space: str
    frame_mode: int
    dc_differential: bool
    position_rule: int
    origin: tuple[float, float, float]
    side: float
    position_pf: float
    extent_radius: float
    scale_pf: float
    opacity_pf: float
    opacity_boost: float
    rotation_pf: float
    dc_pf: float
    ac_pf: float
    iteration: int | None
    widths: list[int]
    layouts: list[int]
    frame_lengths: list[int] = field(default_factory=list)
    file_size: int = 0
    has_cameras: bool = False
    white_background: bool = False
    #: K of :mod:`.precision` (1: none) and the attributes its classes coarsen.
    precision_classes: int = 1
    precision_attributes: tuple[str, ...] = ()

    @property
    def version(self) -> int:
        if any(lay & streams.CONTEXT_CODED for lay in self.layouts):
            return 3
        return 2 if self.precision_classes > 1 else 1

    def context_coded(self, i: int) -> bool:
        """Whether stream ``i``'s frame is context-coded (else zstd)."""
        return bool(self.layouts[i] & streams.CONTEXT_CODED)

    def stream_coders(self) -> dict[str, str]:
        """Each stream's coder, by name: ``context`` or ``zstd``."""
        return {name: "context" if self.context_coded(i) else "zstd" for i, (name, _, _) in enumerate(self.streams)}

    @property
    def streams(self) -> tuple[tuple[str, str, bool], ...]:
        """(name, attribute class, signed) of the file's streams, in order."""
        return STREAMS + (PRECISION_STREAM,) if self.precision_classes > 1 else STREAMS

    @property
    def stream_frames(self) -> int:
        """Frames of the streams (the cameras' frame, when there is one, follows them)."""
        return 1 if self.frame_mode == SINGLE_FRAME else len(self.streams)

    @property
    def header_size(self) -> int:
        return _FIXED.size + 2 * len(self.streams) + 8 * len(self.frame_lengths)

    def stream_shapes(self) -> list[tuple[int, int]]:
        """(elements, components) of every stream, from the counts alone."""
        n = self.num_splats
        m = (self.sh_degree + 1) ** 2
        shapes = [(self.num_nodes, 1), (self.num_leaves, 1), (n, 3), (n, 1), (n, 3), (n, 3), (n, 3 * (m - 1))]
        return shapes + [(n, 1)] if self.precision_classes > 1 else shapes

    def raw_lengths(self) -> list[int]:
        return [streams.raw_length(c, k, w, lay)
                for (c, k), w, lay in zip(self.stream_shapes(), self.widths, self.layouts, strict=True)]


def write(header: Header, raw_streams: list[bytes] | None, cameras_json: bytes | None = None,
          stream_frames: list[bytes] | None = None) -> bytes:
    """Compress ``raw_streams`` (in :data:`STREAMS` order), and the bytes of a ``cameras.json`` if given, and
    assemble the file; or, with one frame per stream, take the streams' frames as they are (``stream_frames``:
    zstd frames, or a context-coded stream's code, :mod:`.context_coding`)."""
    if stream_frames is not None:
        if header.frame_mode != PER_STREAM:
            raise ValueError("ready frames need one frame per stream")
        frames = list(stream_frames)
    elif header.frame_mode == SINGLE_FRAME:
        frames = [entropy.compress(b"".join(raw_streams or []))]
    else:
        frames = [entropy.compress(raw) for raw in raw_streams or []]
    if any(header.layouts[i] & streams.CONTEXT_CODED for i in range(len(header.layouts))) and stream_frames is None:
        raise ValueError("context-coded streams come as ready frames")
    header.has_cameras = cameras_json is not None
    if cameras_json is not None:
        if len(cameras_json) > MAX_CAMERAS_JSON:
            raise ValueError(f"the cameras take {len(cameras_json):,} bytes, more than a file may carry "
                             f"({MAX_CAMERAS_JSON:,})")
        frame = struct.pack("<I", len(cameras_json)) + entropy.compress(cameras_json)
        if len(cameras_json) > max(CAMERAS_FREE_BYTES, CAMERAS_MAX_RATIO * len(frame)):
            raise ValueError(f"the cameras' {len(cameras_json):,} bytes compress to {len(frame):,}, beyond the "
                             f"format's {CAMERAS_MAX_RATIO}:1 (thousands of identical cameras?)")
        frames.append(frame)
    header.frame_lengths = [len(f) for f in frames]
    flags = ((FLAG_DC_DIFFERENTIAL if header.dc_differential else 0) | (FLAG_CAMERAS if header.has_cameras else 0)
             | (FLAG_WHITE_BACKGROUND if header.white_background else 0))
    iteration = UNKNOWN_ITERATION if header.iteration is None else header.iteration
    classes, mask = header.precision_classes, sum(PRECISION_BITS[a] for a in header.precision_attributes)
    if classes > 1 and not mask:
        raise ValueError("precision classes without an attribute to coarsen")
    fixed = _FIXED.pack(
        MAGIC, header.version, header.header_size, 0, header.num_splats, header.num_nodes, header.num_leaves,
        header.sh_degree, COLOUR_SPACE_IDS[header.colour_space], 3, header.frame_mode, flags, header.position_rule,
        classes if classes > 1 else 0, mask if classes > 1 else 0,
        *header.origin, header.side, header.position_pf, header.extent_radius, header.scale_pf, header.opacity_pf,
        header.opacity_boost, header.rotation_pf, header.dc_pf, header.ac_pf, iteration, len(header.streams),
        len(frames), 0,
    )
    table = b"".join(struct.pack("<BB", w, lay) for w, lay in zip(header.widths, header.layouts, strict=True))
    table += b"".join(struct.pack("<Q", n) for n in header.frame_lengths)
    body = fixed[_PREFIX:] + table + b"".join(frames)
    crc = zlib.crc32(body)
    data = fixed[:12] + struct.pack("<I", crc) + body
    header.file_size = len(data)
    if header.num_splats > max(FREE_SPLATS, len(data)):
        raise ValueError(f"{header.num_splats:,} splats compress to {len(data):,} bytes, under one byte per splat: "
                         "the format refuses such degenerate scenes (thousands of identical splats?)")
    return data


def is_container(data: bytes | memoryview) -> bool:
    """Whether ``data`` starts with the container's magic."""
    return bytes(data[: len(MAGIC)]) == MAGIC


def _fail(name: str, problem: str) -> CorruptFileError:
    return CorruptFileError(f"{name}: {problem}")


def _pf(name: str, what: str, value: float) -> float:
    if not (math.isfinite(value) and 0.0 < value < 2.0**24):
        raise _fail(name, f"invalid {what} precision factor {value!r}")
    return value


def read_header(data: bytes | memoryview, name: str = "input") -> Header:
    """Parse and validate the header, the stream table, the frame table and the checksum.

    Every count is checked against the format's limits and every length against the file's real size.
    """
    view = memoryview(data)
    size = len(view)
    if size < len(MAGIC) or bytes(view[: len(MAGIC)]) != MAGIC:
        raise _fail(name, "not a splatpress file (bad magic)")
    if size < _PREFIX:
        raise _fail(name, f"truncated header ({size} bytes)")
    version, header_size, crc = struct.unpack_from("<HHI", view, 8)
    if version not in VERSIONS:
        raise _fail(name, f"unsupported container version {version} (this build reads versions "
                          f"{', '.join(map(str, VERSIONS))})")
    if size < _FIXED.size:
        raise _fail(name, f"truncated header ({size} of {_FIXED.size} bytes)")
    if zlib.crc32(view[_PREFIX:]) != crc:
        raise _fail(name, "checksum mismatch (the file is corrupted or truncated)")
    (_, _, _, _, n, nodes, leaves, degree, colour, channels, frame_mode, flags, rule, classes, mask, ox, oy, oz, side,
     position_pf, radius, scale_pf, opacity_pf, boost, rotation_pf, dc_pf, ac_pf, iteration, num_streams,
     num_frames, reserved2) = _FIXED.unpack_from(view, 0)
    if n > MAX_SPLATS:
        raise _fail(name, f"{n:,} splats is more than the format allows ({MAX_SPLATS:,})")
    if n > max(FREE_SPLATS, size):
        raise _fail(name, f"{n:,} splats cannot be held in {size:,} bytes (the format needs one byte per splat "
                          f"beyond {FREE_SPLATS:,})")
    if leaves > n or (n > 0) != (leaves > 0):
        raise _fail(name, f"{leaves:,} octree leaves cannot hold {n:,} splats")
    if nodes < leaves or nodes > (MAX_DEPTH + 1) * leaves:
        raise _fail(name, f"{nodes:,} octree nodes do not fit {leaves:,} leaves")
    if degree > 3:
        raise _fail(name, f"SH degree {degree} (0–3 supported)")
    if colour not in COLOUR_SPACE_IDS.values():
        raise _fail(name, f"unknown colour space {colour}")
    if channels != 3:
        raise _fail(name, f"{channels} colour channels (3 supported)")
    if frame_mode not in (SINGLE_FRAME, PER_STREAM):
        raise _fail(name, f"unknown frame mode {frame_mode}")
    if flags & ~(FLAG_DC_DIFFERENTIAL | FLAG_CAMERAS | FLAG_WHITE_BACKGROUND) or reserved2:
        raise _fail(name, "unknown flags or non-zero reserved fields")
    if version == 1 and (classes or mask):
        raise _fail(name, "precision classes in a version 1 file")
    with_classes = version == 2 or (version == 3 and (classes or mask))
    if with_classes and not (2 <= classes <= MAX_CLASSES and mask and not mask & ~sum(PRECISION_BITS.values())):
        raise _fail(name, f"invalid precision classes ({classes} classes, attribute bits {mask:#x})")
    precision_classes = classes if with_classes else 1
    file_streams = STREAMS + (PRECISION_STREAM,) if precision_classes > 1 else STREAMS
    if rule not in (RULE_CAMERAS, RULE_EXTENT):
        raise _fail(name, f"unknown position rule {rule}")
    if num_streams != len(file_streams):
        raise _fail(name, f"{num_streams} streams (expected {len(file_streams)})")
    has_cameras = bool(flags & FLAG_CAMERAS)
    expected_frames = (1 if frame_mode == SINGLE_FRAME else len(file_streams)) + has_cameras
    if num_frames != expected_frames:
        raise _fail(name, f"{num_frames} frames (frame mode {frame_mode} has {expected_frames})")
    origin = (ox, oy, oz)
    if not all(math.isfinite(v) for v in (*origin, side, radius)) or not side > 0.0 or not radius >= 0.0:
        raise _fail(name, "invalid octree root cube or position parameters")
    _pf(name, "position", position_pf)
    if not 0.0 <= boost < 1.0:
        raise _fail(name, f"invalid opacity boost {boost!r}")
    expected_size = _FIXED.size + 2 * num_streams + 8 * num_frames
    if header_size != expected_size:
        raise _fail(name, f"header size {header_size} (expected {expected_size})")
    if size < header_size:
        raise _fail(name, f"truncated stream table ({size} of {header_size} bytes)")
    widths, layouts = [], []
    for i, (stream, _, _) in enumerate(file_streams):
        w, lay = struct.unpack_from("<BB", view, _FIXED.size + 2 * i)
        allowed = streams.OCTREE_LAYOUT_BITS if stream == "octree" else streams.LAYOUT_BITS
        coded_ok = lay == streams.CONTEXT_CODED and version == 3 and frame_mode == PER_STREAM
        if w not in streams.WIDTHS or (lay & ~allowed and not coded_ok) or (stream in ("octree", "precision")
                                                                              and w != 1):
            raise _fail(name, f"invalid width {w} or layout {lay} of the {stream} stream")
        widths.append(w)
        layouts.append(lay)
    frame_lengths = list(struct.unpack_from(f"<{num_frames}Q", view, _FIXED.size + 2 * num_streams))
    if sum(frame_lengths) != size - header_size:
        raise _fail(name, f"the frames take {sum(frame_lengths):,} bytes, the file has {size - header_size:,} after "
                          "the header")
    if has_cameras and frame_lengths[-1] < 4:
        raise _fail(name, "truncated cameras frame")
    if version == 3 and not any(lay & streams.CONTEXT_CODED for lay in layouts):
        raise _fail(name, "a version 3 file without a context-coded stream")
    header = Header(
        num_splats=n, num_nodes=nodes, num_leaves=leaves, sh_degree=degree,
        colour_space=next(k for k, v in COLOUR_SPACE_IDS.items() if v == colour), frame_mode=frame_mode,
        dc_differential=bool(flags & FLAG_DC_DIFFERENTIAL), position_rule=rule, origin=origin, side=side,
        position_pf=position_pf, extent_radius=radius, scale_pf=_pf(name, "scale", scale_pf),
        opacity_pf=_pf(name, "opacity", opacity_pf), opacity_boost=boost,
        rotation_pf=_pf(name, "rotation", rotation_pf), dc_pf=_pf(name, "DC", dc_pf), ac_pf=_pf(name, "AC", ac_pf),
        iteration=None if iteration == UNKNOWN_ITERATION else iteration, widths=widths, layouts=layouts,
        frame_lengths=frame_lengths, file_size=size, has_cameras=has_cameras,
        white_background=bool(flags & FLAG_WHITE_BACKGROUND), precision_classes=precision_classes,
        precision_attributes=tuple(a for a, bit in PRECISION_BITS.items() if mask & bit),
    )
    return header


def read_cameras_frame(data: bytes | memoryview, header: Header, name: str = "input") -> bytes | None:
    """The bytes of the ``cameras.json`` a file carries (None when it carries none), length-checked."""
    if not header.has_cameras:
        return None
    view = memoryview(data)
    start = header.header_size + sum(header.frame_lengths[:-1])
    (length,) = struct.unpack_from("<I", view, start)
    if length > MAX_CAMERAS_JSON:
        raise _fail(name, f"the cameras claim {length:,} bytes, more than a file may carry ({MAX_CAMERAS_JSON:,})")
    if length > max(CAMERAS_FREE_BYTES, CAMERAS_MAX_RATIO * header.frame_lengths[-1]):
        raise _fail(name, f"the cameras claim {length:,} bytes from a frame of {header.frame_lengths[-1]:,}")
    try:
        return bytes(entropy.decompress(view[start + 4:start + header.frame_lengths[-1]], length))
    except entropy.FrameError as exc:
        raise _fail(name, f"the cameras frame {exc}") from None


def read_streams(data: bytes | memoryview, header: Header, name: str = "input") -> list[memoryview]:
    """Decompress the frames of a file whose header :func:`read_header` accepted; one buffer per stream: the
    serialized bytes, exactly as long as the counts imply, or a context-coded stream's frame as it is."""
    view = memoryview(data)
    raw_lengths = header.raw_lengths()
    offsets = [header.header_size]
    for n in header.frame_lengths[:header.stream_frames]:
        offsets.append(offsets[-1] + n)
    frames = [view[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
    try:
        if header.frame_mode == SINGLE_FRAME:
            whole = memoryview(entropy.decompress(frames[0], sum(raw_lengths)))
            out, pos = [], 0
            for n in raw_lengths:
                out.append(whole[pos:pos + n])
                pos += n
            return out
        out = []
        for i, ((stream, _, _), frame, n) in enumerate(zip(header.streams, frames, raw_lengths, strict=True)):
            if header.context_coded(i):
                out.append(frame)
                continue
            try:
                out.append(memoryview(entropy.decompress(frame, n)))
            except entropy.FrameError as exc:
                raise entropy.FrameError(f"the {stream} stream {exc}") from None
        return out
    except entropy.FrameError as exc:
        raise _fail(name, str(exc)) from None
