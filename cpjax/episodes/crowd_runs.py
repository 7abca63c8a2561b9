"""Closed-loop runs among real crowds (issue #28; docs/crowds.md): the robot of the
peers' protocol as a planner config, the calibration scores of a scene's runs in
chunks, fixed-width padding of a batch of runs, and the peers' metrics of a
:class:`~cpjax.episodes.runner.BatchResult`.

* :func:`crowd_mpc` — the SQP's robot with the protocol's limits: Δ = the protocol's
  step, speed in [v_min, v_max], ε = the collision distance (robot radius + pedestrian
  radius) and a workspace box around the scene; for the bicycle the steering bound that
  gives the unicycle's largest turn rate at full speed (ω = v tan φ / l) and an
  acceleration bound that reaches either speed limit in one step, for the peers'
  unicycle (``robot="unicycle"``, planning.dynamics.Unicycle) its turn-rate bound. The
  runner's plant is the model the SQP plans with (:mod:`cpjax.episodes.plant`).
* :func:`pad_agents` — a batch of runs with ``N`` agent columns (extra ones never
  valid), so that chunks of one scene share their compiled shapes.
* :func:`crowd_predictor` — the predictor of a batch of runs: the cached forecasts or
  an LSTM's forecasts of the scene aligned with them, or constant velocity.
* :func:`scene_scores` — the position scores R f32[K, T, H] of a predictor on
  K runs, computed chunk by chunk (the aligned forecasts of 2000 runs do not fit in
  memory at once).
* :func:`peer_metrics` — per run: the collision fraction before the goal, the goal
  step, the infeasible fraction and the miscoverage (:mod:`cpjax.episodes.crowd_metrics`),
  from the executed trajectories and the replayed pedestrians.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from cpjax.data.crowds import CrowdEpisodes, CrowdProtocol, CrowdTask, Forecasts, SceneTracks
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.crowd_metrics import (
    collision_fraction,
    goal_steps,
    infeasible_fraction,
    miscoverage,
)
from cpjax.episodes.result import BatchResult
from cpjax.planning.config import MPCConfig
from cpjax.predictors.base import Predictor
from cpjax.predictors.external import SceneForecasts
from cpjax.types import Mode
from cpjax.validate import check_int, check_real


def scene_box(
    tracks: SceneTracks, points: np.ndarray | None = None, margin: float = 2.0
) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max): the extent of the scene's tracks and of ``points``
    f[n, 2] (e.g. the tasks' starts and goals), widened by ``margin`` m."""
    m = check_real("margin", margin, 0.0)
    xy = tracks.pos[tracks.present]
    if points is not None:
        xy = np.concatenate([xy, np.asarray(points, np.float64).reshape(-1, 2)])
    lo, hi = xy.min(axis=0) - m, xy.max(axis=0) + m
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


def crowd_mpc(
    base: MPCConfig,
    protocol: CrowdProtocol,
    box: tuple[float, float, float, float],
    robot: str = "bicycle",
) -> MPCConfig:
    """``base`` with the protocol's robot (see the module docstring) in workspace ``box``:
    the bicycle set to the protocol's limits, or (``robot="unicycle"``) the peers'
    unicycle itself.

    The goal radius must leave the peers' goal tolerance reachable one step before the
    mission's end (r_goal + v_max·Δ ≤ tolerance), so a run that meets its terminal goal
    is counted as arriving by the peers' rule."""
    p = protocol
    v_top = max(abs(p.v_min), abs(p.v_max))
    if v_top == 0:
        raise ValueError("the protocol's speed limits are both 0: the robot cannot move.")
    phi = math.atan(max(abs(p.w_min), abs(p.w_max)) * base.length / v_top)
    if base.r_goal + p.v_max * p.dt > p.goal_tolerance + 1e-12:
        raise ValueError(
            f"MPCConfig.r_goal = {base.r_goal} m plus one step at full speed "
            f"({p.v_max * p.dt:g} m) exceeds the protocol's goal tolerance "
            f"{p.goal_tolerance} m; lower r_goal to at most {p.goal_tolerance - p.v_max * p.dt:g}."
        )
    if robot not in ("bicycle", "unicycle"):
        raise ValueError(f"robot must be 'bicycle' or 'unicycle'; got {robot!r}.")
    if robot == "unicycle" and p.w_min != -p.w_max:
        raise ValueError(
            f"the planner's unicycle turns within ±phi_max; the protocol's turn rates "
            f"[{p.w_min}, {p.w_max}] rad/s are not symmetric."
        )
    return dataclasses.replace(
        base,
        dt=p.dt,
        eps=p.collision_distance,
        v_min=p.v_min,
        v_max=p.v_max,
        phi_max=p.w_max if robot == "unicycle" else phi,
        a_max=(p.v_max - p.v_min) / p.dt,
        box=box,
        model=robot,
    )


