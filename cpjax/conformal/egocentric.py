"""Egocentric scores (ECP-MPC; Shin, Lee and Yang, "Egocentric conformal prediction for
safe and efficient navigation in dynamic cluttered environments", 2025).

Position scores R = max_j ‖Y_j − Ŷ_j‖ count every prediction error alike, also those
that move a pedestrian away from the robot. ECP calibrates the error of the *distance
from the robot* instead: at a robot position x,

    s(x) = [ d(x, Ŷ) − d(x, Y) ]_+ ,   d(x, B) = min_j ‖x − b_j‖,

how much closer the nearest pedestrian really is than predicted (0 when it is farther).
A region C of these scores bounds the true distance by the predicted one: if s ≤ C then
d(x, Y) ≥ d(x, Ŷ) − C, so a plan that keeps d(x, Ŷ) ≥ r + C (the same constraint as a
per-pedestrian region of radius C) keeps d(x, Y) ≥ r. By the triangle inequality
s(x) ≤ max_j ‖Y_j − Ŷ_j‖, so egocentric regions are never larger than position regions
of the same level. ECP evaluates s at the robot's planned position for the predicted
step, x_{t+κ|t}, and adapts the regions online with ACI per horizon
(:class:`cpjax.episodes.crowd_policies.EgocentricACI`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def egocentric_scores(
    robot: ArrayLike, pred: ArrayLike, truth: ArrayLike, present: ArrayLike
) -> np.ndarray:
    """s = [d(x, Ŷ) − d(x, Y)]_+ over the agents ``present``; 0 where none is.

    Args:
      robot: f[..., 2] the robot positions x the distances are measured from.
      pred: f[..., N, 2] the predicted agent positions Ŷ of that step.
      truth: f[..., N, 2] the agents' true positions Y.
      present: bool[..., N] the agents that count (observed when predicted and at the
        predicted step); their pred and truth must be finite.
    Returns:
      f64[...].
    """
    x = np.asarray(robot, np.float64)
    p = np.asarray(pred, np.float64)
    y = np.asarray(truth, np.float64)
    m = np.asarray(present, bool)
    if x.shape[-1:] != (2,) or p.shape != y.shape or p.shape[:-1] != m.shape:
        raise ValueError(
            f"robot must be f[..., 2], pred and truth f[..., N, 2] and present bool[..., N] "
            f"alike; got {x.shape}, {p.shape}, {y.shape} and {m.shape}."
        )
    if p.shape[:-2] != x.shape[:-1]:
        raise ValueError(f"robot's leading axes {x.shape[:-1]} must match pred's {p.shape[:-2]}.")
    if not (np.isfinite(p[m]).all() and np.isfinite(y[m]).all() and np.isfinite(x).all()):
        raise ValueError("a present agent or the robot has a non-finite position.")
    dp = np.where(m, np.linalg.norm(p - x[..., None, :], axis=-1), np.inf).min(-1, initial=np.inf)
    dy = np.where(m, np.linalg.norm(y - x[..., None, :], axis=-1), np.inf).min(-1, initial=np.inf)
    seen = m.any(axis=-1)  # no agent: both distances are +inf, the score 0
    return np.maximum(np.where(seen, dp, 0.0) - np.where(seen, dy, 0.0), 0.0)
