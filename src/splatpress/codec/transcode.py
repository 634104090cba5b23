"""A compressed file's streams coded again by another coder: the same integers, so the same decoded scene.

``transcode(data, "zstd")`` turns a file with context-coded streams (container version 3) into the zstd-only file
every earlier decoder reads; ``transcode(data, "auto")`` the other way. Nothing is quantized again: each stream's
integers are decoded and coded as :func:`.scene_codec.encode_scene` codes them (:func:`.scene_codec.stream_frame`,
each stream's layout chosen anew), so the result is the file the encoder would have written with that coder.
The file comes out with one frame per stream, the encoder's default framing.
"""

from __future__ import annotations

from copy import deepcopy

from splatpress.codec import container, octree
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.params import CODERS
from splatpress.codec.scene_codec import AUTO_LAYOUT, stream_frame
from splatpress.codec.scene_decode import stream_values


def transcode(data: bytes | memoryview, coder: str, name: str = "input") -> bytes:
    """``data`` with every stream coded by ``coder`` (one of :data:`.params.CODERS`). Raises
    :class:`~splatpress.codec.errors.CorruptFileError` for a bad file."""
    if coder not in CODERS:
        raise ValueError(f"unknown stream coder {coder!r} (one of {', '.join(CODERS)})")
    header = deepcopy(container.read_header(data, name))
    values = stream_values(data, name)  # the octree's bytes depth first, as the coders take them
    cameras = container.read_cameras_frame(data, header, name)
    status, _, _ = octree.decode_leaves(values[0].reshape(-1).astype("u1"), header.num_leaves)
    if status != octree.OK:  # a tree the encoder cannot have written: refused before it is coded again
        raise CorruptFileError(f"{name}: {octree.DECODE_ERRORS[status]}")
    header.frame_mode = container.PER_STREAM
    frames = []
    for i, (stream, _, signed) in enumerate(header.streams):
        lay, _, width, frame = stream_frame(stream, values[i], signed, AUTO_LAYOUT, coder)
        header.layouts[i], header.widths[i] = lay, width
        frames.append(frame)
    return container.write(header, None, cameras, stream_frames=frames)
