"""The context-modelled stream coder: bytes equal to an independent twin, exact round trips at every width and
edge value, a code length within a few bytes of the models' ideal, bounded refusal of forged or truncated frames,
and version 3 files that decode to the scene of their zstd-only twin."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from splatpress import codec
from splatpress.codec import container, context_coding, octree, octree_coding, rangecoder, streams
from splatpress.codec.errors import CorruptFileError
from splatpress.scene import GaussianScene
from tests.twins import context_twin


@pytest.fixture(scope="module")
def scene(scene_factory: Callable[..., GaussianScene]) -> GaussianScene:
    return scene_factory(9, n=1200)


@pytest.fixture(scope="module")
def cameras(camera_factory):
    return list(camera_factory(64, 48).values())


def _sample(rng: np.random.Generator, n: int, comps: int, width: int, signed: bool) -> np.ndarray:
    """Correlated values along the rows (a random walk) with zeros and the width's extremes mixed in."""
    top = (1 << (8 * width - 1)) if signed else (1 << (8 * width)) - 1
    walk = np.cumsum(rng.integers(-3, 4, size=(n, comps)), axis=0) * rng.integers(1, 1 + top // 64 + 1)
    v = np.clip(walk, -top if signed else 0, top - 1 if signed else top)
    v[rng.random((n, comps)) < 0.3] = 0
    if signed:
        v.flat[rng.integers(v.size)] = -top  # zigzag 2^(8w) − 1, the largest the width holds
        v.flat[rng.integers(v.size)] = top - 1
    else:
        v.flat[rng.integers(v.size)] = top
    return v.astype(np.int64)


@pytest.mark.parametrize("width", [1, 2, 4])
@pytest.mark.parametrize("signed", [True, False])
def test_values_equal_the_twin_and_round_trip(width: int, signed: bool) -> None:
    rng = np.random.default_rng(width * 2 + signed)
    for n, comps in ((1, 1), (300, 3), (120, 45)):
        v = _sample(rng, n, comps, width, signed)
        code = context_coding.encode_values(v, width, signed)
        assert code is not None
        assert code == context_twin.encode_values(v, width, signed)
        assert np.array_equal(context_coding.decode_values(code, n, comps, width, signed), v)


def test_octree_equals_the_twin_and_round_trips() -> None:
    rng = np.random.default_rng(3)
    means = np.concatenate([rng.normal(0, 1, (1500, 3)), rng.normal(4, 0.05, (500, 3))]).astype(np.float32)
    tree = octree.build_octree(means, np.full(2000, 0.01))
    code = octree_coding.encode_octree(tree.occupancy)
    assert code is not None and code == context_twin.encode_octree(tree.occupancy)
    assert np.array_equal(octree_coding.decode_octree(code, tree.occupancy.size), tree.occupancy)
    assert len(code) < len(codec.entropy.compress(tree.occupancy.tobytes()))


def _ideal_bits(bits: list[tuple[int, int]]) -> float:
    """−Σ log2 P(bit) under the coder's own adaptive rule, for (model, bit) pairs."""
    probs: dict[int, int] = {}
    counts: dict[int, int] = {}
    total = 0.0
    for m, bit in bits:
        p, n = probs.get(m, rangecoder.HALF), counts.get(m, 0)
        total -= math.log2((p if bit == 0 else rangecoder.ONE - p) / rangecoder.ONE)
        rate = rangecoder.ONE // (n + 2)
        probs[m] = p + ((rangecoder.ONE - p) * rate >> 16) if bit == 0 else p - (p * rate >> 16)
        counts[m] = min(n + 1, rangecoder.ADAPT_LIMIT)
    return total


def test_range_coder_is_within_bytes_of_the_ideal_code_length() -> None:
    """Arithmetic coding's promise: the frame is the models' ideal code length plus a constant (the flush and the
    leading zero byte), whatever the skew of the bits."""
    rng = np.random.default_rng(1)
    for skew in (0.5, 0.9, 0.999):
        pairs = [(int(m), int(rng.random() < (1 - skew if m % 2 else skew))) for m in rng.integers(0, 8, 20000)]
        models = rangecoder.new_models(8)
        out = np.zeros(40000, np.uint8)
        st = rangecoder.encoder_state()
        for m, bit in pairs:
            rangecoder.encode_bit(st, out, models, m, bit)
        length = rangecoder.encoder_finish(st, out)
        ideal = _ideal_bits(pairs) / 8
        assert ideal <= length <= ideal + 6 + 1e-3 * ideal, (skew, length, ideal)


def test_all_zero_and_constant_streams_cost_almost_nothing() -> None:
    zeros = np.zeros((20000, 45), np.int64)
    code = context_coding.encode_values(zeros, 1, True)
    assert code is not None and len(code) < 400
    assert np.array_equal(context_coding.decode_values(code, 20000, 45, 1, True), zeros)


def test_truncated_or_forged_frames_are_refused_or_decode_bounded() -> None:
    rng = np.random.default_rng(7)
    v = _sample(rng, 400, 3, 2, True)
    code = context_coding.encode_values(v, 2, True)
    assert code is not None
    for cut in (0, 1, 5, len(code) // 2, len(code) - 1):
        with pytest.raises(ValueError, match="truncated"):
            context_coding.decode_values(code[:cut], 400, 3, 2, True)
    for _ in range(200):
        forged = rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
        try:
            out = context_coding.decode_values(forged, 400, 3, 2, True)
        except ValueError:
            continue
        assert out.shape == (400, 3) and (np.abs(out) <= 1 << 15).all()
    occ = octree.build_octree(rng.normal(0, 1, (300, 3)).astype(np.float32), np.full(300, 0.01)).occupancy
    occ_code = octree_coding.encode_octree(occ)
    assert occ_code is not None
    with pytest.raises(ValueError, match="truncated"):
        octree_coding.decode_octree(occ_code[:-1], occ.size)


def test_a_frame_that_claims_many_values_stops_early() -> None:
    """A tiny frame for a huge count is refused as soon as the decoder has read past it, not after decoding every
    value (the count comes from a header a forger controls)."""
    import time

    start = time.perf_counter()
    with pytest.raises(ValueError, match="truncated"):
        context_coding.decode_values(bytes(16), 2_000_000, 45, 4, True)
    assert time.perf_counter() - start < 5.0


def test_version_3_file_decodes_to_its_zstd_twin(scene: GaussianScene, cameras) -> None:
    """The default coder context-codes the streams where that is smaller (a version 3 file); the scene it decodes
    to is the zstd-only file's, bit for bit, and the file is smaller."""
    auto = codec.encode_scene(scene, cameras)
    plain = codec.encode_scene(scene, cameras, coder="zstd")
    forced = codec.encode_scene(scene, cameras, coder="context")
    assert auto.header.version == 3 and plain.header.version == 1
    assert any(auto.header.context_coded(i) for i in range(len(auto.header.layouts)))
    assert all(forced.header.context_coded(i) for i in range(len(forced.header.layouts)))
    assert len(auto.data) <= min(len(plain.data), len(forced.data))
    want = codec.decode(plain.data)
    for enc in (auto, forced):
        got = codec.decode(enc.data)
        for attr in ("means", "log_scales", "quats", "opacity_logits", "sh"):
            assert np.array_equal(getattr(got, attr), getattr(want, attr)), attr


def test_context_coding_needs_version_3_and_one_frame_per_stream(scene: GaussianScene, cameras) -> None:
    data = bytearray(codec.encode_scene(scene, cameras, coder="context").data)
    for offset, value in ((8, 2), (8, 1), (31, container.SINGLE_FRAME)):
        forged = bytearray(data)
        forged[offset] = value
        with pytest.raises(CorruptFileError):
            codec.decode(bytes(_refix(forged)))
    single = codec.encode_scene(scene, cameras, frame_mode=container.SINGLE_FRAME)
    assert single.header.version == 1  # one frame for all streams is zstd


def test_version_3_without_a_context_coded_stream_is_refused(scene: GaussianScene, cameras) -> None:
    data = bytearray(codec.encode_scene(scene, cameras, coder="zstd").data)
    data[8] = 3
    with pytest.raises(CorruptFileError, match="without a context-coded stream"):
        codec.decode(bytes(_refix(data)))


def test_a_forged_context_frame_raises_only_corrupt_file_error(scene: GaussianScene, cameras) -> None:
    from tests.twins.codec_mutations import _replace_frame

    data = codec.encode_scene(scene, cameras, coder="context").data
    h = codec.read_header(data)
    rng = np.random.default_rng(11)
    for i in range(len(h.layouts)):
        for size in (0, 7, h.frame_lengths[i]):
            forged = _refix(bytearray(_replace_frame(data, i, rng.integers(0, 256, size, np.uint8).tobytes())))
            try:
                codec.decode(bytes(forged))
            except CorruptFileError:
                pass
    assert streams.CONTEXT_CODED & streams.LAYOUT_BITS == 0


def _refix(data: bytearray) -> bytearray:
    import struct
    import zlib

    struct.pack_into("<I", data, 12, zlib.crc32(bytes(data[16:])))
    return data


def test_info_names_each_streams_coder(scene: GaussianScene, cameras, tmp_path, capsys) -> None:
    from splatpress.cli import main

    enc = codec.encode_scene(scene, cameras)
    path = tmp_path / "s.splatpress"
    path.write_bytes(enc.data)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("stream coders"))
    for i, (name, _, _) in enumerate(enc.header.streams):
        assert f"{name} {'context' if enc.header.context_coded(i) else 'zstd'}" in line
    assert "container v3" in out


def test_compress_coder_zstd_writes_what_older_decoders_read(scene: GaussianScene, tmp_path) -> None:
    """``compress --coder zstd`` (the codec alone here): a zstd-only file of version 2 (classes) that decodes to
    the scene of the default, context-coded file."""
    from splatpress.app.example import example_cameras
    from splatpress.cli import main
    from splatpress.io.cameras_json import write_cameras_json
    from splatpress.io.ply import write_ply

    model = tmp_path / "model"
    write_ply(scene, model / "point_cloud" / "iteration_7000" / "point_cloud.ply")
    write_cameras_json(example_cameras(4, 96, 72), model / "cameras.json")
    auto, plain = tmp_path / "auto.splatpress", tmp_path / "plain.splatpress"
    base = ["compress", "-q", "-m", str(model), "--no-cull", "--no-compact"]
    assert main([*base, "-o", str(auto)]) == 0
    assert main([*base, "-o", str(plain), "--coder", "zstd"]) == 0
    a, p = codec.read_header(auto.read_bytes()), codec.read_header(plain.read_bytes())
    assert a.version == 3 and p.version == 2 and not any(p.context_coded(i) for i in range(len(p.layouts)))
    assert auto.stat().st_size < plain.stat().st_size
    got, want = codec.decode(auto.read_bytes()), codec.decode(plain.read_bytes())
    for attr in ("means", "log_scales", "quats", "opacity_logits", "sh"):
        assert np.array_equal(getattr(got, attr), getattr(want, attr)), attr


def test_committed_version_3_file_still_decodes() -> None:
    """The committed version 3 seed decodes to its recorded ply, as the JavaScript decoder's test checks too: a
    change of the coder that would strand files already written fails here."""
    import hashlib
    from pathlib import Path

    from tests.test_web import _ply_bytes

    data = (Path(__file__).parents[1] / "web" / "test" / "data" / "seed_v3.splatpress").read_bytes()
    assert codec.read_header(data).version == 3
    want = (Path(__file__).parents[1] / "web" / "test" / "data" / "seed_v3.ply.sha256").read_text().strip()
    assert hashlib.sha256(_ply_bytes(codec.decode(data))).hexdigest() == want


@pytest.mark.parametrize("with_cameras", [False, True])
def test_transcode_gives_the_file_the_encoder_writes_with_that_coder(scene: GaussianScene, cameras,
                                                                       with_cameras: bool) -> None:
    """Coding a file's streams again (nothing quantized again) gives, byte for byte, the file the encoder writes
    with that coder, both ways, with and without precision classes and carried cameras."""
    from splatpress.codec.params import CodecParams
    from splatpress.codec.transcode import transcode

    weights = np.random.default_rng(5).lognormal(0, 2, scene.num_splats)
    carry = cameras if with_cameras else None
    for params, importance in ((CodecParams(), None), (CodecParams(precision_classes=3), weights)):
        files = {coder: codec.encode_scene(scene, cameras, params, importance=importance, coder=coder,
                                           carry_cameras=carry).data for coder in ("auto", "zstd", "context")}
        for source in files.values():
            for coder, want in files.items():
                assert transcode(source, coder) == want, coder
