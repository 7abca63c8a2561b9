"""The conformal API's traps (issue #17) and formula checks against independent
references: Clopper–Pearson against scipy, ACI's rank against a brute-force rank."""

from __future__ import annotations

import warnings
from fractions import Fraction

import numpy as np
import pytest
from scipy.stats import binomtest

from cpjax.conformal import (
    InfiniteRegionsWarning,
    InsufficientCalibrationData,
    aci,
    conformal_quantile,
    coverage_from_scores,
    joint_table,
    min_calibration_size,
    quantile_index,
    table_from_scores,
)
from cpjax.conformal.aci import _quantile_region
from cpjax.stats import clopper_pearson


# --- Clopper–Pearson against scipy ---------------------------------------------------
@pytest.mark.parametrize("level", [0.95, 0.9, 0.99])
def test_clopper_pearson_matches_scipy_exact_interval(level):
    rng = np.random.default_rng(0)
    cases = [(0, 1), (1, 1), (0, 10), (10, 10), (3, 7), (496, 500), (1, 2000)]
    cases += [(int(k), int(n)) for n in rng.integers(1, 3000, 60) for k in [rng.integers(0, n + 1)]]
    for k, n in cases:
        ref = binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
        lo, hi = clopper_pearson(k, n, level)
        assert lo == pytest.approx(ref.low, rel=1e-9, abs=1e-12), (k, n)
        assert hi == pytest.approx(ref.high, rel=1e-9, abs=1e-12), (k, n)


# --- ACI's conformal rank against a brute-force rank ---------------------------------
def _brute_region(past: np.ndarray, alpha: float) -> float:
    """The smallest past score c with #{past <= c} >= (n + 1)(1 − α); +∞ if none (α read
    as the decimal it prints as, the project's convention, in exact arithmetic)."""
    if alpha <= 0 or past.size == 0:
        return np.inf
    if alpha >= 1:
        return 0.0
    need = (past.size + 1) * (1 - Fraction(repr(float(alpha))))
    for c in sorted(past):
        if int(np.sum(past <= c)) >= need:
            return float(c)
    return np.inf


def test_aci_rank_is_the_conformal_rank():
    rng = np.random.default_rng(3)
    for n in (1, 2, 5, 9, 19, 20, 99, 200):
        past = rng.random(n)
        for alpha in (0.01, 0.05, 0.1, 0.3, 0.5, 0.9, 1 / (n + 1), 0.999):
            assert _quantile_region(past, alpha) == _brute_region(past, alpha), (n, alpha)


def test_aci_regions_follow_the_brute_force_rank_along_a_sequence():
    rng = np.random.default_rng(4)
    n, H = 80, 2
    R = rng.random((n, H))
    res = aci(R, 0.2, gamma=0.05, window=None)
    for i in range(n):
        for k in range(H):
            past = np.array([R[j, k] for j in range(n) if j + k + 1 <= i])
            assert res.C[i, k] == _brute_region(past, res.alpha[i, k]), (i, k)


def test_aci_refuses_bad_scores():
    with pytest.raises(ValueError, match=r"ACI scores\[1, 0\] = nan"):
        aci(np.array([[0.1], [np.nan]]), 0.1)
    with pytest.raises(ValueError, match="non-negative"):
        aci(np.array([[0.1], [-1.0]]), 0.1)
    with pytest.raises(ValueError, match="gamma"):
        aci(np.ones((3, 1)), 0.1, gamma=float("nan"))


# --- T required, score validation, radius bounds -------------------------------------
def test_table_from_scores_needs_T():
    R = np.random.default_rng(0).random((500, 1, 12))  # t = 0 only, a 12-step mission
    with pytest.raises(TypeError):
        table_from_scores(R, 0.05)  # the missing T is the point
    a = table_from_scores(R, 0.05, 12, prefix=True)  # the scores' T_s = 1 < T, said so
    assert a.delta_bar == pytest.approx(0.05 / 12)
    assert (a.C >= table_from_scores(R, 0.05, 1).C).all()


@pytest.mark.parametrize(
    "T, prefix, match",
    [
        (12, False, r"T=12 differs from the scores' mission steps T_s=3 .*prefix=True"),
        (2, False, r"T=2 differs .*T_s=3.*union bound fails; .*scores\[:, :2\]"),
        (2, True, r"union bound fails"),
        (2.5, False, r"T must be a positive integer"),
    ],
)
def test_table_from_scores_refuses_a_T_other_than_the_scores(T, prefix, match):
    R = np.random.default_rng(0).random((100, 3, 3))
    with pytest.raises(ValueError, match=match):
        table_from_scores(R, 0.5, T, prefix=prefix)


@pytest.mark.parametrize(
    "scores", [np.full((20, 2, 2), "0.1"), np.full((20, 2, 2), None), np.ones((20, 2, 2), bool)]
)
def test_table_from_scores_refuses_non_numeric_scores(scores):
    with pytest.raises(ValueError, match=r"calibration scores must be an array of real numbers"):
        table_from_scores(scores, 0.5, 2)