def pad_agents(ep: CrowdEpisodes, N: int) -> CrowdEpisodes:
    """``ep`` with ``N`` ≥ its agent columns: the extra columns are padding (never valid,
    pedestrian id −1)."""
    ag = ep.agents
    K, S, n, _ = ag.pos.shape
    N = check_int("N", N, n)
    if N == n:
        return ep
    pos = np.zeros((K, S, N, 2), np.float32)
    valid = np.zeros((K, S, N), bool)
    ids = np.full((K, N), -1, np.int64)
    pos[:, :, :n], valid[:, :, :n], ids[:, :n] = ag.pos, ag.valid, ep.ped_ids
    agents = Trajectories(pos, valid, ag.dt, ag.t0, dict(ag.meta))
    return dataclasses.replace(ep, agents=agents, ped_ids=ids)


def width(n: int, multiple: int = 16) -> int:
    """The padded agent count of a batch with ``n`` agents: the next multiple."""
    return int(math.ceil(max(n, 1) / multiple) * multiple)


#: the predictors a crowd run can use: the cached Trajectron++ forecasts, cpjax's
#: constant velocity (no training) and a trained LSTM, the last two by their forecasts of
#: the scene from every observation of the window (:mod:`cpjax.predictors.windowed`)
CROWD_PREDICTORS = ("trajectron++", "cv", "lstm", "social_lstm")


def crowd_predictor(
    name: str,
    fc: Forecasts | None,
    episodes: CrowdEpisodes | None,
    tracks: SceneTracks | None,
    forecasts: SceneForecasts | None = None,
) -> Predictor:
    """The predictor ``name`` (:data:`CROWD_PREDICTORS`) for the runs ``episodes`` of a
    scene: the cached forecasts ``fc`` aligned with them, or (cpjax's predictors) their
    forecasts of the scene, ``forecasts``
    (:func:`~cpjax.predictors.windowed.window_forecasts`), aligned with them; "cv"
    without ``forecasts`` is constant velocity on what the runs show."""
    if name not in CROWD_PREDICTORS:
        raise ValueError(f"predictor must be one of {CROWD_PREDICTORS}; got {name!r}.")
    if name == "cv" and forecasts is None:
        from cpjax.predictors import ConstantVelocity

        return ConstantVelocity()
    from cpjax.predictors.external import ExternalForecasts

    if episodes is None:
        raise ValueError(f"the {name} forecasts are aligned with the runs: pass the episodes.")
    if name == "trajectron++":
        if fc is None:
            raise ValueError("the trajectron++ predictor serves the cached forecasts: pass them.")
        return ExternalForecasts.for_episodes(fc, episodes, tracks)
    if forecasts is None:
        raise ValueError(
            f"the {name} predictor serves its forecasts of the scene: pass forecasts= "
            "(cpjax.predictors.windowed.window_forecasts of the trained model)."
        )
    return ExternalForecasts.of_scene(forecasts, episodes)


