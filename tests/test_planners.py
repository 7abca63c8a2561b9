"""The planner protocol: the built-in sampling MPC and CBF filter, and what the runner
does with a planner that misbehaves (NaN, out of bounds, wrong shapes, exceptions) or
cannot say whether it used slack."""

import dataclasses

import numpy as np
import pytest

from cpjax.conformal import table_from_scores
from cpjax.data import Trajectories
from cpjax.episodes import Predictions, braking, run_episodes
from cpjax.episodes.metrics import summarize
from cpjax.episodes.planners import (
    CBFPlanner,
    FunctionPlanner,
    PlanReport,
    SamplingPlanner,
    SQPPlanner,
    make_planner,
    per_episode,
)
from cpjax.episodes.planners.sampling import bicycle_rollout, region_violation
from cpjax.episodes.plant import PLANTS
from cpjax.episodes.safety import safety_verdict
from cpjax.planning import MPCConfig
from cpjax.planning.feasibility import violations
from cpjax.predictors import ConstantVelocity
from cpjax.types import Status

T = 8
CFG = MPCConfig(dt=0.25, eps=0.5, slack=True, rho=1e4, max_iter=30)
X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])


def _standing(B, y=0.0, x=0.0):
    """B recordings of one agent standing at (x, y) (t0 = 2): CV predicts it exactly."""
    pos = np.zeros((B, 2 + T + 1, 1, 2), np.float32)
    pos[..., 0] = x
    pos[..., 1] = y
    return Trajectories(pos, dt=CFG.dt, t0=2)


def _setup(B=3, y=0.0, C=0.2):
    ep = _standing(B, y)
    table = table_from_scores(np.full((50, T, T), C), 0.5, T)
    return ep, table, Predictions.of(ConstantVelocity(), ep, T, table.H)


def _run(planner, B=3, **kw):
    ep, table, pred = _setup(B)
    return run_episodes(planner, None, table, ep, X0, GOAL, predictions=pred, **kw), table


# --- the sampling MPC -------------------------------------------------------------


def test_the_rollout_is_the_plants_and_the_region_check_the_planners():
    rng = np.random.default_rng(0)
    B, K, M, n_r, N = 2, 5, 6, 4, 3
    x0 = np.tile(X0 + [0, 0, 0, 2.0], (B, 1))
    u = rng.uniform([-0.3, -2], [0.3, 2], (B, K, M, 2))
    xs = bicycle_rollout(CFG, x0[:, None], u)
    plant = PLANTS.get(CFG).rollout(np.repeat(x0, K, 0), u.reshape(B * K, M, 2))
    np.testing.assert_allclose(xs.reshape(B * K, M + 1, 4), plant, atol=1e-4)  # f32 plant
    Y = rng.uniform(-3, 0, (B, n_r, N, 2))
    present = rng.uniform(size=(B, N)) < 0.8
    C = rng.uniform(0, 0.5, (B, n_r))
    Y0 = Y[:, 0] + 0.1
    for safety in ("continuous", "samples"):
        cfg = dataclasses.replace(CFG, safety=safety)
        v = region_violation(cfg, xs, Y, present, C, Y0)
        for b in range(B):
            for k in range(K):  # the SQP's one definition, plan by plan
                reg, _ = violations(
                    cfg, xs[b, k], Y[b], np.broadcast_to(present[b], (n_r, N)),
                    cfg.eps + cfg.L * C[b], GOAL, goal_rows=False, Y0=Y0[b],
                )  # fmt: skip
                assert v[b, k] == pytest.approx(reg.max(initial=0.0), abs=1e-12)


def test_sampling_detours_around_a_standing_agent_and_reaches_the_goal():
    r, table = _run(SamplingPlanner(CFG))
    assert (r.status == Status.SOLVED.value).all() and not r.failed.any()
    assert (r.slack <= CFG.feas_tol).all()  # every applied plan kept its regions
    assert np.all(r.margin_cont >= 0.2 - 1e-3)  # ε + C against the exact predictions
    assert np.abs(r.x[:, :, 1]).max() > 0.5  # it left the straight line to do so
    assert r.goal_reached.all() and r.planner == "sampling" and r.safety == "continuous"
    m = summarize(r, table)
    assert m["verdict"]["premises_broken_episodes"]["slack_known"] == 0


