"""A scene to the bytes we ship and back: the order of the codec's steps (thesis 8.1–8.3).

``encode`` quantizes the positions as octree leaves (Eq. 8.1, :mod:`.octree`) and every other attribute uniformly
(Eq. 8.2, :mod:`.quantize`), lays the integers out attribute by attribute in the octree order (:mod:`.streams`),
compresses them with zstd level 22 (:mod:`.entropy`) and writes the container (:mod:`.container`). Given each
splat's importance, the attributes the parameters name are quantized at the splat's precision class
(:mod:`.precision`). :func:`.scene_decode.decode` is its inverse up to the quantization: ``decode(encode(s))``
equals :func:`reconstruct` of ``s`` bit for bit, every position within γ_j of the original.
"""

from __future__ import annotations

import collections
import hashlib
import itertools
import os
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from splatpress.cameras import Camera
from splatpress.codec import container, context_coding, entropy, octree, octree_coding, precision, quantize, streams
from splatpress.codec.container import Header
from splatpress.codec.params import CODERS, EXTENT_PERCENTILE, CodecParams
from splatpress.errors import InputError
from splatpress.scene import GaussianScene

#: Default stream layout: chosen per stream, the candidate whose zstd frame is smallest (see benchmarks/codec.py).
AUTO_LAYOUT = None
#: zstd level at which the candidate layouts are ranked; only the winner is compressed at level 22. Level 9 picks level
#: 22's winner or one close to it, in a fraction of the time (``benchmarks/codec.py`` compares the two).
CHOICE_LEVEL = 9
#: Default framing: one zstd frame per stream (exact per-attribute sizes; see benchmarks/codec.py).
DEFAULT_FRAME_MODE = container.PER_STREAM


@dataclass
class Encoded:
    """An encoded scene: the file's bytes, its header, the splat order (the octree's), the effective position
    tolerance γ_j per splat in that order, and the decoded scene (what the decoder will return)."""

    data: bytes
    header: Header
    order: np.ndarray
    gamma: np.ndarray
    decoded: GaussianScene


def position_tolerance(scene: GaussianScene, cameras: Sequence[Camera] | None,
                       params: CodecParams) -> tuple[np.ndarray, int, float]:
    """γ_j = PF·l_j^min (Eq. 8.1) per splat, the position rule used and the extent R of the camera-free rule.

    With cameras, l_j^min is the distance to the nearest camera centre. Without, it is max(R, |μ_j − m|) with m the
    per-axis median of the centres and R the 90th percentile of |μ_j − m| (:func:`.octree.extent_distance`).
    """
    if cameras:
        centres = np.stack([c.center for c in cameras])
        return params.position_pf * octree.nearest_camera_distance(scene.means, centres), container.RULE_CAMERAS, 0.0
    dist, radius = octree.extent_distance(scene.means, EXTENT_PERCENTILE)
    return params.position_pf * dist, container.RULE_EXTENT, radius


def _check_scene(scene: GaussianScene) -> None:
    for name in ("means", "log_scales", "quats", "opacity_logits", "sh"):
        if not np.isfinite(getattr(scene, name)).all():
            raise InputError(f"the scene has non-finite {name.replace('_', ' ')} (NaN or Inf): cannot encode it")
    if scene.num_splats > container.MAX_SPLATS:
        raise InputError(f"{scene.num_splats:,} splats is more than the format allows ({container.MAX_SPLATS:,})")


def _attribute_arrays(q: quantize.QuantizedAttributes, params: CodecParams,
                      classes: np.ndarray | None) -> Iterator[np.ndarray]:
    """The attribute streams' rows, one stream at a time (a permuted copy lives only while its stream is packed):
    those ``params.precision_attributes`` names class by class when ``classes`` is given
    (:func:`.precision.class_major`), DC differences along the stream's own order."""
    perm = None if classes is None else precision.class_major(classes)

    def rows(name: str) -> np.ndarray:
        values = getattr(q, name)
        return values[perm] if perm is not None and name in params.precision_attributes else values

    yield rows("scale")
    yield rows("opacity").reshape(-1, 1)
    yield rows("rotation")
    yield quantize.dc_differences(rows("dc")) if params.dc_differential else rows("dc")
    ac = rows("ac")
    yield ac.reshape(ac.shape[0], 3 * ac.shape[1])


