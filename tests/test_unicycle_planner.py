"""The SQP planning for the peers' unicycle (MPCConfig.model = "unicycle", issue #28):
its model against the peers' loop and finite differences, the SQP against Ipopt on the
same problem, the robot turning in place where the bicycle cannot, the reach screen's
first step, the speed guard on commands, the runner's plant, and the crowds config."""

import dataclasses

import numpy as np
import pytest

from cpjax.data.crowds import CrowdProtocol
from cpjax.episodes.planners import SQPPlanner
from cpjax.episodes.planners.base import PlanReport, PlanSpec, Step, checked_plan
from cpjax.episodes.plant import PLANTS
from cpjax.episodes.unicycle import Unicycle as PeersUnicycle
from cpjax.episodes.unicycle import UnicyclePlant, pose_state
from cpjax.planning import MPCConfig, Status, dynamics, solve_mpc
from cpjax.planning.screen import reachable_agents
from cpjax.types import Mode

P = CrowdProtocol()
UNI = MPCConfig(
    model="unicycle", dt=0.4, phi_max=0.7, v_min=-0.8, v_max=0.8, a_max=4.0,
    eps=0.5, slack=True, rho=1e4, max_iter=60, goal_mode="cost", w_goal=10.0,
)  # fmt: skip


def test_the_model_is_the_peers_loop_with_the_inputs_in_the_planners_order():
    rng = np.random.default_rng(1)
    B, M = 4, 25
    pose = np.column_stack([rng.uniform(-5, 5, (B, 2)), rng.uniform(-np.pi, np.pi, B)])
    v = rng.uniform(-0.8, 0.8, (B, M))
    w = rng.uniform(-0.7, 0.7, (B, M))
    peers = UnicyclePlant(PeersUnicycle.of(P)).rollout(pose_state(pose), np.stack([v, w], -1))
    ours = PLANTS.get(UNI).rollout(pose_state(pose), np.stack([w, v], -1))
    np.testing.assert_array_equal(ours, peers)  # within the limits: the same float32 steps
    # the speed is the last command, and the speeds the guard reads are the commands
    np.testing.assert_allclose(ours[:, 1:, 3], v, atol=1e-6)
    np.testing.assert_array_equal(dynamics.speeds(UNI, np.zeros(B), np.stack([w, v], -1)), v)


def test_its_jacobians_are_finite_differences():
    model = dynamics.Unicycle(0.4)
    x = np.array([1.0, -2.0, 0.7, 0.3])
    u = np.array([0.2, 0.5])
    A, B = (np.asarray(a, np.float64) for a in model.jacobians(x, u))
    h = 1e-3

    def f(x, u):
        return np.asarray(model.step(np.asarray(x, np.float32), np.asarray(u, np.float32)))

    for i in range(4):
        e = np.zeros(4)
        e[i] = h
        np.testing.assert_allclose(A[:, i], (f(x + e, u) - f(x - e, u)) / (2 * h), atol=2e-3)
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        np.testing.assert_allclose(B[:, i], (f(x, u + e) - f(x, u - e)) / (2 * h), atol=2e-3)
    assert A[3].tolist() == [0.0, 0.0, 0.0, 0.0]  # v' = v_cmd: the old speed is gone


def test_the_unicycle_turns_in_place_where_the_bicycle_cannot():
    # at rest, facing away from a goal 2 m behind: the unicycle turns on the spot and
    # drives there; the bicycle at rest has no steering authority until it moves
    x0, goal = np.array([0.0, 0.0, 0.0, 0.0]), np.array([-2.0, 0.0])
    Y, present, C = np.zeros((10, 1, 2)), np.zeros((10, 1), bool), np.zeros(10)
    s = solve_mpc(UNI, x0, Y, present, C, goal)
    assert s.status in (Status.SOLVED, Status.MAX_ITER)
    assert np.linalg.norm(s.x[-1, :2] - goal) < 0.3
    assert np.all(np.abs(s.u[:, 0]) <= UNI.phi_max + 1e-9)
    assert np.all(np.abs(s.u[:, 1]) <= UNI.v_max + 1e-9)
    # its states are the unicycle's rollout of its inputs
    roll = PLANTS.get(UNI).rollout(x0[None], s.u[None])[0]
    np.testing.assert_allclose(s.x, roll, atol=1e-4)


