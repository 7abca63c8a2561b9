"""The reach screen of an MPC problem's agents (cpjax.planning.screen; issue #28: among
crowds most pedestrians are out of the robot's reach): no agent a feasible plan can come
within its region of is ever dropped (and a screen with too small a reach would drop one:
the check can fail), the kept columns, the warm start that follows its agents, and the
screened planner against the unscreened one."""

import numpy as np
import pytest

from cpjax.conformal import table_from_scores
from cpjax.data import Trajectories
from cpjax.episodes import Predictions, run_episodes
from cpjax.episodes.planners import SQPPlanner
from cpjax.planning import MPCConfig
from cpjax.planning.qp.layout import qp_structure
from cpjax.planning.qp.shift import agent_index, select_agents
from cpjax.planning.screen import MIN_COLUMNS, agent_columns, reachable_agents
from cpjax.predictors import ConstantVelocity

DT, V_BAR = 0.4, 0.8


def _chord_distance(p0, p1, a0, a1):
    """min over s ∈ [0, 1] of ‖(p0 − a0) + s((p1 − p0) − (a1 − a0))‖ (a Python loop's
    closed form: the relative position is linear along the interval)."""
    d0 = p0 - a0
    dd = (p1 - p0) - (a1 - a0)
    den = float(dd @ dd)
    s = 0.0 if den == 0 else min(max(-float(d0 @ dd) / den, 0.0), 1.0)
    return float(np.linalg.norm(d0 + s * dd))


def _random_plans(rng, x0, n_r, n_plans):
    """Plans the robot can drive: the bicycle's explicit step with random steering and
    accelerations, the speed clipped to [−V̄, V̄] from step 1 on (the QP's speed rows)."""
    out = np.zeros((n_plans, n_r + 1, 2))
    for i in range(n_plans):
        px, py, th, v = x0
        out[i, 0] = px, py
        for k in range(n_r):
            px, py = px + DT * v * np.cos(th), py + DT * v * np.sin(th)
            th += DT * v * np.tan(rng.uniform(-0.7, 0.7))
            v = np.clip(v + DT * rng.uniform(-4, 4), -V_BAR, V_BAR)
            if rng.random() < 0.3:  # full speed straight at some point: the far edge
                v = V_BAR * np.sign(v or 1.0)
            out[i, k + 1] = px, py
    return out


def _violated(plans, Y, Y0, present, radius):
    """bool[N]: agents some plan comes within its region of, over some interval (a loop)."""
    n_plans, n_r1, _ = plans.shape
    N = Y.shape[1]
    hit = np.zeros(N, bool)
    for j in range(N):
        for k in range(1, n_r1):
            if not present[k - 1, j]:
                continue
            a0 = Y0[j] if k == 1 else Y[k - 2, j]
            r = max(radius[k - 1], radius[max(k - 2, 0)])
            for i in range(n_plans):
                if _chord_distance(plans[i, k - 1], plans[i, k], a0, Y[k - 1, j]) < r:
                    hit[j] = True
    return hit


def _problem(rng, n_r=6, N=12):
    x0 = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi), rng.uniform(-V_BAR, V_BAR)])
    start = rng.uniform(-8, 8, (N, 2))
    vel = rng.uniform(-1, 1, (N, 2))
    k = np.arange(1, n_r + 1)[:, None, None]
    Y = start[None] + DT * k * vel[None]
    present = rng.random((n_r, N)) < 0.9
    radius = np.sort(rng.uniform(0.5, 2.5, n_r))
    return x0, Y, start, present, radius


def _screen_misses(v_bar, seeds=range(12), n_plans=150):
    """(agents a plan violated that the screen with speed bound ``v_bar`` dropped, agents
    dropped in all)."""
    missed = dropped = 0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        x0, Y, Y0, present, radius = _problem(rng)
        keep = reachable_agents(
            x0[None], Y[None], present[None], radius[None], Y0[None], DT, v_bar, margin=0.0
        )[0]
        plans = _random_plans(rng, x0, len(radius), n_plans)
        hit = _violated(plans, Y, Y0, present, radius)
        missed += int(np.sum(hit & ~keep))
        dropped += int(np.sum(~keep))
    return missed, dropped


def test_the_screen_keeps_every_agent_a_drivable_plan_can_reach_and_drops_others():
    missed, dropped = _screen_misses(V_BAR)
    assert missed == 0
    assert dropped > 20  # the screen does drop agents (not a screen that keeps all)


def test_a_screen_with_too_short_a_reach_would_drop_a_reachable_agent():
    # the same check fails for a screen that assumes a third of the robot's speed
    missed, _ = _screen_misses(V_BAR / 3)
    assert missed > 0


def test_the_screen_keeps_agents_with_an_infinite_radius_or_no_prediction_and_drops_absent():
    x0 = np.zeros((1, 4))
    Y = np.full((1, 3, 3, 2), 50.0)  # all far away
    present = np.ones((1, 3, 3), bool)
    present[0, :, 2] = False
    Y[0, 1, 1] = np.nan  # a present agent without a prediction at k = 2
    radius = np.array([[1.0, np.inf, 1.0]])
    keep = reachable_agents(x0, Y, present, radius, None, DT, V_BAR)
    assert keep.tolist() == [[True, True, False]]  # the infinite radius keeps the present
    keep = reachable_agents(x0, Y, present, np.ones((1, 3)), None, DT, V_BAR)
    assert keep.tolist() == [[False, True, False]]  # the NaN prediction is kept
    with pytest.raises(ValueError, match="dt > 0"):
        reachable_agents(x0, Y, present, radius, None, 0.0, V_BAR)


