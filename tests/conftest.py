"""Shared fixtures: seeded, realistic-ish random scenes and the cameras that look at them."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from splatpress.cameras import Camera, look_at, orbit_cameras
from splatpress.scene import GaussianScene
from tests import skip_policy

pytest_plugins = ("pytester",)  # tests/test_skip_policy.py runs pytest on small generated test files


def pytest_configure(config: pytest.Config) -> None:
    """Under CI (``CI=true``) a skip is a failure unless its reason is allow-listed: see :mod:`tests.skip_policy`."""
    skip_policy.register(config)


SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
"""The real datasets, read in place: ``../shared/data`` seen from the repository root."""


def require_shared(*relative: str) -> None:
    """Fail the calling test (never skip it) when a file of ``../shared/data`` it reads is missing.

    The tests of the real-data paths are the only checks of those paths: a missing dataset must show as a
    failure, not as a quiet skip."""
    missing = [SHARED_DATA / r for r in relative if not (SHARED_DATA / r).exists()]
    if missing:
        pytest.fail(f"{', '.join(map(str, missing))} not found: these tests read the datasets in ../shared/data, "
                    "a sibling of the repository", pytrace=False)


@pytest.fixture
def snow_data() -> None:
    """The snowmiku_plush COLMAP capture is present (else the test fails)."""
    require_shared("snowmiku_plush/sparse/0/images.bin", "snowmiku_plush/images")


@pytest.fixture
def fox_data() -> None:
    """The fox ``transforms.json`` capture is present (else the test fails)."""
    require_shared("fox/transforms.json")


ORBIT_RADIUS = 2.6
"""Distance of the test cameras from the scene centre; the dense part of a scene is the unit ball."""


def _in_ball(rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    """``n`` points uniform in a ball of ``radius`` around the origin."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * (radius * rng.random(n) ** (1.0 / 3.0))[:, None]


def make_scene(seed: int, n: int = 2000, degree: int = 3) -> GaussianScene:
    """A seeded random scene of ``n`` splats with SH ``degree``.

    - 85 % of the centres uniform in the unit ball, 12 % in a ball of radius 3.5 (some behind the
      cameras), 3 % near the camera orbit (radius ``ORBIT_RADIUS``, elevation about 20°), so some splats sit
      on either side of the z = 0.2 near plane of some camera and some project far outside the image;
    - log-scales ~ N(log 0.03, 0.7) per axis, plus 1 % large splats ~ N(log 0.3, 0.3) (wider than a tile);
    - raw quaternions ~ N(0, 1)⁴ times a random length (the renderer must normalise);
    - opacity logits ~ N(0, 2); SH DC ~ N(0, 0.5), AC ~ N(0, 0.1).
    """
    rng = np.random.default_rng(seed)
    n_far = int(0.12 * n)
    n_ring = int(0.03 * n)
    n_core = n - n_far - n_ring
    phi = rng.uniform(0.0, 2.0 * math.pi, n_ring)
    elev = math.radians(20.0) + rng.normal(0.0, 0.08, n_ring)
    rad = ORBIT_RADIUS + rng.normal(0.0, 0.25, n_ring)
    ring = np.stack(
        [rad * np.cos(elev) * np.cos(phi), rad * np.cos(elev) * np.sin(phi), rad * np.sin(elev)], axis=1
    )
    means = np.concatenate([_in_ball(rng, n_core, 1.0), _in_ball(rng, n_far, 3.5), ring])
    means = means[rng.permutation(n)]

    log_scales = rng.normal(math.log(0.03), 0.7, size=(n, 3))
    large = rng.random(n) < 0.01
    log_scales[large] = rng.normal(math.log(0.3), 0.3, size=(int(large.sum()), 3))
    quats = rng.normal(size=(n, 4)) * rng.uniform(0.2, 3.0, size=(n, 1))
    opacity_logits = rng.normal(0.0, 2.0, size=n)
    m = (degree + 1) ** 2
    sh = np.empty((n, m, 3))
    sh[:, 0] = rng.normal(0.0, 0.5, size=(n, 3))
    sh[:, 1:] = rng.normal(0.0, 0.1, size=(n, m - 1, 3))
    return GaussianScene(means, log_scales, quats, opacity_logits, sh)


def make_cameras(width: int, height: int, count: int = 5) -> dict[str, Camera]:
    """``count`` orbit cameras around the unit ball, one off-centre camera (cx ≠ W/2, cy ≠ H/2, fx ≠ fy)
    and one close-up camera inside the scene's outer shell, keyed by name."""
    cams = {c.name: c for c in orbit_cameras(np.zeros(3), ORBIT_RADIUS, count, width, height,
                                             fov_x=math.radians(60.0), elevation=math.radians(20.0))}
    base = look_at(np.array([0.4, -2.3, 0.9]), np.array([0.1, 0.2, 0.0]), np.array([0.0, 0.0, 1.0]),
                   width, height, math.radians(55.0), name="offcentre")
    cams["offcentre"] = replace(base, fx=base.fx * 1.1, fy=base.fx * 0.95, cx=0.37 * width, cy=0.61 * height)
    cams["closeup"] = look_at(np.array([0.9, 0.8, 0.5]), np.array([-0.2, 0.0, 0.0]),
                              np.array([0.0, 0.0, 1.0]), width, height, math.radians(70.0), name="closeup")
    return cams


@pytest.fixture(scope="session")
def scene_factory() -> Callable[..., GaussianScene]:
    """``make_scene(seed, n=2000, degree=3)``, cached per arguments for the session."""
    cache: dict[tuple[int, int, int], GaussianScene] = {}

    def factory(seed: int, n: int = 2000, degree: int = 3) -> GaussianScene:
        key = (seed, n, degree)
        if key not in cache:
            cache[key] = make_scene(seed, n, degree)
        return cache[key]

    return factory


@pytest.fixture(scope="session")
def camera_factory() -> Callable[..., dict[str, Camera]]:
    """``make_cameras(width, height, count=5)``."""
    return make_cameras