def test_sampling_brakes_when_no_candidate_keeps_the_regions():
    ep, table, pred = _setup(2)
    C = table.C.copy()
    C[0] = np.inf
    table = dataclasses.replace(table, C=C)
    x0 = np.array([-3.0, 0.0, 0.0, 1.0])
    r = run_episodes(SamplingPlanner(CFG), None, table, ep, x0, GOAL, predictions=pred)
    assert (r.status[:, 0] == Status.INFEASIBLE.value).all() and r.fallback[:, 0].all()
    np.testing.assert_allclose(r.u[:, 0], np.tile(braking(CFG, T, 1.0)[0], (2, 1)))
    assert not r.fallback[:, 1:].any()


# --- the CBF filter -----------------------------------------------------------------


def test_the_cbf_qp_is_solved_exactly():
    """The enumerated 2-variable QP against a fine grid of the feasible inputs."""
    rng = np.random.default_rng(1)
    p = CBFPlanner(CFG)
    B, R = 4, 5
    G = rng.normal(size=(B, R, 2))
    lo = rng.normal(size=(B, R)) - 2.0
    lo[:, -1] = -np.inf  # an inactive row
    u_nom = rng.uniform([-0.6, -8], [0.6, 8], (B, 2))
    a_lo, a_hi = np.full(B, -CFG.a_max), np.full(B, CFG.a_max)
    u, ok = p._solve(G, lo, u_nom, a_lo, a_hi)
    phi, a = np.meshgrid(np.linspace(-0.6, 0.6, 601), np.linspace(-8, 8, 601), indexing="ij")
    grid = np.stack([phi.ravel(), a.ravel()], 1)
    sc = np.array([CFG.phi_max, CFG.a_max])
    for b in range(B):
        act = np.isfinite(lo[b])
        feas = np.all(grid @ G[b][act].T >= lo[b][act] - 1e-12, axis=1)
        assert ok[b] and feas.any()
        best = np.min(np.sum(((grid[feas] - u_nom[b]) / sc) ** 2, axis=1))
        got = np.sum(((u[b] - u_nom[b]) / sc) ** 2)
        assert np.all(G[b][act] @ u[b] >= lo[b][act] - 1e-7)
        assert got <= best + 1e-9  # no feasible grid point is closer to the nominal


def _run_at(planner, y):
    ep = _standing(1, y)
    table = table_from_scores(np.full((50, T, T), 0.2), 0.5, T)
    pred = Predictions.of(ConstantVelocity(), ep, T, table.H)
    return run_episodes(planner, None, table, ep, X0, GOAL, predictions=pred), table


def test_the_cbf_filter_keeps_an_agent_beside_the_path_out_of_its_region():
    r, table = _run_at(CBFPlanner(CFG), 0.6)
    assert not r.failed.any() and (r.slack <= 1e-6).all() and r.goal_reached.all()
    assert r.margin.min() >= 0.2 - 1e-3  # ε + C = 0.7 from the agent at every sample
    nominal = FunctionPlanner(lambda s: CBFPlanner(CFG).nominal(s.x, s.goal, s.M), CFG)
    r0, _ = _run_at(nominal, 0.6)
    assert r0.margin.min() < 0.2 - 0.05  # unfiltered, the robot enters the region
    m = summarize(r, table)
    assert m["verdict"]["premises_broken_episodes"]["continuous_time"] == r.B


def test_the_cbf_filter_keeps_samples_only_and_the_continuous_margin_sees_it():
    """Head-on, at Δ = 0.25 s: the filter keeps the samples outside ε but the robot's
    chord between two of them passes through the agent; the continuous margin counts
    the violation and the planner's own slack says it could not keep its regions."""
    r, _ = _run_at(CBFPlanner(CFG), 0.0)
    assert r.margin.min() > 0 and r.margin_cont.min() < 0 and r.violated.all()
    assert r.slack_solves().any()


# --- misbehaving planners -------------------------------------------------------------


