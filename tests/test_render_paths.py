"""The compositor's two data layouts and its thread lanes give bit-identical images."""

from __future__ import annotations

import sys

import numba
import numpy as np
import pytest

from splatpress.app.example import example_cameras, example_scene
from splatpress.render import render
from tests.conftest import require_shared

composite_module = sys.modules["splatpress.render.composite"]


@pytest.fixture(scope="module")
def scene_and_camera():
    return example_scene(6000, seed=3), example_cameras(4, 96, 72)[1]


def test_gathered_layout_is_identical(scene_and_camera, monkeypatch: pytest.MonkeyPatch) -> None:
    scene, cam = scene_and_camera
    direct = render(scene, cam, return_depth=True)
    monkeypatch.setattr(composite_module, "GATHER_MIN_BYTES", 0)
    gathered = render(scene, cam, return_depth=True)
    assert direct.rgb.tobytes() == gathered.rgb.tobytes()
    assert direct.alpha.tobytes() == gathered.alpha.tobytes()
    assert direct.depth.tobytes() == gathered.depth.tobytes()
    assert direct.evaluations == gathered.evaluations > 0


def test_any_lane_count_is_identical(scene_and_camera) -> None:
    scene, cam = scene_and_camera
    before = numba.get_num_threads()
    try:
        images = []
        for threads in (1, 2):
            numba.set_num_threads(threads)
            images.append(render(scene, cam).rgb)
    finally:
        numba.set_num_threads(before)
    assert images[0].tobytes() == images[1].tobytes()
    assert np.isfinite(images[0]).all() and images[0].max() > 0.1


def test_reused_tile_table_is_identical(monkeypatch: pytest.MonkeyPatch) -> None:
    """The per-thread table that large frames pack into is reused from frame to frame: a frame rendered after a
    larger and after a smaller one, or into fresh memory, is the same."""
    monkeypatch.setattr(composite_module, "GATHER_MIN_BYTES", 0)  # every frame takes the tile-list table
    scene = example_scene(6000, seed=3)
    small, big = example_cameras(4, 64, 48)[2], example_cameras(4, 160, 120)[1]
    first = render(scene, small)
    render(scene, big)
    after_big = render(scene, small)
    monkeypatch.setattr(composite_module, "SCRATCH_MAX_BYTES", 0)  # no reuse: fresh memory every frame
    fresh = render(scene, small)
    big_fresh = render(scene, big)
    monkeypatch.setattr(composite_module, "SCRATCH_MAX_BYTES", 1 << 29)
    big_after_small = render(scene, big)
    assert first.rgb.tobytes() == after_big.rgb.tobytes() == fresh.rgb.tobytes()
    assert big_fresh.rgb.tobytes() == big_after_small.rgb.tobytes()


def test_lowest_bit_and_row_masks_against_brute_force() -> None:
    """The compositor's pre-pass masks hold exactly the pixels whose float32 exponent reaches the gate, and
    lowest_bit walks them in pixel order."""
    from splatpress.render.composite import gaussian_power, lowest_bit, row_masks

    @numba.njit
    def bits_of(m):
        out = []
        while m != 0:
            out.append(lowest_bit(m))
            m &= m - np.uint32(1)
        return out

    rng = np.random.default_rng(3)
    for m in [1, 2, 0x8000, 0xFFFF, *rng.integers(1, 1 << 16, 200).tolist()]:
        assert list(bits_of(np.uint32(m))) == [b for b in range(16) if m >> b & 1]
    f32 = np.float32
    rows = np.zeros(16, np.uint32)
    for _ in range(200):
        mx, my = f32(rng.uniform(-8, 40)), f32(rng.uniform(-8, 40))
        a, c = rng.uniform(0.005, 2.0, 2)
        b = rng.uniform(-0.9, 0.9) * np.sqrt(a * c)
        gate = f32(rng.uniform(-6, -0.01))
        any_hit = row_masks(mx, my, f32(a), f32(b), f32(c), gate, 16, 0, rows)
        expect_any = 0
        for ly in range(16):
            expect = 0
            for lx in range(16):
                pw = gaussian_power(mx, my, f32(a), f32(b), f32(c), f32(16 + lx), f32(ly))
                expect |= int(pw >= gate) << lx
            assert rows[ly] == expect
            expect_any |= expect
        assert any_hit == expect_any


@pytest.mark.parametrize("name", ["generated", "trained"])
def test_vector_rows_equal_scalar_rows(scene_and_camera, name: str) -> None:
    """The 16-pixel branch-free row path and the scalar bit walk give the same bytes (images, alpha, depth), and
    both paths are taken."""
    from pathlib import Path

    from splatpress.cameras import orbit_cameras
    from splatpress.io.ply import read_ply
    from splatpress.render import bin_tiles, composite, project

    if name == "generated":
        scene, cam = scene_and_camera
    else:
        ply = Path(__file__).resolve().parents[2] / "shared" / "data" / "trained_ply_unpaired" / "point_cloud.ply"
        require_shared("trained_ply_unpaired/point_cloud.ply")
        scene = read_ply(ply)
        centre = np.median(scene.means, axis=0)
        cam = orbit_cameras(centre, 2.0 * float(np.percentile(np.linalg.norm(scene.means - centre, axis=1), 90)),
                            3, 160, 120, np.radians(60), np.radians(20))[1]
    proj = project(scene, cam)
    bins = bin_tiles(proj)
    outs = [composite(proj, bins, np.array([0.2, 0.5, 0.9]), True, dense_row=d) for d in (1, 6, 17)]
    for rgb, alpha, depth, evals in outs[1:]:
        assert rgb.tobytes() == outs[0][0].tobytes()
        assert alpha.tobytes() == outs[0][1].tobytes()
        assert depth.tobytes() == outs[0][2].tobytes()
        assert evals == outs[0][3]
    assert 0.05 < float(outs[0][1].mean()) < 1.0  # a real picture, with both covered and open pixels
