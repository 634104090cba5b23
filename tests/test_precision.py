"""Importance-aware precision (splatpress.codec.precision): the class rule on hand-made importances, the
quantizer's integers against the formula, the class-by-class layout against a scene on the coarse grid, the
version 2 container's refusals, and version 1 files still decoding."""

from __future__ import annotations

import hashlib
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from splatpress import codec
from splatpress.cli import main
from splatpress.codec import container, quantize
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.params import CodecParams
from splatpress.codec.precision import class_major, precision_classes
from splatpress.errors import InputError
from splatpress.scene import GaussianScene

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("means", "log_scales", "quats", "opacity_logits", "sh")


def refix_crc(data: bytes | bytearray) -> bytes:
    data = bytes(data)
    return data[:12] + struct.pack("<I", zlib.crc32(data[16:])) + data[16:]


def same_bits(a: GaussianScene, b: GaussianScene) -> bool:
    return all(np.array_equal(getattr(a, f).view(np.uint32), getattr(b, f).view(np.uint32)) for f in FIELDS)


@pytest.fixture(scope="module")
def scene(scene_factory: Callable[..., GaussianScene]) -> GaussianScene:
    return scene_factory(5, n=1200)


@pytest.fixture(scope="module")
def cameras(camera_factory):
    return list(camera_factory(64, 48).values())


def test_classes_by_hand() -> None:
    """The reference is f times the mean importance (here 160 / 10 = 16). At f = 1, 16 stays at full precision (a
    tie keeps class 0) and below it one class per factor of 4 (⌈½·log2(16/w)⌉: 15.9 → 1, 4 → 1, 3.9 → 2, 1 → 2,
    0.5 → 3), capped at K − 1; an unseen splat takes the coarsest class. At f = ½ the reference is 8: 15.9 → 0,
    4 and 3.9 → 1, 1 → 2 (1.5 rounds up), 0.5 → 2."""
    w = np.array([64.0, 16.0, 15.9, 4.0, 3.9, 1.0, 0.5, 0.0, 22.7, 32.0])
    assert w.sum() == pytest.approx(160.0)
    assert precision_classes(w, 1.0, 4).tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 0, 0]
    assert precision_classes(w, 1.0, 3).tolist() == [0, 0, 1, 1, 2, 2, 2, 2, 0, 0]
    assert precision_classes(w, 0.5, 4).tolist() == [0, 0, 0, 1, 1, 2, 2, 3, 0, 0]
    assert precision_classes(w, 1e-9, 4).tolist() == [0, 0, 0, 0, 0, 0, 0, 3, 0, 0]  # every seen splat at full
    assert not precision_classes(w, 0.5, 1).any()
    assert precision_classes(np.zeros(3), 0.5, 2).tolist() == [1, 1, 1]
    # the rule against its closed form on random importances, and the anchor's independence of the splat count:
    # splats no view sees change the mean, so the same reference needs f scaled by the count
    rng = np.random.default_rng(1)
    w = rng.lognormal(0, 3, 5000)
    ref = 0.3 * w.mean()
    expected = np.clip(np.ceil(0.5 * np.log2(ref / w)), 0, 3)
    assert np.array_equal(precision_classes(w, 0.3, 4), expected)
    padded = precision_classes(np.concatenate([w, np.zeros(5000)]), 0.6, 4)
    assert np.array_equal(padded[:5000], expected) and (padded[5000:] == 3).all()
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="fraction"):
            precision_classes(w, bad, 3)
    with pytest.raises(ValueError, match="classes"):
        precision_classes(w, 0.5, 5)


def test_class_major_is_a_stable_sort() -> None:
    classes = np.array([2, 0, 1, 0, 2, 1, 0], np.uint8)
    assert class_major(classes).tolist() == [1, 3, 6, 2, 5, 0, 4]