def test_agent_columns_are_the_kept_in_order_padded_to_a_power_of_two():
    keep = np.zeros(40, bool)
    keep[[3, 7]] = True
    assert agent_columns(keep).tolist() == [3, 7] + [-1] * (MIN_COLUMNS - 2)
    keep[:20] = True
    cols = agent_columns(keep)
    assert len(cols) == 32 and cols[:20].tolist() == list(range(20)) and set(cols[20:]) == {-1}
    keep[:] = True
    assert agent_columns(keep).tolist() == list(range(40))  # capped at N
    assert agent_columns(np.ones(3, bool)).tolist() == [0, 1, 2]  # N below the minimum


@pytest.mark.parametrize("swept", [False, True])
def test_the_warm_start_follows_its_agents_to_their_new_columns(swept):
    old = qp_structure(5, 3, 4, True, 0, swept)
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=old.n), rng.normal(size=old.m)
    cols = np.array([2, -1, 0])
    new, x2, y2 = select_agents(old, x, y, cols)
    assert new.N == 3 and new.M == old.M and new.swept == swept
    nxu = old.n_x + old.n_u
    assert np.array_equal(x2[:nxu], x[:nxu])
    assert np.array_equal(y2[: 4 * old.M], y[: 4 * old.M])
    for k in range(1, old.n_r + 1):  # a Python loop over the layout's own index functions
        for jn, jo in enumerate(cols):
            row_n = new.rows_regions.start + (k - 1) * new.N + jn
            row_o = old.rows_regions.start + (k - 1) * old.N + jo
            assert x2[new.si(k, jn)] == (x[old.si(k, jo)] if jo >= 0 else 0.0)
            assert y2[row_n] == (y[row_o] if jo >= 0 else 0.0)
            b_n, b_o = new.rows_bounds.start + new.si(k, jn), old.rows_bounds.start + old.si(k, jo)
            assert y2[b_n] == (y[b_o] if jo >= 0 else 0.0)
            if swept:
                s_n = new.rows_region_starts.start + (k - 1) * new.N + jn
                s_o = old.rows_region_starts.start + (k - 1) * old.N + jo
                assert y2[s_n] == (y[s_o] if jo >= 0 else 0.0)
                assert x2[new.si_start(k, jn)] == (x[old.si_start(k, jo)] if jo >= 0 else 0.0)
    same, zs, ys = agent_index(old, np.arange(4))
    assert same == old and np.array_equal(zs, np.arange(old.n))
    assert np.array_equal(ys, np.arange(old.m))
    with pytest.raises(ValueError, match="reach past"):
        agent_index(old, np.array([4]))


T = 12
CFG = MPCConfig(
    dt=DT, eps=0.5, slack=True, rho=1e4, max_iter=30, goal_mode="cost", w_goal=10.0,
    v_min=-V_BAR, v_max=V_BAR, a_max=4.0, box=(-60.0, 60.0, -60.0, 60.0),
)  # fmt: skip


def _crowd(B=3, far=10):
    """Two walkers crossing the robot's path plus ``far`` agents 40 m away, standing."""
    S = 2 + T + 1 + T
    t = np.arange(S) * DT
    N = 2 + far
    pos = np.zeros((B, S, N, 2), np.float32)
    for b in range(B):
        pos[b, :, 0] = np.stack([0.5 + 0.1 * b + 0 * t, -2.0 + 0.4 * t], -1)
        pos[b, :, 1] = np.stack([-1.0 + 0 * t, 2.0 - 0.4 * t], -1)
        ang = np.linspace(0, 2 * np.pi, far, endpoint=False)
        pos[b, :, 2:] = np.stack([40 * np.cos(ang), 40 * np.sin(ang)], -1)[None]
    return Trajectories(pos, dt=DT, t0=2)


def test_the_screened_planner_plans_as_the_unscreened_among_far_agents():
    ep = _crowd()
    table = table_from_scores(np.full((50, T, 4), 0.2), 0.5, T)
    pred = Predictions.of(ConstantVelocity(), ep, T, table.H)
    x0, goal = np.array([-3.0, 0.0, 0.0, 0.0]), np.array([3.0, 0.0])
    runs, widths = {}, []
    for screen in (False, True):
        planner = Columns(SQPPlanner(CFG, solver="condensed", horizon=6, screen=screen))
        runs[screen] = run_episodes(planner, None, table, ep, x0, goal, predictions=pred)
        widths.append(planner.widths)
    a, b = runs[False], runs[True]
    assert widths[0] == [] and set(widths[1]) == {MIN_COLUMNS}  # 12 agents, 4 columns
    assert np.array_equal(a.status, b.status) and set(a.status.ravel()) == {"solved"}
    np.testing.assert_allclose(b.x, a.x, atol=1e-6)
    assert a.margin_cont.min() > 0  # the walkers are kept out of
    assert np.all(a.x[:, -1, 0] - x0[0] > 2.5)  # and passed (at most 3.84 m in 12 steps)
    assert np.abs(a.x[..., 3]).max() <= V_BAR + 1e-6  # at the protocol's speed


class Columns:
    """An SQP planner that records the agent columns of every screened problem."""

    def __init__(self, inner):
        self.inner, self.widths = inner, []
        self.name, self.cfg, self.safety = inner.name, inner.cfg, inner.safety

    def init(self, *a):
        return self.inner.init(*a)

    def plan(self, state, step):
        out = self.inner.plan(state, step)
        self.widths += [len(c) for c in out[1].cols or []]
        return out

    def close(self, state):
        self.inner.close(state)
