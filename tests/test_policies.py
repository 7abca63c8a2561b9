"""Region policies in the closed loop (issue #19): the fixed table reproduces the runner
as it was, batched ACI equals a plain per-episode ACI, the constant baseline is tuned to
the table's mean radius, ACI pulls its miscoverage back to the target where the fixed
quantile fails, and bad settings are refused by name."""

import dataclasses
import math
import pickle

import numpy as np
import pytest

from cpjax.conformal import aci_stream, quantile_index, table_from_scores
from cpjax.conformal.aci import ACIState, aci_regions
from cpjax.data import Trajectories
from cpjax.episodes import BatchResult, run_episodes
from cpjax.episodes.interactive import diagonal
from cpjax.episodes.policies import (
    AdaptiveACI,
    ConstantInflation,
    FixedTable,
    RegionPolicy,
)
from cpjax.episodes.runner import ChunkSpec, SharedEpisodes, concatenate, run_chunks
from cpjax.planning import MPCConfig
from cpjax.predictors import ConstantVelocity

T = 8
CFG = MPCConfig(max_iter=15, dt=0.25, slack=True, rho=1e4)
X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])


def _crossing(B=4, seed=5):
    """B recordings of 2 agents crossing the robot's straight path near x = 0 while it
    passes (t0 = 2), with small noise so constant velocity makes errors."""
    rng = np.random.default_rng(seed)
    S = 2 + T + 1
    pos = np.zeros((B, S, 2, 2), np.float32)
    for b in range(B):
        for j in range(2):
            sgn = 1 if j else -1
            p0 = np.array([rng.uniform(-1, 1), sgn * rng.uniform(1.0, 1.6)])
            v = np.array([rng.uniform(-0.3, 0.3), -sgn * rng.uniform(0.8, 1.2)])
            pos[b, :, j] = p0 + (np.arange(S)[:, None] - 2) * CFG.dt * v
            pos[b, :, j] += rng.normal(0, 0.03, (S, 2))
    return Trajectories(pos, dt=CFG.dt, t0=2)


def _cal_scores():
    return np.random.default_rng(3).gamma(4.0, 0.05, (60, T, T))


def _table():
    return table_from_scores(_cal_scores(), 0.5, T)


# --- the fixed table: today's runner ---------------------------------------------------


def test_fixed_table_is_the_default_and_reproduces_the_runner_before_policies():
    """policy=None and FixedTable(table) give the same result bit for bit, and both the
    costs the runner gave before region policies existed (computed at the parent commit
    on this machine: pinned like tests/test_pinned_results.py; that runner kept the
    regions at the sample times, so the pins are the sample-time planner's)."""
    ep, table = _crossing(), _table()
    cfg = dataclasses.replace(CFG, safety="samples")
    pinned = {
        "closed": [78.99663250388573, 78.79476002527849, 78.93207989263665, 79.19764112264585],
        "open": [78.7292261279265, 78.73242436193016, 86.26081030404131, 80.59361852805546],
    }
    for mode in ("closed", "open"):
        kw = dict(mode=mode, solver="piqp")
        a = run_episodes(cfg, ConstantVelocity(), table, ep, X0, GOAL, **kw)
        b = run_episodes(
            cfg, ConstantVelocity(), table, ep, X0, GOAL, **kw, policy=FixedTable(table)
        )
        for f in dataclasses.fields(BatchResult):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if isinstance(va, np.ndarray) and f.name != "solve_time_s":
                np.testing.assert_array_equal(va, vb, err_msg=f.name)
        np.testing.assert_allclose(a.cost, pinned[mode], rtol=1e-9)
        assert int(a.covered.sum()) == 223 and a.policy == "fixed"
        # the radii used are the table's, and covered compares with them as before
        np.testing.assert_array_equal(a.C_used, np.broadcast_to(table.C, (4, T, T)))
        np.testing.assert_array_equal(a.covered, a.scores <= table.C[None])


