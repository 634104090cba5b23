"""The codec (thesis chapter 8): exactness, the γ bound of Eq. 8.1, Eq. 8.2's error bounds, determinism, the
octree on coincident splats and by hand, the container's refusals, and the command line."""

from __future__ import annotations

import hashlib
import math
import os
import struct
import subprocess
import sys
import zlib
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from splatpress import codec
from splatpress.cameras import Camera
from splatpress.cli import main
from splatpress.codec import container, entropy, octree, quantize, streams
from splatpress.codec.errors import CorruptFileError
from splatpress.codec.params import CodecParams
from splatpress.errors import InputError
from splatpress.io.ply import read_ply, write_ply
from splatpress.scene import GaussianScene
from tests.thread_counts import numba_threads

FIELDS = ("means", "log_scales", "quats", "opacity_logits", "sh")


def bits_equal(a: GaussianScene, b: GaussianScene) -> bool:
    return all(np.array_equal(getattr(a, f).view(np.uint32), getattr(b, f).view(np.uint32)) for f in FIELDS)


def refix_crc(data: bytes) -> bytes:
    """The file with its CRC recomputed, as a forger would."""
    return data[:12] + struct.pack("<I", zlib.crc32(data[16:])) + data[16:]


@pytest.fixture(scope="module")
def scene(scene_factory: Callable[..., GaussianScene]) -> GaussianScene:
    return scene_factory(11, n=1500)


@pytest.fixture(scope="module")
def cameras(camera_factory: Callable[..., dict[str, Camera]]) -> list[Camera]:
    return list(camera_factory(64, 48).values())


# --- exactness and the bounds of Eq. 8.1 / 8.2 ------------------------------------------------------------------


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("colour_space", ["rgb", "ycocg"])
def test_decode_is_the_dequantized_scene_bit_for_bit(scene_factory, cameras, degree: int, colour_space: str) -> None:
    s = scene_factory(degree + 20, n=700, degree=degree)
    enc = codec.encode_scene(s, cameras, CodecParams(colour_space=colour_space))
    back = codec.decode(enc.data)
    assert back.sh_degree == degree and back.num_splats == s.num_splats
    assert bits_equal(back, enc.decoded)
    assert sorted(enc.order.tolist()) == list(range(s.num_splats))
    # and the decoded attributes are Eq. 8.2's, by a twin written here (not the codec's quantizer)
    check_against_eq_8_2(s.subset(enc.order), back, CodecParams(colour_space=colour_space))


def _twin_q(x: np.ndarray, pf: float) -> np.ndarray:
    """q(x) = ⌊½ + x·PF⌋ (Eq. 8.2), value by value in Python floats."""
    return np.array([math.floor(0.5 + float(v) * pf) for v in np.ravel(x)], np.int64).reshape(np.shape(x))


def _twin_ycocg(rgb: np.ndarray) -> np.ndarray:
    """(Y, Co, Cg) = (R + 2G + B, 2R − 2B, −R + 2G − B)/4, the lifting transform of YCoCg."""
    m = np.array([[1.0, 2.0, 1.0], [2.0, 0.0, -2.0], [-1.0, 2.0, -1.0]]) / 4.0
    return np.asarray(rgb, np.float64) @ m.T


def check_against_eq_8_2(s: GaussianScene, d: GaussianScene, p: CodecParams) -> None:
    """The integers of Eq. 8.2 computed from the scene ``s`` (in file order) are those the decoded scene ``d`` holds:
    d's values times PF round to them (the decoder's (q + b)/PF, float32 and colour-space rounding are far below
    half a step), and the rotation's w is √(1 − x² − y² − z²) of them."""
    def ints(v: np.ndarray, pf: float) -> np.ndarray:
        scaled = np.asarray(v, np.float64) * pf
        out = np.rint(scaled).astype(np.int64)
        assert out.size == 0 or np.abs(scaled - out).max() < 1e-3  # d holds a multiple of 1/PF
        return out

    np.testing.assert_array_equal(ints(d.log_scales, p.scale_pf), _twin_q(s.log_scales, p.scale_pf))
    alpha = np.array([1.0 / (1.0 + math.exp(-float(o))) for o in s.opacity_logits])
    alpha_hat = 1.0 / (1.0 + np.exp(-d.opacity_logits.astype(np.float64)))
    q_alpha = _twin_q(alpha, p.opacity_pf)
    inside = (q_alpha > 0) & (q_alpha < p.opacity_pf)  # (q + b)/PF not clipped into (0, 1)
    assert inside.mean() > 0.9
    np.testing.assert_array_equal(ints(alpha_hat[inside] - p.opacity_boost / p.opacity_pf, p.opacity_pf),
                                  q_alpha[inside])
    quats = s.quats.astype(np.float64)
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[quats[:, 0] < 0] *= -1.0
    q_xyz = _twin_q(quats[:, 1:], p.rotation_pf)
    xyz = q_xyz / p.rotation_pf
    unit = (xyz ** 2).sum(1) <= 1.0  # else the decoder scales x, y, z back onto the sphere
    assert unit.mean() > 0.9
    np.testing.assert_array_equal(ints(d.quats[unit, 1:], p.rotation_pf), q_xyz[unit])
    np.testing.assert_allclose(d.quats[unit, 0], np.sqrt(1.0 - (xyz[unit] ** 2).sum(1)), rtol=0, atol=1e-6)
    sh = _twin_ycocg(s.sh) if p.colour_space == "ycocg" else s.sh.astype(np.float64)
    sh_hat = _twin_ycocg(d.sh) if p.colour_space == "ycocg" else d.sh.astype(np.float64)
    np.testing.assert_array_equal(ints(sh_hat[:, 0], p.dc_pf), _twin_q(sh[:, 0], p.dc_pf))
    np.testing.assert_array_equal(ints(sh_hat[:, 1:], p.ac_pf), _twin_q(sh[:, 1:], p.ac_pf))


