"""The renderer against references written apart from it (DESIGN §3; thesis Eq. 3.2–3.6).

Three layers:

1. the float64 numpy twin (``twins.py``) against hand-computed values and against gsplat's pure-PyTorch
   projection (``gsplat.cuda._torch_impl._fully_fused_projection``, float64 on the CPU) and SH evaluation;
2. ``splatpress.render.project`` against the twin's projection: means, conics, depths to float32 accuracy,
   radii and tile rects exactly;
3. ``splatpress.render.render`` against the dense brute-force compositing twin: max |Δ| ≤ 1e-4 on rgb and
   alpha, bit-for-bit repeatable, and independent of the thread count.

Where float32 rounding can legitimately flip a discrete decision (a radius ceil, a tile bound, the α ≥ 1/255 or
T·(1 − α) ≥ 1e-4 tests), the twin says so (``float32_bounds``, ``TwinImage.margin``) and those few splats or
pixels are counted, reported and held to a small budget instead of the 1e-4 tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from splatpress.cameras import Camera
from splatpress.render import TILE as RENDER_TILE
from splatpress.render import project, render
from splatpress.scene import GaussianScene
from tests.twins.numpy_render import (
    ALPHA_MIN,
    F32_EPS,
    TILE,
    Float32Bounds,
    TwinImage,
    TwinProjection,
    float32_bounds,
    sh_to_color,
    tile_rect,
    trace_pixel,
    twin_composite,
    twin_project,
)

PIXEL_TOL = 1e-4
"""Max |Δ| between the renderer and the twin on rgb and alpha (DESIGN §3)."""
MARGIN_BAND = 1e-4
"""Pixels where a threshold decision of the twin lies within this relative distance of flipping are excluded
from the strict comparison. A float32 evaluation of the twin moves these decisions by ~1e-6 relative."""
MAX_BAND_FRACTION = 0.005
"""At most this fraction of an image may fall in the band above."""
MAX_AMBIGUOUS_MISMATCHES = 0
"""Radius/rect mismatches allowed on the flagged, float32-ambiguous splats (none for the seeds used here)."""

ALL_CAMERAS = ("orbit_000", "orbit_001", "orbit_002", "orbit_003", "orbit_004", "offcentre", "closeup")


@dataclass(frozen=True)
class Case:
    """One scene, image size and background; rendered from ``cameras``."""

    seed: int
    degree: int
    width: int
    height: int
    cameras: tuple[str, ...]
    background: tuple[float, float, float] | None = None


CASES = {
    "deg3": Case(1, 3, 200, 150, ALL_CAMERAS),
    "deg3-bg": Case(2, 3, 160, 120, ("orbit_001", "offcentre", "closeup"), (0.2, 0.5, 0.9)),
    "deg0": Case(3, 0, 100, 80, ("orbit_000", "offcentre", "closeup")),
    "deg1-bg": Case(4, 1, 100, 80, ("orbit_002", "orbit_004", "offcentre"), (1.0, 0.25, 0.0)),
}
CASE_CAMERAS = [pytest.param(key, cam, id=f"{key}-{cam}") for key, case in CASES.items() for cam in case.cameras]


@dataclass
class Reference:
    """The twin's view of one (case, camera)."""

    scene: GaussianScene
    camera: Camera
    background: np.ndarray | None
    proj: TwinProjection
    image: TwinImage
    bounds: Float32Bounds


@pytest.fixture(scope="session")
def reference(scene_factory, camera_factory) -> Callable[[str, str], Reference]:
    """``reference(case_key, camera_name)``: scene, camera, twin projection and twin image, cached."""
    cache: dict[tuple[str, str], Reference] = {}

    def get(key: str, cam_name: str) -> Reference:
        if (key, cam_name) not in cache:
            case = CASES[key]
            scene = scene_factory(case.seed, 2000, case.degree)
            camera = camera_factory(case.width, case.height)[cam_name]
            bg = None if case.background is None else np.asarray(case.background, dtype=np.float32)
            proj = twin_project(scene, camera)
            image = twin_composite(proj, camera.width, camera.height, bg)
            cache[(key, cam_name)] = Reference(scene, camera, bg, proj, image, float32_bounds(proj, scene, camera))
        return cache[(key, cam_name)]

    return get


