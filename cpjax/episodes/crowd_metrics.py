"""The conformal-MPC peers' metrics of a run among real crowds, as pure functions
(issue #28; ECP-MPC's evaluation, the forecasts' README; docs/crowds.md).

Per run, over the mission steps s = ``start`` .. (the step the goal is reached) − 1,
``start`` being the end of the warm-up (the peers' 15 observing steps):

* :func:`collision_fraction`: the fraction of those steps in collision, a collision being
  a robot–pedestrian centre distance strictly below the robot's radius plus the
  pedestrian's (:func:`collisions`; a distance equal to it is not one);
* :func:`goal_steps`: the first step at or after ``start`` where the robot is within the
  tolerance of its goal, or the step limit T when it never is (the peers cap theirs at
  the limit);
* :func:`infeasible_fraction`: the fraction of those steps where the planner found no
  feasible plan;
* :func:`miscoverage`: the fraction of scored forecast cells whose score lies outside
  their region (score > radius; a closed region holds its boundary).

Batched code reports, it does not raise: a window with no step (the goal reached at
``start``) gives NaN, as does a run with no scored cell; the shapes are checked.
"""

from __future__ import annotations

import numpy as np

from cpjax.validate import check_int, check_real


def _robot_agents(robot, agents, present):
    robot = np.asarray(robot, np.float64)
    agents = np.asarray(agents, np.float64)
    present = np.asarray(present, bool)
    if robot.ndim != 3 or robot.shape[-1] != 2:
        raise ValueError(f"robot must be f[B, T, 2] positions; got shape {robot.shape}.")
    B, T, _ = robot.shape
    if agents.ndim != 4 or agents.shape[:2] != (B, T) or agents.shape[-1] != 2:
        raise ValueError(
            f"agents must be f[B, T, N, 2] = [{B}, {T}, N, 2] to match robot; got {agents.shape}."
        )
    if present.shape != agents.shape[:3]:
        raise ValueError(f"present must be bool{list(agents.shape[:3])}; got {present.shape}.")
    return robot, agents, present


def min_distances(robot: np.ndarray, agents: np.ndarray, present: np.ndarray) -> np.ndarray:
    """f64[B, T]: the smallest robot–agent centre distance at each step (+∞ with no
    agent present). robot f[B, T, 2], agents f[B, T, N, 2], present bool[B, T, N]."""
    robot, agents, present = _robot_agents(robot, agents, present)
    d = np.linalg.norm(agents - robot[:, :, None], axis=-1)
    return np.where(present, d, np.inf).min(axis=-1, initial=np.inf)


def collisions(
    robot: np.ndarray, agents: np.ndarray, present: np.ndarray, distance: float
) -> np.ndarray:
    """bool[B, T]: a present agent's centre is strictly closer than ``distance`` (the
    sum of the radii, e.g. ``CrowdProtocol.collision_distance``)."""
    d = check_real("distance", distance, 0.0)
    return min_distances(robot, agents, present) < d


def goal_steps(robot: np.ndarray, goal: np.ndarray, tolerance: float, start: int = 0) -> np.ndarray:
    """i64[B]: the first step s ≥ ``start`` with ‖robot[s] − goal‖ ≤ ``tolerance``; T
    (the number of steps given) where the goal is never reached.

    robot f[B, T, 2] the positions at mission steps 0..T−1, goal f[B, 2]."""
    robot = np.asarray(robot, np.float64)
    goal = np.asarray(goal, np.float64)
    if robot.ndim != 3 or robot.shape[-1] != 2 or goal.shape != (robot.shape[0], 2):
        raise ValueError(
            f"robot must be f[B, T, 2] and goal f[B, 2]; got {robot.shape} and {goal.shape}."
        )
    B, T, _ = robot.shape
    tol = check_real("tolerance", tolerance, 0.0)
    s0 = check_int("start", start, 0, T)
    at = np.linalg.norm(robot - goal[:, None], axis=-1) <= tol
    at[:, :s0] = False
    return np.where(at.any(axis=1), np.argmax(at, axis=1), T).astype(np.int64)


def fraction_before_goal(flags: np.ndarray, goal_step: np.ndarray, start: int = 0) -> np.ndarray:
    """f64[B]: the mean of ``flags`` bool[B, T] over steps ``start`` ≤ s < goal_step[b]
    (NaN where that window is empty)."""
    flags = np.asarray(flags, bool)
    g = np.asarray(goal_step)
    if flags.ndim != 2 or g.shape != (flags.shape[0],):
        raise ValueError(
            f"flags must be bool[B, T] and goal_step i[B]; got {flags.shape} and {g.shape}."
        )
    T = flags.shape[1]
    s0 = check_int("start", start, 0, T)
    s = np.arange(T)[None]
    window = (s >= s0) & (s < g[:, None])
    n = window.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (flags & window).sum(axis=1) / n, np.nan)


def collision_fraction(
    robot: np.ndarray,
    agents: np.ndarray,
    present: np.ndarray,
    goal_step: np.ndarray,
    distance: float,
    start: int = 0,
) -> np.ndarray:
    """f64[B]: the fraction of steps ``start`` ≤ s < goal_step in collision
    (:func:`collisions`, :func:`fraction_before_goal`)."""
    return fraction_before_goal(collisions(robot, agents, present, distance), goal_step, start)


def infeasible_fraction(
    infeasible: np.ndarray, goal_step: np.ndarray, start: int = 0
) -> np.ndarray:
    """f64[B]: the fraction of steps ``start`` ≤ s < goal_step where the planner found no
    feasible plan (``infeasible`` bool[B, T])."""
    return fraction_before_goal(infeasible, goal_step, start)


def miscoverage(scores: np.ndarray, radii: np.ndarray, counted: np.ndarray) -> np.ndarray:
    """f64[B]: the fraction of counted cells with score > radius, over every axis after
    the first (e.g. scores f[B, T, H] of :func:`~cpjax.episodes.interactive.diagonal`'s
    cells against the radii they were planned with). NaN where nothing is counted; a
    radius of +∞ covers every score."""
    s = np.asarray(scores, np.float64)
    r = np.asarray(radii, np.float64)
    c = np.asarray(counted, bool)
    if s.shape != r.shape or s.shape != c.shape or s.ndim < 1:
        raise ValueError(
            f"scores, radii and counted must have one shape [B, ...]; got {s.shape}, "
            f"{r.shape} and {c.shape}."
        )
    if np.isnan(s[c]).any() or np.isnan(r[c]).any():
        raise ValueError("a counted cell has a NaN score or radius; mark it not counted.")
    axes = tuple(range(1, s.ndim))
    n = c.sum(axis=axes)
    out = (c & (s > r)).sum(axis=axes)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, out / n, np.nan)
