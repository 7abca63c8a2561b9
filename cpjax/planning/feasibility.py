"""How far a rollout is from meeting the MPC's constraints: the one definition the SQP's
merit, its SOLVED/INFEASIBLE test and the benchmarks' agreement checks use."""

from __future__ import annotations

import numpy as np

from cpjax.planning.config import MPCConfig
from cpjax.planning.qp.assemble import goal_polygon


def violations(
    cfg: MPCConfig,
    xs: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    radius: np.ndarray,
    goal: np.ndarray,
    goal_rows: bool = True,
) -> tuple[np.ndarray, float]:
    """(region violation f64[n_r, N], goal violation) of a rollout xs f64[M+1, 4] (m).

    Region: max(0, r_k − ‖p_k − Ŷ_{k,j}‖) for present agents, r = ε + L·C. Goal (terminal
    mode, when the goal rows are posed): how far p_M lies outside the goal polygon.
    """
    n_r = Y.shape[0]
    diff = xs[1 : n_r + 1, None, :2] - Y
    d = np.sqrt(np.einsum("kjd,kjd->kj", diff, diff))
    reg = np.where(present, np.maximum(radius[:, None] - d, 0.0), 0.0)
    goal_v = 0.0
    if cfg.goal_mode == "terminal" and goal_rows:
        normals, apothem = goal_polygon(cfg.goal_sides)
        goal_v = max(0.0, float(np.max(normals @ (xs[-1, :2] - goal))) - cfg.r_goal * apothem)
    return reg, goal_v


def feasible(cfg: MPCConfig, reg: np.ndarray, goal_v: float) -> bool:
    """The hard constraints within ``feas_tol`` (the regions count only without slack)."""
    return goal_v <= cfg.feas_tol and (cfg.slack or float(reg.max(initial=0.0)) <= cfg.feas_tol)