@pytest.fixture(scope="module")
def renderer() -> SimpleNamespace:
    """The renderer's public API, imported at the top of this module: a renamed name fails at collection."""
    return SimpleNamespace(render=render, project=project, TILE=RENDER_TILE)


# ----------------------------------------------------------------------------------------------------------
# 1. The twin itself
# ----------------------------------------------------------------------------------------------------------


def _camera_at_origin(width: int = 64, height: int = 48, f: float = 50.0, cx: float | None = None,
                      cy: float | None = None) -> Camera:
    """Identity pose: camera axes = world axes (x right, y down, z forward)."""
    return Camera("unit", width, height, f, f, width / 2.0 if cx is None else cx,
                  height / 2.0 if cy is None else cy, np.eye(3), np.zeros(3))


def _one_splat(mean, scales, quat=(2.0, 0.0, 0.0, 0.0), logit=0.0, sh=None) -> GaussianScene:
    sh = np.zeros((1, 1, 3)) if sh is None else np.asarray(sh, dtype=np.float64)[None]
    return GaussianScene(np.array([mean]), np.log(np.array([scales])), np.array([quat]), np.array([logit]), sh)


def test_twin_single_splat_closed_form() -> None:
    """Eq. 3.2 by hand for an axis-aligned splat: μ = (0.3, −0.2, 2), scales (0.1, 0.05, 0.2), f = 50.

    J = [[25, 0, −3.75], [0, 25, 2.5]], Σ = diag(0.01, 0.0025, 0.04), so J Σ Jᵀ + 0.3·I =
    [[7.1125, −0.375], [−0.375, 2.1125]]; μ2D = (50·0.15 + 32 − 0.5, 50·(−0.1) + 24 − 0.5) = (39, 18.5).
    """
    scene = _one_splat((0.3, -0.2, 2.0), (0.1, 0.05, 0.2))
    proj = twin_project(scene, _camera_at_origin())
    a, b, c = 7.1125, -0.375, 2.1125
    det = a * c - b * b
    np.testing.assert_allclose(proj.means2d[0], [39.0, 18.5], rtol=0, atol=1e-5)  # float32 input
    np.testing.assert_allclose(proj.cov2d[0], [a, b, c], rtol=1e-6)
    np.testing.assert_allclose(proj.conics[0], [c / det, -b / det, a / det], rtol=1e-6)
    mid = 0.5 * (a + c)
    radius = math.ceil(3.0 * math.sqrt(mid + math.sqrt(max(0.1, mid * mid - det))))
    assert radius == 9
    assert proj.radii[0] == 9
    # x: (39 − 9)/16 = 1.875 → 1, (39 + 9 + 15)/16 = 3.94 → 3; y: 0.59 → 0, 2.66 → 2; grid (4, 3)
    assert proj.rects[0].tolist() == [1, 0, 3, 2]
    assert proj.depths[0] == pytest.approx(2.0)
    assert proj.opacities[0] == pytest.approx(0.5)
    np.testing.assert_allclose(proj.colors[0], [0.5, 0.5, 0.5])


def test_twin_jacobian_at_clamped_point() -> None:
    """Off-screen splats: J is evaluated at x/z clamped to the frustum limits (1.3·tan(fov/2) centred)."""
    cam = _camera_at_origin()
    tan_x = 0.5 * cam.width / cam.fx
    lim = (cam.width - cam.cx) / cam.fx + 0.3 * tan_x
    assert lim == pytest.approx(1.3 * math.tan(cam.fov_x / 2.0))
    z = 2.0
    scene = _one_splat((3.0 * z, 0.0, z), (0.1, 0.1, 0.1))
    proj = twin_project(scene, cam)
    jx = np.array([cam.fx / z, 0.0, -cam.fx * (lim * z) / z**2])  # at the clamped point, not at x/z = 3
    jy = np.array([0.0, cam.fy / z, 0.0])
    sigma = np.eye(3) * float(np.float32(0.1)) ** 2
    expected = [jx @ sigma @ jx + 0.3, jx @ sigma @ jy, jy @ sigma @ jy + 0.3]
    np.testing.assert_allclose(proj.cov2d[0], expected, rtol=1e-6)
    # an off-centre principal point moves the limits: (W − cx)/fx + 0.3·tan_x on the right
    cam2 = _camera_at_origin(cx=20.0)
    lim2 = (cam2.width - 20.0) / cam2.fx + 0.3 * tan_x
    proj2 = twin_project(scene, cam2)
    jx2 = np.array([cam2.fx / z, 0.0, -cam2.fx * (lim2 * z) / z**2])
    assert proj2.cov2d[0, 0] == pytest.approx(jx2 @ sigma @ jx2 + 0.3, rel=1e-6)
    assert proj2.means2d[0, 0] == pytest.approx(cam2.fx * 3.0 + 20.0 - 0.5, rel=1e-6)


