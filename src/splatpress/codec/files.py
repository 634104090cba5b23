"""Compressed files on disk: read one (refusing what is not one), recognise one, describe one by attribute class.

Writing a model folder from a file, or a file from a model folder, is the application's job
(:mod:`splatpress.app.model_ops`): the codec knows scenes and bytes, not the INRIA folder layout.
"""

from __future__ import annotations

import os
from pathlib import Path

from splatpress.codec import container, decode_cameras, read_header
from splatpress.codec.errors import CorruptFileError

SUFFIX = ".splatpress"


def read_compressed(path: str | os.PathLike[str]) -> bytes:
    """The bytes of a compressed file, refusing what is not one of ours before reading it whole."""
    p = Path(path)
    if not p.is_file():
        raise CorruptFileError(f"{p}: no such file")
    with p.open("rb") as handle:
        if not container.is_container(handle.read(len(container.MAGIC))):
            raise CorruptFileError(f"{p}: not a splatpress file (bad magic)")
        handle.seek(0)
        return handle.read()


def class_sizes(header: container.Header) -> dict[str, tuple[int, int | None]]:
    """Per attribute class of Table 8.2: (serialized bytes, compressed bytes); compressed is None with one frame."""
    raw = header.raw_lengths()
    out: dict[str, list[int | None]] = {c: [0, 0] for c in container.CLASSES}
    for i, (_, cls, _) in enumerate(container.STREAMS):
        out[cls][0] += raw[i]
        if header.frame_mode == container.PER_STREAM and out[cls][1] is not None:
            out[cls][1] += header.frame_lengths[i]
        else:
            out[cls][1] = None
    return {c: (v[0], v[1]) for c, v in out.items()}


def describe(path: str | os.PathLike[str]) -> str:
    """The header of a compressed file and its bytes per attribute class (the columns of Table 8.2)."""
    data = read_compressed(path)
    h = read_header(data, str(path))
    n = h.num_splats
    m = (h.sh_degree + 1) ** 2
    rule = ("nearest camera" if h.position_rule == container.RULE_CAMERAS
            else f"scene extent (R = {h.extent_radius:.6g})")
    lines = [
        f"file            {path}",
        f"format          splatpress container v{container.VERSION}",
        f"splats          {n:,}",
        f"sh degree       {h.sh_degree}",
        f"colour space    {h.colour_space}",
        f"octree          {h.num_nodes:,} nodes, {h.num_leaves:,} leaves, root corner "
        f"({h.origin[0]:.6g}, {h.origin[1]:.6g}, {h.origin[2]:.6g}), side {h.side:.6g}",
        f"positions       gamma = PF * l_min, PF {h.position_pf:g}, l_min from the {rule}",
        f"precision (PF)  scale {h.scale_pf:g}, opacity {h.opacity_pf:g} (boost {h.opacity_boost:g}), "
        f"rotation {h.rotation_pf:g}, DC {h.dc_pf:g}{' differential' if h.dc_differential else ''}, AC {h.ac_pf:g}",
        f"frames          {'one zstd frame' if h.frame_mode == container.SINGLE_FRAME else 'one zstd frame per stream'}"
        f" (level 22)",
        f"iteration       {'unknown' if h.iteration is None else h.iteration}",
        f"cameras         {_cameras_line(data, h, str(path))}",
        f"file size       {h.file_size:,} bytes ({h.file_size / max(n, 1):.2f} bytes per splat, "
        f"header {h.header_size})",
        "",
        f"{'attribute class':<16}{'float32 size':>14}{'serialized':>13}{'compressed':>13}{'% of total':>11}"
        f"{'B/splat':>9}{'factor':>8}",
    ]
    sizes = class_sizes(h)
    total_payload = h.file_size - h.header_size
    float_total = 0
    for cls in container.CLASSES:
        floats = container.PLY_FLOATS[cls] * ((m - 1) if cls == "ac" else 1)
        f32 = 4 * floats * n
        float_total += f32
        raw, comp = sizes[cls]
        if comp is None:
            lines.append(f"{cls:<16}{f32:>14,}{raw:>13,}{'(one frame)':>13}")
            continue
        factor = f"{f32 / comp:.1f}x" if comp else "-"
        lines.append(f"{cls:<16}{f32:>14,}{raw:>13,}{comp:>13,}{100 * comp / max(total_payload, 1):>10.1f}%"
                     f"{comp / max(n, 1):>9.2f}{factor:>8}")
    lines.append(f"{'total':<16}{float_total:>14,}{sum(r for r, _ in sizes.values()):>13,}{h.file_size:>13,}"
                 f"{'100.0%':>11}{h.file_size / max(n, 1):>9.2f}{float_total / h.file_size:>7.1f}x")
    return "\n".join(lines)


def _cameras_line(data: bytes, header: container.Header, name: str) -> str:
    cameras = decode_cameras(data, name)
    if cameras is None:
        return "none"
    return f"{len(cameras)} (a cameras.json of {header.frame_lengths[-1]:,} bytes in the file)"


def is_compressed_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a file that starts with the container's magic."""
    p = Path(path)
    if not p.is_file():
        return False
    with p.open("rb") as handle:
        return container.is_container(handle.read(len(container.MAGIC)))
