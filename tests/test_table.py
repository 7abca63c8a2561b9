"""The C table against a naive loop, its edge cases, and its statistical validity."""

import dataclasses

import numpy as np
import pytest

from cpjax.conformal import (
    InfiniteRegionsWarning,
    InsufficientCalibrationData,
    calibrate,
    calibration_scores,
    coverage_from_scores,
    evaluate_coverage,
    quantile_index,
    table_from_scores,
)
from cpjax.data import Trajectories
from cpjax.predictors import ConstantVelocity
from cpjax.sim import WalkerConfig, random_walkers


def naive_table(pos, valid, t0, T, H, delta, score="max"):
    """Per-(t, κ) loop: constant-velocity prediction, score, sort, index."""
    K, S = pos.shape[:2]
    p = quantile_index(K, delta / T)
    C = np.full((T, H), np.nan)
    for t in range(T):
        a = t0 + t
        for kappa in range(1, H + 1):
            if a + kappa > S - 1:
                continue
            R = []
            for k in range(K):
                vals = []
                for j in range(pos.shape[2]):
                    if not (valid[k, a, j] and valid[k, a + kappa, j]):
                        continue
                    ok = valid[k, a - 1, j] and valid[k, a, j]
                    v = pos[k, a, j] - pos[k, a - 1, j] if ok else np.zeros(2)
                    e = pos[k, a + kappa, j] - (pos[k, a, j] + kappa * v)
                    vals.append(float(e @ e))
                if not vals:
                    R.append(0.0)
                elif score == "max":
                    R.append(np.sqrt(max(vals)))
                else:
                    R.append(np.sqrt(sum(vals)))
            R = np.sort(np.asarray(R, np.float32))
            C[t, kappa - 1] = np.inf if p > K else R[p - 1]
    return C


@pytest.mark.parametrize("score", ["max", "joint"])
def test_table_equals_naive_loop(score):
    cfg = WalkerConfig(num_agents=3, num_steps=14, t0=3)
    tr = random_walkers(60, seed=1, config=cfg)
    valid = np.random.default_rng(0).random(tr.valid.shape) > 0.15  # agents come and go
    tr = Trajectories(tr.pos, valid, tr.dt, tr.t0)
    T, H = 6, 6  # t0 + T + H > S: the late cells are undefined
    table = calibrate(ConstantVelocity(), tr, 0.3, T, H, score=score)
    ref = naive_table(np.asarray(tr.pos, np.float64), tr.valid, tr.t0, T, H, 0.3, score)
    np.testing.assert_array_equal(np.isnan(table.C), np.isnan(ref))
    d = ~np.isnan(ref)
    np.testing.assert_allclose(table.C[d], ref[d], rtol=2e-6, atol=1e-6)
    assert table.p == quantile_index(60, 0.05)


def test_scores_path_equals_predictor_path():
    tr = random_walkers(200, seed=2)
    R, defined = calibration_scores(ConstantVelocity(), tr, 20, 20)
    a = calibrate(ConstantVelocity(), tr, 0.2, 20)  # K = 200 >= 99: finite regions
    b = table_from_scores(R, 0.2, 20, defined=defined)
    assert a.finite
    np.testing.assert_array_equal(a.C, b.C)


def test_infinite_and_raise_when_K_too_small():
    tr = random_walkers(100, seed=0)
    with pytest.warns(InfiniteRegionsWarning, match="K=100.*K=399"):
        table = calibrate(ConstantVelocity(), tr, 0.05, 20, on_infinite="warn")  # K < 399
    assert np.isinf(table.C[table.defined]).all() and not table.finite
    with pytest.raises(InsufficientCalibrationData, match=r"too few.*min_calibration_size"):
        calibrate(ConstantVelocity(), tr, 0.05, 20)  # the default raises