def splat_classes(importance: np.ndarray | None, params: CodecParams) -> np.ndarray | None:
    """Each splat's precision class (scene order) from its importance, or None where the scene has one class."""
    if importance is None or params.precision_classes == 1 or not params.precision_attributes:
        return None
    return precision.precision_classes(importance, params.full_precision_fraction, params.precision_classes)


def encode_scene(scene: GaussianScene, cameras: Sequence[Camera] | None = None, params: CodecParams | None = None,
                 iteration: int | None = None, layout: int | None = AUTO_LAYOUT,
                 frame_mode: int = DEFAULT_FRAME_MODE, carry_cameras: Sequence[Camera] | None = None,
                 white_background: bool = False, importance: np.ndarray | None = None,
                 coder: str | None = None, threads: int | None = None,
                 memo: FrameMemo | None = None) -> Encoded:
    """Encode ``scene`` (positions per Eq. 8.1 with ``cameras`` or the extent rule, the rest per Eq. 8.2).

    ``importance``: each splat's contribution (scene order, :mod:`.precision`); with it and more than one
    precision class in ``params``, the file holds each splat's class. None: every splat at full precision.

    ``carry_cameras``: cameras stored in the file (as a ``cameras.json``) for the decoder to hand back;
    ``white_background``: the scene was trained on white (the header's flag, :mod:`splatpress.background`).
    ``layout``: the layout bits of every stream (those a stream has: :data:`.streams.LEVEL_ORDER` for the octree,
    the others for the attributes), or :data:`AUTO_LAYOUT`: per stream, the candidate of
    :func:`.streams.candidate_layouts` whose zstd frame at :data:`CHOICE_LEVEL` is smallest (the first of equals).
    ``coder``: one of :data:`.params.CODERS`, else ``params.coder``: ``"auto"`` takes, per stream, the smaller of
    its zstd frame and its context code (:mod:`.context_coding`); ``"zstd"`` writes zstd frames only (a file
    every version 1 or 2 decoder reads); ``"context"`` context-codes every stream whose code is shorter than its
    serialized bytes. One frame for all streams is always zstd. ``threads``: 1 codes the streams one after another
    in this thread; otherwise (default: where there is more than one core) on threads (:func:`_stream_frames`).
    ``memo``: a :class:`FrameMemo` kept from one encode to the next, so that a stream whose integers did not change
    is not coded again (an encoder sizing each step, where a step changes a few attributes).

    Deterministic: the same scene, cameras and parameters give the same bytes, whatever the thread count.
    """
    params = params or CodecParams()
    coder = params.coder if coder is None else coder
    if coder not in CODERS:
        raise ValueError(f"unknown stream coder {coder!r} (one of {', '.join(CODERS)})")
    _check_scene(scene)
    gamma, rule, radius = position_tolerance(scene, cameras, params)
    scene_classes = splat_classes(importance, params)
    if scene_classes is not None and "position" in params.precision_attributes:
        gamma = gamma * np.exp2(scene_classes)  # γ_j of Eq. 8.1 doubled per class: the octree alone carries it
    tree = octree.build_octree(scene.means, gamma)
    positions = octree.decode_positions(tree.occupancy, tree.leaf_counts, tree.origin, tree.side)
    order = tree.order
    g = octree.effective_gamma(scene.means, gamma)[order]
    err = np.sqrt(((positions.astype(np.float64) - scene.means[order].astype(np.float64)) ** 2).sum(axis=1))
    if not (err < g).all():  # the octree guarantees this; a failure here is a bug, never a bad input
        raise AssertionError("octree position outside its tolerance")
    stored = tuple(a for a in params.precision_attributes if a in quantize.ATTRIBUTES)
    classes = None if scene_classes is None or not stored else scene_classes[order]
    if classes is not None and not classes.any():
        classes = None  # one class in use: a version 1 file says the same in fewer bytes
    q = quantize.quantize(scene, params, order, classes)
    for attr in stored if classes is not None else ():
        if not _unshifted_within_int32(getattr(q, attr), classes):
            raise InputError(f"cannot encode the {attr} attribute: a value needs more than 32 bits at its precision "
                             "class; lower the precision factor")
    arrays = itertools.chain([tree.occupancy.reshape(-1, 1), (tree.leaf_counts - 1).reshape(-1, 1)],
                             _attribute_arrays(q, params, classes),
                             [] if classes is None else [classes.reshape(-1, 1)])
    file_streams = container.STREAMS
    if classes is not None:
        file_streams = container.STREAMS + (container.PRECISION_STREAM,)
    coded = _stream_frames(((name, values, signed) for (name, _, signed), values
                            in zip(file_streams, arrays, strict=True)),
                           layout, coder, frame_mode == container.PER_STREAM,
                           (os.cpu_count() or 1) if threads is None else threads, memo)
    layouts, raws, widths, frames = (list(column) for column in zip(*coded, strict=True))
    header = Header(
        num_splats=scene.num_splats, num_nodes=int(tree.occupancy.shape[0]), num_leaves=tree.num_leaves,
        sh_degree=scene.sh_degree, colour_space=params.colour_space, frame_mode=frame_mode,
        dc_differential=params.dc_differential, position_rule=rule, origin=tuple(float(v) for v in tree.origin),
        side=float(tree.side), position_pf=float(params.position_pf), extent_radius=float(radius),
        scale_pf=float(params.scale_pf), opacity_pf=float(params.opacity_pf),
        opacity_boost=float(params.opacity_boost), rotation_pf=float(params.rotation_pf), dc_pf=float(params.dc_pf),
        ac_pf=float(params.ac_pf), iteration=iteration, widths=widths, layouts=layouts,
        white_background=white_background, precision_classes=1 if classes is None else params.precision_classes,
        precision_attributes=() if classes is None else stored,
    )
    cameras_json = None
    if carry_cameras:
        from splatpress.io.cameras_json import cameras_json_bytes

        try:
            cameras_json = cameras_json_bytes(carry_cameras)
        except ValueError as exc:
            raise InputError(f"cannot store the cameras: {exc}") from None
    try:
        data = container.write(header, raws, cameras_json,
                               frames if frame_mode == container.PER_STREAM else None)
    except ValueError as exc:
        raise InputError(f"cannot encode the scene: {exc}") from None
    decoded = quantize.dequantize(positions, q, params, classes)
    return Encoded(data, header, order, g, decoded)


