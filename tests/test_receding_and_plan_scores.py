"""The SQP's receding horizon (issue #28: the peers plan 12 steps among crowds) and the
closed loop's plan-scored region policies (ECP-MPC's egocentric scores at the robot's
planned positions): each made to pass and to fail."""

import dataclasses

import numpy as np
import pytest

from cpjax.conformal import table_from_scores
from cpjax.conformal.egocentric import egocentric_scores
from cpjax.data import Trajectories
from cpjax.episodes import Predictions, run_episodes
from cpjax.episodes.crowd_policies import EgocentricACI
from cpjax.episodes.planners import FunctionPlanner, SQPPlanner
from cpjax.episodes.planners.sqp import _shifted
from cpjax.episodes.policies import FixedTable
from cpjax.planning import MPCConfig
from cpjax.planning.qp.layout import qp_structure
from cpjax.planning.sqp import QPWarmStart
from cpjax.predictors import ConstantVelocity

T = 10
CFG = MPCConfig(
    dt=0.25, eps=0.3, slack=True, rho=1e4, max_iter=30, goal_mode="cost", v_max=2.0, a_max=4.0
)
X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])


def _walkers(B=2):
    """B recordings (t0 = 2) of two agents walking across the robot's path at 0.4 m/s:
    constant velocity, so CV predicts them exactly."""
    S = 2 + T + 1 + T
    t = np.arange(S)[:, None] * CFG.dt
    pos = np.zeros((B, S, 2, 2), np.float32)
    pos[:, :, 0, 0], pos[:, :, 0, 1] = 0.5, -2.0 + 0.4 * t[:, 0]
    pos[:, :, 1, 0], pos[:, :, 1, 1] = -1.0, 2.0 - 0.4 * t[:, 0]
    return Trajectories(pos, dt=CFG.dt, t0=2)


def _setup(B=2, C=0.1):
    ep = _walkers(B)
    table = table_from_scores(np.full((50, T, 4), C), 0.5, T)
    return ep, table, Predictions.of(ConstantVelocity(), ep, T, table.H)


class Lengths:
    """An SQP planner that records the length of every plan it makes."""

    def __init__(self, inner):
        self.inner, self.lengths = inner, []
        self.name, self.cfg, self.safety = inner.name, inner.cfg, inner.safety

    def init(self, *a):
        return self.inner.init(*a)

    def plan(self, state, step):
        out = self.inner.plan(state, step)
        self.lengths.append(out[1].last.shape[1])
        return out

    def planned(self, state):
        return self.inner.planned(state)

    def close(self, state):
        self.inner.close(state)


# --- the receding horizon -----------------------------------------------------------


@pytest.mark.parametrize(
    "horizon, expect", [(4, [4] * 7 + [3, 2, 1]), (None, list(range(T, 0, -1)))]
)
def test_a_receding_horizon_plans_h_steps_and_the_default_to_the_missions_end(horizon, expect):
    ep, table, pred = _setup()
    planner = Lengths(SQPPlanner(CFG, solver="condensed", horizon=horizon))
    r = run_episodes(planner, None, table, ep, X0, GOAL, predictions=pred, processes=1)
    assert planner.lengths == expect
    assert (r.x[:, -1, 0] > r.x[:, 0, 0] + 1.0).all()  # the goal cost drives it forward


def test_a_receding_horizon_is_refused_below_one_step():
    with pytest.raises(ValueError, match="horizon"):
        SQPPlanner(CFG, horizon=0)


def test_the_receding_warm_start_is_the_last_solution_one_stage_on():
    st = qp_structure(4, 4, 2, True, 0, True)
    x, y = np.arange(1.0, st.n + 1), np.arange(1.0, st.m + 1)
    w = _shifted(QPWarmStart(st, x, y, 0.5))
    assert w.structure == st and w.trust == 0.5
    for k in range(3):  # stage k of the new plan is stage k + 1 of the old
        np.testing.assert_array_equal(w.x[st.ui(k, np.arange(2))], x[st.ui(k + 1, np.arange(2))])
    np.testing.assert_array_equal(w.x[st.ui(3, np.arange(2))], 0.0)  # the new last stage
    assert _shifted(None) is None


# --- plan-scored policies ------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Recorder(FixedTable):
    """A fixed table that asks for the robot's plans and records what it is shown."""

    name: str = "recorder"
    needs_plans = True

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "seen", {})

    def update(self, state, t, scores, revealed):
        self.seen[t] = (np.array(scores), np.array(revealed))
        return state


def test_a_plan_scored_policy_sees_the_egocentric_scores_of_the_steps_taken():
    ep, table, pred = _setup()
    rec = Recorder(table)
    planner = SQPPlanner(CFG, solver="condensed", horizon=4)
    r = run_episodes(planner, None, table, ep, X0, GOAL, predictions=pred, processes=1, policy=rec)
    P = np.asarray(pred.pred)  # [T, H, N, 2, B]
    pos, valid = np.asarray(ep.pos, np.float64), np.asarray(ep.valid)
    assert sorted(rec.seen) == list(range(T))
    for t in range(T):
        scores, revealed = rec.seen[t]
        assert revealed[:, 0].all() and not revealed[:, t + 1 :].any()
        for b in range(2):  # κ = 1: the step applied, at the robot's true position
            s = ep.t0 + t + 1
            want = egocentric_scores(
                r.x[b, t + 1, :2], P[t, 0, :, :, b], pos[b, s], valid[b, s] & valid[b, s - 1]
            )
            assert scores[b, 0] == pytest.approx(float(want), abs=1e-9)
            assert r.policy_scores[b, t, 0] == pytest.approx(float(want), abs=1e-9)
    # CV predicts these walkers exactly: every egocentric score is (about) 0
    assert np.nanmax(r.policy_scores) < 1e-4
    assert np.isnan(r.policy_scores[:, -1, 1:]).all()  # beyond the mission: never revealed


def test_a_wrong_prediction_gives_the_egocentric_score_its_error_towards_the_robot():
    ep, table, pred = _setup(B=1)
    P = np.array(pred.pred)
    P[..., 0, 1, :] -= 1.0  # agent 0 predicted 1 m behind (further from the robot's row)
    bad = Predictions(P, pred.scores, pred.defined)
    r = run_episodes(
        SQPPlanner(CFG, solver="condensed", horizon=4), None, table, ep, X0, GOAL,
        predictions=bad, processes=1, policy=Recorder(table),
    )  # fmt: skip
    assert np.nanmax(r.policy_scores) > 0.05  # someone was nearer than predicted


def test_egocentric_aci_runs_in_the_closed_loop_and_a_planner_without_plans_is_refused():
    ep, table, pred = _setup()
    ego = EgocentricACI(0.2, 0.01, 20, np.full((20, 4), 0.1))
    r = run_episodes(
        SQPPlanner(CFG, solver="condensed", horizon=4), None, table, ep, X0, GOAL,
        predictions=pred, processes=1, policy=ego,
    )  # fmt: skip
    assert r.policy == "egocentric" and r.policy_scores.shape == (2, T, 4)
    # exact predictions: every score 0 ≤ its radius, so ACI's level rises and radii shrink
    assert r.C_used[:, -1, 0].max() <= r.C_used[:, 0, 0].min()
    blind = FunctionPlanner(lambda step: np.zeros((step.B, 2)), CFG, name="blind")
    with pytest.raises(ValueError, match="'blind' has no planned"):
        run_episodes(blind, None, table, ep, X0, GOAL, predictions=pred, processes=1, policy=ego)
