"""The Ipopt reference through the planner protocol gives the episodes of the separate
loop it replaced (``episodes.reference.ipopt_closed_loop``, deleted after this check):
states to 1e-6, statuses and fallbacks equal, Ipopt's iteration counts within 10 % (or
2) of each solve's: the same solutions, found by builds of Ipopt that take a step or two
more or less (CasADi 3.8.2 takes 36 iterations where the pinned run took 38, with states
equal to 1e-14). The old loop's episodes are pinned in tests/data/ipopt_closed_loop.npz
(written by it, on the cases below)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip(
    "casadi", reason='CasADi is not installed (it comes with pip install -e ".[test]")'
)

from cpjax.conformal import table_from_scores  # noqa: E402
from cpjax.data import Trajectories  # noqa: E402
from cpjax.episodes import Predictions, braking, run_episodes  # noqa: E402
from cpjax.episodes.metrics import summarize  # noqa: E402
from cpjax.episodes.planners.ipopt import IpoptPlanner  # noqa: E402
from cpjax.planning import MPCConfig, Status  # noqa: E402
from cpjax.predictors import ConstantVelocity  # noqa: E402

PINNED = Path(__file__).parent / "data" / "ipopt_closed_loop.npz"
T = 8
CFG = MPCConfig(max_iter=30, dt=0.25, eps=0.5, slack=True, rho=1e4)
X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])
FIELDS = ("x", "u", "status", "iterations", "slack", "fallback", "cost")


def _episodes(B, seed=0):
    """B recordings of 2 agents crossing the robot's path near the middle (t0 = 2)."""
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


def cases():
    """name -> (cfg, table, episodes, x0, predictions): the continuous and the
    sample-time NLP, and a first step no region can be kept at (fallbacks)."""
    ep = _episodes(3)
    table = table_from_scores(np.full((50, T, T), 0.3), 0.5, T)
    pred = Predictions.of(ConstantVelocity(), ep, T, table.H)
    C = table.C.copy()
    C[0] = np.inf
    blocked = dataclasses.replace(table, C=C)
    x1 = np.array([-3.0, 0.0, 0.0, 1.0])
    return {
        "continuous": (CFG, table, ep, X0, pred),
        "samples": (dataclasses.replace(CFG, safety="samples"), table, ep, X0, pred),
        "fallback": (CFG, blocked, ep, x1, pred),
    }


def protocol_run(name):
    cfg, table, ep, x0, pred = cases()[name]
    return run_episodes(IpoptPlanner(cfg), None, table, ep, x0, GOAL, predictions=pred)


@pytest.mark.parametrize("name", ["continuous", "samples", "fallback"])
def test_the_protocol_planner_gives_the_old_loops_episodes(name):
    old = np.load(PINNED)
    r = protocol_run(name)
    np.testing.assert_array_equal(r.status, old[f"{name}.status"])
    np.testing.assert_array_equal(r.fallback, old[f"{name}.fallback"])
    np.testing.assert_allclose(r.iterations, old[f"{name}.iterations"], rtol=0.1, atol=2)
    np.testing.assert_allclose(r.x, old[f"{name}.x"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(r.u, old[f"{name}.u"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(r.slack, old[f"{name}.slack"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(r.cost, old[f"{name}.cost"], rtol=1e-6)
    assert r.planner == "ipopt" and r.safety == cases()[name][0].safety
    if name == "fallback":  # the first step cannot keep an infinite region: braking
        assert (r.status[:, 0] == Status.INFEASIBLE.value).all()
        assert r.fallback[:, 0].all() and not r.fallback[:, 1:].any()
        np.testing.assert_allclose(r.u[:, 0], np.tile(braking(CFG, T, 1.0)[0], (3, 1)))
    else:
        assert (r.status == Status.SOLVED.value).all() and r.goal_reached.all()
        m = summarize(r, cases()[name][1])
        assert m.verdict.premises["slack_known"] == 0


def test_the_open_loop_solves_once_and_applies_the_plan_whole():
    cfg, table, ep, x0, pred = cases()["continuous"]
    r = run_episodes(IpoptPlanner(cfg), None, table, ep, x0, GOAL, predictions=pred, mode="open")
    assert r.status.shape == (3, 1) and (r.status == Status.SOLVED.value).all()
    assert r.goal_reached.all() and np.all(r.margin_cont >= -1e-6)
    closed = protocol_run("continuous")
    assert (closed.cost <= r.cost + 1e-6).mean() >= 2 / 3  # re-planning is the cheaper


def test_chunks_on_two_processes_give_the_one_process_episodes():
    cfg, table, ep, x0, pred = cases()["continuous"]
    one = protocol_run("continuous")
    two = run_episodes(
        IpoptPlanner(cfg), None, table, ep, x0, GOAL, predictions=pred, processes=2, chunk=2
    )
    np.testing.assert_array_equal(two.status, one.status)
    np.testing.assert_array_equal(two.iterations, one.iterations)
    np.testing.assert_allclose(two.x, one.x, atol=1e-9)


def test_a_receding_horizon_longer_than_the_mission_is_the_shrinking_one():
    cfg, table, ep, x0, pred = cases()["continuous"]
    one = protocol_run("continuous")
    long = run_episodes(IpoptPlanner(cfg, horizon=T), None, table, ep, x0, GOAL, predictions=pred)
    np.testing.assert_array_equal(long.status, one.status)
    np.testing.assert_allclose(long.x, one.x, atol=1e-6)


def test_the_receding_horizon_plans_h_steps_and_another_path():
    cfg, _, ep, x0, _ = cases()["continuous"]
    cfg = dataclasses.replace(cfg, goal_mode="cost")
    h = 4
    table = table_from_scores(np.full((50, T, h), 0.3), 0.5, T)
    pred = Predictions.of(ConstantVelocity(), ep, T, h)
    planner = IpoptPlanner(cfg, horizon=h, tol=1e-7)  # its own solvers (keyed by options)
    ip = run_episodes(planner, None, table, ep, x0, GOAL, predictions=pred)
    assert (ip.status == Status.SOLVED.value).all() and np.all(ip.margin_cont >= -1e-6)
    N = ep.num_agents
    # every step's NLP has min(h, T − t) stages and as many region steps
    assert sorted(planner.solvers._mpcs) == sorted({(min(h, T - t),) * 2 + (N,) for t in range(T)})
    full = run_episodes(IpoptPlanner(cfg), None, table, ep, x0, GOAL, predictions=pred)
    assert np.abs(full.x - ip.x).max() > 0.05  # a 4-step horizon plans another path
    with pytest.raises(ValueError, match="IpoptPlanner.horizon"):
        IpoptPlanner(cfg, horizon=0)