def test_miscoverage_counts_the_mission_cells_against_the_radii_used():
    ep, table = _crossing(), _table()
    r = run_episodes(
        CFG, ConstantVelocity(), table, ep, X0, GOAL, policy=ConstantInflation(0.02, T)
    )
    mis = r.miscoverage()
    for k in range(1, T + 1):  # a plain loop over the cells t + κ ≤ T
        cells = [(b, t) for b in range(r.B) for t in range(T) if t + k <= T]
        miss = sum(r.scores[b, t, k - 1] > r.C_used[b, t, k - 1] for b, t in cells)
        assert mis[k - 1] == pytest.approx(miss / len(cells))
    assert mis[0] > 0  # 2 cm is too small for these errors


def test_results_with_radii_used_round_trip_and_older_files_still_load(tmp_path):
    ep, table = _crossing(2), _table()
    aci = AdaptiveACI.matching(table, _cal_scores(), gamma=0.05)
    r = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, policy=aci)
    r.save_npz(tmp_path / "r.npz")
    back = BatchResult.load_npz(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.C_used, r.C_used)
    assert back.policy == "aci" and back.agent_pos is None
    # a file from before policies: no C_used, no policy
    with np.load(tmp_path / "r.npz") as z:
        old = {k: z[k] for k in z.files if k not in ("C_used", "policy")}
    np.savez(tmp_path / "old.npz", **old)
    back = BatchResult.load_npz(tmp_path / "old.npz")
    assert back.C_used is None and back.policy == "fixed"
    np.testing.assert_array_equal(back.covered, r.covered)
    np.testing.assert_array_equal(back.miscoverage(), r.miscoverage())
    # take and concatenate carry the radii
    both = concatenate([r.take([1]), r.take([0])])
    np.testing.assert_array_equal(both.C_used, r.C_used[[1, 0]])


# --- ACI: batched equals a plain loop --------------------------------------------------


def _naive_aci(scores, warm, delta, gamma, W):
    """ACI over one episode's steps from first principles: Python lists per horizon, the
    exact rank ``quantile_index`` on the sorted window, the κ-step prediction made at t
    scored at t + κ against the radius it was given. scores f[T, H] (R_{t+κ|t})."""
    n_t, H = scores.shape
    hist = [list(warm[:, k]) for k in range(H)]
    alpha = [float(delta)] * H
    C = np.zeros((n_t, H))
    for t in range(n_t):
        for k in range(1, H + 1):  # revealed now: made at t - κ
            s = t - k
            if s >= 0:
                err = scores[s, k - 1] > C[s, k - 1]
                alpha[k - 1] += gamma * (delta - err)
                hist[k - 1].append(float(scores[s, k - 1]))
        for k in range(H):
            past = sorted(hist[k][-W:])
            a = alpha[k]
            if a <= 0 or not past:
                C[t, k] = math.inf
            elif a >= 1:
                C[t, k] = 0.0
            else:
                p = quantile_index(len(past), a)
                C[t, k] = math.inf if p > len(past) else past[p - 1]
    return C


@pytest.mark.parametrize("gamma", [0.0, 0.02, 0.3])
def test_batched_aci_policy_equals_a_per_episode_loop_and_aci_stream(gamma):
    """The policy's one vectorised step over B episodes (as the runner calls it: radii,
    then the diagonal of revealed scores) gives, per episode, the radii of a plain
    per-episode ACI loop and of aci_stream over that episode's steps."""
    rng = np.random.default_rng(11)
    B, n_t, H, W, delta = 5, 30, 4, 12, 0.1
    R = rng.gamma(2.0, 1.0, (B, n_t, H)) * np.linspace(1, 2.5, n_t)[None, :, None]
    R[:, :, 1] = np.round(R[:, :, 1], 1)  # ties with the radii
    warm = rng.gamma(2.0, 1.0, (9, H))
    pol = AdaptiveACI(delta, gamma, W, warm)
    state = pol.init(B)
    C = np.zeros((B, n_t, H))
    for t in range(n_t):
        C[:, t], state = pol.radii(state, t)
        state = pol.update(state, t, *diagonal(R, t))
    for b in range(B):
        np.testing.assert_array_equal(C[b], _naive_aci(R[b], warm, delta, gamma, W))
        if gamma > 0:  # aci_stream takes gamma > 0 only
            s = aci_stream(
                R[b],
                np.arange(n_t, dtype=float),
                np.arange(n_t)[:, None] + np.arange(1, H + 1)[None, :] + 0.0,
                delta,
                gamma,
                W,
                warm,
            )
            np.testing.assert_array_equal(C[b], s.C)


