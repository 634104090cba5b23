"""The bytes we ship back to a scene: the decoder of :mod:`.scene_codec`'s files (thesis 8.1–8.3).

``decode`` reads the container (:mod:`.container`), decodes each stream (zstd, :mod:`.entropy` and
:mod:`.streams`, or the context coder, :mod:`.context_coding` and :mod:`.octree_coding`), puts the octree's leaves
back as positions (:mod:`.octree`), the coarsened attributes' rows back in octree order (:mod:`.precision`) and
de-quantizes them (:mod:`.quantize`). ``decode(encode(s))`` equals :func:`.scene_codec.reconstruct` of ``s`` bit for
bit. Any bad input raises :class:`CorruptFileError`, one line naming the file, and nothing else.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import numpy as np

from splatpress.cameras import Camera
from splatpress.codec import container, context_coding, octree, octree_coding, precision, quantize, streams
from splatpress.codec.container import Header, read_header
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.params import CodecParams
from splatpress.errors import InputError
from splatpress.scene import GaussianScene

T = TypeVar("T")


def params_of(header: Header) -> CodecParams:
    """The quantizer parameters a header records."""
    return CodecParams(position_pf=header.position_pf,
                       scale_pf=header.scale_pf, opacity_pf=header.opacity_pf, opacity_boost=header.opacity_boost,
                       rotation_pf=header.rotation_pf, dc_pf=header.dc_pf, ac_pf=header.ac_pf,
                       colour_space=header.colour_space, dc_differential=header.dc_differential,
                       precision_classes=header.precision_classes,
                       precision_attributes=header.precision_attributes or CodecParams().precision_attributes)


def decode_cameras(data: bytes | memoryview, name: str = "input") -> list[Camera] | None:
    """The cameras a compressed file carries, or None. Raises :class:`CorruptFileError` for a bad file."""
    from splatpress.io.cameras_json import parse_cameras_json

    header = read_header(data, name)
    raw = container.read_cameras_frame(data, header, name)
    if raw is None:
        return None
    try:
        return parse_cameras_json(raw, f"{name} (its cameras)")
    except InputError as exc:
        raise CorruptFileError(str(exc)) from None


def decode(data: bytes | memoryview, name: str = "input") -> GaussianScene:
    """Decode a compressed scene. Raises :class:`CorruptFileError` (one line, naming ``name``) for any bad input.

    The streams decode side by side on threads (:func:`_decoded_scene`), each carrying on with what it alone
    needs (the octree's leaves and centres; an attribute's rows back in octree order, then its floats) before the
    scene is put together."""
    header = read_header(data, name)
    raws = container.read_streams(data, header, name)
    return _decoded_scene(raws, header, name)


#: The scene's name for each attribute's floats (for the decoder's messages).
SCENE_NAMES = {"scale": "log_scales", "opacity": "opacity_logits", "rotation": "quats", "dc": "sh", "ac": "sh"}


def _decoded_scene(raws: list[memoryview], header: Header, name: str) -> GaussianScene:
    """The scene of a file's streams: the octree's positions, and each attribute's integers in octree order made
    floats (:func:`.quantize.attribute_floats`, as :func:`.quantize.dequantize` makes them). The
    leaf counts and the precision classes, which the other streams' steps need, come first; then every other
    stream on a thread of its own (their kernels release the GIL), the first bad stream in file order raising."""
    n = header.num_splats
    extra = _stream_values(raws[1], 1, header, name).reshape(-1)
    if int(extra.sum()) + header.num_leaves != n:  # values < 2^32 and leaves < 2^30: no int64 overflow
        raise CorruptFileError(f"{name}: the octree leaves hold {int(extra.sum()) + header.num_leaves:,} splats, "
                               f"the header says {n:,}")
    classes = (_classes(_stream_values(raws[7], 7, header, name), header, name)
               if header.precision_classes > 1 else None)
    perm = precision.class_major(classes) if classes is not None else None
    params = params_of(header)

    def finite(x: np.ndarray, attr: str) -> np.ndarray:
        if not np.isfinite(x).all():
            raise CorruptFileError(f"{name}: decoded {attr.replace('_', ' ')} are not finite")
        return x

    def positions() -> np.ndarray:
        occupancy = _stream_values(raws[0], 0, header, name).reshape(-1).astype(np.uint8)
        if header.layouts[0] & streams.LEVEL_ORDER:
            status, occupancy = octree.from_level_order(occupancy)
            if status != octree.OK:
                raise CorruptFileError(f"{name}: {octree.DECODE_ERRORS[status]}")
        status, depths, cells = octree.decode_leaves(occupancy, header.num_leaves)
        if status != octree.OK:
            raise CorruptFileError(f"{name}: {octree.DECODE_ERRORS[status]}")
        origin = np.array(header.origin, dtype=np.float64)
        with np.errstate(all="ignore"):  # a forged root cube may overflow: caught by the finiteness check
            centres = octree.leaf_centres(cells, depths, origin, header.side).astype(np.float32)
        return finite(np.repeat(centres, extra + 1, axis=0), "means")

    def attribute(i: int) -> np.ndarray:
        """Stream i's attribute as the scene's floats."""
        attr = quantize.ATTRIBUTES[i - 2]
        values = _stream_values(raws[i], i, header, name)
        if attr == "opacity":
            values = values.reshape(-1)
        elif attr == "dc" and header.dc_differential:
            values = quantize.dc_from_differences(values)
        elif attr == "ac":
            values = values.reshape(n, (header.sh_degree + 1) ** 2 - 1, 3)
        if classes is not None and attr in header.precision_attributes:
            # coarsened attributes are stored class by class: their rows go back in octree order
            restored = precision.restore_rows(values, perm, classes)
            if restored is None:
                raise CorruptFileError(f"{name}: a {attr} value times its precision class's step leaves the "
                                       "32-bit range")
            values = restored
        with np.errstate(all="ignore"):  # per thread: a forged PF may overflow, caught by the finiteness check
            floats = quantize.attribute_floats(attr, values, params)
        finite(floats[:, 1:] if attr == "ac" else floats, SCENE_NAMES[attr])  # the AC's row 0 is the DC's
        return floats

    jobs = {0: positions, **{i: (lambda i=i: attribute(i)) for i in range(2, 2 + len(quantize.ATTRIBUTES))}}
    threaded = any(header.context_coded(i) for i in jobs)
    done = _longest_first(jobs, raws, len(jobs) if threaded else 1)
    floats = {attr: done[i + 2] for i, attr in enumerate(quantize.ATTRIBUTES)}
    sh = floats["ac"]
    sh[:, 0] = floats["dc"][:, 0]
    return GaussianScene(done[0], floats["scale"], floats["rotation"], floats["opacity"], sh)


def _classes(stream: np.ndarray, header: Header, name: str) -> np.ndarray:
    """The precision class of every splat (octree order) from the precision stream's values, checked against the
    header's class count."""
    classes = stream.reshape(-1)
    if classes.size and int(classes.max()) >= header.precision_classes:
        raise CorruptFileError(f"{name}: a splat of precision class {int(classes.max())}, the header has "
                               f"{header.precision_classes} classes")
    return classes.astype(np.uint8)


