"""Joint (union-bound-free) regions and adaptive conformal inference."""

import numpy as np
import pytest

from cpjax.conformal import (
    aci,
    aci_stream,
    cell_mask,
    coverage_from_scores,
    fit_normalisers,
    joint_table,
    table_from_scores,
)


def _correlated_scores(g, K, T=10, H=10):
    """Errors correlated across κ (a shared factor), growing with κ, i.i.d. across rows."""
    shared = g.normal(size=(K, 1, 1))
    own = g.normal(size=(K, T, H))
    scale = np.arange(1, H + 1)[None, None, :] * (1 + 0.1 * np.arange(T))[None, :, None]
    return np.abs(shared + 0.5 * own) * scale


@pytest.mark.parametrize("normaliser", ["quantile", "lp"])
def test_joint_validity_repeated_splits_and_less_conservative(normaliser):
    delta, reps = 0.1, 200
    K_fit = K_cal = 300
    M = 300
    joint_cov, bonf_cov, joint_r, bonf_r = [], [], [], []
    for seed in range(reps):
        g = np.random.default_rng(seed)
        R = _correlated_scores(g, K_fit + K_cal + M)
        fit, cal, test = R[:K_fit], R[K_fit : K_fit + K_cal], R[K_fit + K_cal :]
        jr = joint_table(fit, cal, delta, cells="t0", normaliser=normaliser)
        # Bonferroni over the same 10 cells at t = 0, with all 600 non-test recordings
        bt = table_from_scores(np.concatenate([fit, cal]), delta, T=10)
        joint_cov.append(coverage_from_scores(jr.table, test).joint_t0.rate)
        bonf_cov.append(coverage_from_scores(bt, test).joint_t0.rate)
        joint_r.append(np.nanmean(jr.table.C[0]))
        bonf_r.append(np.mean(bt.C[0]))
    for cov in (joint_cov, bonf_cov):
        cov = np.asarray(cov)
        assert cov.mean() >= 1 - delta - 3 * cov.std(ddof=1) / np.sqrt(reps)
    # the joint regions are tighter on average, and less over-covering
    assert np.mean(joint_r) < 0.95 * np.mean(bonf_r)
    assert np.mean(joint_cov) < np.mean(bonf_cov)


def test_joint_over_all_cells_holds_jointly():
    delta, reps = 0.1, 200
    cov = []
    for seed in range(reps):
        g = np.random.default_rng(1000 + seed)
        R = _correlated_scores(g, 700, T=4, H=5)
        jr = joint_table(R[:200], R[200:400], delta, cells="all")
        cov.append(coverage_from_scores(jr.table, R[400:]).joint_all.rate)
    cov = np.asarray(cov)
    assert cov.mean() >= 1 - delta - 3 * cov.std(ddof=1) / np.sqrt(reps)


def test_normalisers_never_see_calibration_data():
    g = np.random.default_rng(0)
    fit = _correlated_scores(g, 200)
    cal = _correlated_scores(g, 200)
    a = joint_table(fit, cal, 0.1, cells="all")
    b = joint_table(fit, cal * 5.0 + 3.0, 0.1, cells="all")  # calibration data changed
    np.testing.assert_array_equal(a.sigma, b.sigma)  # σ depends on the fit split only
    assert b.q > a.q  # q is where the calibration data enter
    c = joint_table(fit * 2.0, cal, 0.1, cells="all")
    assert not np.allclose(c.sigma, a.sigma)
    # the fit function itself only takes the fit scores
    np.testing.assert_array_equal(fit_normalisers(fit, a.mask, 0.1), a.sigma)


def test_joint_table_plugs_into_the_region_table_interface():
    g = np.random.default_rng(1)
    R = _correlated_scores(g, 400, T=3, H=4)
    jr = joint_table(R[:200], R[200:], 0.2, cells="one_step")
    assert jr.table.C.shape == (3, 4)
    assert np.isfinite(jr.table.C[:, 0]).all() and np.isnan(jr.table.C[:, 1:]).all()
    assert jr.table.method == "joint-quantile-one_step"
    np.testing.assert_array_equal(cell_mask("t0", 3, 4)[0], [True, True, True, False])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"normaliser": "median"}, "unknown normaliser"),
        ({"cells": "diagonal"}, "unknown cell set"),
        ({"delta": 1.2}, "delta"),
    ],
)
def test_joint_bad_input(kwargs, match):
    g = np.random.default_rng(2)
    R = _correlated_scores(g, 100, T=2, H=2)
    args = {"delta": 0.1, **kwargs}
    with pytest.raises(ValueError, match=match):
        joint_table(R[:50], R[50:], **args)