def test_twin_near_plane() -> None:
    """Splats at z ≤ 0.2 are not drawn; just beyond it they are (reference ``in_frustum``)."""
    cam = _camera_at_origin()
    assert twin_project(_one_splat((0.0, 0.0, 0.19), (0.01, 0.01, 0.01)), cam).radii[0] == 0
    assert twin_project(_one_splat((0.0, 0.0, -1.0), (0.01, 0.01, 0.01)), cam).radii[0] == 0
    assert twin_project(_one_splat((0.0, 0.0, 0.21), (0.01, 0.01, 0.01)), cam).radii[0] > 0


def test_tile_rect_rule() -> None:
    """getRect: (int)((μ − r)/16) ≤ t < (int)((μ + r + 15)/16), clamped to [0, grid]; W = 100, H = 80 gives
    a 7 × 5 grid."""
    means = np.array([[39.0, 18.5], [-3.2, 20.0], [-19.5, 40.0], [130.0, 200.0], [95.0, 79.0], [50.0, 40.0]])
    radii = np.array([9, 5, 4, 3, 200, 0])
    rects = tile_rect(means, radii, 100, 80)
    assert rects.tolist() == [
        [1, 0, 3, 2],  # 1.875 → 1, 3.94 → 3; 0.59 → 0, 2.66 → 2
        [0, 0, 1, 2],  # −0.51 truncates to 0; 1.05 → 1
        [0, 2, 0, 3],  # (−19.5 + 4 + 15)/16 = −0.03 → 0: empty in x
        [7, 5, 7, 5],  # beyond the grid: clamped, empty
        [0, 0, 7, 5],  # larger than the image: the whole grid
        [3, 2, 4, 3],  # r = 0 still yields a one-tile rect; the radius decides drawing
    ]


def test_twin_composite_by_hand() -> None:
    """Eq. 3.4–3.6 with the reference thresholds at one pixel, and tile binning.

    Three splats centred on pixel (5, 5), front to back α = 0.99 (clamped from o = 1), 0.5, 0.99:
    T: 1 → 0.01 → 0.005; the third would leave 5e-5 < 1e-4, so compositing stops before it.
    A fourth, nearer splat has α < 1/255 and is skipped. A fifth, nearest of all, centred on (15, 5) with
    α = e^(−1/4) one pixel away, is binned to tile (1, 0) only: it shows at (16, 5) but not at (14, 5),
    which lies in tile (0, 0).
    """
    colors = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.3, 0.3, 0.3]])
    proj = SimpleNamespace(
        means2d=np.array([[5.0, 5.0]] * 4 + [[15.0, 5.0]]),
        conics=np.array([[0.5, 0.0, 0.5]] * 5),
        opacities=np.array([1.0, 0.5, 0.99, 0.5 * ALPHA_MIN, 1.0]),
        colors=colors,
        depths=np.array([1.0, 2.0, 3.0, 0.5, 0.1]),
        radii=np.array([3, 3, 3, 3, 3]),
        rects=np.array([[0, 0, 1, 1]] * 4 + [[1, 0, 2, 1]]),
    )
    bg = np.array([0.1, 0.2, 0.3])
    img = twin_composite(proj, 32, 16, bg)
    expected = 0.99 * colors[0] + 0.01 * 0.5 * colors[1] + 0.005 * bg
    np.testing.assert_allclose(img.rgb[5, 5], expected, rtol=1e-12)
    assert img.alpha[5, 5] == pytest.approx(1.0 - 0.005, rel=1e-12)
    assert img.depth[5, 5] == pytest.approx(0.99 * 1.0 + 0.005 * 2.0, rel=1e-12)
    a5 = math.exp(-0.25)
    np.testing.assert_allclose(img.rgb[5, 16], a5 * colors[4] + (1.0 - a5) * bg, rtol=1e-12)
    # (14, 5): the first four splats are 9 px away (α ~ 1e-9, skipped), the fifth is not binned there
    np.testing.assert_array_equal(img.rgb[5, 14], bg)
    assert img.alpha[5, 14] == 0.0