def test_every_position_is_within_gamma(scene: GaussianScene, cameras: list[Camera]) -> None:
    """|decoded μ_j − μ_j| < γ_j = PF·l_j^min (Eq. 8.1), l_j^min the distance to the nearest camera."""
    params = CodecParams(position_pf=1e-3)
    enc = codec.encode_scene(scene, cameras, params)
    centres = np.stack([c.center for c in cameras])
    l_min = np.sqrt(((scene.means[:, None, :].astype(np.float64) - centres[None]) ** 2).sum(-1)).min(1)
    gamma = params.position_pf * l_min[enc.order]
    err = np.linalg.norm(enc.decoded.means.astype(np.float64) - scene.means[enc.order].astype(np.float64), axis=1)
    floor = octree.gamma_floor(*octree.root_cube(scene.means))
    assert np.all(err < np.maximum(gamma, floor))
    assert np.all(err < gamma)  # the float32 floor is far below PF·l here
    assert np.allclose(enc.gamma, gamma)
    # the tolerance is used: positions are not needlessly exact
    assert np.median(err / gamma) > 0.2


def test_without_cameras_the_extent_rule_sets_gamma(scene: GaussianScene) -> None:
    params = CodecParams(position_pf=1e-3)
    enc = codec.encode_scene(scene, None, params)
    m = np.median(scene.means.astype(np.float64), axis=0)
    d = np.linalg.norm(scene.means - m, axis=1)
    radius = np.percentile(d, 90)
    gamma = params.position_pf * np.maximum(d, radius)[enc.order]
    err = np.linalg.norm(enc.decoded.means.astype(np.float64) - scene.means[enc.order].astype(np.float64), axis=1)
    assert np.all(err < gamma)
    assert enc.header.position_rule == container.RULE_EXTENT
    assert enc.header.extent_radius == pytest.approx(radius)


@pytest.mark.parametrize("colour_space", ["rgb", "ycocg"])
def test_quantization_errors_are_half_a_step(scene: GaussianScene, colour_space: str) -> None:
    """Eq. 8.2: |x̂ − x| ≤ ½/PF (plus float32 rounding) for the log-scales and the SH (in the colour space they are
    coded in); the opacity error is ½/PF around the boost; the rotation is the canonical one up to the
    quantization of x, y, z."""
    p = CodecParams(opacity_boost=0.25, colour_space=colour_space)
    enc = codec.encode_scene(scene, None, p)
    s, d = scene.subset(enc.order), enc.decoded
    assert np.abs(d.log_scales - s.log_scales).max() <= 0.5 / p.scale_pf + 1e-5
    sh_s, sh_d = quantize.to_colour_space(s.sh, colour_space), quantize.to_colour_space(d.sh, colour_space)
    assert np.abs(sh_d[:, 0] - sh_s[:, 0]).max() <= 0.5 / p.dc_pf + 1e-5
    assert np.abs(sh_d[:, 1:] - sh_s[:, 1:]).max() <= 0.5 / p.ac_pf + 1e-5
    alpha = 1 / (1 + np.exp(-s.opacity_logits.astype(np.float64)))
    alpha_hat = 1 / (1 + np.exp(-d.opacity_logits.astype(np.float64)))
    shift = alpha_hat - alpha - p.opacity_boost / p.opacity_pf
    inside = (alpha > 1e-3) & (alpha < 1 - 1e-3)
    assert np.abs(shift[inside]).max() <= 0.5 / p.opacity_pf + 1e-5
    qc = quantize.canonical_quaternions(s.quats)
    assert np.all(d.quats[:, 0] >= 0)
    dot = np.abs((qc * d.quats.astype(np.float64)).sum(1)) / np.linalg.norm(d.quats, axis=1)
    angle = 2 * np.degrees(np.arccos(np.clip(dot, -1, 1)))
    assert np.median(angle) < 120.0 / p.rotation_pf  # degrees: a few steps of 1/PF in x, y, z


