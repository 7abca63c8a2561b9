"""The goal as a cost on the plan's positions too (MPCConfig.w_goal_path, the
conformal-MPC peers' stage cost): J gains w_goal_path Σ_{k<M} ‖p_k − g‖² in the QP's
form, the SQP's merit, the batch planner's judge and the Ipopt reference alike; 0 (the
default) leaves every QP and cell id as before."""

import dataclasses

import numpy as np
import pytest

from cpjax.planning import MPCConfig, Status, objective, solve_mpc
from cpjax.planning.backends import CondensedBackend
from cpjax.planning.config import LATER_FIELDS
from cpjax.planning.feasibility import violations
from cpjax.planning.qp.layout import qp_structure
from cpjax.planning.sqp import MPCProblem, solve_mpc_batch

CFG = MPCConfig(
    dt=0.25, eps=0.3, slack=True, rho=1e4, max_iter=60, goal_mode="cost", v_max=2.0, a_max=4.0
)
PATH = dataclasses.replace(CFG, w_goal_path=1.0)


def _loop_cost(cfg, xs, us, goal):
    """J by a Python loop over the plan's steps (xs f[M+1, 4], x_0 first)."""
    M = len(us)
    J = 0.0
    for k in range(1, M + 1):
        J += cfg.w_v * xs[k, 3] ** 2
        miss = (xs[k, 0] - goal[0]) ** 2 + (xs[k, 1] - goal[1]) ** 2
        J += (cfg.w_goal if k == M else cfg.w_goal_path) * miss
    for k in range(M):
        J += cfg.w_u * (us[k, 0] ** 2 + us[k, 1] ** 2)
    return J


def test_the_config_checks_the_weight_and_ids_keep_the_old_fields():
    with pytest.raises(ValueError, match="w_goal_path"):
        MPCConfig(w_goal_path=-1.0, goal_mode="cost")
    with pytest.raises(ValueError, match="needs goal_mode = 'cost'"):
        MPCConfig(w_goal_path=1.0)  # a terminal goal
    assert "w_goal_path" not in CFG.to_dict()  # runs before the field keep their ids
    assert CFG.to_dict() == {
        k: v for k, v in dataclasses.asdict(CFG).items() if k not in LATER_FIELDS
    }
    assert PATH.to_dict()["w_goal_path"] == 1.0


@pytest.mark.parametrize("cfg", [CFG, PATH], ids=["last", "path"])
def test_the_qp_form_and_the_cost_are_a_loops_cost(cfg):
    rng = np.random.default_rng(1)
    M, goal = 7, np.array([1.5, -0.7])
    st = qp_structure(M, 0, 0, False, 0, False)
    xs = rng.normal(size=(M + 1, 4))
    us = rng.normal(size=(M, 2))
    want = _loop_cost(cfg, xs, us, goal)
    assert objective.plan_cost(cfg, xs, us, goal) == pytest.approx(want, rel=1e-12)
    # the QP's ½ zᵀ diag(P) z + qᵀ z + const around ū = 0 is J plus the proximal w_p Σ u²
    P, q = objective.qp_cost_terms(cfg, st, np.zeros((M, 2)), goal)
    z = np.zeros(st.n)
    for k in range(1, M + 1):
        z[st.xi(k, np.arange(4))] = xs[k]
    for k in range(M):
        z[st.ui(k, np.arange(2))] = us[k]
    qp = 0.5 * z @ (P * z) + q @ z + objective.cost_constant(cfg, goal, M)
    prox = float(np.sum(objective.prox_weights(cfg) * us**2))
    assert qp == pytest.approx(want + prox, rel=1e-12)


def _goal_taken(T=10):
    """From rest at (−2, 0) towards a goal at (0, 0) that an agent reaches at the plan's
    6th step and stands on: the plan's end must keep away from the goal, its first steps
    need not."""
    x0, goal = np.array([-2.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0])
    Y = np.tile(np.array([[[6.0, 6.0]]]), (T, 1, 1))
    Y[5:] = goal
    return x0, goal, Y, np.ones((T, 1), bool), np.full(T, 0.2)