def test_min_over_t():
    R = np.random.default_rng(0).random((50, 4, 3))
    t = table_from_scores(R, 0.5, 4)
    m = t.min_over_t()
    np.testing.assert_array_equal(m.C, np.broadcast_to(t.C.min(axis=0), t.C.shape))
    assert m.method.endswith("min-over-t")


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda tr: calibrate(ConstantVelocity(), tr, 1.5, 5), "delta.*1.5"),
        (lambda tr: calibrate(ConstantVelocity(), tr, 0.0, 5), "delta"),
        (lambda tr: calibrate(ConstantVelocity(), tr, 0.1, 50), "T=50.*longer"),
        (lambda tr: calibrate(ConstantVelocity(), tr, 0.1, 5, 0), "H must"),
        (lambda tr: calibrate(ConstantVelocity(), tr, 0.1, 5, score="l1"), "unknown score"),
        (lambda tr: table_from_scores(np.zeros((4, 3)), 0.1, 3), r"\[K, T, H\]"),
        (lambda tr: table_from_scores(np.full((4, 3, 2), np.nan), 0.9, 3), "finite"),
        (lambda tr: table_from_scores(-np.ones((4, 3, 2)), 0.9, 3), "non-negative"),
        (lambda tr: table_from_scores(np.ones((4, 3, 2)), 0.9, None), "T .* is required"),
    ],
)
def test_bad_input(call, match):
    tr = random_walkers(30, seed=0)
    with pytest.raises(ValueError, match=match):
        call(tr)


def test_coverage_counts_by_hand():
    # K=4, δ=0.5, T=2: δ̄ = 1/4, p = ⌈5·3/4⌉ = 4 -> C = max score.
    cal = np.array([[[1, 2], [1, 2]], [[2, 3], [2, 3]], [[3, 4], [3, 4]], [[4, 5], [4, 5]]], float)
    table = table_from_scores(cal, 0.5, 2)
    np.testing.assert_array_equal(table.C, [[4, 5], [4, 5]])
    test = np.array([[[0, 0], [0, 0]], [[5, 0], [0, 0]], [[0, 6], [0, 0]], [[0, 0], [9, 0]]], float)
    rep = coverage_from_scores(table, test)
    assert (rep.joint_t0.covered, rep.joint_t0.total) == (2, 4)  # rows 1 and 2 fail at t=0
    assert rep.one_step.covered == 2  # rows 1 and 3 fail a one-step region
    np.testing.assert_array_equal(rep.marginal_covered, [[3, 3], [3, 4]])
    assert rep.marginal.mean == pytest.approx(13 / 16)
    assert rep.joint_t0.guaranteed == 0.5 and rep.marginal.guaranteed == 0.75


def test_statistical_validity_repeated_splits():
    """≥ 200 seeded repetitions on i.i.d. scores: marginal coverage in
    [1−δ̄, 1−δ̄+1/(K+1)] within Monte Carlo error; joint coverage ≥ 1−δ."""
    K, M, T, H, delta = 199, 400, 5, 4, 0.1
    dbar = delta / T
    reps = 250
    marg, joint, one = [], [], []
    for seed in range(reps):
        g = np.random.default_rng(seed)
        # correlated across (t, κ) within a recording, i.i.d. across recordings
        base = g.exponential(size=(K + M, 1, 1))
        R = np.abs(base + 0.5 * g.normal(size=(K + M, T, H))) * np.arange(1, H + 1)
        table = table_from_scores(R[:K], delta, T)
        rep = coverage_from_scores(table, R[K:])
        marg.append(rep.marginal.mean)
        joint.append(rep.joint_t0.rate)
        one.append(rep.one_step.rate)
    marg, joint, one = map(np.asarray, (marg, joint, one))
    se = marg.std(ddof=1) / np.sqrt(reps)
    exact = quantile_index(K, dbar) / (K + 1)  # E[coverage] for continuous scores
    assert 1 - dbar - 3 * se <= marg.mean() <= 1 - dbar + 1 / (K + 1) + 3 * se
    assert abs(marg.mean() - exact) < 4 * se
    for j in (joint, one):
        assert j.mean() >= 1 - delta - 3 * j.std(ddof=1) / np.sqrt(reps)


def test_end_to_end_coverage_with_cv_predictor():
    data = random_walkers(1500, seed=7)
    cal, test = data.split([1000, 500], seed=0)
    table = calibrate(ConstantVelocity(), cal, 0.1, 20)
    rep = evaluate_coverage(ConstantVelocity(), table, test)
    assert rep.joint_t0.consistent and rep.one_step.consistent
    # The interval covers test sampling only; one calibration draw moves the conditional
    # coverage of a cell by about sqrt(δ̄(1−δ̄)/K) (its Beta law), so allow 3 of those.
    dbar = table.delta_bar
    tol = 3 * np.sqrt(dbar * (1 - dbar) / table.K) + 3 * rep.marginal.sem
    assert rep.marginal.mean >= 1 - dbar - tol
    assert rep.joint_t0.total == 500
    d = rep.to_dict()
    assert set(d) >= {"joint_t0", "one_step", "marginal_pooled"}