def test_quaternion_sign_is_not_stored() -> None:
    """q and −q are the same rotation: both encode to the same file (w ≥ 0 canonical form, 8.2.2)."""
    rng = np.random.default_rng(3)
    n = 300
    base = GaussianScene(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) - 3, rng.normal(size=(n, 4)),
                         rng.normal(size=n), rng.normal(size=(n, 4, 3)))
    flipped = base.copy()
    flipped.quats = -flipped.quats
    assert codec.encode(base) == codec.encode(flipped)


def test_dc_differences_invert() -> None:
    q = np.random.default_rng(0).integers(-300, 300, size=(50, 3))
    assert np.array_equal(quantize.dc_from_differences(quantize.dc_differences(q)), q)


@pytest.mark.parametrize("layout", range(8))
def test_stream_layouts_round_trip(layout: int) -> None:
    rng = np.random.default_rng(layout)
    for hi in (100, 30000, 2**30):
        for zeros in (0.0, 0.9, 1.0):
            v = rng.integers(-hi, hi, size=(37, 5)) * (rng.random((37, 5)) >= zeros)
            raw, width = streams.pack(v, layout, signed=True)
            assert len(raw) == streams.raw_length(37, 5, width, layout)
            assert np.array_equal(streams.unpack(raw, 37, 5, width, layout, signed=True), v)
    assert streams.width_for(streams.zigzag(np.array([-128, 127]))) == 1


def test_sparse_layout_by_hand() -> None:
    v = np.array([[0, 3], [0, 0], [-1, 0]])  # zigzag: 0 6 / 0 0 / 1 0
    raw, width = streams.pack(v, streams.SPARSE, signed=True)
    assert width == 1 and raw == bytes([0b01001000, 6, 1, 0, 0, 0, 0])  # mask 010010, values, zero tail
    raw, _ = streams.pack(v, streams.SPARSE | streams.COMPONENT_MAJOR, signed=True)
    assert raw == bytes([0b00110000, 1, 6, 0, 0, 0, 0])  # component-major: 0 0 1 | 6 0 0


@pytest.mark.parametrize("forged, problem", [
    (bytes([0b01001001, 6, 1, 0, 0, 0, 0]), "past its end"),
    (bytes([0b01001000, 6, 1, 0, 0, 0, 9]), "after its values"),
    (bytes([0b01001000, 6, 0, 0, 0, 0, 0]), "zero value"),
])
def test_forged_sparse_streams_are_refused(forged: bytes, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        streams.unpack(forged, 3, 2, 1, streams.SPARSE, signed=True)


def test_layout_per_stream_is_the_smallest(scene: GaussianScene) -> None:
    compacted = scene.copy()
    # as after compaction: most splats without AC, the others with only a few low-band coefficients
    rng = np.random.default_rng(5)
    keep = (rng.random((scene.num_splats, 1, 1)) < 0.2) & (rng.random(compacted.sh[:, 1:].shape) < 0.3)
    compacted.sh[:, 1:] *= keep
    auto = codec.encode_scene(compacted, coder="zstd")
    for layout in range(8):
        fixed = codec.encode_scene(compacted, layout=layout, coder="zstd")
        assert len(auto.data) <= len(fixed.data)
        assert bits_equal(codec.decode(fixed.data), auto.decoded)
    assert bits_equal(codec.decode(auto.data), auto.decoded)


@pytest.mark.parametrize("frame_mode", [container.SINGLE_FRAME, container.PER_STREAM])
@pytest.mark.parametrize("layout", [0, streams.COMPONENT_MAJOR | streams.BYTE_PLANES, streams.SPARSE, None])
def test_every_framing_decodes(scene: GaussianScene, frame_mode: int, layout: int) -> None:
    enc = codec.encode_scene(scene, None, None, layout=layout, frame_mode=frame_mode)
    assert bits_equal(codec.decode(enc.data), enc.decoded)


def test_tiny_scenes() -> None:
    for n in (0, 1, 2):
        rng = np.random.default_rng(n)
        s = GaussianScene(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 4)),
                          rng.normal(size=n), rng.normal(size=(n, 16, 3)))
        enc = codec.encode_scene(s)
        back = codec.decode(enc.data)
        assert back.num_splats == n and bits_equal(back, enc.decoded)


