"""The κ-decaying slack price (MPCConfig.slack_decay): region slack at the plan's step k
priced ρ·decay^(k−1) in the QP's costs, the SQP's merit and the Ipopt reference; one
price (1, the default) leaves every QP, merit and cell id as before."""

import dataclasses

import numpy as np
import pytest

from cpjax.planning import MPCConfig, Status, objective, solve_mpc
from cpjax.planning.config import LATER_FIELDS
from cpjax.planning.feasibility import violations
from cpjax.planning.qp.layout import qp_structure

CFG = MPCConfig(
    dt=0.25, eps=0.3, slack=True, rho=1e4, max_iter=60, goal_mode="cost", v_max=2.0, a_max=4.0
)


def _blocked(T=10):
    """From rest at (−2, 0) towards (2.5, 0) (a goal cost): one agent stands on the
    straight path at (0.8, 0), its radius growing with the step, so that keeping every
    region means stopping short of it, while the first steps' regions are easy to keep."""
    x0, goal = np.array([-2.0, 0.0, 0.0, 0.0]), np.array([2.5, 0.0])
    Y = np.tile(np.array([[[0.8, 0.0]]]), (T, 1, 1))
    C = 0.25 * np.arange(1, T + 1)
    return x0, goal, Y, np.ones((T, 1), bool), C


def test_the_config_refuses_a_decay_outside_0_1_and_ids_keep_the_old_fields():
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="slack_decay must be in"):
            MPCConfig(slack_decay=bad)
    one = MPCConfig(slack=True)
    assert "slack_decay" not in one.to_dict()  # the ids of runs before the field stay
    assert one.to_dict() == {
        k: v for k, v in dataclasses.asdict(one).items() if k not in LATER_FIELDS
    }
    assert MPCConfig(slack_decay=0.5).to_dict()["slack_decay"] == 0.5


@pytest.mark.parametrize("swept", [False, True])
def test_the_qp_prices_each_slack_at_rho_times_its_steps_weight(swept):
    # a loop over the layout's own index function, not the vectorised fill
    cfg = dataclasses.replace(CFG, slack_decay=0.5)
    st = qp_structure(6, 4, 3, True, 0, swept)
    _, q = objective.qp_cost_terms(cfg, st, np.zeros((6, 2)), np.zeros(2))
    for k in range(1, 5):
        for j in range(3):
            assert q[st.si(k, j)] == cfg.rho * 0.5 ** (k - 1)
            if swept:
                assert q[st.si_start(k, j)] == cfg.rho * 0.5 ** (k - 1)
    # one price: exactly ρ everywhere (as before the field); hard regions: one price too
    _, q1 = objective.qp_cost_terms(CFG, st, np.zeros((6, 2)), np.zeros(2))
    assert np.all(q1[st.n_x + st.n_u :] == CFG.rho)
    hard = dataclasses.replace(cfg, slack=False)
    assert np.all(objective.region_weights(hard, 4) == 1.0)


def test_weighted_misses_are_a_loops():
    cfg = dataclasses.replace(CFG, slack_decay=0.3)
    rng = np.random.default_rng(0)
    reg = np.maximum(rng.normal(size=(2, 5, 3)), 0.0)
    got = objective.weighted_misses(cfg, reg, 0.1).sum(axis=(1, 2))
    for b in range(2):
        want = sum(0.3**k * max(reg[b, k, j] - 0.1, 0.0) for k in range(5) for j in range(3))
        assert got[b] == pytest.approx(want, rel=1e-12)


def test_far_regions_yield_to_the_goal_and_the_first_steps_keep_theirs():
    x0, goal, Y, present, C = _blocked()
    one = solve_mpc(CFG, x0, Y, present, C, goal)
    dec = solve_mpc(dataclasses.replace(CFG, slack_decay=0.05), x0, Y, present, C, goal)
    assert one.status in (Status.SOLVED, Status.MAX_ITER)
    assert dec.status in (Status.SOLVED, Status.MAX_ITER)
    radius = CFG.eps + CFG.L * C
    reg_one, _ = violations(CFG, one.x, Y, present, radius, goal, False)
    reg_dec, _ = violations(CFG, dec.x, Y, present, radius, goal, False)
    # one price: the robot keeps (almost) every region and stops short of the agent
    assert reg_one.sum() < 1e-2
    # decayed: it drives on into the far regions (cheap) and ends nearer the goal ...
    assert reg_dec[5:].sum() > 0.1
    d_one = np.linalg.norm(one.x[-1, :2] - goal)
    d_dec = np.linalg.norm(dec.x[-1, :2] - goal)
    assert d_dec < d_one - 0.1
    # ... while the first steps' regions, priced near ρ, are kept
    assert reg_dec[:2].max() < 1e-3


def test_the_ipopt_reference_prices_the_same_decayed_slack():
    pytest.importorskip("casadi")
    from cpjax.planning.dynamics import Bicycle
    from cpjax.planning.reference_ipopt import IpoptMPC
    from cpjax.planning.sqp import initial_inputs

    T = 10
    cfg = dataclasses.replace(CFG, slack_decay=0.05, safety="samples")
    x0, goal, Y, present, C = _blocked(T)
    s = solve_mpc(cfg, x0, Y, present, C, goal)
    u0 = initial_inputs(cfg, x0, goal, T)
    xs0 = np.asarray(Bicycle(cfg.dt, cfg.length).rollout(x0, u0), np.float64)
    r = IpoptMPC(cfg, T, T, 1).solve(x0, Y, present, C, goal, u0, xs0)
    assert r.outcome is Status.SOLVED
    # its objective is J + ρ Σ_k w_k Σ_j s_kj (the slacks indexed [N, n_r] or [n_r, N])
    w = objective.region_weights(cfg, T)
    s_kj = r.s if r.s.shape == (T, 1) else r.s.T
    priced = r.cost + cfg.rho * float((s_kj * w[:, None]).sum())
    assert r.objective == pytest.approx(priced, rel=1e-6)
    # the SQP and Ipopt, two solvers of the same decayed problem, agree on its merit
    radius = cfg.eps + cfg.L * C
    merit = []
    for x, cost in ((s.x, s.cost), (r.x, r.cost)):
        reg, _ = violations(cfg, x, Y, present, radius, goal, False)
        merit.append(cost + cfg.rho * float((reg * w[:, None]).sum()))
    assert merit[0] == pytest.approx(merit[1], rel=0.01)