def test_quantized_integers_follow_the_formula(scene: GaussianScene) -> None:
    """q = ⌊½ + x·PF·2^−s⌋ for the named attributes (Eq. 8.2 at the class's step), the class-free integers for the
    others, and x̂ = q·2^s/PF: the de-quantized values lie within half a class step of the input."""
    params = CodecParams(precision_attributes=("scale", "rotation", "dc", "ac"))
    rng = np.random.default_rng(3)
    shifts = rng.integers(0, 3, scene.num_splats)
    q = quantize.quantize(scene, params, shifts=shifts)
    plain = quantize.quantize(scene, params)
    step = 2.0 ** shifts
    log_scales = scene.log_scales.astype(np.float64)
    assert np.array_equal(q.scale, np.floor(0.5 + log_scales * params.scale_pf / step[:, None]).astype(np.int64))
    assert np.array_equal(q.opacity, plain.opacity)  # not named here
    sh = quantize.to_colour_space(scene.sh, params.colour_space)
    assert np.array_equal(q.dc, np.floor(0.5 + sh[:, 0] * params.dc_pf / step[:, None]).astype(np.int64))
    assert np.array_equal(q.ac, np.floor(0.5 + sh[:, 1:] * params.ac_pf / step[:, None, None]).astype(np.int64))
    out = quantize.round_trip(scene, params, ("scale", "rotation", "dc", "ac"), shifts)
    err = np.abs(out.log_scales.astype(np.float64) - log_scales)
    assert (err <= 0.5 * step[:, None] / params.scale_pf + 1e-6).all()
    assert (err[shifts == 2] > 0.5 / params.scale_pf).any()  # coarser than class 0 where the class says so
    # quantizing the result again at the same classes gives the same integers
    again = quantize.quantize(out, params, shifts=shifts)
    assert np.array_equal(again.scale, q.scale) and np.array_equal(again.ac, q.ac)


def _on_coarse_grid(scene: GaussianScene, params: CodecParams, shifts: np.ndarray) -> GaussianScene:
    """``scene`` with every named attribute already on its class's grid (and the rest on Eq. 8.2's). Rotations are
    taken near the identity first, so that no rounded x, y, z leaves the unit ball (the decoder renormalises
    those, off the grid)."""
    scene = scene.copy()
    q = quantize.canonical_quaternions(scene.quats)
    q[:, 0] = 1.0
    q[:, 1:] *= 0.3
    scene.quats = quantize.canonical_quaternions(q).astype(np.float32)
    return quantize.round_trip(quantize.round_trip(scene, params, quantize.ATTRIBUTES, shifts), params,
                               quantize.ATTRIBUTES)


@pytest.mark.parametrize("frame_mode", [container.SINGLE_FRAME, container.PER_STREAM])
@pytest.mark.parametrize("named", [("scale", "rotation", "dc", "ac"), quantize.ATTRIBUTES, ("ac",)])
def test_class_by_class_layout_decodes_to_the_same_scene(scene: GaussianScene, cameras, frame_mode: int,
                                                         named: tuple[str, ...]) -> None:
    """A scene already on each splat's class grid decodes from a version 2 file to the scene the version 1 file
    of the same scene decodes to, bit for bit: the rows went out class by class and came back in octree order.
    The classes the file holds are the rule's, in octree order."""
    params = CodecParams(precision_classes=4, full_precision_fraction=0.6, precision_attributes=named)
    weights = np.random.default_rng(0).lognormal(0, 2, scene.num_splats)
    classes = precision_classes(weights, params.full_precision_fraction, 4)
    on_grid = _on_coarse_grid(scene, params, classes)
    v2 = codec.encode_scene(on_grid, cameras, params, frame_mode=frame_mode, importance=weights, coder="zstd")
    v1 = codec.encode_scene(on_grid, cameras, CodecParams(precision_classes=1), frame_mode=frame_mode,
                            coder="zstd")
    assert v2.header.version == 2 and v1.header.version == 1
    decoded = codec.decode(v2.data)
    assert same_bits(decoded, v2.decoded) and same_bits(decoded, codec.decode(v1.data))
    assert np.array_equal(codec.decode_classes(v2.data), classes[v2.order])
    assert len(v2.data) < len(v1.data)  # the coarse classes' integers are smaller


