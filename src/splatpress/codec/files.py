"""Compressed files on disk: read one (refusing what is not one), recognise one, describe one by attribute class.
Both kinds of compressed file are read here: ours (``.splatpress``) and SPZ (:mod:`splatpress.codec.spz`).

Writing a model folder from a file, or a file from a model folder, is the application's job
(:mod:`splatpress.app.model_ops`): the codec knows scenes and bytes, not the INRIA folder layout.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from splatpress.cameras import Camera
from splatpress.codec import container, decode, decode_cameras, decode_classes, read_header, spz
from splatpress.codec.errors import CorruptFileError
from splatpress.scene import GaussianScene

SUFFIX = ".splatpress"
_GZIP = b"\x1f\x8b"


@dataclass
class LoadedFile:
    """A compressed file decoded: its scene, the cameras it carries (None: none), its training iteration (None:
    unknown), its format (``splatpress`` or ``spz``) and whether it records a white background (SPZ records
    none: False)."""

    scene: GaussianScene
    cameras: list[Camera] | None
    iteration: int | None
    kind: str
    white_background: bool = False


def file_kind(path: str | os.PathLike[str]) -> str | None:
    """``splatpress`` or ``spz`` for a file that starts as one (an SPZ file is gzip, so a gzip file named
    ``.spz`` counts), None for anything else."""
    p = Path(path)
    if not p.is_file():
        return None
    with p.open("rb") as handle:
        head = handle.read(len(container.MAGIC))
    if container.is_container(head):
        return "splatpress"
    if head[:4] == spz.MAGIC.to_bytes(4, "little") or (head[:2] == _GZIP and p.suffix.lower() == ".spz"):
        return "spz"
    return None


def load_compressed(path: str | os.PathLike[str]) -> LoadedFile:
    """Decode a ``.splatpress`` or an SPZ file, everything checked (:class:`CorruptFileError` otherwise)."""
    if file_kind(path) == "spz":
        scene, _ = spz.decode_spz(Path(path).read_bytes(), str(path))
        return LoadedFile(scene, None, None, "spz")
    data = read_compressed(path)
    header = read_header(data, str(path))
    return LoadedFile(decode(data, str(path)), decode_cameras(data, str(path)), header.iteration, "splatpress",
                      header.white_background)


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
    if header.precision_classes > 1:
        out["precision"] = [0, 0]
    for i, (_, cls, _) in enumerate(header.streams):
        out[cls][0] += raw[i]
        if header.frame_mode == container.PER_STREAM and out[cls][1] is not None:
            out[cls][1] += header.frame_lengths[i]
        else:
            out[cls][1] = None
    return {c: (v[0], v[1]) for c, v in out.items()}


def describe_spz(path: str | os.PathLike[str]) -> str:
    """The header of an SPZ file, its blocks' sizes and the scene's extent."""
    data = Path(path).read_bytes()
    scene, h = spz.decode_spz(data, str(path))
    lo, hi = scene.bounds()
    n = h.num_points
    used = spz.sh_bits_used(spz.read_header(data, str(path))[1][5], n, h.sh_degree)
    sh_bits = ", ".join(f"degree {d + 1} {'all zero' if b is None else f'{b} bits'}" for d, b in enumerate(used))
    container_kind = "zstd, one frame per block" if h.version == 4 else "one gzip stream"
    lines = [
        f"file            {path}",
        f"format          SPZ v{h.version} ({container_kind})",
        f"splats          {n:,}",
        f"sh degree       {h.sh_degree}" + (f" (AC bytes rounded to: {sh_bits})" if used else ""),
        f"positions       24-bit fixed point, {h.fractional_bits} fractional bits (step {2.0 ** -h.fractional_bits:g})",
        f"flags           {'antialiased' if h.antialiased else 'none'}",
        f"bounding box    min ({lo[0]:.4g}, {lo[1]:.4g}, {lo[2]:.4g})  max ({hi[0]:.4g}, {hi[1]:.4g}, {hi[2]:.4g})",
        f"file size       {h.file_bytes:,} bytes ({h.file_bytes / n:.2f} bytes per splat)",
    ]
    return "\n".join(lines)


def describe(path: str | os.PathLike[str]) -> str:
    """The header of a compressed file and its bytes per attribute class (the columns of Table 8.2); an SPZ file
    by :func:`describe_spz`."""
    if file_kind(path) == "spz":
        return describe_spz(path)
    data = read_compressed(path)
    h = read_header(data, str(path))
    n = h.num_splats
    m = (h.sh_degree + 1) ** 2
    rule = ("nearest camera" if h.position_rule == container.RULE_CAMERAS
            else f"scene extent (R = {h.extent_radius:.6g})")
    frames = ("one zstd frame (level 22)" if h.frame_mode == container.SINGLE_FRAME
              else "one frame per stream, zstd (level 22) or context-coded")
    lines = [
        f"file            {path}",
        f"format          splatpress container v{h.version}",
        f"splats          {n:,}",
        f"sh degree       {h.sh_degree}",
        f"colour space    {h.colour_space}",
        f"octree          {h.num_nodes:,} nodes, {h.num_leaves:,} leaves, root corner "
        f"({h.origin[0]:.6g}, {h.origin[1]:.6g}, {h.origin[2]:.6g}), side {h.side:.6g}",
        f"positions       gamma = PF * l_min, PF {h.position_pf:g}, l_min from the {rule}",
        f"precision (PF)  scale {h.scale_pf:g}, opacity {h.opacity_pf:g} (boost {h.opacity_boost:g}), "
        f"rotation {h.rotation_pf:g}, DC {h.dc_pf:g}{' differential' if h.dc_differential else ''}, AC {h.ac_pf:g}",
        f"precision       {_precision_line(data, h, str(path))}",
        f"frames          {frames}",
        f"stream coders   {', '.join(f'{k} {v}' for k, v in h.stream_coders().items())}",
        f"iteration       {'unknown' if h.iteration is None else h.iteration}",
        f"background      {'white' if h.white_background else 'black'} (what the scene was trained on)",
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
    for cls in sizes:
        floats = container.PLY_FLOATS.get(cls, 0) * ((m - 1) if cls == "ac" else 1)
        f32 = 4 * floats * n
        float_total += f32
        raw, comp = sizes[cls]
        if comp is None:
            lines.append(f"{cls:<16}{f32:>14,}{raw:>13,}{'(one frame)':>13}")
            continue
        factor = f"{f32 / comp:.1f}x" if comp and f32 else "-"
        lines.append(f"{cls:<16}{f32:>14,}{raw:>13,}{comp:>13,}{100 * comp / max(total_payload, 1):>10.1f}%"
                     f"{comp / max(n, 1):>9.2f}{factor:>8}")
    lines.append(f"{'total':<16}{float_total:>14,}{sum(r for r, _ in sizes.values()):>13,}{h.file_size:>13,}"
                 f"{'100.0%':>11}{h.file_size / max(n, 1):>9.2f}{float_total / h.file_size:>7.1f}x")
    return "\n".join(lines)


def _precision_line(data: bytes, header: container.Header, name: str) -> str:
    if header.precision_classes == 1:
        return "one class (every splat at the PFs above)"
    counts = np.bincount(decode_classes(data, name), minlength=header.precision_classes)
    share = ", ".join(f"class {k} (step x{1 << k}) {100 * c / max(header.num_splats, 1):.1f} %"
                      for k, c in enumerate(counts))
    return f"{header.precision_classes} classes on {', '.join(header.precision_attributes)}: {share}"


def _cameras_line(data: bytes, header: container.Header, name: str) -> str:
    cameras = decode_cameras(data, name)
    if cameras is None:
        return "none"
    return f"{len(cameras)} (a cameras.json of {header.frame_lengths[-1]:,} bytes in the file)"


def is_compressed_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a compressed file of either kind (:func:`file_kind`)."""
    return file_kind(path) is not None
