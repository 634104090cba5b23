"""SH energy compaction (thesis 7.4) and SH degree change, checked against independent references.

- The batched closed form (Eq. 7.11 with Γ = √λ·diag(0, 1, …, 1), Eq. 7.10) against scipy's least squares on the
  stacked, sqrt-weighted system [√W·Y; Γ] x = [√W·C; 0], with the column rule (Eq. 7.14) and the two passes
  re-implemented here in plain numpy.
- The toy example of 7.4.1 and the equator sampling of 7.5.
- The scene path (Gram matrices built inside the kernel from camera directions and contributions) against a numpy
  twin that evaluates the basis with :func:`splatpress.sh.sh_basis` and builds the same system densely.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from splatpress.cameras import Camera
from splatpress.codec.params import CodecParams
from splatpress.codec.quantize import quantize, quantize_values
from splatpress.render.contribution import camera_contribution
from splatpress.render.removal import score_camera
from splatpress.scene import GaussianScene
from splatpress.sh import rgb_to_ycocg, sh_basis
from splatpress.stages.observations import (
    PAIR_BYTES,
    ObservationBuilder,
    Observations,
    observe,
    observe_blocks,
    splat_blocks,
)
from splatpress.stages.sh_fit import (
    ac_zero_fraction,
    change_degree,
    compact,
    fit_sh,
    pad_degree,
    solve_normal_equations,
    truncate_degree,
)
from tests.thread_counts import numba_threads

PF = 32.0


# ------------------------------------------------------------------------------------------------ references

def lstsq_ridge(Y: np.ndarray, w: np.ndarray, C: np.ndarray, reg: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """argmin ‖√W(Yx − C)‖² + ‖Γx‖² over x supported on ``cols`` (bool), by scipy's lstsq on the stacked system
    [√W·Y; Γ] x = [√W·C; 0] (Eq. 7.9); the other coefficients are 0."""
    m = Y.shape[1]
    x = np.zeros((m, C.shape[1]))
    if not cols.any():
        return x
    sw = np.sqrt(w)[:, None]
    gamma = np.diag(np.sqrt(reg))[:, cols]
    A = np.vstack([sw * Y[:, cols], gamma])
    B = np.vstack([sw * C, np.zeros((m, C.shape[1]))])
    x[cols] = scipy.linalg.lstsq(A, B)[0]
    return x


def column_rule(Y: np.ndarray, w: np.ndarray, alpha: float) -> np.ndarray:
    """Kept columns by Eq. 7.14: column i (i ≥ 1) goes if |cos| > α with any earlier column of √W·Y."""
    Yw = np.sqrt(w)[:, None] * Y
    norms = np.linalg.norm(Yw, axis=0)
    cos = (Yw.T @ Yw) / np.outer(norms, norms)
    keep = np.ones(Y.shape[1], bool)
    for i in range(1, Y.shape[1]):
        if np.any(np.abs(cos[i, :i]) > alpha):
            keep[i] = False
    return keep


def reference_solve(Y, w, C, lam, alpha, pf):
    """The whole solver in numpy/scipy: column rule, pass 1, then per channel the zeros of q(x) forced and
    re-solved."""
    m = Y.shape[1]
    reg = np.full(m, lam)
    reg[0] = 0.0
    keep = column_rule(Y, w, alpha) if alpha < 1.0 else np.ones(m, bool)
    x = lstsq_ridge(Y, w, C, reg, keep)
    if pf is None:
        return x, keep
    out = x.copy()
    for c in range(3):
        cols = keep & (quantize_values(x[:, c], pf) != 0)
        cols[0] = keep[0]
        out[:, c] = lstsq_ridge(Y, w, C[:, c:c + 1], reg, cols)[:, 0]
    return out, keep


def gram(Y: np.ndarray, w: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (Y.T * w) @ Y, (Y.T * w) @ C


def random_dirs(rng: np.random.Generator, n: int, centre: np.ndarray | None = None, spread: float = 1.0):
    d = rng.normal(size=(n, 3))
    if centre is not None:
        d = centre + spread * d
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# --------------------------------------------------------------------------------- the closed form (Eq. 7.11)

@pytest.mark.parametrize("degree", [1, 2, 3])
def test_closed_form_matches_lstsq(degree: int) -> None:
    """Without the column rule and the second pass, the batched solver is Eq. 7.11 — checked against lstsq on
    random weighted SH systems (directions from wide to narrow, λ from 1e-3 to 10, 1 to 60 rows)."""
    rng = np.random.default_rng(degree)
    m = (degree + 1) ** 2
    cases = []
    for _ in range(40):
        rows = int(rng.integers(1, 60))
        spread = float(rng.choice([0.05, 0.3, 3.0]))
        Y = sh_basis(random_dirs(rng, rows, rng.normal(size=3), spread), degree)
        w = rng.lognormal(0.0, 1.5, rows)
        C = rng.normal(0.0, 0.3, (rows, 3))
        lam = float(10.0 ** rng.uniform(-3, 1))
        cases.append((Y, w, C, lam))
    for Y, w, C, lam in cases:
        A, b = gram(Y, w, C)
        got, removed = solve_normal_equations(A[None], b[None], lam=lam, alpha=1.0)
        reg = np.full(m, lam)
        reg[0] = 0.0
        want = lstsq_ridge(Y, w, C, reg, np.ones(m, bool))
        np.testing.assert_allclose(got[0], want, rtol=1e-7, atol=1e-9)
        assert removed[0] == 0


def test_batch_of_random_systems_with_column_rule_and_two_passes() -> None:
    """All splats at once (one call), column rule and second pass on: equal to the per-case numpy reference."""
    rng = np.random.default_rng(7)
    m = 16
    grams, rhss, refs, keeps = [], [], [], []
    for _ in range(200):
        rows = int(rng.integers(4, 80))
        Y = sh_basis(random_dirs(rng, rows, rng.normal(size=3), float(rng.choice([0.1, 0.4, 2.0]))), 3)
        w = rng.lognormal(0.0, 1.0, rows) * 10.0 ** rng.uniform(-1, 3)
        C = rng.normal(0.0, 0.2, (rows, 3))
        lam = 1.0
        A, b = gram(Y, w, C)
        grams.append(A)
        rhss.append(b)
        x, keep = reference_solve(Y, w, C, lam, 0.9, PF)
        refs.append(x)
        keeps.append(keep)
    got, removed = solve_normal_equations(np.stack(grams), np.stack(rhss), lam=1.0, alpha=0.9, pf=PF)
    want = np.stack(refs)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(removed, [m - k.sum() for k in keeps])
    # the rule fired somewhere and the second pass made exact zeros beyond it
    assert removed.sum() > 0
    forced = (got[:, 1:] == 0.0) & np.stack(keeps)[:, 1:, None]
    assert forced.sum() > 0
    # every coefficient the first pass quantized to zero is exactly zero after the second
    first, _ = solve_normal_equations(np.stack(grams), np.stack(rhss), lam=1.0, alpha=0.9)
    assert np.all(got[:, 1:][quantize_values(first[:, 1:], PF) == 0] == 0.0)


def test_toy_example_of_7_4_1() -> None:
    """C = 1, two almost parallel columns: ridge regression spreads the energy, L' ≈ (0.4, 0.2, 1); with the
    column rule the second column goes and L' ≈ (0.5, 0, 1), the sparse answer. Γ = 0.1·I as in the thesis."""
    Y = np.array([[2.01, 1.01, 0.0], [2.0, 1.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    C = np.ones((4, 3))
    w = np.ones(4)
    A, b = gram(Y, w, C)
    reg = np.full(3, 0.01)
    dense, _ = solve_normal_equations(A[None], b[None], lam=reg, alpha=1.0)
    np.testing.assert_allclose(dense[0, :, 0], [0.4, 0.2, 1.0], atol=0.01)
    np.testing.assert_allclose(dense[0], lstsq_ridge(Y, w, C, reg, np.ones(3, bool)), rtol=1e-8)
    sparse, removed = solve_normal_equations(A[None], b[None], lam=reg, alpha=0.9)
    assert removed[0] == 1
    assert np.all(sparse[0, 1] == 0.0)
    # the reduced problem solved by hand: x0 = c1·C / (|c1|² + 0.01), x2 = 1 / (1 + 0.01)
    c1 = Y[:, 0]
    np.testing.assert_allclose(sparse[0, :, 0], [c1.sum() / (c1 @ c1 + 0.01), 0.0, 1.0 / 1.01], rtol=1e-12)
    np.testing.assert_allclose(sparse[0, :, 0], [0.5, 0.0, 1.0], atol=0.02)


def test_no_regularisation_with_dependent_columns_drops_them() -> None:
    """λ = 0 and exactly dependent columns (one direction only): no NaN, the fit reproduces the colours."""
    rng = np.random.default_rng(3)
    d = random_dirs(rng, 1)
    Y = np.repeat(sh_basis(d, 3), 5, axis=0)
    C = np.repeat(rng.normal(size=(1, 3)), 5, axis=0)
    A, b = gram(Y, np.ones(5), C)
    x, _ = solve_normal_equations(A[None], b[None], lam=0.0, alpha=1.0)
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(Y @ x[0], C, atol=1e-9)


# ------------------------------------------------------------------------------------------- scene helpers

def one_splat_scene(sh: np.ndarray, mean=(0.0, 0.0, 0.0)) -> GaussianScene:
    return GaussianScene(np.array([mean], np.float32), np.full((1, 3), math.log(0.05), np.float32),
                         np.array([[1.0, 0.0, 0.0, 0.0]], np.float32), np.array([3.0], np.float32), sh[None])


def observations_by_hand(centres: np.ndarray, weights: np.ndarray) -> Observations:
    """One splat seen by every camera with the given weights."""
    c = len(centres)
    return Observations(np.asarray(centres, np.float64), np.arange(c + 1, dtype=np.int64),
                        np.zeros(c, np.int32), np.asarray(weights, np.float32), 1)


def drawn_colour(sh: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """SH(d)·L + 0.5 clamped at 0 (DESIGN §3), (rows, 3)."""
    return np.maximum(sh_basis(dirs, int(math.isqrt(sh.shape[0])) - 1) @ sh.astype(np.float64) + 0.5, 0.0)


# ---------------------------------------------------------------------------------------------- equator (7.5)

@pytest.mark.parametrize("height", [0.0, 0.35])
def test_equator_sampling_zeroes_the_bases_constant_along_it(height: float) -> None:
    """A splat seen from cameras on a ring around it (directions at a fixed elevation, z = const): on the circle,
    every degree-3 basis function is a trigonometric polynomial of order ≤ 3, so only 7 independent columns exist
    — DC, y, x, xy, x²−y², y(3x²−y²), x(x²−3y²) (indices 0, 1, 3, 4, 8, 9, 15). The others either do not vary
    along the ring (z, 3z²−1, z(5z²−3): parallel to DC) or repeat a lower one times a constant (xz ∝ x, yz ∝ y, …):
    the column rule keeps the lowest and zeroes the rest, as 7.5 describes for Y_{1,−1} on Truck's equator. The
    7 survivors span the ring's colours, so the cameras still see the original colours."""
    rng = np.random.default_rng(11)
    sh = rng.normal(0.0, 0.15, (16, 3)).astype(np.float32)
    sh[0] = rng.normal(0.0, 0.4, 3)
    phi = np.linspace(0.0, 2.0 * math.pi, 36, endpoint=False)
    dirs = np.stack([np.cos(phi), np.sin(phi), np.full_like(phi, height)], axis=1)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = -3.0 * dirs  # d = normalize(μ − c) with μ = 0
    scene = one_splat_scene(sh)
    weights = rng.uniform(0.5, 2.0, len(phi))
    result = fit_sh(scene, observations_by_hand(centres, weights), lam=1e-9, alpha=0.9)
    ycc = rgb_to_ycocg(result.sh[0].astype(np.float64))
    survivors = [0, 1, 3, 4, 8, 9, 15]
    zeroed = [i for i in range(16) if i not in survivors]
    assert np.all(np.abs(ycc[zeroed]) < 1e-6), ycc[zeroed]
    assert result.column_rule[0] == len(zeroed)
    # Y_{1,0} (index 2, ∝ z) is the thesis's basis that "doesn't change at all along the equator"
    assert np.all(np.abs(ycc[2]) < 1e-6)
    # the view-dependence along the ring survives in the basis that varies along it
    assert np.abs(ycc[[1, 3]]).max() > 0.05
    original = drawn_colour(sh, dirs)
    np.testing.assert_allclose(drawn_colour(result.sh[0], dirs), original, atol=2e-5)


# ------------------------------------------------------------------------------------- the scene-level path

@pytest.fixture(scope="module")
def small_case(scene_factory, camera_factory) -> tuple[GaussianScene, list[Camera], np.ndarray]:
    scene = scene_factory(5, n=600)
    cams = list(camera_factory(96, 72, count=10).values())
    contributions = np.stack([camera_contribution(scene, c) for c in cams])
    return scene, cams, contributions


def build(cams: list[Camera], contributions: np.ndarray, columns: np.ndarray | None = None) -> Observations:
    n = contributions.shape[1] if columns is None else len(columns)
    builder = ObservationBuilder(n, cams)
    for i in range(len(cams)):
        builder.add(i, contributions[i] if columns is None else contributions[i, columns])
    return builder.build()


def twin_system(scene: GaussianScene, cams: list[Camera], contributions: np.ndarray, k: int, degree: int):
    """Splat k's weighted system in numpy: rows = cameras that see it, Y from sh_basis, C the drawn colour − 0.5
    in YCoCg, w = contribution / pixels / cameras · P_ref."""
    from splatpress.stages.observations import REFERENCE_PIXELS

    seen = [i for i in range(len(cams)) if contributions[i, k] > 0]
    mu = scene.means[k].astype(np.float64)
    dirs = np.stack([mu - cams[i].center for i in seen]) if seen else np.zeros((0, 3))
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-300)
    w = np.array([contributions[i, k] / (cams[i].width * cams[i].height) / len(cams) * REFERENCE_PIXELS
                  for i in seen], np.float32).astype(np.float64)
    C = rgb_to_ycocg(drawn_colour(scene.sh[k], dirs) - 0.5)
    return sh_basis(dirs, degree), w, C


def test_contribution_pass_equals_the_score_pass(small_case) -> None:
    scene, cams, contributions = small_case
    for i, cam in enumerate(cams[:4]):
        cs = score_camera(scene, cam, np.zeros((cam.height, cam.width, 3), np.float32))
        np.testing.assert_allclose(contributions[i], cs.contribution, rtol=1e-12, atol=0.0)
    assert (contributions > 0).any(axis=0).mean() > 0.5


def test_scene_solver_matches_numpy_twin(small_case) -> None:
    """Directions, drawn colours, weights and normal equations built in numpy, solved by scipy (twin of the
    kernel's accumulation), against :func:`compact` on the whole scene."""
    scene, cams, contributions = small_case
    out, result = compact(scene, build(cams, contributions), lam=1.0, alpha=0.9, ac_pf=PF)
    checked = 0
    for k in range(0, scene.num_splats, 7):
        Y, w, C = twin_system(scene, cams, contributions, k, 3)
        if len(w) == 0:
            continue
        x, _ = reference_solve(Y, w, C, 1.0, 0.9, PF)
        np.testing.assert_allclose(rgb_to_ycocg(out.sh[k].astype(np.float64)), x, atol=2e-6)
        checked += 1
    assert checked > 50
    assert result.seen.mean() > 0.5


def test_batch_equals_per_splat(small_case) -> None:
    """Each splat solved alone (a one-splat scene with only its observations) equals the batch."""
    scene, cams, contributions = small_case
    obs = build(cams, contributions)
    batch, _ = compact(scene, obs)
    for k in range(0, scene.num_splats, 37):
        alone, _ = compact(scene.subset(np.array([k])), build(cams, contributions, np.array([k])))
        np.testing.assert_array_equal(alone.sh[0], batch.sh[k])


def test_deterministic_across_thread_counts(small_case) -> None:
    scene, cams, _ = small_case
    # 1 thread against 2 (forced, :mod:`thread_counts`)
    with numba_threads(1):
        one_obs = observe(scene, cams, progress=False)
        one, _ = compact(scene, one_obs)
    with numba_threads(2):
        two_obs = observe(scene, cams, progress=False)
        two, _ = compact(scene, two_obs)
    np.testing.assert_array_equal(one_obs.weight, two_obs.weight)
    np.testing.assert_array_equal(one.sh, two.sh)
    again, _ = compact(scene, two_obs)
    np.testing.assert_array_equal(again.sh, two.sh)


def test_splat_blocks_fit_the_budget() -> None:
    assert splat_blocks(10, 0, 1) == [range(0, 10)]
    assert splat_blocks(10, 100, 100 * PAIR_BYTES) == [range(0, 10)]
    assert splat_blocks(10, 101, 100 * PAIR_BYTES) == [range(0, 9), range(9, 10)]
    assert splat_blocks(10, 1e9, 1) == [range(k, k + 1) for k in range(10)]  # never emptier than one splat
    assert splat_blocks(0, 5, 1) == [range(0)]
    blocks = splat_blocks(1000, 7e6, 2**20)
    assert [b.start for b in blocks[1:]] == [b.stop for b in blocks[:-1]] and blocks[-1].stop == 1000
    assert max(len(b) for b in blocks) * 7e6 / 1000 * PAIR_BYTES <= 2**20


@pytest.mark.parametrize("degree", [None, 1])
def test_blocked_observations_give_the_same_fit(small_case, degree: int | None) -> None:
    """Observed a block of splats at a time (a budget of about a quarter of the pairs), the compaction and the
    degree change are the same bytes as from every observation at once; the blocks hold a quarter of the pairs."""
    scene, cams, contributions = small_case
    whole = observe(scene, cams, progress=False)
    budget = whole.num_pairs * PAIR_BYTES // 4
    blocks = list(observe_blocks(scene, cams, progress=False, budget_bytes=budget))
    assert len(blocks) >= 4
    assert [b.start for b, _ in blocks[1:]] == [b.stop for b, _ in blocks[:-1]]
    assert sum(obs.num_pairs for _, obs in blocks) == whole.num_pairs
    for block, obs in blocks:
        np.testing.assert_array_equal(obs.index + block.start, whole.index[(whole.index >= block.start)
                                                                            & (whole.index < block.stop)])
    if degree is None:
        one, one_fit = compact(scene, whole)
        cut, cut_fit = compact(scene, iter(blocks))
    else:
        one, one_fit = change_degree(scene, degree, whole)
        cut, cut_fit = change_degree(scene, degree, iter(blocks))
    np.testing.assert_array_equal(cut.sh, one.sh)
    np.testing.assert_array_equal(cut_fit.seen, one_fit.seen)
    np.testing.assert_array_equal(cut_fit.column_rule, one_fit.column_rule)
    with pytest.raises(ValueError, match="cover"):
        compact(scene, iter(blocks[:-1]))
    with pytest.raises(ValueError, match="continue"):
        compact(scene, iter(blocks[1:]))


def test_unseen_splats_keep_dc_and_lose_ac(small_case) -> None:
    scene, cams, contributions = small_case
    contributions = contributions.copy()
    contributions[:, :50] = 0.0  # no camera sees the first 50
    out, result = compact(scene, build(cams, contributions))
    assert not result.seen[:50].any()
    np.testing.assert_array_equal(out.sh[:50, 0], scene.sh[:50, 0])
    assert np.all(out.sh[:50, 1:] == 0.0)
    # nothing else about the scene changes
    np.testing.assert_array_equal(out.means, scene.means)
    np.testing.assert_array_equal(out.opacity_logits, scene.opacity_logits)


def test_degree_zero_scene_is_unchanged(small_case) -> None:
    scene, cams, contributions = small_case
    flat = truncate_degree(scene, 0)
    out, _ = compact(flat, build(cams, contributions))
    np.testing.assert_array_equal(out.sh, flat.sh)
    lowered, _ = change_degree(flat, 0, build(cams, contributions))
    np.testing.assert_array_equal(lowered.sh, flat.sh)


def test_weights_do_not_depend_on_camera_count_or_resolution(small_case) -> None:
    """Each camera listed twice: every weight halves and the sums are equal, so the result is the same. The
    cameras at twice the resolution give nearly the same weights (image fractions; pixel sums would grow 4×; the
    renderer's 0.3-pixel dilation makes small splats cover a slightly larger fraction at low resolution) and
    nearly the same sparsity."""
    scene, cams, contributions = small_case
    base, _ = compact(scene, build(cams, contributions))
    twice, _ = compact(scene, build(cams + cams, np.concatenate([contributions, contributions])))
    np.testing.assert_allclose(twice.sh, base.sh, atol=1e-5)
    big = [c.resized(2 * c.width, 2 * c.height) for c in cams]
    obs_big = observe(scene, big, progress=False)
    obs = build(cams, contributions)
    tw, tw_big = obs.total_weight(), obs_big.total_weight()
    strong = tw > np.percentile(tw[tw > 0], 50)
    assert abs(np.median(tw_big[strong] / tw[strong]) - 1.0) < 0.15
    hi, _ = compact(scene, obs_big)
    assert abs(ac_zero_fraction(hi.sh)["all"] - ac_zero_fraction(base.sh)["all"]) < 0.02


def test_lambda_trades_energy_for_fidelity(small_case) -> None:
    """Larger λ: fewer non-zero AC coefficients and a larger weighted colour error on the training directions."""
    scene, cams, contributions = small_case
    obs = build(cams, contributions)
    zeros, errors = [], []
    for lam in (0.01, 1.0, 100.0):
        out, _ = compact(scene, obs, lam=lam)
        zeros.append(ac_zero_fraction(out.sh)["all"])
        err = 0.0
        for k in range(0, scene.num_splats, 5):
            Y, w, _ = twin_system(scene, cams, contributions, k, 3)
            if len(w):
                old = rgb_to_ycocg(np.maximum(Y @ scene.sh[k].astype(np.float64) + 0.5, 0) - 0.5)
                new = rgb_to_ycocg(Y @ out.sh[k].astype(np.float64))
                err += float((w[:, None] * (new - old) ** 2).sum())
        errors.append(err)
    assert zeros[0] < zeros[1] < zeros[2]
    assert errors[0] < errors[1] < errors[2]


# ------------------------------------------------------------------------------------------- degree change

def test_lowering_the_degree_fits_better_than_truncation(small_case) -> None:
    """At λ = 0 the fit is the weighted least-squares projection onto the lower basis: its weighted colour error
    at the observed directions is never above truncation's, and equal to a scipy lstsq fit."""
    scene, cams, contributions = small_case
    obs = build(cams, contributions)
    for degree in (0, 1, 2):
        fitted, result = change_degree(scene, degree, obs, lam=0.0)
        assert fitted.sh_degree == degree and result is not None
        cut = truncate_degree(scene, degree)
        better = 0
        for k in range(0, scene.num_splats, 11):
            Y, w, C = twin_system(scene, cams, contributions, k, degree)
            if len(w) == 0:
                continue
            fit_err = (w[:, None] * (rgb_to_ycocg(Y @ fitted.sh[k].astype(np.float64)) - C) ** 2).sum()
            cut_err = (w[:, None] * (rgb_to_ycocg(Y @ cut.sh[k].astype(np.float64)) - C) ** 2).sum()
            assert fit_err <= cut_err * (1 + 1e-6) + 1e-12
            better += fit_err < 0.99 * cut_err
            want = lstsq_ridge(Y, w, C, np.zeros(Y.shape[1]), np.ones(Y.shape[1], bool))
            # unregularised fits of few views can need large, cancelling coefficients: allow their float32 rounding
            tol = 1e-6 + 2.0**-21 * float((np.abs(Y) @ np.abs(want)).max())
            np.testing.assert_allclose(Y @ rgb_to_ycocg(fitted.sh[k].astype(np.float64)), Y @ want, atol=tol)
        assert better > 10


def test_raising_the_degree_pads_with_zeros(small_case) -> None:
    scene = truncate_degree(small_case[0], 1)
    for degree in (1, 2, 3):
        padded, result = change_degree(scene, degree)
        assert result is None and padded.sh_degree == degree
        np.testing.assert_array_equal(padded.sh[:, :4], scene.sh)
        assert np.all(padded.sh[:, 4:] == 0.0)
    with pytest.raises(ValueError):
        pad_degree(scene, 0)
    with pytest.raises(ValueError):
        change_degree(scene, 0)  # lowering needs observations


def test_bad_parameters_raise(small_case) -> None:
    scene, cams, contributions = small_case
    obs = build(cams, contributions)
    for kwargs in ({"lam": -1.0}, {"lam": math.nan}, {"alpha": 0.0}, {"alpha": 1.5}):
        with pytest.raises(ValueError):
            compact(scene, obs, **kwargs)
    with pytest.raises(ValueError):
        compact(scene.subset(np.arange(10)), obs)


def _numpy_ridge(Y: np.ndarray, w: np.ndarray, c: np.ndarray, lam: float, cols: np.ndarray) -> np.ndarray:
    """argmin over x supported on ``cols`` of Σ w (Y x − c)² + λ Σ_{i ≥ 1} x_i², by numpy's dense lstsq on the
    stacked rows [√w·Y; √λ·I without the DC row] (one channel)."""
    m = Y.shape[1]
    x = np.zeros(m)
    ridge = np.sqrt(lam) * np.eye(m)[1:]
    A = np.vstack([np.sqrt(w)[:, None] * Y, ridge])[:, cols]
    b = np.concatenate([np.sqrt(w) * c, np.zeros(m - 1)])
    x[cols] = np.linalg.lstsq(A, b, rcond=None)[0]
    return x


def test_forced_zeros_are_exact_and_quantize_to_zero_through_the_codec(small_case) -> None:
    """The second pass (README "SH energy compaction"): after the first solve, every AC coefficient x with
    q(x) = ⌊½ + PF·x⌋ = 0, i.e. −½ ≤ PF·x < ½, is forced to exactly zero and the others are solved again. Each
    splat's solve is redone here with numpy's lstsq (column rule off, α = 1, so the zero set is the quantizer's
    alone); then the scene, stored in RGB float32, goes through the codec's quantizer, which must give 0 exactly on
    that set."""
    scene, cams, contributions = small_case
    params = CodecParams()
    pf, lam = params.ac_pf, 1.0
    out, _ = compact(scene, build(cams, contributions), lam=lam, alpha=1.0, ac_pf=pf)
    codec_q = quantize(out, params).ac  # (N, 15, 3), the integers of the file, YCoCg
    fitted = rgb_to_ycocg(out.sh.astype(np.float64))
    checked = forced = moved = 0
    for k in range(0, scene.num_splats, 5):
        Y, w, C = twin_system(scene, cams, contributions, k, 3)
        if len(w) == 0:
            continue
        for c in range(3):
            first = _numpy_ridge(Y, w, C[:, c], lam, np.ones(16, bool))
            zero = (-0.5 <= pf * first) & (pf * first < 0.5)
            zero[0] = False  # the DC is never forced
            again = _numpy_ridge(Y, w, C[:, c], lam, ~zero)
            assert np.all(again[zero] == 0.0)
            assert np.all(codec_q[k, zero[1:], c] == 0), (k, c)
            np.testing.assert_allclose(fitted[k, :, c], again, rtol=0, atol=2e-6)
            np.testing.assert_array_less(np.abs(fitted[k, zero, c]), 1e-7)  # zero up to the RGB float32 rounding
            forced += int(zero.sum())
            moved += int(np.abs(again - first)[~zero].max() > 1e-4)  # the re-solve moved the kept ones
        checked += 1
    assert checked > 50 and forced > 10 * checked and moved > 0
    assert ac_zero_fraction(out.sh)["all"] > ac_zero_fraction(scene.sh)["all"]


# ------------------------------------------------------------------------------------------- command line

@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from splatpress.app.example import make_example

    out = tmp_path_factory.mktemp("shexample")
    return make_example(out, num_splats=3000, num_views=16, width=128, height=96, show_progress=False)


def test_compact_command_with_source(example: Path, tmp_path: Path) -> None:
    from splatpress.cli import main
    from splatpress.io.model_folder import load_model

    report = tmp_path / "compact.json"
    out = tmp_path / "compacted"
    assert main(["compact", "-q", "-m", str(example / "model"), "-s", str(example / "data"), "-r", "2",
                 "-o", str(out), "--json", str(report)]) == 0
    data = json.loads(report.read_text())
    assert data["references"] == "source cameras (train split)" and data["cameras"] == 14
    assert data["lam"] == 1.0 and data["alpha"] == 0.9
    assert data["zero_after"]["all"] > data["zero_before"]["all"]
    model = load_model(out)
    assert model.scene.num_splats == 3000 and model.scene.sh_degree == 3
    assert data["zero_after"]["all"] == pytest.approx(ac_zero_fraction(model.scene.sh)["all"], abs=1e-4)


def test_compact_command_self_referenced(example: Path, tmp_path: Path, capsys) -> None:
    from splatpress.cli import main

    ply = next((example / "model" / "point_cloud").rglob("point_cloud.ply"))
    assert main(["compact", "-q", "-m", str(ply), "-o", str(tmp_path / "c.ply"), "--lambda", "3"]) == 0
    assert "cameras around the scene" in capsys.readouterr().out
    assert main(["compact", "-q", "-m", str(example / "model"), "-o", str(tmp_path / "d.ply")]) == 0
    assert "cameras.json" in capsys.readouterr().out


def test_sh_command(example: Path, tmp_path: Path, capsys) -> None:
    from splatpress.cli import main
    from splatpress.io.ply import read_ply

    assert main(["sh", "-q", "-m", str(example / "model"), "--degree", "1", "-o", str(tmp_path / "d1.ply")]) == 0
    assert read_ply(tmp_path / "d1.ply").sh_degree == 1
    assert main(["sh", "-q", "-m", str(tmp_path / "d1.ply"), "--degree", "3", "-o", str(tmp_path / "d3.ply")]) == 0
    padded = read_ply(tmp_path / "d3.ply")
    assert padded.sh_degree == 3 and np.all(padded.sh[:, 4:] == 0)
    assert main(["sh", "-q", "-m", str(example / "model"), "--degree", "0", "--truncate",
                 "-o", str(tmp_path / "t0.ply")]) == 0
    capsys.readouterr()
    assert main(["compact", "-q", "-m", str(example / "model"), "-o", str(tmp_path / "x.ply"),
                 "--alpha", "2"]) == 2
    assert "alpha" in capsys.readouterr().err
    assert not (tmp_path / "x.ply").exists()