def test_non_finite_input_is_refused(scene: GaussianScene) -> None:
    bad = scene.copy()
    bad.sh[3, 2, 1] = np.nan
    with pytest.raises(InputError, match="non-finite sh"):
        codec.encode(bad)


# --- determinism -----------------------------------------------------------------------------------------------


def test_identical_bytes_across_runs_and_thread_counts(scene: GaussianScene, cameras: list[Camera]) -> None:
    """1 thread against 2 (forced, :mod:`thread_counts`): the same bytes."""
    with numba_threads(1):
        one = codec.encode(scene, cameras)
    with numba_threads(2):
        two = codec.encode(scene, cameras)
    assert one == two == codec.encode(scene.copy(), cameras)


def test_streams_on_threads_give_the_serial_bytes(monkeypatch, scene: GaussianScene, cameras: list[Camera]) -> None:
    """The encoder codes its streams on threads where there are cores (two in flight, each with its context code
    beside its zstd frames): the same bytes as one stream after another on one core."""
    from splatpress.codec import scene_codec

    importance = np.random.default_rng(3).random(scene.num_splats)
    calls: list[bool] = []
    frame = scene_codec.stream_frame
    monkeypatch.setattr(scene_codec, "stream_frame", lambda *a, **k: calls.append(len(a) > 6) or frame(*a, **k))
    threaded = scene_codec.encode_scene(scene, cameras, importance=importance, threads=4).data
    assert calls and all(calls)  # each stream handed a pool for its context code
    calls.clear()
    serial = scene_codec.encode_scene(scene, cameras, importance=importance, threads=1).data
    assert calls and not any(calls)  # all in this thread
    assert threaded == serial


def test_a_frame_memo_codes_again_only_the_streams_that_changed(scene: GaussianScene,
                                                                 cameras: list[Camera]) -> None:
    """A step that changes the scales alone: with the last encode's memo, every other stream is handed back, and
    each file is byte for byte the one an encode without the memo writes; a scene of other splats misses."""
    from splatpress.codec.scene_codec import FrameMemo, encode_scene

    importance = np.random.default_rng(5).random(scene.num_splats)
    memo = FrameMemo()
    first = encode_scene(scene, cameras, importance=importance, memo=memo).data
    assert memo.hits == 0 and first == encode_scene(scene, cameras, importance=importance).data
    grown = scene.copy()
    grown.log_scales += np.float32(0.25)
    second = encode_scene(grown, cameras, importance=importance, memo=memo).data
    assert second == encode_scene(grown, cameras, importance=importance).data != first
    assert memo.hits == len(memo.frames) - 1  # all but the scale stream
    fewer = scene.subset(np.arange(scene.num_splats) % 3 != 0)
    third = encode_scene(fewer, cameras, importance=importance[: fewer.num_splats], memo=memo).data
    assert memo.hits == len(memo.frames) - 1  # no new hit
    assert third == encode_scene(fewer, cameras, importance=importance[: fewer.num_splats]).data


def test_identical_bytes_in_a_fresh_process(tmp_path: Path, scene: GaussianScene) -> None:
    ply = tmp_path / "s.ply"
    write_ply(scene, ply)
    here = hashlib.sha256(codec.encode(read_ply(ply))).hexdigest()
    code = ("import hashlib, sys; from splatpress import codec; from splatpress.io.ply import read_ply; "
            "print(hashlib.sha256(codec.encode(read_ply(sys.argv[1]))).hexdigest())")
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code, str(ply)], capture_output=True, text=True, env=env,
                         check=True)
    assert out.stdout.strip() == here


# --- the octree ---------------------------------------------------------------------------------------------


def test_hand_made_octree() -> None:
    """Three splats in the unit cube, checked by hand.

    A = (0,0,0) with γ = 0.5, B = (1,1,1) with γ = 0.2, C = (0.1,0.9,0.1) with γ = 0.5. The root centre (½,½,½)
    is √3/2 ≈ 0.87 from A: split. Depth 1: A in octant 0, C in octant 2 (y high), B in octant 7 → root byte
    0b10000101. Octant 0's centre (¼,¼,¼) is 0.43 < 0.5 from A: leaf. Octant 2's centre (¼,¾,¼) is 0.26 from C:
    leaf. Octant 7's centre (¾,¾,¾) is 0.43 ≥ 0.2 from B: split, only octant 7 occupied (0b10000000); its centre
    (⅞,⅞,⅞) is 0.22 ≥ 0.2: split again (0b10000000); (15/16, …) is 0.108 < 0.2: leaf.
    """
    means = np.array([[0, 0, 0], [1, 1, 1], [0.1, 0.9, 0.1]], dtype=np.float32)
    tree = octree.build_octree(means, np.array([0.5, 0.2, 0.5]))
    assert tree.occupancy.tolist() == [0b10000101, 0, 0, 0b10000000, 0b10000000, 0]
    assert tree.leaf_counts.tolist() == [1, 1, 1]
    assert tree.order.tolist() == [0, 2, 1]
    pos = octree.decode_positions(tree.occupancy, tree.leaf_counts, tree.origin, tree.side)
    assert pos.tolist() == [[0.25, 0.25, 0.25], [0.25, 0.75, 0.25], [0.9375, 0.9375, 0.9375]]


