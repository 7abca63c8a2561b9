"""Statistics of simulated recordings: the data report of scenario 1's ORCA scenes
(``cpjax data orca --stats DIR``: speeds, path lengths, the closest pairwise distances,
the time to the goal, the rejected fraction)."""

from __future__ import annotations

from typing import Any

import numpy as np

from cpjax.data.trajectories import Trajectories

PERCENTILES = (1, 5, 25, 50, 75, 95, 99)


def describe(x: np.ndarray) -> dict[str, Any]:
    """Mean, standard deviation, range and percentiles (p1 … p99) of the values ``x``."""
    x = np.asarray(x)
    q = np.percentile(x, PERCENTILES)
    return {
        "mean": float(x.mean()),
        "std": float(x.std()),
        "min": float(x.min()),
        "max": float(x.max()),
        "percentiles": dict(zip([f"p{p}" for p in PERCENTILES], map(float, q), strict=True)),
    }


def scene_statistics(
    traj: Trajectories,
    generation: dict[str, Any],
    goal_time: np.ndarray,
    min_dist: np.ndarray,
    radius: float,
) -> dict[str, Any]:
    """The statistics of simulated recordings.

    Args:
      traj: the recordings (``pos f32[K, S, N, 2]``).
      generation: the generator's report (accepted, simulated, rejected, ...; its
        ``rejected_fraction`` is repeated at the top level).
      goal_time: f32[K, N] each pedestrian's time to its goal over its whole walk (s).
      min_dist: f32[K] each scene's closest pairwise distance over the whole walk (m).
      radius: the pedestrians' radius (m): contact is at 2 × radius.
    """
    pos = np.asarray(traj.pos)  # [K, S, N, 2]
    step = np.linalg.norm(np.diff(pos, axis=1), axis=-1)  # [K, S-1, N]
    speed = step / traj.dt
    path_len = step.sum(axis=1)  # per agent over the recording
    d = np.linalg.norm(pos[:, :, :, None] - pos[:, :, None, :], axis=-1)
    d = d + np.eye(pos.shape[2]) * 1e9
    min_pair_rec = d.min(axis=(1, 2, 3))
    return {
        "num_recordings": traj.num_recordings,
        "agents": traj.num_agents,
        "samples": traj.num_steps,
        "dt_s": traj.dt,
        "generation": generation,
        "rejected_fraction": generation["rejected_fraction"],
        "speed_m_per_s": describe(speed.ravel()),
        "path_length_in_recording_m": describe(path_len.ravel()),
        "min_pair_distance_in_recording_m": describe(min_pair_rec),
        "min_pair_distance_whole_walk_m": describe(np.asarray(min_dist)),
        "time_to_goal_s": describe(np.asarray(goal_time).ravel()),
        "contact_distance_2r_m": 2 * radius,
    }