def test_calibrate_refuses_a_horizon_beyond_the_mission():
    from cpjax.conformal import calibrate
    from cpjax.predictors import ConstantVelocity
    from cpjax.sim.synthetic import WalkerConfig, random_walkers

    cal = random_walkers(40, 0, WalkerConfig(num_steps=12, t0=4))
    with pytest.raises(
        ValueError, match=r"H must be an integer in 1\.\.T=4; got 6\. The planner looks"
    ):
        calibrate(ConstantVelocity(), cal, 0.5, 4, 6)


@pytest.mark.parametrize(
    "fn",
    [
        lambda R: conformal_quantile(R, 0.1),
        lambda R: table_from_scores(R, 0.5, 2),
        lambda R: joint_table(np.abs(R) + 1, R, 0.2, "all"),
    ],
)
@pytest.mark.parametrize("bad", [np.nan, -0.5, np.inf])
def test_calibration_scores_are_validated(fn, bad):
    R = np.random.default_rng(1).random((40, 2, 3))
    R[7, 1, 2] = bad
    with pytest.raises(ValueError, match=r"scores\[7, 1, 2\]"):
        fn(R)


@pytest.mark.parametrize("bad", [np.nan, -0.5])
def test_test_scores_are_validated(bad):
    table = table_from_scores(np.random.default_rng(2).random((40, 2, 3)), 0.5, 2)
    test = np.zeros((5, 2, 3))
    test[3, 0, 1] = bad
    with pytest.raises(ValueError, match=r"test scores\[3, 0, 1\]"):
        coverage_from_scores(table, test)


def test_radius_is_bounds_checked():
    table = table_from_scores(np.random.default_rng(2).random((40, 3, 4)), 0.5, 3)
    assert table.radius(2, 4) == table.C[2, 3]
    for t, kappa, what in [(0, 0, "kappa=0"), (0, 5, "kappa=5"), (3, 1, "t=3"), (-1, 1, "t=-1")]:
        with pytest.raises(IndexError, match=what):
            table.radius(t, kappa)


# --- infinite regions ----------------------------------------------------------------
def test_infinite_regions_raise_with_the_K_needed_or_warn_when_asked():
    K, delta, T = 60, 0.1, 8
    R = np.random.default_rng(5).random((K, T, T))
    need = min_calibration_size(delta, T)
    with pytest.raises(InsufficientCalibrationData, match=rf"K={K}.*at least K={need}"):
        table_from_scores(R, delta, T)
    with pytest.warns(InfiniteRegionsWarning, match=rf"at least K={need}"):
        t = table_from_scores(R, delta, T, on_infinite="warn")
    assert np.isinf(t.C).all()
    with pytest.raises(ValueError, match="on_infinite"):
        table_from_scores(R, delta, T, on_infinite="inf")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isfinite(table_from_scores(R[:, :1], delta, 1).C).all()  # K=60 >= 9


# --- per-recording masks -------------------------------------------------------------
def test_masked_table_uses_per_cell_calibration_sizes():
    rng = np.random.default_rng(6)
    K, T, H = 300, 2, 4
    R = rng.random((K, T, H))
    mask = np.ones((K, T, H), bool)
    mask[:100, :, 3] = False  # 100 recordings end before κ = 4
    R_nan = np.where(mask, R, np.nan)
    table = table_from_scores(R_nan, 0.2, T, mask=mask)
    np.testing.assert_array_equal(table.K_cell[:, 3], [200, 200])
    np.testing.assert_array_equal(table.K_cell[:, :3], K)
    for t in range(T):
        for k in range(H):
            s = np.sort(R[mask[:, t, k], t, k])
            p = quantile_index(len(s), 0.1)
            assert table.C[t, k] == s[p - 1]
    assert table.to_dict()["K_cell"][0] == [300, 300, 300, 200]


def test_masked_coverage_counts_only_reached_cells():
    cal = np.random.default_rng(7).random((50, 1, 2))
    table = table_from_scores(cal, 0.5, 1)  # δ̄ = 0.5
    C = table.C[0]
    test = np.array([[[0.0, 2.0]], [[0.0, np.nan]], [[2.0, np.nan]]])
    mask = np.array([[[True, True]], [[True, False]], [[True, False]]])
    rep = coverage_from_scores(table, test, mask=mask)
    assert C.max() < 2
    assert rep.joint_t0.covered == 2  # T = 1: the cell (0, κ=1) only; recording 2 misses
    assert rep.joint_all.covered == 1  # only recording 1 (its one reached cell holds)
    np.testing.assert_array_equal(rep.marginal_total, [[3, 1]])
    np.testing.assert_array_equal(rep.marginal_covered, [[2, 0]])
    assert rep.marginal.mean == pytest.approx((0.5 + 1 + 0) / 3)
    with pytest.raises(ValueError, match="mask must be bool"):
        coverage_from_scores(table, test, mask=mask[:, :, :1])


def test_masked_infinite_cells_raise():
    R = np.random.default_rng(8).random((30, 1, 2))
    mask = np.ones_like(R, bool)
    mask[10:, 0, 1] = False  # only 10 recordings reach κ = 2: needs 19 at δ̄ = 0.05
    with pytest.raises(InsufficientCalibrationData, match="1 of 2 cells"):
        table_from_scores(R, 0.05, 1, mask=mask)