def test_coincident_splats_share_a_leaf() -> None:
    rng = np.random.default_rng(5)
    means = np.concatenate([np.tile([[0.3, -0.2, 0.7]], (100, 1)), rng.normal(size=(200, 3))]).astype(np.float32)
    gamma = np.full(300, 1e-4)
    tree = octree.build_octree(means, gamma)
    assert 100 in tree.leaf_counts.tolist() and tree.leaf_counts.sum() == 300
    pos = octree.decode_positions(tree.occupancy, tree.leaf_counts, tree.origin, tree.side)
    err = np.linalg.norm(pos.astype(np.float64) - means[tree.order], axis=1)
    assert np.all(err < gamma)


@pytest.mark.parametrize("where", [0.0, 1.0, 1000.0, 3e7, 1e-30])
def test_near_coincident_splats_and_zero_tolerance_terminate(where: float) -> None:
    """Splats one float32 ulp apart with γ = 0 (a splat at a camera centre): the float32 floor of γ ends the split
    by depth 24, far inside the format's limit of 32."""
    base = np.float32(where)
    x = [base]
    for _ in range(7):
        x.append(np.nextafter(x[-1], np.float32(np.inf)))
    means = np.array([[v, v, -v] for v in x] + [[base, base, base]] * 3, dtype=np.float32)
    tree = octree.build_octree(means, np.zeros(len(means)))
    status, depths, _ = octree.decode_leaves(tree.occupancy, tree.num_leaves)
    assert status == octree.OK and depths.max() <= 25
    pos = octree.decode_positions(tree.occupancy, tree.leaf_counts, tree.origin, tree.side)
    g = octree.effective_gamma(means, np.zeros(len(means)))[tree.order]
    err = np.linalg.norm(pos.astype(np.float64) - means[tree.order].astype(np.float64), axis=1)
    assert np.all(err < g)


def test_all_splats_identical_at_the_origin() -> None:
    means = np.zeros((50, 3), dtype=np.float32)
    tree = octree.build_octree(means, np.zeros(50))
    assert tree.leaf_counts.tolist() == [50]
    pos = octree.decode_positions(tree.occupancy, tree.leaf_counts, tree.origin, tree.side)
    assert np.abs(pos).max() < 1e-36


def _level_order_twin(dfs: list[int]) -> list[int]:
    """Level order by the book: parse the depth-first bytes into a tree, then walk it breadth first."""
    pos = 0

    def parse() -> tuple[int, list]:
        nonlocal pos
        byte = dfs[pos]
        pos += 1
        return byte, [parse() for _ in range(bin(byte).count("1"))]

    queue, out = deque([parse()]), []
    while queue:
        byte, children = queue.popleft()
        out.append(byte)
        queue.extend(children)
    return out