def test_twin_color_degree_one_by_hand() -> None:
    """computeColorFromSH degree 1: rgb = C0·L0 − C1·y·L1 + C1·z·L2 − C1·x·L3 + 0.5, clamped at 0."""
    sh = np.zeros((1, 4, 3))
    sh[0, 0] = [0.2, -5.0, 0.0]
    sh[0, 1] = [1.0, 0.0, 0.0]
    sh[0, 2] = [0.0, 1.0, 0.0]
    sh[0, 3] = [0.0, 0.0, 1.0]
    d = np.array([[0.6, 0.0, 0.8]])
    c0, c1 = 0.28209479177387814, 0.4886025119029199
    np.testing.assert_allclose(sh_to_color(sh, d)[0], [c0 * 0.2 + 0.5, 0.0, -c1 * 0.6 + 0.5], rtol=1e-12)


@pytest.mark.parametrize("key", list(CASES))
def test_twin_float32_band(reference, key: str) -> None:
    """The twin evaluated in float32 (on a float32-rounded projection) differs from the float64 twin by
    ≤ 1e-4 everywhere outside the threshold band: the band is wide enough for float32 renderers."""
    ref = reference(key, CASES[key].cameras[-1])
    proj32 = SimpleNamespace(**{name: np.asarray(getattr(ref.proj, name)).astype(np.float32)
                                for name in ("means2d", "conics", "opacities", "colors", "depths")},
                             radii=ref.proj.radii, rects=ref.proj.rects)
    img32 = twin_composite(proj32, ref.camera.width, ref.camera.height, ref.background, dtype=np.float32)
    diff = np.maximum(np.abs(img32.rgb - ref.image.rgb).max(axis=2), np.abs(img32.alpha - ref.image.alpha))
    band = ref.image.margin < MARGIN_BAND
    assert band.mean() <= MAX_BAND_FRACTION
    assert diff[~band].max() <= PIXEL_TOL / 10


# ----------------------------------------------------------------------------------------------------------
# 1b. The twin against gsplat's pure-PyTorch reference
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["deg3", "deg0", "deg1-bg"])
def test_twin_projection_matches_gsplat(reference, key: str) -> None:
    """Twin vs ``gsplat.cuda._torch_impl._fully_fused_projection`` in float64 (same EWA with the same clamp
    limits and +0.3): means (gsplat = ours + 0.5), conics and depths to 1e-10 for the splats both keep; the
    near cull agrees; colours agree with gsplat's SH evaluation (+0.5, clamped at 0)."""
    import gsplat.cuda._torch_impl as impl  # the test extras install gsplat and torch: a failed import fails
    import torch

    for cam_name in ALL_CAMERAS:
        ref = reference(key, cam_name)
        scene, cam, tw = ref.scene, ref.camera, ref.proj
        f64 = torch.float64
        covars, _ = impl._quat_scale_to_covar_preci(
            torch.tensor(scene.quats, dtype=f64), torch.tensor(scene.log_scales, dtype=f64).exp(),
            compute_preci=False,
        )
        radii, means2d, depths, conics, _ = impl._fully_fused_projection(
            torch.tensor(scene.means, dtype=f64), covars, torch.tensor(cam.world_to_camera, dtype=f64)[None],
            torch.tensor(cam.K, dtype=f64)[None], cam.width, cam.height, eps2d=0.3, near_plane=0.2,
        )
        radii, means2d = radii[0].numpy(), means2d[0].numpy()
        depths, conics = depths[0].numpy(), conics[0].numpy()

        np.testing.assert_array_equal(tw.valid, depths > 0.2)
        both = (tw.radii > 0) & (radii > 0).all(axis=1)
        assert both.sum() > 0.7 * (tw.radii > 0).sum()
        scale = 1.0 + np.abs(tw.means2d[both])
        assert np.all(np.abs(means2d[both] - (tw.means2d[both] + 0.5)) <= 1e-10 * scale), cam_name
        rel = np.abs(conics[both] - tw.conics[both]).max(axis=1) / np.abs(tw.conics[both][:, [0, 2]]).max(axis=1)
        assert rel.max() <= 1e-10, cam_name
        np.testing.assert_allclose(depths[both], tw.depths[both], rtol=1e-12, atol=0)

        dirs = torch.tensor(scene.means.astype(np.float64) - cam.center[None, :])
        sh = torch.tensor(scene.sh, dtype=f64)
        colors = (impl._spherical_harmonics(scene.sh_degree, dirs, sh) + 0.5).clamp_min(0.0).numpy()
        np.testing.assert_allclose(tw.colors, colors, rtol=0, atol=1e-12)


