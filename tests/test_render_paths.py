"""The compositor's two data layouts and its thread lanes give bit-identical images."""

from __future__ import annotations

import sys

import numba
import numpy as np
import pytest

from splatpress.example import example_cameras, example_scene
from splatpress.render import render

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
