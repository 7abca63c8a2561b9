"""Open-loop (Theorem 2) and closed-loop (Algorithm 1, Theorem 3) controllers for one
episode. The batch runner of cpjax.eval drives many episodes in lock-step; these are the
per-episode reference implementations.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from cpjax.conformal.table import RegionTable
from cpjax.dynamics import Bicycle
from cpjax.mpc.backend import OSQPBackend
from cpjax.mpc.problem import MPCConfig
from cpjax.mpc.sqp import Solution, Status, solve_mpc
from cpjax.predictors.base import Predictor


@dataclasses.dataclass
class EpisodeResult:
    """One controlled episode.

    Attributes:
      x: f64[T+1, 4] robot states; u: f64[T, 2] applied inputs.
      status: per solve (one for open loop, T for closed loop); iterations, slack, time_s
        likewise. fallback: bool[T], True where a failed solve was replaced by the
        shifted previous plan or by braking.
      margin: f64[T] min_j ‖p_τ − Y_{τ,j}‖ − ε against the actual agents, τ = 1..T.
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
    cost: float
    goal_reached: bool

    @property
    def violated(self) -> bool:
        return bool(np.any(self.margin < 0))


def _margin(cfg, x, Y_true, present):
    d = np.linalg.norm(x[1:, None, :2] - Y_true, axis=-1)
    d = np.where(present, d, np.inf)
    return d.min(axis=1) - cfg.eps


def _finish(cfg, x, u, sols, fallback, pos, valid, t0, goal):
    T = len(u)
    Y_true, present = pos[t0 + 1 : t0 + T + 1], valid[t0 + 1 : t0 + T + 1]
    return EpisodeResult(
        x=x,
        u=u,
        status=[s.status for s in sols],
        iterations=[s.iterations for s in sols],
        slack=[s.slack for s in sols],
        time_s=[s.time_s for s in sols],
        fallback=fallback,
        margin=_margin(cfg, x, Y_true, present),
        cost=float(np.sum(x[1:, 3] ** 2)),
        goal_reached=bool(np.linalg.norm(x[-1, :2] - goal) <= cfg.r_goal + cfg.feas_tol),
    )


def _braking(cfg, M, v0):
    """Inputs f64[M, 2] that brake from speed v0 to a stop (never reversing)."""
    u = np.zeros((M, 2))
    v = max(float(v0), 0.0)
    for k in range(M):
        a = -min(cfg.a_max, v / cfg.dt)
        u[k, 1] = a
        v += cfg.dt * a
    return u


def open_loop(
    cfg: MPCConfig,
    predictor: Predictor,
    table: RegionTable,
    pos: np.ndarray,
    valid: np.ndarray,
    t0: int,
    x0: np.ndarray,
    goal: np.ndarray,
    backend: OSQPBackend | None = None,
) -> EpisodeResult:
    """Theorem 2: solve once at t = 0 with H = T, apply the whole sequence.

    Args:
      pos, valid: f32[S, N, 2], bool[S, N], one recording (mission step 0 at t0).
      x0: f64[4] robot state; goal: f64[2].
    """
    T = table.T
    bike = Bicycle(cfg.dt, cfg.length)
    Y = np.asarray(predictor.predict(predictor.params, jnp.asarray(pos), jnp.asarray(valid), t0, T))
    present = np.broadcast_to(valid[t0], (T, valid.shape[1]))
    sol = solve_mpc(cfg, x0, Y, present, table.C[0, :T], goal, backend=backend)
    fallback = np.zeros(T, bool)
    u = sol.u if sol.status in (Status.SOLVED, Status.MAX_ITER) and sol.u is not None else None
    if u is None:
        u = _braking(cfg, T, x0[3])
        fallback[:] = True
    x = np.asarray(bike.rollout(jnp.asarray(x0), jnp.asarray(u)), np.float64)
    return _finish(cfg, x, u, [sol], fallback, pos, valid, t0, goal)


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
    backend: OSQPBackend | None = None,
) -> EpisodeResult:
    """Algorithm 1: at every t re-predict, re-solve (warm-started from the shifted
    previous plan) and apply u_t only. H defaults to the table's horizon.

    A failed solve (INFEASIBLE or SOLVER_ERROR) falls back to the shifted previous plan,
    or to braking when there is none, and is flagged in ``fallback``.
    """
    T = table.T
    H = table.H if H is None else H
    bike = Bicycle(cfg.dt, cfg.length)
    backend = backend or OSQPBackend()
    x = np.zeros((T + 1, 4))
    x[0] = x0
    u_applied = np.zeros((T, 2))
    sols: list[Solution] = []
    fallback = np.zeros(T, bool)
    plan = None
    pj, vj = jnp.asarray(pos), jnp.asarray(valid)
    for t in range(T):
        M = T - t
        n_r = min(H, M)
        Y = np.asarray(predictor.predict(predictor.params, pj, vj, t0 + t, n_r))
        present = np.broadcast_to(valid[t0 + t], (n_r, valid.shape[1]))
        u_init = None if plan is None else plan[1:]  # the shifted previous plan
        sol = solve_mpc(cfg, x[t], Y, present, table.C[t, :n_r], goal, u_init, backend)
        sols.append(sol)
        if sol.status in (Status.SOLVED, Status.MAX_ITER) and sol.u is not None:
            plan = sol.u
        else:
            fallback[t] = True
            plan = u_init if u_init is not None else _braking(cfg, M, x[t, 3])
        u_applied[t] = plan[0]
        x[t + 1] = np.asarray(bike.step(jnp.asarray(x[t]), jnp.asarray(plan[0])))
    return _finish(cfg, x, u_applied, sols, fallback, pos, valid, t0, goal)