def test_scenes_exercise_the_edge_cases(reference) -> None:
    """The random scenes contain what the comparisons must cover, from every camera: splats larger than a
    tile, splats crossing the image border, splats behind the camera and inside the near plane, splats just
    beyond it, and opaque pixels where compositing stops early."""
    for cam_name in ALL_CAMERAS:
        ref = reference("deg3", cam_name)
        tw, w, h = ref.proj, ref.camera.width, ref.camera.height
        drawn = tw.radii > 0
        mu, r = tw.means2d, tw.radii
        crossing = drawn & ((mu[:, 0] - r < 0) | (mu[:, 0] + r >= w) | (mu[:, 1] - r < 0) | (mu[:, 1] + r >= h))
        counts = {
            "larger than a tile": int((tw.radii > TILE).sum()),
            "crossing the border": int(crossing.sum()),
            "behind the camera": int((tw.depths < 0.0).sum()),
            "inside the near plane": int(((tw.depths >= 0.0) & (tw.depths <= 0.2)).sum()),
            "just beyond the near plane": int((drawn & (tw.depths < 1.0)).sum()),
            "opaque pixels": int((ref.image.alpha > 1.0 - 1e-3).sum()),
        }
        assert min(counts.values()) >= 1, (cam_name, counts)


# ----------------------------------------------------------------------------------------------------------
# 2. project() against the twin
# ----------------------------------------------------------------------------------------------------------


def _projection_mismatches(proj, tw: TwinProjection, bounds: Float32Bounds) -> tuple[np.ndarray, np.ndarray]:
    """(mismatched, unexplained) splat masks for radii and rects."""
    radii = np.asarray(proj.radii).astype(np.int64)
    rects = np.asarray(proj.rects).astype(np.int64)
    drawn = (radii > 0) & (tw.radii > 0)
    mismatched = (radii != tw.radii) | (drawn & np.any(rects != tw.rects, axis=1))
    allowed = bounds.radius_ambiguous | bounds.rect_ambiguous
    return mismatched, mismatched & ~allowed


