"""Pedestrians that react to the robot (issue #19): the same simulator as the recordings,
a predictor called step by step equal to the sweep, recordings that change when the
pedestrians see the robot, and episodes measured against what the agents did."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.conformal import table_from_scores
from cpjax.data import Trajectories
from cpjax.episodes import run_episodes
from cpjax.episodes.interactive import diagonal, step_predictions
from cpjax.episodes.policies import AdaptiveACI
from cpjax.episodes.safety import sample_margin
from cpjax.predictors import ConstantVelocity, prediction_sweep
from cpjax.predictors.lstm import LSTMConfig, LSTMPredictor
from cpjax.sim.circle_crossing import (
    CircleCrossingConfig,
    generate_circle_crossing,
    simulate_episode,
)
from cpjax.sim.reactive import (
    ReactiveConfig,
    scenes_at_start,
    sim_config_of,
    step_scenes,
)
from cpjax.studies.config import SOFT_REGION_PLANNER

T = 20
SIM = CircleCrossingConfig(T=T)
PLANNER = dataclasses.replace(SOFT_REGION_PLANNER, max_iter=30, max_iter_warm=4)
X0 = np.array([-5.0, 0.0, 0.0, 0.0])
GOAL = np.array([5.0, 0.0])
RUN = dict(solver="piqp", workers=1)


@pytest.fixture(scope="module")
def scenes():
    """5 scenario-1 recordings (the generator's own output, with its metadata); every
    test runs this one batch size, so the jitted simulator compiles once."""
    return generate_circle_crossing(5, 7, SIM)[0]


@pytest.fixture(scope="module")
def table():
    return table_from_scores(np.random.default_rng(0).gamma(4.0, 0.02, (60, T, T)), 0.5, T)


def test_the_stepping_reproduces_the_recordings_with_the_robot_out_of_sight(scenes):
    """The history re-run and the N+1-agent stepping with the robot invisible (or far out
    of ORCA's range) give the recorded walk: the same simulator. (On scenario 1's 500 test
    episodes the mission steps agree within 1e-4 m in 87 % of the scenes, 1 mm in 96 %
    and 2.3 cm in the worst: last-bit differences of the N+1-agent kernel that ORCA
    amplifies, as circle_crossing.LANES describes; docs/adaptive.md.)"""
    sim = sim_config_of(scenes)
    assert sim == SIM
    start, hist = scenes_at_start(scenes, sim)
    np.testing.assert_allclose(hist, scenes.pos[:, : scenes.t0 + 1], atol=1e-4)
    B = scenes.num_recordings
    far = np.full((B, 2), 100.0)
    hidden, out_of_range = start, start
    for k in range(T):
        hidden = step_scenes(hidden, np.zeros((B, 2)), np.ones((B, 2)), sim, visible=False)
        out_of_range = step_scenes(out_of_range, far, far, sim)
        rec = scenes.pos[:, scenes.t0 + k + 1]
        np.testing.assert_allclose(hidden.pos, rec, atol=1e-3, err_msg=f"step {k}")
        np.testing.assert_array_equal(out_of_range.pos, hidden.pos)


def test_a_pedestrian_walking_at_the_robot_turns_aside_only_when_it_sees_it():
    """One pedestrian walking head-on along the robot's line: unseen it walks straight
    through the robot's path; seen (the robot as an ORCA agent), it steps aside and
    keeps its distance."""
    sim = dataclasses.replace(SIM, num_agents=1)
    start, goal = jnp.array([[4.0, 0.1]]), jnp.array([[-4.0, -0.1]])
    rec = jax.jit(lambda s, g: simulate_episode(s, g, sim))(start, goal)["pos"]
    traj = Trajectories(np.asarray(rec)[None], dt=sim.sample_dt, t0=sim.t0)
    state, _ = scenes_at_start(traj, sim)
    robot = np.array([[-1.5, 0.0]])  # the robot drives along y = 0 at 1 m/s
    v = np.array([[sim.sample_dt, 0.0]])
    seen, unseen, gap_seen, gap_unseen = state, state, [], []
    for k in range(T):
        r0, r1 = robot + k * v, robot + (k + 1) * v
        seen = step_scenes(seen, r0, r1, sim)
        unseen = step_scenes(unseen, r0, r1, sim, visible=False)
        gap_seen.append(np.linalg.norm(seen.pos[0, 0] - r1[0]))
        gap_unseen.append(np.linalg.norm(unseen.pos[0, 0] - r1[0]))
    assert min(gap_unseen) < 0.3  # it would walk into the robot
    assert min(gap_seen) > 0.45  # it keeps about the two radii (0.3 + 0.2 m)
    assert abs(seen.pos[0, 0, 1] - unseen.pos[0, 0, 1]) > 0.2  # sideways


@pytest.mark.parametrize("model", ["cv", "lstm"])
def test_the_per_step_prediction_equals_the_sweep_on_a_replayed_episode(scenes, model):
    """The reactive path's one predictor call per step, on a recording whose future is
    blanked, equals the up-front sweep's prediction at that step."""
    if model == "cv":
        pred = ConstantVelocity()
    else:
        cfg = LSTMConfig(model="lstm", hidden=16, embed=8)
        params = LSTMPredictor.init_params(cfg, jax.random.key(0))
        params = jax.tree.map(
            lambda x: x + 0.05 * jax.random.normal(jax.random.key(1), x.shape), params
        )
        pred = LSTMPredictor(cfg, params)
    ep = scenes
    sweep, _, defined = prediction_sweep(pred, ep, T, T)  # pred [T, H, N, 2, B]
    sweep = np.asarray(sweep)
    for t in range(T):
        now = ep.t0 + t
        pos = np.array(ep.pos)
        pos[:, now + 1 :] = 0.0  # the future does not exist yet
        step = np.moveaxis(step_predictions(pred, pos, np.asarray(ep.valid), now, T), 0, -1)
        k = defined[t]  # the sweep leaves predictions past the recordings' end at 0
        np.testing.assert_allclose(step[k], sweep[t][k], atol=2e-5, err_msg=f"t={t}")


def test_reactive_agents_change_the_recordings_and_the_episodes_are_measured_on_them(scenes, table):
    """Seen, the pedestrians deviate from their recordings; the result's agents, scores,
    margins and coverage are those of what they did (a sweep of the produced recordings
    gives the same scores); with the robot unseen the runner gets the recordings back."""
    ep, cv = scenes, ConstantVelocity()
    seen = run_episodes(PLANNER, cv, table, ep, X0, GOAL, reactive=ReactiveConfig(), **RUN)
    hidden = run_episodes(
        PLANNER, cv, table, ep, X0, GOAL, reactive=ReactiveConfig(visible=False), **RUN
    )
    replay = run_episodes(PLANNER, cv, table, ep, X0, GOAL, **RUN)
    recorded = ep.pos[:, ep.t0 : ep.t0 + T + 1]
    np.testing.assert_allclose(hidden.agent_pos, recorded, atol=1e-3)
    np.testing.assert_allclose(hidden.x, replay.x, atol=1e-3)
    assert replay.agent_pos is None
    # the pedestrians see the robot: from mission step 0 on they walk differently
    np.testing.assert_array_equal(seen.agent_pos[:, 0], recorded[:, 0])
    dev = np.linalg.norm(seen.agent_pos - recorded, axis=-1)
    assert dev.max() > 0.3 and (dev.max(axis=(1, 2)) > 1e-3).sum() >= 3
    # measured against what they did
    made = np.array(ep.pos[:, : ep.t0 + T + 1])
    made[:, ep.t0 :] = seen.agent_pos
    made = Trajectories(made, dt=ep.dt, t0=ep.t0)
    _, scores, _ = prediction_sweep(cv, made, T, T)
    np.testing.assert_allclose(seen.scores, np.asarray(scores), atol=1e-5)
    present = np.ones(seen.agent_pos.shape[:3], bool)[:, 1:]
    margin = sample_margin(seen.x[:, 1:, :2], seen.agent_pos[:, 1:], present, PLANNER.eps)
    np.testing.assert_allclose(seen.margin, margin, atol=1e-9)
    np.testing.assert_array_equal(seen.covered, seen.scores <= table.C[None])
    assert not np.array_equal(seen.scores, replay.scores)


def test_adaptive_regions_with_reactive_agents_learn_from_the_scores_as_they_come(scenes, table):
    """ACI inside the reactive loop updates from the scores revealed after each step,
    which are the final result's: replaying the policy on them gives the radii used."""
    ep = scenes
    warm = np.random.default_rng(1).gamma(4.0, 0.02, (60, T))
    pol = AdaptiveACI(0.05, 0.3, 60, warm)  # finite radii from the start (p = 58 of 60)
    react = ReactiveConfig()
    r = run_episodes(
        PLANNER, ConstantVelocity(), table, ep, X0, GOAL, policy=pol, reactive=react, **RUN
    )
    state, C = pol.init(r.B), np.zeros_like(r.C_used)
    for t in range(T):
        C[:, t], state = pol.radii(state, t)
        state = pol.update(state, t, *diagonal(r.scores.astype(np.float64), t))
    np.testing.assert_array_equal(r.C_used, C)
    assert np.isfinite(r.C_used[:, 0]).all() and not r.fallback[:, 0].any()


def test_bad_reactive_use_is_named(scenes, table):
    ep, cv = scenes.subset(slice(0, 1)), ConstantVelocity()
    rc = ReactiveConfig()
    with pytest.raises(ValueError, match="closed loop"):
        run_episodes(PLANNER, cv, table, ep, X0, GOAL, mode="open", reactive=rc, **RUN)
    from cpjax.episodes import Predictions

    preds = Predictions.of(cv, ep, T, T)
    with pytest.raises(ValueError, match="up-front prediction sweep"):
        run_episodes(PLANNER, cv, table, ep, X0, GOAL, predictions=preds, reactive=rc, **RUN)
    with pytest.raises(ValueError, match="one process"):
        run_episodes(PLANNER, cv, table, ep, X0, GOAL, processes=2, reactive=rc, **RUN)
    with pytest.raises(ValueError, match="predictor"):
        run_episodes(PLANNER, None, table, ep, X0, GOAL, reactive=rc, **RUN)
    with pytest.raises(ValueError, match="robot_radius"):
        ReactiveConfig(robot_radius=-0.2)
    with pytest.raises(ValueError, match="circle_crossing_orca"):
        sim_config_of(Trajectories(np.zeros((1, 3, 1, 2)), t0=1))
    jitter = dataclasses.replace(SIM, goal_jitter=0.1)
    with pytest.raises(ValueError, match="goal_jitter"):
        scenes_at_start(ep, jitter)