def test_the_path_cost_pulls_the_plans_first_steps_to_the_goal():
    x0, goal, Y, present, C = _goal_taken()
    last = solve_mpc(CFG, x0, Y, present, C, goal)
    path = solve_mpc(PATH, x0, Y, present, C, goal)
    for r in (last, path):
        assert r.status in (Status.SOLVED, Status.MAX_ITER)
        reg, _ = violations(CFG, r.x, Y, present, CFG.eps + CFG.L * C, goal, False)
        assert reg.max() < 1e-3  # both keep every region: the goal is the cost's to trade
    d_last = np.linalg.norm(last.x[1:6, :2] - goal, axis=1)
    d_path = np.linalg.norm(path.x[1:6, :2] - goal, axis=1)
    assert d_path.sum() < d_last.sum() - 0.3
    # the cost each reports is the loop's J of its own plan
    assert path.cost == pytest.approx(_loop_cost(PATH, path.x, path.u, goal), rel=1e-6)
    # the batched SQP on arrays (its own judge of J) plans the same
    b = solve_mpc_batch(PATH, [MPCProblem(x0, Y, present, C, goal)], [CondensedBackend()])
    assert b[0].cost == pytest.approx(path.cost, rel=1e-3)
    assert b[0].cost == pytest.approx(_loop_cost(PATH, b[0].x, b[0].u, goal), rel=1e-6)


def test_the_ipopt_reference_prices_the_same_path_cost():
    pytest.importorskip("casadi")
    from cpjax.planning.dynamics import Bicycle
    from cpjax.planning.reference_ipopt import IpoptMPC
    from cpjax.planning.sqp import initial_inputs

    T = 10
    cfg = dataclasses.replace(PATH, safety="samples")
    x0, goal, Y, present, C = _goal_taken(T)
    s = solve_mpc(cfg, x0, Y, present, C, goal)
    u0 = initial_inputs(cfg, x0, goal, T)
    xs0 = np.asarray(Bicycle(cfg.dt, cfg.length).rollout(x0, u0), np.float64)
    r = IpoptMPC(cfg, T, T, 1).solve(x0, Y, present, C, goal, u0, xs0)
    assert r.outcome is Status.SOLVED
    assert r.cost == pytest.approx(_loop_cost(cfg, r.x, r.u, goal), rel=1e-6)
    # two solvers of the same problem agree on its cost
    assert s.cost == pytest.approx(r.cost, rel=0.01)


def test_the_qp_form_of_a_batch_with_its_own_goals_is_each_problems():
    """Leading batch axes: three problems with three goals, each's P, q and constant
    those of the problem alone (the goal of one must not leak into another's)."""
    M = 5
    st = qp_structure(M, 0, 0, False, 0, False)
    goals = np.array([[1.0, -2.0], [0.0, 3.0], [-4.0, 0.5]])
    us = np.random.default_rng(2).normal(size=(3, M, 2))
    P, q = objective.qp_cost_terms(PATH, st, us, goals)
    for b in range(3):
        Pb, qb = objective.qp_cost_terms(PATH, st, us[b], goals[b])
        np.testing.assert_array_equal(P[b], Pb)
        np.testing.assert_array_equal(q[b], qb)
        k = np.arange(1, M)
        np.testing.assert_array_equal(q[b, st.xi(k, 1)], -2 * PATH.w_goal_path * goals[b, 1])


@pytest.mark.parametrize("cfg", [CFG, PATH], ids=["last", "path"])
def test_the_sampling_planners_costs_are_a_loops(cfg):
    from cpjax.episodes.planners import SamplingPlanner

    rng = np.random.default_rng(4)
    b, K, M = 2, 3, 6
    xs = rng.normal(size=(b, K, M + 1, 4))
    u = rng.normal(size=(b, K, M, 2))
    goal = rng.normal(size=(b, 2))
    J = SamplingPlanner(cfg).costs(xs, u, goal)
    for i in range(b):
        for j in range(K):
            assert J[i, j] == pytest.approx(_loop_cost(cfg, xs[i, j], u[i, j], goal[i]), rel=1e-12)