def decode_classes(data: bytes | memoryview, name: str = "input") -> np.ndarray:
    """Each splat's precision class in a compressed file (octree order; zeros for a file without classes).
    Raises :class:`CorruptFileError` for a bad file."""
    header = read_header(data, name)
    if header.precision_classes == 1:
        return np.zeros(header.num_splats, np.uint8)
    raw = container.read_streams(data, header, name)[7]
    return _classes(_stream_values(raw, 7, header, name), header, name)


def stream_values(data: bytes | memoryview, name: str = "input") -> list[np.ndarray]:
    """Every stream's integers as the file stores them, (count, components) each, whatever their coder; the
    octree's bytes depth first (a level-order stream put back in that order). Raises :class:`CorruptFileError`
    for a bad file."""
    header = read_header(data, name)
    values = _all_stream_values(container.read_streams(data, header, name), header, name)
    if header.layouts[0] & streams.LEVEL_ORDER:
        status, dfs = octree.from_level_order(values[0].reshape(-1).astype(np.uint8))
        if status != octree.OK:
            raise CorruptFileError(f"{name}: {octree.DECODE_ERRORS[status]}")
        values[0] = dfs.reshape(-1, 1)
    return values


def _all_stream_values(raws: list[memoryview], header: Header, name: str) -> list[np.ndarray]:
    """Every stream's integers; context-coded streams decode side by side on threads (their kernels release the
    GIL and share nothing), the first bad stream in file order raising."""
    coded = sum(header.context_coded(i) for i in range(len(raws)))
    jobs = {i: functools.partial(_stream_values, raw, i, header, name) for i, raw in enumerate(raws)}
    done = _longest_first(jobs, raws, coded)
    return [done[i] for i in range(len(raws))]


def _longest_first(jobs: dict[int, Callable[[], T]], raws: list[memoryview], threads: int) -> dict[int, T]:
    """Each job's result by stream index, the jobs on up to ``threads`` threads (fewer than 2: in this one) taken
    by the length of their stream, longest first, so that the last to start is a short one; the first failure in
    stream order raises."""
    workers = min(threads, len(jobs), os.cpu_count() or 1)
    if workers < 2:
        return {i: jobs[i]() for i in sorted(jobs)}
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {i: pool.submit(jobs[i]) for i in sorted(jobs, key=lambda i: -len(raws[i]))}
        return {i: futures[i].result() for i in sorted(jobs)}


def _stream_values(raw: bytes | memoryview, i: int, header: Header, name: str) -> np.ndarray:
    """Stream ``i``'s (count, components) integers from its buffer of :func:`.container.read_streams`."""
    (count, comps), w, lay = header.stream_shapes()[i], header.widths[i], header.layouts[i]
    stream, _, signed = header.streams[i]
    try:
        if not lay & streams.CONTEXT_CODED:
            return streams.unpack(raw, count, comps, w, lay, signed)
        if stream == "octree":
            return octree_coding.decode_octree(raw, count).reshape(-1, 1)
        return context_coding.decode_values(raw, count, comps, w, signed)
    except ValueError as exc:
        raise CorruptFileError(f"{name}: the {stream} stream: {exc}") from None