#: Streams :func:`encode_scene` codes at once: each holds its values (and a permuted copy) until it is done, so
#: the memory of the largest stream and one more, never of all of them.
STREAMS_IN_FLIGHT = 2


Frame = tuple[int, bytes, int, bytes]  # a stream's (layout, serialized bytes, width, frame)


class FrameMemo:
    """The frames of the last encode that used this memo, per stream: a stream whose integers, signedness and
    coding choices match is handed its layout, width and frame again instead of being coded anew
    (:func:`stream_frame` is a function of those alone, so the bytes are the same). Keys hold a digest of the
    integers, not the integers."""

    def __init__(self) -> None:
        self.frames: dict[str, tuple[bytes, Frame]] = {}
        self.hits = 0

    @staticmethod
    def key(values: np.ndarray, signed: bool, layout: int | None, coder: str, framed: bool) -> bytes:
        v = np.ascontiguousarray(values)
        digest = hashlib.blake2b(v.view(np.uint8).reshape(-1), digest_size=16)
        digest.update(repr((v.shape, v.dtype.str, signed, layout, coder, framed)).encode())
        return digest.digest()

    def get(self, name: str, key: bytes) -> Frame | None:
        held = self.frames.get(name)
        if held is None or held[0] != key:
            return None
        self.hits += 1
        return held[1]