def _nan_in_episode_1(step):
    u = np.tile([0.0, 2.0], (step.B, 1))
    u[1] = np.nan
    return u, PlanReport.make(step.B, slack=0.0)


def test_nan_controls_brake_that_episode_with_an_explicit_status():
    r, table = _run(FunctionPlanner(_nan_in_episode_1, CFG, "nan"))
    assert (r.status[1] == Status.INVALID.value).all() and r.fallback[1].all()
    assert (r.status[[0, 2]] == Status.SOLVED.value).all() and not r.fallback[[0, 2]].any()
    np.testing.assert_allclose(r.u[1, 0], braking(CFG, T, 0.0)[0])
    np.testing.assert_allclose(r.u[0], np.tile([0.0, 2.0], (T, 1)))
    m = summarize(r, table)
    assert m["episodes_with_fallback"]["count"] == 1
    assert m["verdict"]["premises_broken_episodes"]["no_fallback"] == 1


def test_inputs_outside_the_bounds_are_not_applied():
    def too_hard(step):
        return np.tile([0.0, 3 * CFG.a_max], (step.B, 1)), PlanReport.make(step.B, slack=0.0)

    r, _ = _run(FunctionPlanner(too_hard, CFG))
    assert (r.status == Status.INVALID.value).all() and r.fallback.all()
    assert np.abs(r.u[..., 1]).max() <= CFG.a_max


def test_inputs_that_drive_the_speed_past_its_bounds_are_not_applied_and_at_the_bound_are():
    cfg = dataclasses.replace(CFG, v_max=1.0, a_max=2.0)

    def flat_out(step):  # +0.5 m/s per step: 0.5, 1.0 (the bound: kept), then 1.5
        return np.tile([0.0, 2.0], (step.B, 1)), PlanReport.make(step.B, slack=0.0)

    r, _ = _run(FunctionPlanner(flat_out, cfg))
    assert (r.status[:, :2] == Status.SOLVED.value).all()
    assert (r.status[:, 2] == Status.INVALID.value).all() and r.fallback[:, 2].all()
    assert r.x[..., 3].max() <= cfg.v_max + 1e-9


def test_braking_brakes_from_either_direction_and_never_reverses():
    for v0 in (3.0, -0.7):
        u = braking(CFG, 6, v0)
        v = v0 + CFG.dt * np.cumsum(u[:, 1])
        assert np.abs(u[:, 1]).max() <= CFG.a_max and v[-1] == 0.0
        assert np.all(np.sign(v) * np.sign(v0) >= 0)  # never past 0


def test_the_cold_guess_keeps_the_speed_bounds_and_is_the_constant_acceleration_within():
    from cpjax.planning.sqp import initial_inputs

    x0 = np.array([0.0, 0.0, 0.0, 0.0])
    u = initial_inputs(CFG, x0, np.array([3.0, 0.0]), 8)  # a = 2·3/2² = 1.5: v ≤ 3 < 8
    np.testing.assert_array_equal(u[:, 1], np.full(8, 1.5))
    slow = dataclasses.replace(CFG, v_min=-0.8, v_max=0.8)
    u = initial_inputs(slow, x0, np.array([20.0, 0.0]), 8)
    v = np.cumsum(u[:, 1]) * slow.dt
    assert v.max() == pytest.approx(0.8) and v.max() <= 0.8 + 1e-12 and u[0, 1] > 0


@pytest.mark.parametrize(
    "fn, error, words",
    [
        (lambda s: np.zeros((s.B, 3)), ValueError, "shape (3, 3); expected (3, 2)"),
        (lambda s: np.zeros(2), ValueError, "shape (2,)"),
        (lambda s: (np.zeros((s.B, 2)), "fine"), ValueError, "expected a PlanReport"),
        (lambda s: 1 / 0, RuntimeError, "at mission step t = 0 raised ZeroDivisionError"),
    ],
)
def test_wrong_shapes_and_exceptions_are_errors_naming_the_planner(fn, error, words):
    with pytest.raises(error, match="planner 'bad'") as e:
        _run(FunctionPlanner(fn, CFG, "bad"))
    assert words in str(e.value)