def test_without_importance_or_with_one_class_the_file_is_version_1(scene: GaussianScene, cameras) -> None:
    """Without classes, a zstd-only file is version 1 and a default one (context-coded streams) version 3
    without classes; one class in use is no class."""
    assert codec.encode_scene(scene, cameras, coder="zstd").header.version == 1
    plain = codec.encode(scene, cameras)
    assert codec.read_header(plain).version == 3 and codec.read_header(plain).precision_classes == 1
    everyone = np.ones(scene.num_splats)  # all at the reference: every splat in class 0
    assert codec.encode(scene, cameras, importance=everyone) == plain
    assert codec.encode(scene, cameras, CodecParams(precision_classes=1), importance=np.arange(1200.0)) == plain


def test_version_1_files_still_decode() -> None:
    """The committed version 1 seed file (written before precision classes existed) decodes to its recorded ply."""
    from tests.test_web import _ply_bytes

    data = (ROOT / "web" / "test" / "data" / "seed.splatpress").read_bytes()
    assert codec.read_header(data).version == 1
    sha = hashlib.sha256(_ply_bytes(codec.decode(data))).hexdigest()
    assert sha == (ROOT / "web" / "test" / "data" / "seed.ply.sha256").read_text().strip()


def _v2(scene: GaussianScene, cameras) -> bytes:
    params = CodecParams(precision_classes=3)
    weights = np.random.default_rng(2).lognormal(0, 2, scene.num_splats)
    return codec.encode_scene(scene, cameras, params, frame_mode=container.PER_STREAM, importance=weights,
                              coder="zstd").data


@pytest.mark.parametrize("at, value", [(34, 0), (34, 1), (34, 5), (35, 0), (35, 32), (8, 1)])
def test_forged_precision_header_is_refused(scene: GaussianScene, cameras, at: int, value: int) -> None:
    data = bytearray(_v2(scene, cameras))
    data[at] = value
    with pytest.raises(CorruptFileError, match="precision classes"):
        codec.decode(refix_crc(data), "f.splatpress")


def _replace_stream(data: bytes, index: int, raw: bytes) -> bytes:
    from splatpress.codec import entropy

    h = codec.read_header(data)
    offsets = np.cumsum([h.header_size, *h.frame_lengths]).tolist()
    frame = entropy.compress(raw)
    out = bytearray(data[:offsets[index]] + frame + data[offsets[index + 1]:])
    struct.pack_into("<Q", out, container._FIXED.size + 2 * len(h.streams) + 8 * index, len(frame))
    return refix_crc(out)


def test_forged_classes_and_ranges_are_refused(scene: GaussianScene, cameras) -> None:
    data = _v2(scene, cameras)
    h = codec.read_header(data)
    raws = container.read_streams(data, h)
    classes = codec.decode_classes(data).copy()
    classes[5] = 3  # the header has 3 classes: 0, 1, 2
    dense = bytearray(data)
    dense[container._FIXED.size + 2 * 7 + 1] = 0  # the stream's layout: dense bytes
    with pytest.raises(CorruptFileError, match="precision class 3"):
        codec.decode(_replace_stream(refix_crc(dense), 7, classes.tobytes()))
    assert raws[7]
    # a 4-byte scale at the coarsest class: q·2^2 past 2^31
    assert h.widths[2] in (1, 2, 4)
    n = h.num_splats
    values = np.zeros((n, 3), np.int64)
    values[:, :] = 1 << 30
    from splatpress.codec import streams

    raw, width = streams.pack(values, 0, True)
    forged = bytearray(data)
    table = container._FIXED.size
    forged[table + 2 * 2: table + 2 * 2 + 2] = bytes([width, 0])
    with pytest.raises(CorruptFileError, match="32-bit range"):
        codec.decode(_replace_stream(refix_crc(forged), 2, raw))


def test_encoder_refuses_values_past_the_range(scene: GaussianScene, cameras) -> None:
    big = scene.copy()
    big.log_scales = big.log_scales.copy()
    # splat 0 in class 1: its stored ⌊½ + x·PF/2⌋ fits 32 bits, but times 2 it leaves the format's range
    big.log_scales[0] = 1.9e8
    weights = np.ones(scene.num_splats)
    weights[0] = 1e-9
    with pytest.raises(InputError, match="32 bits"):
        codec.encode_scene(big, cameras, CodecParams(precision_classes=2), importance=weights)


