"""Scale compensation: the line search finds a known offset, keeps 0 when nothing helps, and its error is the
mean per-view PSNR (or the pooled MSE) computed independently."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from splatpress.cameras import Camera
from splatpress.evaluate.metrics import psnr
from splatpress.render import render
from splatpress.scene import GaussianScene
from splatpress.stages.cull_folds import view_folds
from splatpress.stages.scale_fit import STEP, fit_scale_offset, reference_error, with_scale_offset
from splatpress.stages.scores import view_groups
from tests.conftest import make_cameras


@pytest.fixture(scope="module")
def case(scene_factory: Callable[..., GaussianScene], camera_factory) -> tuple[GaussianScene, list[Camera]]:
    return scene_factory(21, n=1500, degree=1), list(camera_factory(48, 36).values())


def _views(scene: GaussianScene, cameras: list[Camera]) -> list[tuple[Camera, np.ndarray]]:
    return [(c, np.clip(render(scene, c).rgb, 0.0, 1.0)) for c in cameras]


def test_reference_error_is_the_mean_view_psnr_and_the_pooled_mse(case) -> None:
    scene, cameras = case
    views = _views(with_scale_offset(scene, 0.05), cameras)
    mean_psnr = np.mean([psnr(np.clip(render(scene, c).rgb, 0, 1), img) for c, img in views])
    assert -10 * math.log10(reference_error(scene, views, "views")) == pytest.approx(mean_psnr, abs=1e-9)
    pooled = np.mean(np.concatenate([((np.clip(render(scene, c).rgb, 0, 1).astype(float) - img) ** 2).ravel()
                                     for c, img in views]))
    assert reference_error(scene, views, "pooled") == pytest.approx(pooled, rel=1e-12)
    with pytest.raises(ValueError, match="objective"):
        reference_error(scene, views, "mean")


@pytest.mark.parametrize("truth, objective", [(0.034, "views"), (-0.027, "views"), (0.034, "pooled")])
def test_the_search_finds_the_offset_the_references_were_rendered_with(case, truth: float, objective: str) -> None:
    scene, cameras = case
    views = _views(with_scale_offset(scene, truth), cameras)
    fit = fit_scale_offset(scene, views, objective, progress=False)
    assert abs(fit.offset - truth) < 0.25 * STEP
    assert fit.error_after < fit.error_before and fit.gain_db > 0
    # brute force on a fine grid around the truth: nothing there beats the fit by more than a grid cell's worth
    grid = [reference_error(with_scale_offset(scene, truth + d), views, objective) for d in (-0.01, 0.01)]
    assert fit.error_after < min(grid)
    assert fit.error_after == pytest.approx(reference_error(with_scale_offset(scene, fit.offset), views, objective))


def test_no_offset_when_the_references_are_the_scene_itself(case) -> None:
    scene, cameras = case
    fit = fit_scale_offset(scene, _views(scene, cameras), progress=False)
    assert fit.offset == 0.0 and fit.error_after == fit.error_before
    assert fit.trials[0][0] == 0.0 and len(fit.trials) <= 4


def test_deterministic(case) -> None:
    scene, cameras = case
    views = _views(with_scale_offset(scene, 0.02), cameras)
    a = fit_scale_offset(scene, views, progress=False)
    b = fit_scale_offset(scene, views, progress=False)
    assert a == b


def test_a_fold_of_the_views_is_the_fit_on_those_views_alone(case) -> None:
    """With view folds the trials render the first fold only (every k-th group of views): the same trials and
    offset as the fit handed that fold's views, and a different set of errors from the fit on every view."""
    scene, _ = case
    cameras = list(make_cameras(48, 36, count=40).values())
    views = _views(with_scale_offset(scene, 0.03), cameras)
    fold = [i for g in view_folds(len(views), 3)[0] for i in view_groups(len(views))[g]]
    assert fold == [*range(0, 8), *range(24, 32)]
    folded = fit_scale_offset(scene, views, progress=False, folds=3)
    assert folded == fit_scale_offset(scene, [views[i] for i in fold], progress=False)
    assert folded.trials != fit_scale_offset(scene, views, progress=False).trials
    assert abs(folded.offset - 0.03) < 0.25 * STEP