def _stream_frames(named: Iterable[tuple[str, np.ndarray, bool]], layout: int | None, coder: str,
                   framed: bool, threads: int, memo: FrameMemo | None = None) -> list[Frame]:
    """:func:`stream_frame` of each (name, values, signed), in order, or ``memo``'s frame where it holds the same
    stream. With ``threads`` > 1 the streams go to threads, :data:`STREAMS_IN_FLIGHT` at a time, each stream's
    context code on a thread of its own beside its zstd frames (zstd and the coders' kernels release the GIL);
    the results are the serial ones. The memo serves framed streams alone, and holds their frames, not their
    serialized bytes (which a file of one frame per stream does not use)."""
    memo = memo if framed else None
    keys: list[tuple[str, bytes]] = []

    def jobs() -> Iterator[tuple[str, np.ndarray, bool, Frame | None]]:
        for name, values, signed in named:
            key = FrameMemo.key(values, signed, layout, coder, framed) if memo is not None else b""
            keys.append((name, key))
            yield name, values, signed, memo.get(name, key) if memo is not None else None

    done: list[Frame] = []
    if threads < 2:
        done = [held or stream_frame(name, values, signed, layout, coder, framed)
                for name, values, signed, held in jobs()]
    else:
        # two pools: a stream's thread waits on its context code, which must never queue behind that wait
        with (ThreadPoolExecutor(max_workers=STREAMS_IN_FLIGHT) as pool,
              ThreadPoolExecutor(max_workers=STREAMS_IN_FLIGHT) as context_pool):
            flight: collections.deque[Future | Frame] = collections.deque()
            for name, values, signed, held in jobs():
                if len(flight) == STREAMS_IN_FLIGHT:
                    done.append(_result(flight.popleft()))
                flight.append(held or pool.submit(stream_frame, name, values, signed, layout, coder, framed,
                                                  context_pool))
            done.extend(_result(f) for f in flight)
    if memo is not None:
        memo.frames = {name: (key, (lay, b"", width, frame))
                       for (name, key), (lay, _, width, frame) in zip(keys, done, strict=True)}
    return done


def _result(item: Future | Frame) -> Frame:
    return item.result() if isinstance(item, Future) else item


def stream_frame(name: str, values: np.ndarray, signed: bool, layout: int | None, coder: str,
                 framed: bool = True, pool: Executor | None = None) -> tuple[int, bytes, int, bytes]:
    """One stream of :func:`encode_scene`: (layout, serialized bytes, width, frame). The layout is ``layout``'s
    bits that the stream has, or for :data:`AUTO_LAYOUT` the candidate whose zstd frame at :data:`CHOICE_LEVEL` is
    smallest (the first of equals); the frame (``framed``: one frame per stream, else empty) its zstd frame at
    level 22, or the context code where ``coder`` takes it (:data:`.params.CODERS`). The octree's ``values`` are
    the depth-first bytes of a tree the decoder accepts (:func:`.octree.decode_leaves`): the level-order
    conversion trusts them. ``pool``: the context code runs there while this thread makes the zstd frames."""
    try:
        raw, width = streams.pack(values, 0, signed)
    except ValueError as exc:
        raise InputError(f"cannot encode the {name} attribute: {exc}") from None
    occupancy = values.reshape(-1).astype(np.uint8) if name == "octree" else None

    def context_code() -> bytes | None:
        return (octree_coding.encode_octree(occupancy) if occupancy is not None
                else context_coding.encode_values(values, width, signed))

    context = None
    if framed and coder != "zstd":
        context = pool.submit(context_code) if pool is not None else None
    if layout is AUTO_LAYOUT:
        choices = streams.candidate_layouts(name, width)
    elif name == "octree":
        choices = [layout & streams.OCTREE_LAYOUT_BITS]
    else:
        choices = [layout & streams.LAYOUT_BITS]
    best: tuple[int, bytes, int] | None = None
    for lay in choices:
        if occupancy is not None:
            candidate = octree.to_level_order(occupancy).tobytes() if lay & streams.LEVEL_ORDER else raw
        else:
            candidate = raw if lay == 0 else streams.pack(values, lay, signed)[0]
        size = len(entropy.compress(candidate, CHOICE_LEVEL)) if len(choices) > 1 else 0
        if best is None or size < best[2]:
            best = (lay, candidate, size)
    assert best is not None
    lay, raw = best[0], best[1]
    if not framed:
        return lay, raw, width, b""
    frame = entropy.compress(raw)
    if coder != "zstd":
        code = context.result() if context is not None else context_code()
        if code is not None and (coder == "context" or len(code) < len(frame)):
            lay, frame = streams.CONTEXT_CODED, code
    return lay, raw, width, frame