class _GenericCV(ConstantVelocity):
    """Constant velocity through the protocol's default sweep paths (vmap over t and K)."""

    def sweep(self, params, pos, valid, t0, T, horizon):
        return super(ConstantVelocity, self).sweep(params, pos, valid, t0, T, horizon)

    def sweep_batch(self, params, pos, valid, t0, T, horizon, limit=None):
        return super(ConstantVelocity, self).sweep_batch(params, pos, valid, t0, T, horizon, limit)


def test_default_protocol_paths_equal_fast_path():
    tr = random_walkers(120, seed=4, config=WalkerConfig(num_steps=30, t0=5))
    a = calibrate(ConstantVelocity(), tr, 0.2, 10, 10)
    b = calibrate(_GenericCV(), tr, 0.2, 10, 10)
    np.testing.assert_array_equal(a.C, b.C)
    Ra, _ = calibration_scores(ConstantVelocity(), tr, 10, 12)
    Rb, _ = calibration_scores(_GenericCV(), tr, 10, 12)
    np.testing.assert_allclose(Ra, Rb, rtol=1e-6, atol=1e-6)


def test_sweep_compiles_once():
    tr = random_walkers(50, seed=5)
    cv = ConstantVelocity()
    calibrate(cv, tr, 0.3, 5, 5)
    n = cv.compiles
    calibrate(cv, random_walkers(50, seed=6), 0.3, 5, 5)
    assert cv.compiles == n == 1


def test_min_over_t_of_a_partly_defined_table_takes_defined_rows_only():
    """A table whose later rows end before the horizon (t + κ > 5 undefined, column
    κ = 4 never defined): each column's radius is the minimum over the rows that define
    it (a plain loop), an undefined row is no radius 0, and a column no row defines stays
    undefined (NaN)."""
    rng = np.random.default_rng(3)
    Tm, H = 4, 4
    defined = np.arange(Tm)[:, None] + np.arange(1, H + 1)[None, :] <= 5
    defined[:, 3] = False
    t = table_from_scores(0.5 + rng.random((60, Tm, H)), 0.5, Tm, defined=defined)
    assert np.isnan(t.C[~defined]).all() and not defined.all()
    m = t.min_over_t()
    for k in range(H):
        rows = [t.C[i, k] for i in range(Tm) if defined[i, k]]
        want = min(rows) if rows else np.nan
        np.testing.assert_array_equal(m.C[:, k], np.full(Tm, want))
    assert (m.C[:, :3] >= 0.5).all()  # every score is >= 0.5: no radius below it
    assert np.isnan(m.C[:, 3]).all() and m.defined[:, :3].all()


def test_a_table_round_trips_through_its_npz_members_and_a_bad_one_is_refused(tmp_path):
    from cpjax.conformal.table import table_arrays, table_of_arrays
    from cpjax.io import atomic_save_npz, read_npz

    rng = np.random.default_rng(0)
    R = rng.gamma(2.0, 0.3, (300, 6, 3))
    plain = table_from_scores(R, 0.2, 6)
    mask = rng.random((300, 6, 3)) > 0.1
    marked = dataclasses.replace(
        table_from_scores(R, 0.2, 6, mask=mask), score="joint", joint=True, method="joint-x"
    )
    for t in (plain, marked):
        atomic_save_npz(tmp_path / "t.npz", **table_arrays(t))
        back = table_of_arrays(read_npz(tmp_path / "t.npz"))
        assert back.to_dict() == t.to_dict() and back.joint == t.joint
        np.testing.assert_array_equal(back.C, t.C)
    assert "K_cell" not in table_arrays(plain) and "K_cell" in table_arrays(marked)
    assert "joint" not in str(table_arrays(plain)["table"])  # the defaults are left out
    bad = dict(table_arrays(plain), table=np.array('{"delta": 0.2, "colour": 1}'))
    with pytest.raises(ValueError, match="not a cpjax RegionTable"):
        table_of_arrays(bad)
