"""The CasADi + Ipopt reference: its soft-region NLP against the SQP on one problem, and
its planner (cpjax.episodes.planners.IpoptPlanner) against the SQP on tiny episodes; the
planner's fallbacks, open loop and processes: tests/test_planner_ipopt.py."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip(
    "casadi", reason='CasADi is not installed (it comes with pip install -e ".[test]")'
)

from cpjax.conformal import table_from_scores  # noqa: E402
from cpjax.data import Trajectories  # noqa: E402
from cpjax.episodes import run_episodes  # noqa: E402
from cpjax.episodes.planners.ipopt import SOLVERS, IpoptPlanner  # noqa: E402
from cpjax.episodes.runner import Predictions  # noqa: E402
from cpjax.planning import MPCConfig, OSQPBackend, Status, solve_mpc  # noqa: E402
from cpjax.planning.backends import OSQPSettings  # noqa: E402
from cpjax.planning.dynamics import Bicycle  # noqa: E402
from cpjax.planning.feasibility import violations  # noqa: E402
from cpjax.planning.reference_ipopt import (  # noqa: E402
    IpoptDuals,
    IpoptMPC,
    ipopt_status,
    nlp_layout,
    shift_duals,
)
from cpjax.planning.sqp import initial_inputs  # noqa: E402
from cpjax.predictors import ConstantVelocity  # noqa: E402

SOFT = MPCConfig(eps=0.5, slack=True, rho=1e4)


def _rollout(cfg, x0, u):
    bike = Bicycle(cfg.dt, cfg.length)
    return np.asarray(bike.rollout(jnp.asarray(x0), jnp.asarray(u)), np.float64)


def _crossing(T, cfg):
    """From rest at (-5, 0) to (5, 0): agent 0 walks up onto the start (1.5 m/s), agent 1
    stands 0.8 m beside the straight path, agent 2 walks up across it (1 m/s)."""
    x0, goal = np.array([-5.0, 0.0, 0.0, 0.0]), np.array([5.0, 0.0])
    p = np.array([[-5.0, -1.0], [0.0, 0.8], [2.5, -2.5]])
    v = np.array([[0.0, 1.5], [0.0, 0.0], [0.0, 1.0]])
    Y = p[None] + np.arange(1, T + 1)[:, None, None] * cfg.dt * v[None]
    return x0, goal, Y, 0.3 + 0.02 * np.arange(T)


def _clearance(cfg, x, Y, C):
    """min over k, j of ‖p_k − Ŷ_{k,j}‖ − (ε + L·C_k)."""
    d = np.linalg.norm(x[1 : len(Y) + 1, None, :2] - Y, axis=-1)
    return float((d - (cfg.eps + cfg.L * C)[:, None]).min())


@pytest.mark.parametrize("safety", ["samples", "continuous"])
def test_soft_regions_agree_with_the_sqp_on_cost_and_clearance(safety):
    # agent 0 reaches the robot before it can get away from rest: both need ≈ 0.25 m of
    # slack, and both find the same plan around the others. Under continuous safety the
    # slack is forced over whole intervals; there the SQP needs the exact-penalty rule
    # for the goal and the corrections (MPCConfig.realtime's) to come within 5 % of
    # Ipopt's J (without them it stalls 27 % above: the goal's Maratos effect), and its
    # merit J + ρ Σ(violation) within 0.5 %
    T = 20
    cfg = dataclasses.replace(SOFT, safety=safety)
    if safety == "continuous":
        cfg = dataclasses.replace(cfg, adaptive_penalty=True, soc_steps=3)
    x0, goal, Y, C = _crossing(T, cfg)
    present = np.ones((T, 3), bool)
    # OSQP hits its iteration cap on some QPs of the continuous solve, and which ones
    # depends on the install (docs/mpc.md, known fragilities): on 2026-12-21 the default
    # 20 000 iterations ended SOLVER_ERROR, on 2026-12-22's fresh install 100 000 did,
    # with the SQP giving up after 2 such failures. It retries 5 now
    # (sqp.core.QP_ERROR_RETRIES), and the solve is SOLVED at both caps.
    u0 = initial_inputs(cfg, x0, goal, T)
    r = IpoptMPC(cfg, T, T, 3).solve(x0, Y, present, C, goal, u0, _rollout(cfg, x0, u0))
    assert r.outcome is Status.SOLVED and r.success
    rel = 0.01 if safety == "samples" else 0.06  # measured 4.7-5.3 % (continuous)
    for cap in (20_000, 100_000):
        backend = OSQPBackend(OSQPSettings(max_iter=cap))
        s = solve_mpc(cfg, x0, Y, present, C, goal, backend=backend)
        assert s.status is Status.SOLVED, cap
        assert r.cost == pytest.approx(s.cost, rel=rel)
    assert r.slack == pytest.approx(s.slack, abs=2e-3) and r.slack > 0.1
    radius = cfg.eps + cfg.L * C
    reg_s, _ = violations(cfg, s.x, Y, present, radius, goal, False)
    reg_r, _ = violations(cfg, r.x, Y, present, radius, goal, False)
    merit_s, merit_r = s.cost + cfg.rho * reg_s.sum(), r.cost + cfg.rho * reg_r.sum()
    assert merit_s == pytest.approx(merit_r, rel=0.005)
    if safety == "samples":
        assert _clearance(cfg, r.x, Y, C) == pytest.approx(_clearance(cfg, s.x, Y, C), abs=2e-3)
    # Ipopt's states are the bicycle's rollout of its inputs (multiple shooting, converged)
    np.testing.assert_allclose(r.x, _rollout(SOFT, x0, r.u), atol=1e-4)
    # the slack variables are the region violations, priced at ρ in the objective
    assert r.s.max() == pytest.approx(r.slack, abs=1e-6)
    assert r.objective == pytest.approx(r.cost + cfg.rho * r.s.sum(), rel=1e-6)


def test_a_region_the_robot_starts_in_is_paid_for_with_slack():
    # at rest p_1 = p_0 whatever the inputs: an agent predicted 0.1 m away at step 1,
    # radius 0.5 + 0.3, forces s_{1,0} = 0.7 m; no other region is present
    T = 6
    cfg = SOFT
    x0, goal = np.zeros(4), np.array([2.0, 0.0])
    Y = np.zeros((T, 1, 2))
    Y[0, 0] = (0.1, 0.0)
    present = np.zeros((T, 1), bool)
    present[0] = True
    C = np.full(T, 0.3)
    u0 = initial_inputs(cfg, x0, goal, T)
    r = IpoptMPC(cfg, T, T, 1).solve(x0, Y, present, C, goal, u0, _rollout(cfg, x0, u0))
    assert r.outcome is Status.SOLVED
    assert r.s[0, 0] == pytest.approx(0.7, abs=1e-5) and np.abs(r.s[1:]).max() < 1e-6
    assert r.slack == pytest.approx(0.7, abs=1e-5)
    assert r.objective - r.cost == pytest.approx(cfg.rho * 0.7, rel=1e-4)
    s = solve_mpc(cfg, x0, Y, present, C, goal)
    assert s.slack == pytest.approx(r.slack, abs=1e-3)
    # the slack no input can change leaves the rest of the plan alone: J is the
    # agent-free optimum's
    free = solve_mpc(cfg, x0, Y, np.zeros_like(present), C, goal)
    assert free.status is Status.SOLVED and free.slack == 0.0
    assert r.cost == pytest.approx(free.cost, rel=1e-3)
    # hard regions: the same problem is infeasible
    hard = dataclasses.replace(cfg, slack=False)
    h = IpoptMPC(hard, T, T, 1).solve(x0, Y, present, C, goal, u0, _rollout(cfg, x0, u0))
    assert h.outcome is Status.INFEASIBLE and h.duals is None


def test_status_mapping_and_the_shift_of_the_multipliers():
    assert ipopt_status("Solve_Succeeded") is Status.SOLVED
    assert ipopt_status("Solved_To_Acceptable_Level") is Status.SOLVED
    assert ipopt_status("Infeasible_Problem_Detected") is Status.INFEASIBLE
    assert ipopt_status("Maximum_Iterations_Exceeded") is Status.SOLVER_ERROR
    assert ipopt_status("Restoration_Failed") is Status.SOLVER_ERROR
    samples = dataclasses.replace(SOFT, safety="samples")
    old, new = nlp_layout(samples, 4, 2, 3), nlp_layout(samples, 3, 2, 3)
    # each multiplier holds its block's number * 100 + stage * 10 + column
    blocks = [old.w_blocks(), old.g_blocks()]
    vecs = [
        np.concatenate(
            [
                (100 * i + 10 * np.arange(k)[:, None] + np.arange(w)[None]).ravel()
                for i, (k, w, _) in enumerate(bl)
            ]
        ).astype(float)
        for bl in blocks
    ]
    d = shift_duals(IpoptDuals(old, *vecs), new)
    assert d.layout == new and len(d.lam_w) == new.n_w and len(d.lam_g) == new.n_g
    u = d.lam_w[:6].reshape(3, 2)
    np.testing.assert_array_equal(u, 10 * np.arange(1, 4)[:, None] + np.arange(2))
    s = d.lam_w[6 + 12 :].reshape(2, 3)
    np.testing.assert_array_equal(s[0], 200 + 10 + np.arange(3))  # stage 1 -> 0
    np.testing.assert_array_equal(s[1], 0)  # a region step the old solve did not have
    goal = d.lam_g[-new.goal_rows :]
    np.testing.assert_array_equal(goal, 300 + np.arange(new.goal_rows))  # kept as it was
    assert shift_duals(d, new) is d
    # at M = 1 the terminal polygon is data (as in the SQP): no goal rows
    assert nlp_layout(SOFT, 1, 1, 3).goal_rows == 0
    # continuous safety: a θ block (the separating directions) after the slacks, and the
    # intervals' start rows after the end rows, both shifted stage by stage
    old, new = nlp_layout(SOFT, 4, 2, 3), nlp_layout(SOFT, 3, 2, 3)
    assert old.swept and old.n_w == 6 * 4 + 2 * 6 and old.n_g == 16 + 6 + 6 + old.goal_rows
    vecs = [
        np.concatenate(
            [
                (100 * i + 10 * np.arange(k)[:, None] + np.arange(w)[None]).ravel()
                for i, (k, w, _) in enumerate(bl)
            ]
        ).astype(float)
        for bl in (old.w_blocks(), old.g_blocks())
    ]
    d = shift_duals(IpoptDuals(old, *vecs), new)
    th = d.lam_w[6 * 3 + 6 :].reshape(2, 3)
    np.testing.assert_array_equal(th[0], 300 + 10 + np.arange(3))
    starts = d.lam_g[12 + 6 : 12 + 12].reshape(2, 3)
    np.testing.assert_array_equal(starts[0], 200 + 10 + np.arange(3))


T = 8
CFG = MPCConfig(max_iter=30, dt=0.25, eps=0.5, slack=True, rho=1e4)
REALTIME_KEYS = dict(rti=True, shared_cold_start=True, adaptive_penalty=True, soc_steps=3)
X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])


def _episodes(B, seed=0):
    """B recordings of 2 agents crossing the robot's path near the middle (t0 = 2): the
    regions are active (the robot keeps exactly ε + C from the predictions)."""
    rng = np.random.default_rng(seed)
    S = 2 + T + 1
    pos = np.zeros((B, S, 2, 2), np.float32)
    for b in range(B):
        for j in range(2):
            side = 1 if j else -1
            p0 = np.array([rng.uniform(-1.5, 1.5), side * rng.uniform(1.0, 2.0)])
            v = np.array([rng.uniform(-0.2, 0.2), -side * rng.uniform(0.6, 1.2)])
            pos[b, :, j] = p0 + (np.arange(S)[:, None] - 2) * CFG.dt * v
    return Trajectories(pos, dt=CFG.dt, t0=2)


def _setup(B):
    ep = _episodes(B)
    table = table_from_scores(np.full((50, T, T), 0.3), 0.5, T)
    return ep, table, Predictions.of(ConstantVelocity(), ep, T, table.H)


def test_the_ipopt_planner_runs_the_runners_episodes_and_costs_agree():
    ep, table, pred = _setup(3)
    SOLVERS.clear()  # the process's kept solvers: this run builds them
    planner = IpoptPlanner(CFG)
    solvers = planner.solvers
    r = run_episodes(planner, None, table, ep, X0, GOAL, predictions=pred)
    assert solvers.built == T  # one NLP per shape (M, n_r, N)
    assert r.mode == "closed" and r.x.shape == (3, T + 1, 4) and r.status.shape == (3, T)
    assert (r.status == Status.SOLVED.value).all() and not r.fallback.any()
    assert (r.iterations > 0).all() and (r.qp_iterations == 0).all()
    assert (r.solve_time_s > 0).all()
    assert r.iterations[:, 1:].mean() < r.iterations[:, 0].mean()  # warm steps are cheap
    for b in range(3):
        np.testing.assert_allclose(_rollout(CFG, X0, r.u[b]), r.x[b], atol=1e-4)
    assert r.goal_reached.all()
    # regions active: the robot rides them, between the samples too (continuous safety)
    assert np.all(r.margin_cont >= 0.3 - 1e-3) and np.any(r.margin_cont < 0.31)
    # the studies' SQP (real-time iterations, the shared cold start, the goal's exact
    # penalty) on the same episodes: here, with Δ = 0.25 s and walkers crossing mid-path,
    # its shared-normal rows cost up to 6 % more than Ipopt's exact intervals (measured
    # 3-6 %; on scenario 1's Δ = 1/8 s the two agree to 0.1 % on average, docs/mpc.md);
    # the sample-time planners agree within 3 %
    fast = MPCConfig.realtime(**{**dataclasses.asdict(CFG), **REALTIME_KEYS})
    sqp = run_episodes(fast, None, table, ep, X0, GOAL, predictions=pred)
    np.testing.assert_allclose(sqp.cost, r.cost, rtol=0.07)
    assert (sqp.cost >= r.cost - 1e-6).mean() >= 2 / 3  # Ipopt's exact form is the looser
    samples = dataclasses.replace(CFG, safety="samples")
    r_s = run_episodes(IpoptPlanner(samples), None, table, ep, X0, GOAL, predictions=pred)
    sqp_s = run_episodes(samples, None, table, ep, X0, GOAL, predictions=pred)
    np.testing.assert_allclose(r_s.cost, sqp_s.cost, rtol=0.03)
    # the same solvers again: nothing new is built, the same episodes come back
    again = run_episodes(planner, None, table, ep, X0, GOAL, predictions=pred)
    assert solvers.built == T
    np.testing.assert_allclose(again.x, r.x, atol=1e-9)