def test_vectorised_aci_regions_equal_the_exact_rank_per_element():
    """aci_regions over a batch (one pass) against quantile_index on each sorted window,
    including levels where (n+1)(1−α) is an integer (α read as its decimal)."""
    rng = np.random.default_rng(2)
    for trial in range(300):
        B, H, W = rng.integers(1, 5), rng.integers(1, 4), rng.integers(1, 25)
        hist = rng.choice([0.0, 1.0, 2.0], (B, H, W)) if trial % 2 else rng.random((B, H, W))
        count = rng.integers(0, 2 * W, (B, H))
        alpha = rng.choice([0.05, 0.1, 0.25, 0.5, 0.0025, -0.1, 0.0, 1.0, 1.5, 0.3], (B, H))
        alpha = alpha + rng.choice([0.0, 1.25e-5, -0.005], (B, H))
        got = aci_regions(ACIState(alpha, hist, count))
        for idx in np.ndindex(B, H):
            n = min(count[idx], W)
            past = sorted(hist[idx][:n])
            a = float(alpha[idx])
            if a <= 0 or n == 0:
                want = math.inf
            elif a >= 1:
                want = 0.0
            else:
                p = quantile_index(n, a)
                want = math.inf if p > n else past[p - 1]
            assert got[idx] == want, (trial, idx, a, n)


def test_aci_matching_starts_from_the_tables_first_row_and_clips():
    table, cal = _table(), _cal_scores()
    pol = AdaptiveACI.matching(table, cal, gamma=0.1)
    assert pol.delta == table.delta_bar and pol.window == cal.shape[0] and pol.H == T
    C, _ = pol.radii(pol.init(3), 0)
    np.testing.assert_array_equal(C, np.broadcast_to(table.C[0], (3, T)))
    capped = AdaptiveACI.matching(table, cal, gamma=0.1, max_radius=0.1)
    C, _ = capped.radii(capped.init(2), 0)
    np.testing.assert_array_equal(C, np.minimum(table.C[0], 0.1)[None].repeat(2, 0))


def _aci_loop(R, warm, delta, gamma, W, infinite, cap, clip):
    """C f64[n, H] of ACI by a plain loop per horizon κ: the (1 − α) conformal quantile
    of the last W scores, ``infinite[κ]`` where it is infinite, capped at ``cap[κ]``;
    the score of the prediction made at s is revealed to the update at s + κ − 1."""
    n, H = R.shape
    C = np.zeros((n, H))
    alphas = np.zeros((n, H))
    for k in range(H):
        a, hist = delta, list(warm[:, k])
        for t in range(n):
            past = np.sort(hist[-W:])
            if a >= 1:
                r = 0.0
            elif a <= 0 or quantile_index(len(past), a) > len(past):
                r = infinite[k]
            else:
                r = past[quantile_index(len(past), a) - 1]
            C[t, k] = min(r, cap[k])
            alphas[t, k] = a
            s = t - k
            if s >= 0:
                a = a + gamma * (delta - float(R[s, k] > C[s, k]))
                if clip:
                    a = min(max(a, 0.0), 1.0)
                hist.append(R[s, k])
    return C, alphas