def test_level_order_by_hand_and_against_a_twin() -> None:
    # root with octants 0 and 1, each holding one leaf in octant 0: depths 0 1 2 1 2
    dfs = np.array([0b11, 0b1, 0, 0b1, 0], dtype=np.uint8)
    assert octree.to_level_order(dfs).tolist() == [0b11, 0b1, 0b1, 0, 0]
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 400, 3000):
        means = rng.normal(size=(n, 3)).astype(np.float32)
        means[: n // 3] = means[0] + 1e-3 * rng.normal(size=(n // 3, 3)).astype(np.float32)
        tree = octree.build_octree(means, rng.uniform(1e-4, 1e-2, size=n))
        level = octree.to_level_order(tree.occupancy)
        assert level.tolist() == _level_order_twin(tree.occupancy.tolist())
        status, back = octree.from_level_order(level)
        assert status == octree.OK and np.array_equal(back, tree.occupancy)


def test_level_order_decoder_refuses_malformed_levels() -> None:
    def status(values: list[int]) -> int:
        return octree.from_level_order(np.array(values, dtype=np.uint8))[0]

    assert status([3, 0]) == octree.ERR_TRUNCATED  # level 1 needs two nodes
    assert status([3, 0, 0, 0]) == octree.ERR_TRAILING
    assert status([1] * 40 + [0]) == octree.ERR_TOO_DEEP
    assert status([255] + [0] * 8) == octree.OK and status([]) == octree.OK


def test_octree_decoder_refuses_malformed_trees() -> None:
    deep = np.array([1] * 40 + [0], dtype=np.uint8)
    assert octree.decode_leaves(deep, 1)[0] == octree.ERR_TOO_DEEP
    assert octree.decode_leaves(np.array([3, 0], dtype=np.uint8), 2)[0] == octree.ERR_TRUNCATED
    assert octree.decode_leaves(np.array([3, 0, 0, 0], dtype=np.uint8), 2)[0] == octree.ERR_TRAILING
    assert octree.decode_leaves(np.array([3, 0, 0], dtype=np.uint8), 1)[0] == octree.ERR_TOO_MANY_LEAVES
    assert octree.decode_leaves(np.array([3, 0, 0], dtype=np.uint8), 3)[0] == octree.ERR_TOO_FEW_LEAVES
    assert octree.decode_leaves(np.array([255] + [0] * 8, dtype=np.uint8), 8)[0] == octree.OK


# --- the container refuses bad files --------------------------------------------------------------------------


def test_bad_files_get_one_line_errors(scene: GaussianScene) -> None:
    data = codec.encode(scene)
    cases = {
        "bad magic": b"PLY\n" + data[4:],
        "truncated header": data[:10],
        "checksum": data[:-1] + bytes([data[-1] ^ 1]),
        "checksum ": data[:len(data) // 2],
        "version": data[:8] + struct.pack("<H", 9) + data[10:],
    }
    for expected, bad in cases.items():
        with pytest.raises(CorruptFileError, match=expected.strip()) as info:
            codec.decode(bad, "f.splatpress")
        assert "\n" not in str(info.value) and str(info.value).startswith("f.splatpress: ")


@pytest.mark.parametrize("offset, value, expected", [
    (16, 1 << 31, "more than the format allows"),
    (16, 60000, "decodes to"),
    (24, 10**6, "leaves cannot hold"),
    (20, 1, "nodes do not fit"),
    (28, 7, "SH degree"),
    (140, 3, "invalid width"),
])
def test_forged_counts_are_refused_before_allocating(scene: GaussianScene, offset: int, value: int,
                                                     expected: str) -> None:
    data = bytearray(codec.encode(scene))
    fmt = "<B" if offset in (28, 140) else "<I"
    struct.pack_into(fmt, data, offset, value)
    with pytest.raises(CorruptFileError, match=expected):
        codec.decode(refix_crc(bytes(data)))


def test_forged_frame_lengths_and_pfs(scene: GaussianScene) -> None:
    data = codec.encode(scene)
    h = codec.read_header(data)
    table = container._FIXED.size + 2 * len(container.STREAMS)
    forged = bytearray(data)
    struct.pack_into("<QQ", forged, table, h.frame_lengths[0] + 5, h.frame_lengths[1] - 5)
    with pytest.raises(CorruptFileError):
        codec.decode(refix_crc(bytes(forged)))
    forged = bytearray(data)
    struct.pack_into("<d", forged, 84, math.nan)
    with pytest.raises(CorruptFileError, match="precision factor"):
        codec.decode(refix_crc(bytes(forged)))


def _same_cameras(a: list[Camera], b: list[Camera]) -> bool:
    return len(a) == len(b) and all(
        (x.name, x.uid, x.width, x.height, x.fx, x.fy, x.cx, x.cy) == (y.name, y.uid, y.width, y.height, y.fx, y.fy,
                                                                      y.cx, y.cy)
        and np.array_equal(x.R, y.R) and np.array_equal(x.t, y.t) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("frame_mode", [container.SINGLE_FRAME, container.PER_STREAM])
def test_cameras_travel_in_the_file(scene: GaussianScene, cameras: list[Camera], frame_mode: int) -> None:
    from splatpress.io.cameras_json import cameras_json_bytes

    plain = codec.encode_scene(scene, cameras, frame_mode=frame_mode)
    carried = codec.encode_scene(scene, cameras, frame_mode=frame_mode, carry_cameras=cameras)
    assert codec.decode_cameras(plain.data) is None
    back = codec.decode_cameras(carried.data)
    assert back is not None and _same_cameras(back, cameras)
    assert bits_equal(codec.decode(carried.data), codec.decode(plain.data))
    # the streams are untouched; the cameras add one frame of at most their JSON's size plus its length prefix
    extra = len(carried.data) - len(plain.data)
    assert 8 + 4 < extra <= 8 + 4 + len(cameras_json_bytes(cameras)) + 16
    assert carried.data[carried.header.header_size:].startswith(plain.data[plain.header.header_size:])


def test_forged_cameras_are_refused(scene: GaussianScene, cameras: list[Camera]) -> None:
    data = codec.encode_scene(scene, cameras, carry_cameras=cameras).data
    h = codec.read_header(data)
    start = h.header_size + sum(h.frame_lengths[:-1])
    huge = bytearray(data)
    struct.pack_into("<I", huge, start, container.MAX_CAMERAS_JSON + 1)
    short = bytearray(data)
    struct.pack_into("<I", short, start, struct.unpack_from("<I", data, start)[0] - 1)
    garbage = b"[{\"id\": 1}]"
    not_cameras = bytearray(data[:start] + struct.pack("<I", len(garbage)) + entropy.compress(garbage))
    table = container._FIXED.size + 2 * len(container.STREAMS)
    struct.pack_into("<Q", not_cameras, table + 8 * (len(h.frame_lengths) - 1), len(not_cameras) - start)
    bomb = bytearray(data)
    struct.pack_into("<I", bomb, start, container.MAX_CAMERAS_JSON)
    cases = {"more than a file may carry": huge, "decodes to more than": short, "from a frame of": bomb,
             "its cameras.*lacks key": not_cameras}
    for expected, bad in cases.items():
        with pytest.raises(CorruptFileError, match=expected) as info:
            codec.decode_cameras(refix_crc(bytes(bad)), "f.splatpress")
        assert "\n" not in str(info.value) and str(info.value).startswith("f.splatpress")


def test_cameras_that_compress_too_well_are_refused(scene: GaussianScene, cameras: list[Camera]) -> None:
    with pytest.raises(InputError, match="identical cameras"):
        codec.encode_scene(scene, cameras, carry_cameras=cameras[:1] * 3000)


def test_zip_bomb_is_refused() -> None:
    """A small file may not describe a huge scene: one byte per splat beyond 65,536 splats."""
    n = 200_000
    s = GaussianScene(np.zeros((n, 3)), np.zeros((n, 3)), np.tile([1.0, 0, 0, 0], (n, 1)), np.zeros(n),
                      np.zeros((n, 1, 3)))
    with pytest.raises(InputError, match="under one byte per splat"):
        codec.encode(s)


# --- files and the command line -------------------------------------------------------------------------------


def test_cli_compress_info_decompress(tmp_path: Path, scene: GaussianScene, capsys) -> None:
    from splatpress.app.example import example_cameras
    from splatpress.io.cameras_json import write_cameras_json

    model = tmp_path / "model"
    write_ply(scene, model / "point_cloud" / "iteration_7000" / "point_cloud.ply")
    write_cameras_json(example_cameras(8, 64, 48), model / "cameras.json")
    out = tmp_path / "scene.splatpress"
    assert main(["compress", "-m", str(model), "-o", str(out), "--no-cull", "--no-compact"]) == 0
    assert main(["compress", "-m", str(model), "-o", str(tmp_path / "x"), "--iterations", "-1"]) == 2
    assert not (tmp_path / "x").exists()
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "splats          1,500" in text and "nearest camera" in text and "iteration       7000" in text
    for cls in ("position", "scale", "opacity", "rotation", "dc", "ac", "total"):
        assert f"\n{cls} " in text
    assert main(["decompress", str(out), "-o", str(tmp_path / "out.ply")]) == 0
    back = read_ply(tmp_path / "out.ply")
    assert bits_equal(back, codec.decode(out.read_bytes()))
    assert main(["decompress", str(out), "-o", str(tmp_path / "folder")]) == 0
    assert (tmp_path / "folder" / "point_cloud" / "iteration_7000" / "point_cloud.ply").is_file()
    assert (tmp_path / "folder" / "cameras.json").read_bytes() == (model / "cameras.json").read_bytes()
    bare = tmp_path / "bare.splatpress"
    assert main(["compress", "-m", str(model), "-o", str(bare), "--no-cull", "--no-compact", "--no-cameras"]) == 0
    assert main(["decompress", str(bare), "-o", str(tmp_path / "bare")]) == 0
    assert not (tmp_path / "bare" / "cameras.json").exists() and bare.stat().st_size < out.stat().st_size
    assert main(["info", str(tmp_path / "out.ply")]) == 0  # the ply path still works
    (tmp_path / "bad.splatpress").write_bytes(out.read_bytes()[:-3])
    capsys.readouterr()
    assert main(["decompress", str(tmp_path / "bad.splatpress"), "-o", str(tmp_path / "bad.ply")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "checksum" in err
    assert not (tmp_path / "bad.ply").exists()


def test_blocked_quantize_pack_and_dequantize_equal_the_whole_array_formulas(scene_factory) -> None:
    """Past one block of splats (quantize.BLOCK, streams.PACK_BLOCK), the blocked passes give the integers, bytes
    and floats of Eq. 8.2 written over the whole arrays at once."""
    n = quantize.BLOCK + 1234
    s = scene_factory(5, n=n)
    params = CodecParams()
    order = np.random.default_rng(0).permutation(n)
    q = quantize.quantize(s, params, order)
    t = s.subset(order)
    alpha = 1.0 / (1.0 + np.exp(-t.opacity_logits.astype(np.float64)))
    sh = quantize.to_colour_space(t.sh, params.colour_space)

    def q_of(x: np.ndarray, pf: float) -> np.ndarray:
        return np.floor(0.5 + np.asarray(x, np.float64) * pf).astype(np.int64)

    np.testing.assert_array_equal(q.scale, q_of(t.log_scales, params.scale_pf))
    np.testing.assert_array_equal(q.opacity, q_of(alpha, params.opacity_pf))
    np.testing.assert_array_equal(q.rotation, q_of(quantize.canonical_quaternions(t.quats)[:, 1:], params.rotation_pf))
    np.testing.assert_array_equal(q.dc, q_of(sh[:, 0], params.dc_pf))
    np.testing.assert_array_equal(q.ac, q_of(sh[:, 1:], params.ac_pf))
    assert n > streams.PACK_BLOCK
    for values, signed in ((q.ac, True), (q.dc, True), (np.abs(q.scale), False)):
        flat = values.reshape(n, -1)
        u = streams.zigzag(flat) if signed else flat.astype(np.uint64)
        width = streams.width_for(u)
        for layout in streams.candidate_layouts("ac", width):
            raw, got_width = streams.pack(values, layout, signed)
            assert got_width == width
            np.testing.assert_array_equal(streams.unpack(raw, n, flat.shape[1], width, layout, signed), flat)
        whole = u.astype({1: np.uint8, 2: "<u2", 4: "<u4"}[width])
        assert streams.pack(values, 0, signed)[0] == whole.tobytes()
    d = quantize.dequantize(t.means, q, params)
    xyz = q.rotation / params.rotation_pf
    n2 = (xyz * xyz).sum(axis=1, keepdims=True)
    xyz = np.where(n2 > 1.0, xyz / np.sqrt(np.maximum(n2, 1.0)), xyz)
    w = np.sqrt(np.maximum(0.0, 1.0 - (xyz * xyz).sum(axis=1, keepdims=True)))
    np.testing.assert_array_equal(d.quats, np.concatenate([w, xyz], axis=1).astype(np.float32))
    np.testing.assert_array_equal(d.log_scales, (q.scale / params.scale_pf).astype(np.float32))
    ac = np.empty((n, q.ac.shape[1], 3), np.float32)
    np.divide(q.ac, np.float32(params.ac_pf), out=ac, dtype=np.float32, casting="unsafe")
    whole_sh = np.concatenate([(q.dc / params.dc_pf).astype(np.float32)[:, None], ac], axis=1)
    np.testing.assert_array_equal(d.sh, quantize.from_colour_space(whole_sh, params.colour_space))


@pytest.mark.parametrize("colour_space", ["ycocg", "rgb"])
def test_lighting_kernel_equals_the_numpy_steps(colour_space: str) -> None:
    """The decoder's compiled lighting pass against the numpy steps it replaces, bit for bit: DC q / PF in float64
    rounded to float32, AC float32(q) / float32(PF), then the colour conversion in float32."""
    from splatpress.codec.quantize import from_colour_space, lighting

    rng = np.random.default_rng(4)
    dc = rng.integers(-40000, 40000, (500, 3))
    ac = rng.integers(-300, 300, (500, 15, 3)) * (rng.random((500, 15, 3)) < 0.3)
    block = np.empty((500, 16, 3), np.float32)
    block[:, 0] = dc.astype(np.float64) / 64.0
    np.divide(ac, np.float32(37.0), out=block[:, 1:], dtype=np.float32, casting="unsafe")
    want = from_colour_space(block, colour_space)
    got = lighting(dc, ac, 64.0, 37.0, colour_space)
    assert got.dtype == np.float32 and np.array_equal(got.view(np.uint32), want.view(np.uint32))


def test_an_ac_pf_below_float32s_range_is_refused_not_raised(scene: GaussianScene) -> None:
    """A forged AC PF that passes the header's check (0 < PF) but is 0 as a float32: the lighting divides by zero,
    which must give the non-finite refusal, never an exception of the compiled pass."""
    data = bytearray(codec.encode(scene))
    struct.pack_into("<d", data, 124, 1e-50)  # the AC PF, the last of the six PFs at offset 84
    struct.pack_into("<I", data, 12, zlib.crc32(bytes(data[16:])))
    with pytest.raises(CorruptFileError, match="not finite"):
        codec.decode(bytes(data))
