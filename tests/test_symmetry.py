"""The 24 writings of a Gaussian: the cube's rotations form the group, each writing is the same covariance, the
one chosen is the nearest the identity (checked by brute force on the rotation matrices), and the codec stores
fewer rotation bits for the same renders."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from splatpress.codec import encode_scene
from splatpress.codec.params import CodecParams
from splatpress.codec.symmetry import CUBE, in_fundamental_zone, nearest_identity
from splatpress.codec.targets import SplatpressTarget
from splatpress.render import render
from tests.conftest import make_cameras, make_scene
from tests.twins.numpy_render import quat_to_rotmat


def _covariances(quats: np.ndarray, log_scales: np.ndarray) -> np.ndarray:
    r = quat_to_rotmat(quats)  # the numpy twin's matrices, written apart from the module under test
    s2 = np.exp(2.0 * np.asarray(log_scales, np.float64))
    return np.einsum("nij,nj,nkj->nik", r, s2, r)


def _random_rotations(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


def test_the_cube_rotations_are_the_signed_permutations_of_determinant_one() -> None:
    mats = quat_to_rotmat(CUBE)
    assert np.allclose(np.abs(mats).sum(axis=1), 1.0) and np.allclose(np.abs(mats).sum(axis=2), 1.0)
    assert np.allclose(np.linalg.det(mats), 1.0)
    keys = {tuple(np.rint(m).astype(int).ravel()) for m in mats}
    assert len(keys) == 24  # every signed permutation matrix of determinant 1, each once
    for a in mats:  # closed under products
        for b in mats:
            assert tuple(np.rint(a @ b).astype(int).ravel()) in keys
    assert np.array_equal(CUBE[0], [1.0, 0.0, 0.0, 0.0])


def test_each_splat_keeps_its_gaussian_and_takes_the_writing_nearest_the_identity() -> None:
    n = 2000
    quats = _random_rotations(n, 3)
    log_scales = np.random.default_rng(4).normal(-3.0, 0.8, size=(n, 3)).astype(np.float32)
    q, s = nearest_identity(quats, log_scales)
    assert q.dtype == np.float32 and s.dtype == np.float32 and (q[:, 0] >= 0).all()
    before, after = _covariances(quats, log_scales), _covariances(q, s)
    scale = np.abs(before).max(axis=(1, 2))[:, None, None]
    assert np.abs(after - before).max() < 1e-5 * scale.max() and (np.abs(after - before) / scale).max() < 1e-5
    # the scales are only moved: each splat's three values are its own, reordered
    assert np.array_equal(np.sort(s, axis=1), np.sort(log_scales, axis=1))
    # brute force on the matrices: trace(R·G) = 4w² − 1 is largest for the writing chosen
    r = quat_to_rotmat(quats)
    traces = np.einsum("nij,gji->ng", r, quat_to_rotmat(CUBE))
    chosen = np.einsum("nii->n", quat_to_rotmat(q))
    assert np.all(chosen >= traces.max(axis=1) - 1e-5)
    # every rotation lies within the zone: at most 62.8° from the identity, the largest misorientation under cubic
    # symmetry (Mackenzie, "Second paper on statistics associated with the random disorientation of cubes"), so
    # cos(θ/2) ≥ 0.853; the rotations given spread over every angle
    assert q[:, 0].min() >= np.cos(np.radians(62.81) / 2) - 1e-6 and np.abs(quats[:, 0]).min() < 0.5


def test_a_splat_in_the_zone_keeps_its_writing() -> None:
    quats = np.array([[1.0, 0.0, 0.0, 0.0], [0.96, 0.2, -0.1, 0.05], [-0.96, -0.2, 0.1, -0.05]], np.float32)
    log_scales = np.array([[-1.0, -2.0, -3.0]] * 3, np.float32)
    q, s = nearest_identity(quats, log_scales)
    canonical = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    canonical[2] *= -1
    assert np.allclose(q, canonical, atol=1e-7) and np.array_equal(s, log_scales)


def test_the_codec_stores_fewer_rotation_bits_for_the_same_renders() -> None:
    scene = make_scene(7, n=4000, degree=1)
    scene.quats = _random_rotations(scene.num_splats, 8)
    cameras = list(make_cameras(64, 48).values())
    zoned = in_fundamental_zone(scene)
    for cam in cameras:
        assert np.abs(render(zoned, cam).rgb - render(scene, cam).rgb).max() < 1e-4
    params = replace(CodecParams(), precision_classes=1)
    plain = encode_scene(scene, cameras, params)
    written = encode_scene(zoned, cameras, params)
    assert len(written.data) < len(plain.data)
    rot = [SplatpressTarget(cameras, params).class_bytes(enc)["rotation"] for enc in (plain, written)]
    assert rot[1] < 0.85 * rot[0]
    # the encoder's preparation is this rewrite where the parameters ask for it, and where it measures it smaller
    on = SplatpressTarget(cameras, replace(params, fundamental_zone="on"))
    assert np.array_equal(on.prepare(scene).quats, zoned.quats)
    assert SplatpressTarget(cameras, replace(params, fundamental_zone="off")).prepare(scene) is scene
    auto = SplatpressTarget(cameras, params)
    assert params.fundamental_zone == "auto" and np.array_equal(auto.prepare(scene).quats, zoned.quats)
    sizes = [SplatpressTarget(cameras, params).class_bytes(enc) for enc in (plain, written)]
    assert auto.rotation_writing == {"as given": sizes[0]["rotation"] + sizes[0]["scale"],
                                     "nearest the identity": sizes[1]["rotation"] + sizes[1]["scale"],
                                     "chosen": "nearest the identity"}


def test_alike_neighbours_written_apart_cost_more_on_the_generated_example(tmp_path) -> None:
    """Why the rewrite is measured, not always made: the README's example lies along surfaces, its neighbours
    written alike (each disc's smallest scale on the same axis); rewritten, its rotation and scale streams take more
    bytes, and the encoder's measured choice keeps the scene as given."""
    from splatpress.app.example import make_example
    from splatpress.io.model_folder import load_model

    make_example(tmp_path, num_splats=3000, num_views=12, width=96, height=72, show_progress=False)
    model = load_model(tmp_path / "model")
    params = replace(CodecParams(), precision_classes=1)
    target = SplatpressTarget(model.cameras, params)
    plain, zoned = (target.class_bytes(encode_scene(s, model.cameras, params))
                    for s in (model.scene, in_fundamental_zone(model.scene)))
    assert zoned["rotation"] + zoned["scale"] > plain["rotation"] + plain["scale"]
    assert target.prepare(model.scene) is model.scene and target.rotation_writing == {
        "as given": plain["rotation"] + plain["scale"], "nearest the identity": zoned["rotation"] + zoned["scale"],
        "chosen": "as given"}  # the streams' bytes measured apart are the file's