@pytest.mark.parametrize(("key", "cam_name"), CASE_CAMERAS)
def test_project_matches_twin(renderer, reference, key: str, cam_name: str) -> None:
    """project() vs twin_project(): radii and tile rects exactly; means, conics, depths within first-order
    float32 bounds (≈ 1e-5 relative; ε·κ for the conic of a covariance with condition number κ); colours
    ≤ 1e-5; opacities to float32 rounding."""
    ref = reference(key, cam_name)
    tw, fb = ref.proj, ref.bounds
    n = ref.scene.num_splats
    proj = renderer.project(ref.scene, ref.camera)
    for name, shape, kind in (("means2d", (n, 2), np.float32), ("conics", (n, 3), np.float32),
                              ("radii", (n,), np.int32), ("depths", (n,), np.float32),
                              ("colors", (n, 3), np.float32), ("opacities", (n,), np.float32),
                              ("rects", (n, 4), np.int32)):
        value = np.asarray(getattr(proj, name))
        assert value.shape == shape, name
        assert value.dtype == kind, name

    mismatched, unexplained = _projection_mismatches(proj, tw, fb)
    if unexplained.any():
        k = int(np.argmax(unexplained))
        pytest.fail(
            f"{unexplained.sum()} radius/rect mismatches not explained by float32 rounding; first: splat {k}: "
            f"renderer r={proj.radii[k]} rect={list(proj.rects[k])}, twin r={tw.radii[k]} "
            f"rect={list(tw.rects[k])}, 3·sqrt(λ_max)={3 * math.sqrt(tw.lambda_max[k]):.9g}, "
            f"μ={tw.means2d[k].tolist()}, z={tw.depths[k]:.9g}, cov2d={tw.cov2d[k].tolist()}"
        )
    assert mismatched.sum() <= MAX_AMBIGUOUS_MISMATCHES, f"float32-ambiguous mismatches at {np.nonzero(mismatched)}"

    both = (np.asarray(proj.radii) > 0) & (tw.radii > 0)
    d_mean = np.abs(proj.means2d[both].astype(np.float64) - tw.means2d[both])
    worst = float((d_mean / fb.mean[both]).max())
    assert worst <= 1.0, f"means2d off by up to {d_mean.max():.3g} px ({worst:.3g} × the float32 bound)"
    d_depth = np.abs(proj.depths[both].astype(np.float64) - tw.depths[both])
    assert np.all(d_depth <= fb.depth[both]), f"depths off by up to {d_depth.max():.3g}"
    norm = np.abs(tw.conics[both][:, [0, 2]]).max(axis=1)
    rel = np.abs(proj.conics[both].astype(np.float64) - tw.conics[both]).max(axis=1) / norm
    allowed = 1e-5 + fb.conic[both]
    assert np.all(rel <= allowed), f"conics off by up to {rel.max():.3g} relative ({(rel / allowed).max():.3g}×)"
    d_color = np.abs(proj.colors[both].astype(np.float64) - tw.colors[both]).max()
    assert d_color <= 1e-5
    np.testing.assert_allclose(proj.opacities[both], tw.opacities[both], rtol=4 * F32_EPS, atol=0)
    print(f"{key}/{cam_name}: drawn {int(both.sum())}, max |Δμ| {d_mean.max():.2e} px, max |Δz| "
          f"{d_depth.max():.2e}, max conic rel {rel.max():.2e}, max |Δcolour| {d_color:.2e}, "
          f"radius/rect mismatches {int(mismatched.sum())} (flagged {int(fb.rect_ambiguous.sum())})")


# ----------------------------------------------------------------------------------------------------------
# 3. render() against the dense compositing twin
# ----------------------------------------------------------------------------------------------------------


def _excluded_pixels(proj, ref: Reference, margin: np.ndarray) -> np.ndarray:
    """Pixels in the twin's threshold band, plus the tiles of any float32-ambiguous radius/rect mismatch."""
    excluded = margin < MARGIN_BAND
    mismatched, _ = _projection_mismatches(proj, ref.proj, ref.bounds)
    for k in np.nonzero(mismatched)[0]:
        for rect in (ref.proj.rects[k], np.asarray(proj.rects[k])):
            excluded[rect[1] * TILE : rect[3] * TILE, rect[0] * TILE : rect[2] * TILE] = True
    return excluded


def _compare_images(result, image: TwinImage, excluded: np.ndarray, projections: dict, label: str) -> str:
    """Assert rgb and alpha agree to PIXEL_TOL outside ``excluded``; on failure, trace the worst pixel."""
    h, w = excluded.shape
    rgb = np.asarray(result.rgb)
    alpha = np.asarray(result.alpha)
    assert rgb.shape == (h, w, 3) and rgb.dtype == np.float32
    assert alpha.shape == (h, w) and alpha.dtype == np.float32
    diff = np.maximum(np.abs(rgb.astype(np.float64) - image.rgb).max(axis=2),
                      np.abs(alpha.astype(np.float64) - image.alpha))
    strict = np.where(excluded, 0.0, diff)
    if strict.max() > PIXEL_TOL:
        py, px = np.unravel_index(int(np.argmax(strict)), strict.shape)
        lines = [
            f"{label}: {(strict > PIXEL_TOL).sum()} pixels differ by more than {PIXEL_TOL}; worst at "
            f"(x={px}, y={py}): renderer rgb={rgb[py, px].tolist()} alpha={alpha[py, px]:.9g}, twin "
            f"rgb={image.rgb[py, px].tolist()} alpha={image.alpha[py, px]:.9g}",
        ]
        for name, proj in projections.items():
            lines.append(f"-- trace on the {name} projection:")
            lines.extend(trace_pixel(proj, int(px), int(py)))
        pytest.fail("\n".join(lines))
    assert excluded.mean() <= MAX_BAND_FRACTION, f"{label}: {excluded.sum()} pixels in the float32 band"
    return (f"{label}: max |Δ| {strict.max():.2e} (rgb/alpha) outside {int(excluded.sum())} banded pixels "
            f"(all pixels: {diff.max():.2e})")


