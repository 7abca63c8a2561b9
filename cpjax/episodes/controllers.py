"""Open-loop (Theorem 2) and closed-loop (Algorithm 1, Theorem 3) controllers for one
episode: the lock-step runner of :mod:`cpjax.episodes.runner` with B = 1, so one episode and
a batch follow the same algorithm (and the serial baseline of the episode benchmark is a
loop over these).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.conformal.table import RegionTable
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.runner import run_episodes
from cpjax.planning.config import MPCConfig
from cpjax.predictors.base import Predictor


@dataclasses.dataclass
class EpisodeResult:
    """One controlled episode.

    Attributes:
      x: f64[T+1, 4] robot states; u: f64[T, 2] applied inputs.
      status: per solve (one for open loop, T for closed loop), Status values;
        iterations, slack, time_s likewise. fallback: bool[T], True where a failed solve
        was replaced by the shifted previous plan or by braking.
      margin: f64[T] min_j ‖p_τ − Y_{τ,j}‖ − ε against the actual agents, τ = 1..T.
      margin_cont: f64[T] the same over each interval [τ−1, τ], robot and agents moving
        linearly between samples (violations count this one).
      cost: J = Σ_τ v_τ² of the executed trajectory. goal_reached: ‖p_T − g‖ ≤ r_goal
        (+ feas_tol).
    """

    x: np.ndarray
    u: np.ndarray
    status: list
    iterations: list
    slack: list
    time_s: list
    fallback: np.ndarray
    margin: np.ndarray
    margin_cont: np.ndarray
    cost: float
    goal_reached: bool

    @property
    def violated(self) -> bool:
        return bool(np.any(self.margin_cont < 0))


def _one(
    mode, cfg, predictor, table, pos, valid, t0, x0, goal, H=None, solver="osqp"
) -> EpisodeResult:
    traj = Trajectories(
        np.asarray(pos, np.float32)[None], np.asarray(valid, bool)[None], cfg.dt, t0
    )
    r = run_episodes(
        cfg, predictor, table, traj, x0, goal, mode=mode, H=H, workers=1, solver=solver
    )
    return EpisodeResult(
        x=r.x[0],
        u=r.u[0],
        status=list(r.status[0]),
        iterations=list(r.iterations[0]),
        slack=list(r.slack[0]),
        time_s=list(r.solve_time_s[0]),
        fallback=r.fallback[0],
        margin=r.margin[0],
        margin_cont=r.margin_cont[0],
        cost=float(r.cost[0]),
        goal_reached=bool(r.goal_reached[0]),
    )


def open_loop(
    cfg: MPCConfig,
    predictor: Predictor,
    table: RegionTable,
    pos: np.ndarray,
    valid: np.ndarray,
    t0: int,
    x0: np.ndarray,
    goal: np.ndarray,
    solver: str = "osqp",
) -> EpisodeResult:
    """Theorem 2: solve once at t = 0 with H = T, apply the whole sequence.

    Args:
      pos, valid: f32[S, N, 2], bool[S, N], one recording (mission step 0 at t0).
      x0: f64[4] robot state; goal: f64[2]. solver: the QP backend ("osqp", "piqp").
    """
    return _one("open", cfg, predictor, table, pos, valid, t0, x0, goal, None, solver)


def closed_loop(
    cfg: MPCConfig,
    predictor: Predictor,
    table: RegionTable,
    pos: np.ndarray,
    valid: np.ndarray,
    t0: int,
    x0: np.ndarray,
    goal: np.ndarray,
    H: int | None = None,
    solver: str = "osqp",
) -> EpisodeResult:
    """Algorithm 1: at every t re-predict, re-solve (warm-started from the shifted
    previous plan) and apply u_t only. H defaults to the table's horizon; ``solver`` is
    the QP backend ("osqp" or "piqp").

    A failed solve (INFEASIBLE or SOLVER_ERROR) falls back to the shifted previous plan,
    or to braking when there is none, and is flagged in ``fallback``.
    """
    return _one("closed", cfg, predictor, table, pos, valid, t0, x0, goal, H, solver)