def geometry_stream_bytes(scene: GaussianScene, writings: Sequence[tuple[np.ndarray, np.ndarray]],
                          cameras: Sequence[Camera] | None, params: CodecParams) -> list[int]:
    """For writings of ``scene``'s Gaussians, (quaternions, log-scales) each (:mod:`.symmetry`), the bytes of the
    scale and rotation streams :func:`encode_scene` would write for each at one precision class, coded as it
    codes them. The octree of the scene's positions is built once, for the order the streams take; no other
    attribute is quantized, and no scene is copied, so this holds six integers per splat, not the scene's streams
    (its lighting coefficients most of all)."""
    _check_scene(scene)
    gamma, _, _ = position_tolerance(scene, cameras, params)
    order = octree.build_octree(scene.means, gamma).order
    signed = {name: flag for name, _, flag in container.STREAMS}
    sizes = []
    for quats, log_scales in writings:
        scale, rotation = quantize.geometry_integers(log_scales[order], quats[order], params)
        sizes.append(sum(len(stream_frame(name, values, signed[name], AUTO_LAYOUT, params.coder)[3])
                         for name, values in (("scale", scale), ("rotation", rotation))))
    return sizes


def encode(scene: GaussianScene, cameras: Sequence[Camera] | None = None, params: CodecParams | None = None,
           iteration: int | None = None, importance: np.ndarray | None = None) -> bytes:
    """The bytes of ``scene`` compressed (see :func:`encode_scene`)."""
    return encode_scene(scene, cameras, params, iteration, importance=importance).data


def reconstruct(scene: GaussianScene, cameras: Sequence[Camera] | None = None,
                params: CodecParams | None = None, importance: np.ndarray | None = None) -> GaussianScene:
    """The de-quantized scene, in octree order: what ``decode(encode(scene))`` returns."""
    return encode_scene(scene, cameras, params, importance=importance).decoded


def _unshifted_within_int32(q: np.ndarray, classes: np.ndarray) -> bool:
    """:func:`_within_int32` of ``q`` back on Eq. 8.2's grid (:func:`.quantize.unshift`), a block of rows at a
    time: the whole of it at once would be two more int64 copies of the attribute."""
    return all(_within_int32(quantize.unshift(q[k:k + quantize.BLOCK], classes[k:k + quantize.BLOCK]))
               for k in range(0, q.shape[0], quantize.BLOCK))


def _within_int32(q: np.ndarray) -> bool:
    """Whether every integer lies in [−2^31, 2^31): the format's range for a value back on Eq. 8.2's grid."""
    return not q.size or (int(q.min()) >= -(1 << 31) and int(q.max()) < 1 << 31)
