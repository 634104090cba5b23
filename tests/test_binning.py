"""Tile binning: the lists are the reference's (every tile of a splat's rectangle, in depth order) less only tiles
the splat cannot reach with α ≥ 1/255, checked pixel by pixel; and the pruned lists give bit-identical images."""

from __future__ import annotations

import numpy as np
import pytest

from splatpress.app.example import example_cameras, example_scene
from splatpress.render.binning import (
    TileBins,
    alpha_gate,
    alpha_gates,
    bin_tiles,
    depth_order,
    reaches_tile,
    tile_range,
)
from splatpress.render.composite import composite
from splatpress.render.project import TILE, project
from tests.conftest import make_cameras, make_scene

F32 = np.float32


def reference_lists(proj) -> dict[int, list[int]]:
    """The reference rasterizer's lists, by brute force: every drawn splat in every tile of its rectangle, in
    ascending depth (ties by index)."""
    lists: dict[int, list[int]] = {}
    tiles_x = proj.tiles_x
    for i in depth_order(proj):
        x0, y0, x1, y1 = (int(v) for v in proj.rects[i])
        for ty in range(y0, y1):
            for tx in range(x0, x1):
                lists.setdefault(ty * tiles_x + tx, []).append(int(i))
    return lists


def reachable_pixels(proj, i: int, tile: int) -> int:
    """Pixels of ``tile`` where splat ``i`` has power ≤ 0 and α = min(0.99, o·exp(power)) ≥ 1/255, computed in
    float32 in the compositor's operation order."""
    x0 = (tile % proj.tiles_x) * TILE
    y0 = (tile // proj.tiles_x) * TILE
    px, py = np.meshgrid(np.arange(x0, min(x0 + TILE, proj.width), dtype=F32),
                         np.arange(y0, min(y0 + TILE, proj.height), dtype=F32))
    a, b, c = proj.conics[i]
    dx = proj.means2d[i, 0] - px
    dy = proj.means2d[i, 1] - py
    power = F32(-0.5) * (a * dx * dx + c * dy * dy) - b * dx * dy
    alpha = np.minimum(F32(0.99), proj.opacities[i] * np.exp(power))
    return int(((power <= 0) & (alpha >= F32(1.0 / 255.0))).sum())


def bins_from_lists(lists: dict[int, list[int]], proj) -> TileBins:
    order = depth_order(proj)
    rank = {int(i): k for k, i in enumerate(order)}
    n_tiles = proj.tiles_x * proj.tiles_y
    ids = [i for t in range(n_tiles) for i in lists.get(t, [])]
    offsets = np.cumsum([0] + [len(lists.get(t, [])) for t in range(n_tiles)]).astype(np.int64)
    return TileBins(offsets, np.array(ids, np.int32), np.array([rank[i] for i in ids], np.int32), order,
                    proj.tiles_x, proj.tiles_y, alpha_gates(proj.opacities))


CASES = [("random", name) for name in ("orbit_000", "offcentre", "closeup")] + [("example", "1")]


@pytest.fixture(scope="module")
def projections() -> dict[tuple[str, str], object]:
    scene = make_scene(21, n=2500)
    cams = make_cameras(160, 120)
    out = {("random", name): project(scene, cams[name]) for name in ("orbit_000", "offcentre", "closeup")}
    out[("example", "1")] = project(example_scene(4000, seed=2), example_cameras(4, 200, 150)[1])
    return out


@pytest.mark.parametrize("case", CASES)
def test_lists_are_the_reference_less_unreachable_tiles(projections, case) -> None:
    proj = projections[case]
    bins = bin_tiles(proj)
    full = reference_lists(proj)
    dropped = kept_unreachable = total = 0
    for tile in range(proj.tiles_x * proj.tiles_y):
        ours = bins.ids[bins.offsets[tile]:bins.offsets[tile + 1]].tolist()
        ref = full.get(tile, [])
        total += len(ref)
        assert set(ours) <= set(ref)
        assert ours == [i for i in ref if i in set(ours)]  # the reference's depth order, a subsequence
        for i in set(ref) - set(ours):
            assert reachable_pixels(proj, i, tile) == 0, f"splat {i} dropped from tile {tile} but reaches it"
            dropped += 1
        kept_unreachable += sum(reachable_pixels(proj, i, tile) == 0 for i in ours)
    assert np.array_equal(bins.ids, bins.order[bins.ranks])
    unpruned = bin_tiles(proj, prune=False)  # the kernel without pruning builds the reference's lists exactly
    assert unpruned.ids.tolist() == [i for t in range(proj.tiles_x * proj.tiles_y) for i in full.get(t, [])]
    # the test is only as good as the pruning it sees: a real share of the reference's entries goes, and what
    # stays unreachable is only the conservative margin's
    assert dropped > 0.15 * total, f"{dropped} of {total} dropped"
    assert kept_unreachable < 0.02 * total, f"{kept_unreachable} of {total} kept without a reachable pixel"


@pytest.mark.parametrize("case", CASES)
def test_pruned_lists_give_identical_images(projections, case) -> None:
    proj = projections[case]
    full = bins_from_lists(reference_lists(proj), proj)
    pruned = bin_tiles(proj)
    assert np.array_equal(bin_tiles(proj, prune=False).offsets, full.offsets)
    assert pruned.num_intersections < full.num_intersections
    bg = np.array([0.2, 0.4, 0.6], np.float32)
    a = composite(proj, full, bg, want_depth=True)
    b = composite(proj, pruned, bg, want_depth=True)
    for x, y in zip(a[:3], b[:3], strict=True):
        assert x.tobytes() == y.tobytes()
    assert b[3] < a[3]  # fewer splat-pixel evaluations


def test_reaches_tile_by_hand() -> None:
    """A round splat (conic 1/σ², σ = 2 px) of opacity 1 at (0, 0): α ≥ 1/255 out to r = σ·sqrt(2·ln 255) ≈ 6.66."""
    inv = 1.0 / 4.0
    gate = float(alpha_gate(1.0))
    assert reaches_tile(0.0, 0.0, inv, 0.0, inv, gate, 6.0, -5.0, 20.0, 5.0)  # nearest pixel 6 px away
    assert not reaches_tile(0.0, 0.0, inv, 0.0, inv, gate, 7.0, -5.0, 20.0, 5.0)  # 7 px away
    assert not reaches_tile(0.0, 0.0, inv, 0.0, inv, gate, 5.0, 5.0, 9.0, 9.0)  # corner at distance 7.07
    assert reaches_tile(0.0, 0.0, inv, 0.0, inv, gate, -3.0, -3.0, 3.0, 3.0)  # mean inside
    # elongated along x = y: a tile on the diagonal is reached, the same distance across it is not
    a, b, c = np.linalg.inv(np.array([[40.0, 39.0], [39.0, 40.0]]))[[0, 0, 1], [0, 1, 1]]
    assert reaches_tile(0.0, 0.0, a, b, c, gate, 10.0, 10.0, 12.0, 12.0)
    assert not reaches_tile(0.0, 0.0, a, b, c, gate, 10.0, -12.0, 12.0, -10.0)


def test_tile_range_by_hand() -> None:
    """σ = 2 px, opacity 1 at (40, 40): α ≥ 1/255 within 6.66 px, so x and y in [33.3, 46.7]: tile 2 only, cut
    from a given rectangle of tiles 0–5."""
    inv = 1.0 / 4.0
    gate = float(alpha_gate(1.0))
    assert tile_range(40.0, 40.0, inv, 0.0, inv, gate, 0, 0, 6, 6) == (2, 2, 3, 3)
    assert tile_range(47.0, 40.0, inv, 0.0, inv, gate, 0, 0, 6, 6) == (2, 2, 4, 3)  # 40.3–53.7: tiles 2 and 3
    assert tile_range(40.0, 40.0, inv, 0.0, inv, gate, 3, 0, 6, 6)[2] == 3  # never outside the rectangle (empty)
    faint = float(alpha_gate(1.0 / 300.0))  # o < 1/255: never composited
    x0, y0, x1, y1 = tile_range(40.0, 40.0, inv, 0.0, inv, faint, 0, 0, 6, 6)
    assert x1 == x0 and y1 == y0