def test_info_names_the_classes(scene: GaussianScene, cameras, tmp_path: Path, capsys) -> None:
    path = tmp_path / "s.splatpress"
    path.write_bytes(_v2(scene, cameras))
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "container v2" in out and "3 classes on scale, opacity, rotation, dc, ac" in out
    assert "class 2 (step x4)" in out
    assert "precision" in out.split("attribute class")[1]


def test_benchmark_order0_entropy_by_hand() -> None:
    """benchmarks/precision.py's order-0 bits: a column of 4 symbols with counts 2, 1, 1 codes in 2·1 + 1·2 + 1·2
    = 6 bits; given the rows' classes, each part is counted apart (a constant part costs nothing)."""
    from benchmarks.precision import order0_bits

    col = np.array([[5], [5], [7], [9]])
    assert order0_bits(col) == pytest.approx(6.0)
    assert order0_bits(np.hstack([col, col])) == pytest.approx(12.0)
    assert order0_bits(col, np.array([0, 0, 1, 1])) == pytest.approx(2.0)


def test_codec_alone_takes_the_classes_from_the_models_cameras(scene: GaussianScene, tmp_path: Path) -> None:
    """``compress --no-cull --no-compact`` on a model with cameras: each splat's class from its contribution to
    those cameras (rendered at most 480 pixels wide), the file's classes equal to the rule's on that importance;
    ``--precision-classes 1`` writes a file without classes."""
    from splatpress.app.example import example_cameras
    from splatpress.app.model_ops import importance_cameras
    from splatpress.io.cameras_json import write_cameras_json
    from splatpress.io.ply import write_ply
    from splatpress.stages.observations import importance

    model = tmp_path / "model"
    write_ply(scene, model / "point_cloud" / "iteration_7000" / "point_cloud.ply")
    cams = example_cameras(6, 960, 720)
    write_cameras_json(cams, model / "cameras.json")
    small = importance_cameras(cams)
    assert (small[0].width, small[0].height) == (480, 360) and small[0].fov_x == pytest.approx(cams[0].fov_x)
    out, flat = tmp_path / "c.splatpress", tmp_path / "flat.splatpress"
    assert main(["compress", "-q", "-m", str(model), "-o", str(out), "--no-cull", "--no-compact"]) == 0
    assert main(["compress", "-q", "-m", str(model), "-o", str(flat), "--no-cull", "--no-compact",
                 "--precision-classes", "1"]) == 0
    data = out.read_bytes()
    assert codec.read_header(data).precision_classes == CodecParams().precision_classes
    assert codec.read_header(data).ac_pf == CodecParams().dense_ac_pf  # the lighting is not compacted
    assert codec.read_header(flat.read_bytes()).precision_classes == 1
    loaded = codec.decode_cameras(data)
    weights = importance(scene, importance_cameras(loaded), progress=False)
    expected = codec.encode_scene(scene, loaded, CodecParams(), importance=weights)
    assert np.array_equal(codec.decode_classes(data), codec.decode_classes(expected.data))
    assert len(data) < len(flat.read_bytes())


def test_restore_rows_against_numpy() -> None:
    """The decoder's one-pass kernel against the same inverse written with numpy: scatter row r to splat perm[r]
    and multiply by 2^class; None exactly when a product leaves the 32-bit range."""
    from splatpress.codec.precision import restore_rows

    rng = np.random.default_rng(4)
    classes = rng.integers(0, 4, 500).astype(np.uint8)
    perm = class_major(classes)
    stored = rng.integers(-1000, 1000, (500, 3)).astype(np.int16)
    want = np.empty((500, 3), np.int64)
    want[perm] = stored.astype(np.int64) * (2 ** classes[perm].astype(np.int64))[:, None]
    got = restore_rows(stored, perm, classes)
    assert got is not None and got.dtype == np.int32 and np.array_equal(got, want)
    edge = np.zeros((500, 1), np.int64)
    edge[0] = (2**31 - 1) >> int(classes[perm[0]])  # the largest value that fits at that class
    assert restore_rows(edge, perm, classes) is not None
    edge[0] += 1 if classes[perm[0]] else 2**31
    assert restore_rows(edge, perm, classes) is None