def test_a_report_of_the_wrong_length_or_status_is_refused():
    def short(step):
        return np.zeros((step.B, 2)), PlanReport.make(step.B - 1)

    with pytest.raises(ValueError, match="report.status has shape"):
        _run(FunctionPlanner(short, CFG, "short"))

    def odd(step):
        return np.zeros((step.B, 2)), PlanReport.make(step.B, status="fine")

    with pytest.raises(ValueError, match="unknown statuses"):
        _run(FunctionPlanner(odd, CFG, "odd"))


def test_an_episode_that_raises_falls_back_alone():
    def one(step):  # a planner of one episode: the agent at y = 0 ... and a bug
        if step.x[0] > -2.0 and step.t == 3:
            raise RuntimeError("boom")
        return np.array([0.0, 1.0]), 0.0

    ep, table, pred = _setup(2)
    x0 = np.array([[-3.0, 0.0, 0.0, 0.0], [-1.5, 0.0, 0.0, 0.0]])
    r = run_episodes(per_episode(one, CFG), None, table, ep, x0, GOAL, predictions=pred)
    assert r.status[1, 3] == Status.SOLVER_ERROR.value and r.fallback[1, 3]
    assert r.fallback.sum() == 1 and (r.status[0] == Status.SOLVED.value).all()


# --- what a planner says about slack -------------------------------------------------


def test_a_planner_that_cannot_say_about_slack_is_never_held():
    B = 100
    kw = dict(
        mode="closed", delta=0.05, eps=0.5, violated=np.zeros(B, bool),
        covered_event=np.ones(B, bool), guaranteed=0.95, regions_used=np.full(3, 0.2),
        margin=np.ones((B, 4)), fallback_episodes=np.zeros(B, bool),
        slack_episodes=np.zeros(B, bool), planner_safety="continuous",
    )  # fmt: skip
    assert safety_verdict(**kw).value.value == "HELD"
    unknown = np.zeros(B, bool)
    unknown[7] = True
    v = safety_verdict(**kw, slack_unknown_episodes=unknown)
    assert v.value.value == "CERTIFIED" and v.premises["slack_known"] == 1
    assert any("cannot say whether it used region slack" in r for r in v.reasons)
    # the same premise from a run: a function planner reports no slack
    r, table = _run(FunctionPlanner(lambda s: np.tile([0.0, 1.0], (s.B, 1)), CFG))
    assert np.isnan(r.slack).all() and r.slack_unknown().all()
    m = summarize(r, table)
    assert m["verdict"]["premises_broken_episodes"]["slack_known"] == r.B
    assert m["verdict"]["premises_broken_episodes"]["continuous_time"] == r.B  # unknown


def test_an_mpc_config_is_the_sqp_planner_and_names_resolve():
    r_cfg, _ = _run(CFG, workers=1)
    r_sqp, _ = _run(SQPPlanner(CFG))
    np.testing.assert_array_equal(r_cfg.x, r_sqp.x)
    np.testing.assert_array_equal(r_cfg.status, r_sqp.status)
    assert isinstance(make_planner("sampling", CFG), SamplingPlanner)
    assert isinstance(make_planner("cbf", CFG), CBFPlanner)
    fn = make_planner("tests.test_planners:_nan_in_episode_1", CFG)
    assert isinstance(fn, FunctionPlanner) and fn.cfg == CFG
    with pytest.raises(ValueError, match="unknown planner 'rrt'"):
        make_planner("rrt", CFG)
    with pytest.raises(ValueError, match="has no 'nothing'"):
        make_planner("tests.test_planners:nothing", CFG)


def test_a_module_in_the_working_directory_is_found(tmp_path, monkeypatch):
    import sys

    (tmp_path / "my_planner_here.py").write_text(
        "import numpy as np\n\ndef brake(step):\n    return np.zeros((step.B, 2))\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", ".", str(tmp_path))])
    p = make_planner("my_planner_here:brake", CFG)
    assert isinstance(p, FunctionPlanner) and p.fn.__name__ == "brake"
    with pytest.raises(ValueError, match="cannot import module 'not_here_either'"):
        make_planner("not_here_either:x", CFG)