def scene_scores(
    fc: Forecasts,
    tracks: SceneTracks,
    tasks: Sequence[CrowdTask],
    T: int,
    H: int,
    chunk: int = 128,
    predictor: str = "trajectron++",
    forecasts: SceneForecasts | None = None,
) -> np.ndarray:
    """f32[K, T, H]: the position scores R_{t+κ|t} (the largest error over the present
    pedestrians) of ``predictor`` (the cached forecasts ``fc`` by default; cpjax's
    predictors' forecasts of the scene, ``forecasts``: :func:`crowd_predictor`) on the
    runs ``tasks`` of ``tracks``, ``chunk`` runs at a time."""
    from cpjax.conformal import calibration_scores
    from cpjax.data.crowds import crowd_episodes

    chunk = check_int("chunk", chunk, 1)
    out = []
    for i in range(0, len(tasks), chunk):
        ep = crowd_episodes(tracks, list(tasks[i : i + chunk]), T, H)
        ep = pad_agents(ep, width(ep.agents.num_agents))
        pred = crowd_predictor(predictor, fc, ep, tracks, forecasts)
        R, defined = calibration_scores(pred, ep.agents, T, H)
        if not np.all(defined):
            raise ValueError("a calibration run's forecast cells reach past its recording.")
        out.append(np.asarray(R, np.float32))
    if not out:
        raise ValueError("no calibration runs: pass at least one task.")
    return np.concatenate(out)


#: the peers' per-run metrics :func:`peer_metrics` returns
PEER_METRICS = ("collision_fraction", "goal_step", "infeasible_fraction", "miscoverage")


def peer_metrics(
    result: BatchResult, episodes: CrowdEpisodes, protocol: CrowdProtocol, offset: int = 0
) -> dict[str, np.ndarray]:
    """The peers' metrics of B closed-loop runs (a BatchResult of ``episodes``).

    Over the mission steps s = 0 .. (goal step) − 1, the robot at x_s against the
    pedestrians at s (:mod:`cpjax.episodes.crowd_metrics`):

    * collision_fraction f64[B]: steps with a centre distance below the collision
      distance;
    * goal_step i64[B]: the first step within the goal tolerance, T where never, plus
      ``offset`` (the warm-up steps before mission step 0, so it reads on the peers'
      100-step clock); reached bool[B];
    * infeasible_fraction f64[B]: steps whose solve failed (a fallback ran) or whose
      applied plan needed region slack (the regions could not be kept);
    * miscoverage f64[B]: the mission's scored cells (t + κ ≤ T) whose score exceeds
      the radius it was planned with: the position scores, or the scores the policy
      learned from where it scores the robot's plans (``result.policy_scores``: the
      egocentric scores at the planned positions).
    """
    if result.mode != Mode.CLOSED:
        raise ValueError(f"peer_metrics needs a closed-loop result; got {result.mode!r}.")
    ag = episodes.agents
    B, T = result.x.shape[0], result.x.shape[1] - 1
    if B != len(episodes) or ag.mission_steps < T:
        raise ValueError(
            f"the result holds {B} runs of {T} steps; the episodes {len(episodes)} runs of "
            f"{ag.mission_steps}: pass the episodes the result was run on."
        )
    robot = result.x[:, :T, :2]
    s = ag.t0 + np.arange(T)
    peds, present = np.asarray(ag.pos)[:, s], np.asarray(ag.valid)[:, s]
    g = goal_steps(robot, episodes.goal, protocol.goal_tolerance)
    hit = collision_fraction(robot, peds, present, g, protocol.collision_distance)
    infeasible = result.fallback | result.slack_solves()
    own = result.policy_scores  # a plan-scored policy's scores (egocentric), else None
    scores = result.scores if own is None else np.where(np.isfinite(own), own, 0.0)
    cells = np.broadcast_to(result.mission_cells(), result.scores.shape)
    C = result.C_used
    if C is None:
        raise ValueError("peer_metrics needs the radii the run planned with (C_used).")
    counted = cells & np.isfinite(C) & (True if own is None else np.isfinite(own))
    return {
        "collision_fraction": hit,
        "goal_step": g + int(offset),
        "reached": g < T,
        "infeasible_fraction": infeasible_fraction(infeasible, g),
        "miscoverage": miscoverage(scores, np.where(counted, C, 0.0), counted),
    }