def test_the_sqp_and_ipopt_agree_on_a_unicycle_crossing():
    pytest.importorskip("casadi")
    from cpjax.planning.reference_ipopt import IpoptMPC
    from cpjax.planning.sqp import initial_inputs

    T = 12
    cfg = dataclasses.replace(UNI, safety="samples")
    x0, goal = np.array([-3.0, 0.0, 0.0, 0.0]), np.array([3.0, 0.0])
    # one agent standing on the straight path
    Y = np.tile(np.array([[[0.0, 0.1]]]), (T, 1, 1))
    present, C = np.ones((T, 1), bool), np.full(T, 0.3)
    s = solve_mpc(cfg, x0, Y, present, C, goal)
    u0 = initial_inputs(cfg, x0, goal, T)
    assert np.all(np.abs(u0[:, 1]) <= cfg.v_max) and np.all(u0[:, 0] == 0)
    xs0 = PLANTS.get(cfg).rollout(x0[None], u0[None])[0]
    r = IpoptMPC(cfg, T, T, 1).solve(x0, Y, present, C, goal, u0, xs0)
    assert s.status in (Status.SOLVED, Status.MAX_ITER) and r.outcome is Status.SOLVED
    # Ipopt's states are the unicycle's (its own CasADi model of it)
    roll = PLANTS.get(cfg).rollout(x0[None], r.u[None])[0]
    np.testing.assert_allclose(r.x, roll, atol=1e-3)
    # both go around the agent, at the same cost (a detour left or right ties)
    d = np.linalg.norm(s.x[1:, :2] - Y[:, 0], axis=1)
    assert d.min() >= cfg.eps + C[0] - 1e-3
    assert s.cost == pytest.approx(r.cost, rel=0.02)


def test_the_screen_reaches_a_full_first_step_for_the_unicycle():
    # at rest: the bicycle's first step is fixed (0 m), the unicycle's may be v̄·Δ
    x0 = np.array([[0.0, 0.0, 0.0, 0.0]])
    Y = np.zeros((1, 1, 1, 2))
    Y[0, 0, 0] = (0.6 + 0.3, 0.0)  # radius 0.6 + margin 0 + 0.3 m: within 0.32 m of reach
    args = (x0, Y, np.ones((1, 1, 1), bool), np.array([[0.6]]), None, 0.4, 0.8)
    bicycle = reachable_agents(*args, margin=0.0)
    v1 = dynamics.first_step_reach(UNI, x0[:, 3])
    unicycle = reachable_agents(*args, margin=0.0, first_speed=v1)
    assert not bicycle[0, 0] and unicycle[0, 0]
    # and the unicycle's plan does reach it: full speed straight for one step
    p1 = PLANTS.get(UNI).rollout(x0, np.array([[[0.0, 0.8]]]))[0, 1, :2]
    assert np.linalg.norm(p1 - Y[0, 0, 0]) < 0.6


def _step(x, B=1):
    n_r, N = 3, 1
    return Step(
        t=0, M=3, x=x, goal=np.zeros((B, 2)), Y=np.zeros((B, n_r, N, 2)),
        C=np.zeros((B, n_r)), present=np.zeros((B, N), bool),
        observed=np.full((B, N, 2), np.nan), history=np.zeros((B, 1, N, 2), np.float32),
        history_valid=np.zeros((B, 1, N), bool),
    )  # fmt: skip


class _Fixed:
    """A planner that returns one input: (ω, v_cmd)."""

    def __init__(self, cfg, u):
        self.cfg, self.u, self.name = cfg, np.asarray(u, np.float64), "fixed"

    def init(self, B, x0, goal, T, spec):
        return None

    def plan(self, state, step):
        B = step.B
        return np.tile(self.u, (B, 1)), state, PlanReport.make(B)


