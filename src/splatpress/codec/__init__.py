"""The codec: a (culled, compacted) scene to the bytes we ship and back (thesis chapter 8, 8.1–8.3).

This ``__init__`` is the face only; the files, in the order the encoder uses them:

- ``params.py``: the precision factors PF of Eq. 8.1 and 8.2 (:class:`CodecParams`), each with its reason.
- ``octree.py``: positions as octree leaves within γ_j of each splat (Eq. 8.1), and the octree order.
- ``quantize.py``: every other attribute, uniformly (Eq. 8.2), in RGB or YCoCg.
- ``streams.py``: the integers laid out attribute by attribute in octree order, with the candidate layouts.
- ``entropy.py``: zstd level 22 with bounded streaming decompression.
- ``rangecoder.py``, ``context_coding.py`` and ``octree_coding.py``: the other entropy coder, an adaptive binary
  range coder under context models of the values and of the octree's occupancy (container version 3), kept per
  stream where it is smaller than zstd.
- ``container.py``: the byte layout of a file (magic, header, CRC, frames) and its checked reader.
- ``scene_codec.py``: :func:`encode_scene`, the steps above in order, and :func:`reconstruct` (what the decoder
  will return, without the bytes).
- ``scene_decode.py``: :func:`decode`, their inverse, each stream's steps on a thread of its own.
- ``transcode.py``: a file's streams coded again by another coder (the same scene).
- ``files.py``: a compressed file on disk, ours or SPZ (read it refusing what is not one, describe it).
- ``spz.py``: Niantic's SPZ (versions 2–4), written and read, for the viewers that read it.
- ``targets.py``: the formats the encoder can write (ours, SPZ, PLY), each with its own quantization.
- ``errors.py``: :class:`CorruptFileError`, the one error the decoder raises.

Folders (an INRIA model in, a ``.ply`` or model folder out) are the application's: :mod:`splatpress.app.model_ops`.
"""

from splatpress.codec.container import Header, read_header
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.params import CodecParams
from splatpress.codec.scene_codec import Encoded, encode, encode_scene, position_tolerance, reconstruct
from splatpress.codec.scene_decode import decode, decode_cameras, decode_classes, params_of, stream_values
from splatpress.codec.transcode import transcode

__all__ = [
    "CodecParams",
    "CorruptFileError",
    "Encoded",
    "Header",
    "decode",
    "decode_cameras",
    "decode_classes",
    "encode",
    "encode_scene",
    "params_of",
    "position_tolerance",
    "read_header",
    "reconstruct",
    "stream_values",
    "transcode",
]