@pytest.mark.parametrize(
    "delta, gamma, small", [(0.2, 0.05, 0.01), (0.5, 0.6, 0.0)], ids=["misses", "covers"]
)
def test_aci_radii_per_horizon_where_infinite_capped_and_clipped_are_a_loops(delta, gamma, small):
    """A radius per horizon where the quantile is infinite (the peers' speed · κΔ), a cap
    per horizon, and levels clipped to [0, 1] (ACP-MPC's code), against a plain loop of
    the update, over 12 steps of misses far beyond the caps and then small scores
    (``covers``: γ so large that unclipped levels pass 1)."""
    rng = np.random.default_rng(7)
    H, W, n = 3, 15, 40
    warm = rng.gamma(2.0, 0.1, (W, H))
    bound = 0.5 * 0.4 * np.arange(1, H + 1)
    cap = np.array([5.0, 6.0, 7.0])
    R = np.where(np.arange(n)[:, None] < 12, 10.0, small) * np.ones((n, H))
    plain = AdaptiveACI(delta, gamma, W, warm, max_radius=cap, infinite_radius=bound)
    clip = dataclasses.replace(plain, clip_levels=True)
    assert plain.describe()["infinite_radius"] == pytest.approx(list(bound))
    assert plain.describe()["max_radius"] == pytest.approx(list(cap))
    assert clip.describe()["clip_levels"] is True and "clip_levels" not in plain.describe()
    got = {}
    for name, pol in (("plain", plain), ("clip", clip)):
        state, C, alpha = pol.init(1), np.zeros((n, H)), np.zeros((n, H))
        for t in range(n):
            c, state = pol.radii(state, t)
            C[t], alpha[t] = c[0], state.aci.alpha[0]
            state = pol.update(state, t, *diagonal(R[None], t))
        want, want_alpha = _aci_loop(R, warm, delta, gamma, W, bound, cap, name == "clip")
        np.testing.assert_array_equal(C, want, err_msg=name)
        np.testing.assert_allclose(alpha, want_alpha, err_msg=name)
        assert (C <= cap).all()
        got[name] = alpha
    assert ((got["clip"] >= 0) & (got["clip"] <= 1)).all()
    assert ((got["plain"] < 0) | (got["plain"] > 1)).any()  # the clip had work to do
    with pytest.raises(ValueError, match=r"f\[3\] finite radii"):
        AdaptiveACI(delta, gamma, W, warm, max_radius=np.array([0.2, 0.4]))
    with pytest.raises(ValueError, match=r"infinite_radius.*f\[3\]"):
        AdaptiveACI(delta, gamma, W, warm, infinite_radius=np.array([0.2, np.inf, 0.4]))
    with pytest.raises(ValueError, match=r"max_radius.*\['a'"):
        AdaptiveACI(delta, gamma, W, warm, max_radius=["a", "b", "c"])
    with pytest.raises(ValueError, match="clip_levels must be True or False; got 'false'"):
        AdaptiveACI(delta, gamma, W, warm, clip_levels="false")


def test_the_fixed_quantile_miscovers_under_a_shift_where_aci_returns_to_its_target():
    """Scores ×1.5 against the calibration (a long synthetic stream per episode): the
    fixed conformal radius of the calibration scores (a FixedTable's) miscovers far
    above δ; ACI's long-run miscoverage comes back within 0.01 of δ in every episode and
    horizon."""
    rng = np.random.default_rng(4)
    B, n_t, H, W, delta = 3, 3000, 2, 300, 0.1
    warm = rng.gamma(2.0, 1.0, (W, H))
    R = 1.5 * rng.gamma(2.0, 1.0, (B, n_t, H))
    fixed = np.sort(warm, axis=0)[quantile_index(W, delta) - 1]  # the table's radii
    fixed_mis = (R > fixed).mean(axis=1)
    assert (fixed_mis > 2 * delta).all(), fixed_mis
    pol = AdaptiveACI(delta, 0.01, W, warm)
    state, C = pol.init(B), np.zeros((B, n_t, H))
    for t in range(n_t):
        C[:, t], state = pol.radii(state, t)
        state = pol.update(state, t, *diagonal(R, t))
    np.testing.assert_array_equal(C[:, 0], np.broadcast_to(fixed, (B, H)))  # starts there
    mis = (R > C)[:, : n_t - H].mean(axis=1)  # the predictions scored inside the stream
    assert (np.abs(mis - delta) <= 0.01).all(), mis


# --- in the runner ---------------------------------------------------------------------


def test_aci_in_the_closed_loop_plans_with_the_radii_it_learns_from_its_own_errors():
    """The runner's radii are the policy replayed offline on the result's own scores (the
    ones revealed after each step); covered compares with them; the radii move away
    from the table's as the episode's errors come in."""
    ep, table, cal = _crossing(3), _table(), _cal_scores()
    pol = AdaptiveACI.matching(table, cal, gamma=0.5)
    r = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, policy=pol, solver="piqp")
    state, C = pol.init(r.B), np.zeros_like(r.C_used)
    scores = r.scores.astype(np.float64)
    for t in range(T):
        C[:, t], state = pol.radii(state, t)
        state = pol.update(state, t, *diagonal(scores, t))
    np.testing.assert_array_equal(r.C_used, C)
    np.testing.assert_array_equal(r.covered, r.scores <= r.C_used)
    assert r.policy == "aci"
    assert (r.C_used[:, 1:] != table.C[None, 1:]).any()