@pytest.mark.parametrize(("key", "cam_name"), CASE_CAMERAS)
def test_render_matches_twin(renderer, reference, key: str, cam_name: str) -> None:
    """render() vs twin_composite(twin_project()): max |Δ| ≤ 1e-4 on rgb and alpha (Eq. 3.6, DESIGN §3),
    depth Σ T·α·z to 1e-4 relative."""
    ref = reference(key, cam_name)
    result = renderer.render(ref.scene, ref.camera, background=ref.background, return_depth=True)
    proj = renderer.project(ref.scene, ref.camera)
    excluded = _excluded_pixels(proj, ref, ref.image.margin)
    summary = _compare_images(result, ref.image, excluded, {"twin": ref.proj, "renderer": proj},
                              f"{key}/{cam_name}")
    depth = np.asarray(result.depth)
    assert depth.shape == excluded.shape and depth.dtype == np.float32
    z_scale = max(1.0, float(np.abs(ref.proj.depths[ref.proj.radii > 0]).max()))
    d_depth = np.where(excluded, 0.0, np.abs(depth.astype(np.float64) - ref.image.depth))
    assert d_depth.max() <= PIXEL_TOL * z_scale, f"depth off by {d_depth.max():.3g}"
    print(summary + f", depth {d_depth.max():.2e}")


@pytest.mark.parametrize(("key", "cam_name"), [p for p in CASE_CAMERAS if p.values[1] in ("offcentre", "closeup")])
def test_render_matches_twin_composite_of_its_projection(renderer, reference, key: str, cam_name: str) -> None:
    """Compositing alone: the dense twin run on the renderer's own (float32) projection reproduces render()."""
    ref = reference(key, cam_name)
    proj = renderer.project(ref.scene, ref.camera)
    image = twin_composite(proj, ref.camera.width, ref.camera.height, ref.background)
    result = renderer.render(ref.scene, ref.camera, background=ref.background)
    excluded = image.margin < MARGIN_BAND
    print(_compare_images(result, image, excluded, {"renderer": proj}, f"{key}/{cam_name} (own projection)"))


def test_render_without_depth_and_default_background(renderer, reference) -> None:
    """return_depth=False gives depth None; background None is black (Eq. 3.6 with c_bg = 0)."""
    ref = reference("deg0", "orbit_000")
    result = renderer.render(ref.scene, ref.camera)
    assert result.depth is None
    black = renderer.render(ref.scene, ref.camera, background=np.zeros(3, dtype=np.float32))
    np.testing.assert_array_equal(result.rgb, black.rgb)
    assert renderer.TILE == TILE


def test_render_is_deterministic(renderer, reference) -> None:
    """Bit-for-bit identical output for repeated calls and for 1 vs 2 numba threads."""
    import numba
    ref = reference("deg3", "closeup")
    first = renderer.render(ref.scene, ref.camera, background=np.array([0.3, 0.1, 0.7]), return_depth=True)
    again = renderer.render(ref.scene, ref.camera, background=np.array([0.3, 0.1, 0.7]), return_depth=True)
    for name in ("rgb", "alpha", "depth"):
        assert np.asarray(getattr(first, name)).tobytes() == np.asarray(getattr(again, name)).tobytes(), name
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has a single thread here")
    previous = numba.get_num_threads()
    try:
        outputs = []
        for threads in (1, 2):
            numba.set_num_threads(threads)
            outputs.append(renderer.render(ref.scene, ref.camera, background=np.array([0.3, 0.1, 0.7]),
                                           return_depth=True))
    finally:
        numba.set_num_threads(previous)
    for name in ("rgb", "alpha", "depth"):
        one, two = (np.asarray(getattr(o, name)) for o in outputs)
        assert one.tobytes() == two.tobytes(), name
        assert one.tobytes() == np.asarray(getattr(first, name)).tobytes(), name