def test_the_speed_guard_reads_the_unicycles_commands():
    spec = PlanSpec(mode=Mode.CLOSED, T=3, H=3, N=1, dt=0.4)
    x = np.array([[0.0, 0.0, 0.0, 0.7]])
    ok = checked_plan(_Fixed(UNI, [0.3, 0.8]), None, _step(x), spec)
    assert not ok[3][0]  # a full-speed command from 0.7 m/s is a valid unicycle input
    bad = checked_plan(_Fixed(UNI, [0.3, 0.9]), None, _step(x), spec)
    assert bad[3][0] and bad[2].status[0] == Status.INVALID.value
    np.testing.assert_array_equal(np.ravel(bad[0][0]), [0.0, 0.0])  # the unicycle's braking: stop
    # read as the bicycle's acceleration, 0.8 would have driven 0.7 m/s to 1.02 m/s
    bike = dataclasses.replace(UNI, model="bicycle")
    assert checked_plan(_Fixed(bike, [0.3, 0.8]), None, _step(x), spec)[3][0]


def test_bad_model_names_and_bicycle_only_planners_are_refused():
    with pytest.raises(ValueError, match="model must be 'bicycle' or 'unicycle'"):
        MPCConfig(model="car")
    from cpjax.episodes.planners import CBFPlanner, SamplingPlanner

    with pytest.raises(ValueError, match="steers the bicycle"):
        SamplingPlanner(UNI)
    with pytest.raises(ValueError, match="steers the bicycle"):
        CBFPlanner(UNI)
    assert "model" not in MPCConfig().to_dict() and UNI.to_dict()["model"] == "unicycle"


def test_the_crowds_config_keeps_old_ids_for_the_bicycle_and_names_the_unicycle():
    from cpjax.episodes.crowd_runs import crowd_mpc
    from cpjax.studies.config import CrowdsConfig
    from cpjax.studies.crowds import cell_fields

    assert "robot" not in cell_fields(CrowdsConfig(forecasts="x"), "protocol")
    assert cell_fields(CrowdsConfig(forecasts="x", robot="unicycle"), "protocol")["robot"] == (
        "unicycle"
    )
    with pytest.raises(ValueError, match="robot"):
        CrowdsConfig(forecasts="x", robot="car")  # type: ignore[arg-type]
    box = (-10.0, 10.0, -10.0, 10.0)
    m = crowd_mpc(CrowdsConfig().mpc, P, box, "unicycle")
    assert m.model == "unicycle" and m.phi_max == P.w_max and m.v_max == P.v_max
    b = crowd_mpc(CrowdsConfig().mpc, P, box)
    assert b.model == "bicycle" and b.phi_max < np.pi / 2


def test_a_closed_loop_of_the_unicycle_drives_its_plans():
    from cpjax.conformal import table_from_scores
    from cpjax.data import Trajectories
    from cpjax.episodes import Predictions, run_episodes
    from cpjax.predictors import ConstantVelocity

    rng = np.random.default_rng(3)
    T, H, B, t0 = 8, 4, 3, 2
    S = t0 + T + H + 1
    pos = np.zeros((B, S, 1, 2), np.float32)
    pos[:, :, 0, 0] = 30.0  # one far agent, standing
    agents = Trajectories(pos=pos, valid=np.ones((B, S, 1), bool), dt=0.4, t0=t0)
    table = table_from_scores(rng.uniform(0, 0.1, (200, T, H)), 0.5, T)
    x0 = pose_state(np.column_stack([np.zeros(B), np.zeros(B), np.full(B, np.pi)]))
    goal = np.tile([2.0, 1.0], (B, 1))
    cfg = dataclasses.replace(UNI, box=(-50.0, 50.0, -50.0, 50.0))
    preds = Predictions.of(ConstantVelocity(), agents, T, H)
    r = run_episodes(
        SQPPlanner(cfg, solver="osqp", horizon=4), None, table, agents, x0, goal,
        mode="closed", predictions=preds, solver="osqp",
    )  # fmt: skip
    # the executed states are the peers' plant stepped with the applied commands
    xs = np.asarray(r.x, np.float64)
    peers = UnicyclePlant(PeersUnicycle.of(P)).rollout(xs[:, 0], np.asarray(r.u)[..., ::-1])
    np.testing.assert_allclose(xs, peers, atol=1e-5)
    assert np.all(np.abs(xs[:, 1:, 3]) <= 0.8 + 1e-6)
    assert not np.any(r.fallback)
    # it arrived (heading π at the start: the goal lies behind it; it may reverse, v ≥ −0.8)
    assert np.all(np.linalg.norm(xs[:, -1, :2] - goal, axis=1) < 0.6)