def test_a_bigger_constant_radius_keeps_the_robot_farther():
    ep, table = _crossing(3), _table()
    near, far = (
        run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, policy=ConstantInflation(c, T))
        for c in (0.0, 1.0)
    )
    assert far.margin.min() > near.margin.min() + 0.3, (near.margin.min(), far.margin.min())
    assert (far.C_used == 1.0).all() and far.policy == "constant"


def test_constant_inflation_matches_the_mean_radius_the_closed_loop_uses():
    table = _table()
    table.C[2, 1] = np.inf  # an infinite cell is left out
    for H in (T, 3):
        got = ConstantInflation.matching(table, H)
        cells = [
            table.C[t, k - 1]
            for t in range(T)
            for k in range(1, min(H, T - t) + 1)
            if np.isfinite(table.C[t, k - 1])
        ]
        assert got.radius == pytest.approx(sum(cells) / len(cells), rel=1e-12)
        C, _ = got.radii(got.init(2), 5)
        assert C.shape == (2, T) and (C == got.radius).all()


def test_policies_travel_with_chunks_and_split_batches_give_the_same_episodes():
    """A policy pickles (it goes to worker processes inside the chunk's spec), and the
    per-episode state makes two chunks equal to the whole batch."""
    ep, table = _crossing(4), _table()
    pol = pickle.loads(pickle.dumps(AdaptiveACI.matching(table, _cal_scores(), gamma=0.5)))
    assert isinstance(pol, RegionPolicy)
    whole = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, policy=pol, solver="piqp")
    from cpjax.episodes import Predictions

    shared = SharedEpisodes.of(
        ep, np.tile(X0, (4, 1)), np.tile(GOAL, (4, 1)), Predictions.of(ConstantVelocity(), ep, T, T)
    )
    spec = ChunkSpec(CFG, table, "closed", T, 1, "piqp", None, pol)
    parts = concatenate(run_chunks(None, shared, [(spec, range(0, 2)), (spec, range(2, 4))]))
    np.testing.assert_array_equal(parts.C_used, whole.C_used)
    np.testing.assert_array_equal(parts.x, whole.x)


# --- bad input -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: AdaptiveACI(0.0, 0.01, 10, horizons=2), "delta.*0"),
        (lambda: AdaptiveACI(1.5, 0.01, 10, horizons=2), "delta.*1.5"),
        (lambda: AdaptiveACI(0.1, -0.1, 10, horizons=2), "gamma.*-0.1"),
        (lambda: AdaptiveACI(0.1, float("nan"), 10, horizons=2), "gamma.*nan"),
        (lambda: AdaptiveACI(0.1, 0.01, 0, horizons=2), "window.*0"),
        (lambda: AdaptiveACI(0.1, 0.01, 2.5, horizons=2), "window.*2.5"),
        (lambda: AdaptiveACI(0.1, 0.01, 10), "horizons"),
        (lambda: AdaptiveACI(0.1, 0.01, 10, np.ones((5, 3)), horizons=2), "3 horizons"),
        (lambda: AdaptiveACI(0.1, 0.01, 10, np.full((5, 2), np.nan)), "warm-up"),
        (lambda: AdaptiveACI(0.1, 0.01, 10, horizons=2, max_radius=-1.0), "max_radius.*-1"),
        (lambda: ConstantInflation(float("nan"), 2), "radius.*nan"),
        (lambda: ConstantInflation(-0.1, 2), "radius.*-0.1"),
        (lambda: ConstantInflation(0.1, 0), "horizons.*0"),
        (lambda: FixedTable(np.zeros((2, 2))), "RegionTable"),
    ],
)
def test_bad_policy_settings_are_named(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_policy_use_in_the_runner_is_named():
    ep, table = _crossing(1), _table()
    aci = AdaptiveACI.matching(table, _cal_scores(), gamma=0.1)
    with pytest.raises(ValueError, match="open loop"):
        run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode="open", policy=aci)
    with pytest.raises(ValueError, match="H=3"):
        run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, policy=ConstantInflation(0.1, 3))
    with pytest.raises(ValueError, match="region policy"):
        run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, policy=0.3)