def _drifting(n, H, seed, drift=True):
    g = np.random.default_rng(seed)
    sigma = 1.0 + 2.0 * np.arange(n) / n * drift  # drifts up threefold (if drift)
    return np.abs(g.normal(size=(n, H))) * sigma[:, None] * np.arange(1, H + 1)


@pytest.mark.parametrize("H", [1, 3])
def test_aci_long_run_miscoverage_converges_to_delta_where_fixed_fails(H):
    delta, n = 0.1, 8000
    warm = _drifting(500, H, seed=1, drift=False)  # a calibration set from before the drift
    R = _drifting(n, H, seed=2)
    res = aci(R, delta, gamma=0.01, window=400, warmup=warm)
    mis = res.miscoverage()
    assert np.all(np.abs(mis - delta) <= 0.01), mis
    # fixed regions from the warm-up set fail under the drift
    fixed = np.quantile(warm, 1 - delta, axis=0)
    fixed_mis = (R > fixed[None]).mean(axis=0)
    assert np.all(fixed_mis > 2 * delta), fixed_mis
    # bookkeeping: the κ-step score at t is revealed only when t + κ < n
    assert not res.scored[-1].any() and res.scored[: n - H].all()
    assert np.isfinite(res.running_miscoverage[-1]).all()


def test_aci_bad_input():
    with pytest.raises(ValueError, match="gamma"):
        aci(np.ones((10, 1)), 0.1, gamma=0.0)
    with pytest.raises(ValueError, match="f\\[n, H\\]"):
        aci(np.ones(10), 0.1)


def test_aci_stream_with_series_times_is_aci():
    R = _drifting(600, 3, seed=4)
    warm = _drifting(100, 3, seed=5, drift=False)
    a = aci(R, 0.1, gamma=0.01, window=200, warmup=warm)
    t = np.arange(600, dtype=float)
    reveal = t[:, None] + np.arange(1, 4)[None, :]
    b = aci_stream(R, t, reveal, 0.1, gamma=0.01, window=200, warmup=warm)
    np.testing.assert_array_equal(a.C, b.C)
    np.testing.assert_array_equal(a.err, b.err)
    np.testing.assert_array_equal(a.scored, b.scored)


def test_batched_aci_update_equals_a_loop_over_episodes():
    """The pure pair over a batch of B episodes (one vectorised step per t) gives the
    same levels and regions as B separate runs of aci_update."""
    from cpjax.conformal import aci_init, aci_regions, aci_update

    rng = np.random.default_rng(7)
    B, H, n, W = 5, 3, 40, 16
    R = rng.gamma(2.0, 1.0, (B, n, H)) * np.linspace(1, 2, n)[None, :, None]  # drift
    warm = rng.gamma(2.0, 1.0, (10, H))
    delta, gamma = 0.2, 0.05

    def run(batch_shape, scores):
        st = aci_init(delta, H, W, warm, batch_shape)
        used = np.full(batch_shape + (n, H), np.inf)
        for t in range(n):
            used[..., t, :] = aci_regions(st)
            # the κ-step prediction made at t - κ is scored now
            k = np.arange(1, H + 1)
            src = t - k
            rev = np.broadcast_to(src >= 0, batch_shape + (H,))
            r_now = np.stack([scores[..., max(t - kk, 0), kk - 1] for kk in k], -1)
            c_then = np.stack([used[..., max(t - kk, 0), kk - 1] for kk in k], -1)
            st = aci_update(st, r_now, rev, c_then, delta, gamma)
        return st, used

    batched, used_b = run((B,), R)
    for b in range(B):
        one, used_1 = run((), R[b])
        np.testing.assert_array_equal(batched.alpha[b], one.alpha)
        np.testing.assert_array_equal(used_b[b], used_1)
