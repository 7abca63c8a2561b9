"""The Ipopt closed loop: the reference the batch runner is measured against (#16).

The same episodes, predictions, table and horizon rule as
``run_episodes(mode="closed")``, planned by CasADi + Ipopt
(:class:`~cpjax.planning.reference_ipopt.IpoptMPC`, hard or soft regions as ``cfg.slack``
says) instead of the SQP. At mission step t of an episode: M = T − t steps,
n_r = min(H, M) region steps with radii ``table.C[t, :n_r]``, the agents valid at t0 + t,
the predictions ``pred[t, :n_r, :, :, b]``. Every solve but an episode's first starts from
the previous plan shifted one stage (u[1:], x[1:]) and the previous multipliers shifted
with it (:func:`~cpjax.planning.reference_ipopt.shift_duals`); the first from
:func:`~cpjax.planning.sqp.initial_inputs` rolled out. A failed solve falls back as in the
runner (the shifted previous plan, else braking) and flags the step in ``fallback``. The
true plant is the runner's, and the result is built by
:func:`~cpjax.episodes.runner.batch_result`, so margins, costs and coverage are measured
by the same code.

Needs CasADi (``pip install -e ".[bench]"``).
"""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from cpjax.conformal.table import RegionTable
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.interactive import observed_at
from cpjax.episodes.plant import PLANTS
from cpjax.episodes.runner import (
    SLACK_TOL,
    BatchResult,
    Predictions,
    Solves,
    batch_result,
    braking,
    concatenate,
)
from cpjax.planning.config import MPCConfig
from cpjax.planning.reference_ipopt import IpoptMPC, shift_duals
from cpjax.planning.sqp import initial_inputs
from cpjax.types import Status


class IpoptSolvers:
    """The :class:`IpoptMPC` of each problem shape (M, n_r, N) for one planner, built on
    first use and kept: a closed loop of T steps builds T of them once and reuses them for
    every episode. ``options`` go to IpoptMPC (tol, max_iter, dual_warm_start)."""

    def __init__(self, cfg: MPCConfig, **options):
        self.cfg = cfg
        self.options = options
        self._mpcs: dict[tuple[int, int, int], IpoptMPC] = {}

    def get(self, M: int, n_r: int, N: int) -> IpoptMPC:
        key = (M, n_r, N)
        if key not in self._mpcs:
            self._mpcs[key] = IpoptMPC(self.cfg, M, n_r, N, **self.options)
        return self._mpcs[key]

    def build(self, T: int, H: int, N: int) -> IpoptSolvers:
        """Build every shape a closed loop of T steps with horizon H needs (a warm-up)."""
        for t in range(T):
            self.get(T - t, min(H, T - t), N)
        return self

    @property
    def built(self) -> int:
        """How many shapes are built."""
        return len(self._mpcs)


def ipopt_closed_loop(
    cfg: MPCConfig,
    table: RegionTable,
    episodes: Trajectories,
    x0: np.ndarray,
    goal: np.ndarray,
    *,
    H: int | None = None,
    predictions: Predictions,
    processes: int = 1,
    solvers: IpoptSolvers | None = None,
    cold_restarts: bool = True,
) -> BatchResult:
    """Run B episodes of the Ipopt closed loop (see the module docstring).

    Args:
      cfg: the planner (cfg.slack: soft regions with L1 slack priced at cfg.rho).
      table: the C table (T mission steps). episodes: B recordings (mission step 0 at
        ``episodes.t0``). x0: f64[4] or f64[B, 4]; goal: f64[2] or f64[B, 2].
      H: the prediction horizon (default: the table's).
      predictions: the runner's :class:`Predictions` of these episodes for
        (T, table.H): pred f32[T, H, N, 2, B].
      processes: split the episodes into this many chunks, each run in its own spawned
        worker process (a pool created and shut down inside the call; each worker builds
        its own solvers). The episodes are independent, so the result is the one of
        processes=1, in episode order; ``wall_s`` includes the workers' start.
      solvers: the solvers of ``cfg`` to use and keep (built on first use if None;
        ignored with processes > 1).
      cold_restarts: an episode's first (cold) solve that fails, or whose plan needs
        region slack above ``SLACK_TOL``, is restarted from the detour guesses of
        ``cfg.cold_restarts`` (as the SQP's cold restarts: steer by ±φ in the first half,
        back in the second), until one is solved without slack; the best is kept (solved
        before failed, then the lower objective J + ρ Σ s), iterations and times summed.
        From the straight guess Ipopt can settle between two regions with slack (a
        local minimum) where a detour needs none.

    Returns:
      A BatchResult, mode "closed". Per solve: status SOLVED / INFEASIBLE /
      SOLVER_ERROR (:func:`~cpjax.planning.reference_ipopt.ipopt_status`), iterations
      the Ipopt iterations, qp_iterations 0 (Ipopt solves no QPs), slack the largest region
      violation of the plan, solve_time_s the solve's own wall time (not amortised).
    """
    start = time.perf_counter()
    B, T = episodes.num_recordings, table.T
    H = table.H if H is None else int(H)
    if not 1 <= H <= table.H:
        raise ValueError(f"H={H} must be in 1..{table.H} (the table's horizon).")
    if T > episodes.mission_steps:
        raise ValueError(
            f"the table has T={T} mission steps but the episodes hold only "
            f"{episodes.mission_steps} after t0={episodes.t0}."
        )
    pred = predictions.pred
    if pred.shape[0] != T or pred.shape[1] < table.H or pred.shape[-1] != B:
        raise ValueError(
            f"predictions of shape {pred.shape} do not match T={T}, H>={table.H}, B={B}."
        )
    if processes < 1:
        raise ValueError(f"processes must be >= 1; got {processes}.")
    x0 = np.broadcast_to(np.asarray(x0, np.float64), (B, 4)).copy()
    goal = np.broadcast_to(np.asarray(goal, np.float64), (B, 2)).copy()
    n = min(processes, B)
    if n > 1:
        merged = _in_processes(cfg, table, episodes, x0, goal, H, predictions, n, cold_restarts)
    else:
        if solvers is None:
            solvers = IpoptSolvers(cfg)
        elif solvers.cfg != cfg:
            raise ValueError("solvers were built for another MPCConfig than cfg.")
        merged = _run(cfg, table, episodes, x0, goal, H, predictions, solvers, cold_restarts)
    merged.wall_s = time.perf_counter() - start
    return merged


def _run(cfg, table, episodes, x0, goal, H, predictions, solvers, restarts) -> BatchResult:
    """The closed loop of all B episodes in this process, in lock-step over t (one plant
    call a step); every solve is one episode's own."""
    B, N = episodes.num_recordings, episodes.num_agents
    T, t0 = table.T, episodes.t0
    pred = predictions.pred
    valid = np.asarray(episodes.valid)
    plant = PLANTS.get(cfg)
    solves = Solves.empty(B, T)  # qp_iterations stay 0: Ipopt solves no QPs
    status, iters, slack, stime = (
        solves.status,
        solves.iterations,
        solves.slack,
        solves.solve_time_s,
    )
    fallback = np.zeros((B, T), bool)
    x = np.zeros((B, T + 1, 4))
    x[:, 0] = x0
    u_applied = np.zeros((B, T, 2))
    # the initial point of each episode's next solve: inputs f[M, 2], states f[M+1, 4]
    # (x_0 first) and multipliers (None: primal only)
    guess_u = np.stack([initial_inputs(cfg, x0[b], goal[b], T) for b in range(B)])
    guess_x = list(plant.rollout(x0, guess_u))
    guess_u = list(guess_u)
    duals = [None] * B
    plans: list[np.ndarray | None] = [None] * B
    for t in range(T):
        M = T - t
        n_r = min(H, M)
        mpc = solvers.get(M, n_r, N)
        C = table.C[t, :n_r]
        seen = observed_at(episodes.pos, valid, t0 + t)  # f64[B, N, 2]
        no_states = []  # episodes whose next initial point needs a rollout (fallbacks)
        for b in range(B):
            lam = None if duals[b] is None else shift_duals(duals[b], mpc.layout)
            present = np.broadcast_to(valid[b, t0 + t], (n_r, N))
            Y = pred[t, :n_r, :, :, b]
            Y0 = seen[b]
            r = mpc.solve(x[b, t], Y, present, C, goal[b], guess_u[b], guess_x[b], lam, Y0)
            its, secs = r.iterations, r.time_s
            if t == 0 and restarts and _needs_restart(r):
                for phi in cfg.cold_restarts:
                    u = _detour(guess_u[b], phi)
                    xg = plant.rollout(x0[b, None], u[None])[0]
                    r2 = mpc.solve(x0[b], Y, present, C, goal[b], u, xg, None, Y0)
                    its, secs = its + r2.iterations, secs + r2.time_s
                    if _rank(r2) < _rank(r):
                        r = r2
                    if not _needs_restart(r):
                        break
            status[b, t] = r.outcome.value
            iters[b, t], slack[b, t], stime[b, t] = its, r.slack, secs
            if r.outcome is Status.SOLVED:
                plans[b], duals[b] = r.u, r.duals
                guess_x[b] = r.x[1:]
            else:
                fallback[b, t] = True
                prev = plans[b]
                plans[b] = prev[1:] if prev is not None else braking(cfg, M, x[b, t, 3])
                duals[b] = None
                no_states.append(b)
            u_applied[b, t] = plans[b][0]
            guess_u[b] = plans[b][1:]
        x[:, t + 1] = plant.rollout(x[:, t], u_applied[:, t, None])[:, 1]
        if no_states and M > 1:
            idx = np.array(no_states)
            xs = plant.rollout(x[idx, t + 1], np.stack([guess_u[b] for b in no_states]))
            for i, b in enumerate(no_states):
                guess_x[b] = xs[i]
    return batch_result(
        cfg, "closed", episodes, predictions, table, goal, H, solves, x, u_applied, fallback, 0.0
    )


def _needs_restart(r) -> bool:
    return r.outcome is not Status.SOLVED or r.slack > SLACK_TOL


def _rank(r) -> tuple[bool, float]:
    return (r.outcome is not Status.SOLVED, r.objective if np.isfinite(r.objective) else np.inf)


def _detour(u: np.ndarray, phi: float) -> np.ndarray:
    """The inputs u f64[M, 2] steering by phi in the first half and by −phi after."""
    u = u.copy()
    M = len(u)
    u[: M // 2, 0] = phi
    u[M // 2 :, 0] = -phi
    return u


def _chunk(cfg, table, arrays, x0, goal, H, predictions, restarts) -> BatchResult:
    """One worker's episodes (module level: a spawned worker imports it)."""
    pos, valid, dt, t0 = arrays
    episodes = Trajectories(pos, valid, dt, t0)
    return _run(cfg, table, episodes, x0, goal, H, predictions, IpoptSolvers(cfg), restarts)


def _in_processes(cfg, table, episodes, x0, goal, H, predictions, n, restarts) -> BatchResult:
    chunks = np.array_split(np.arange(episodes.num_recordings), n)
    pos, valid = np.asarray(episodes.pos), np.asarray(episodes.valid)
    ctx = multiprocessing.get_context("spawn")  # fork is unsafe under JAX's threads
    with ProcessPoolExecutor(n, mp_context=ctx) as pool:
        futures = [
            pool.submit(
                _chunk,
                cfg,
                table,
                (pos[idx], valid[idx], episodes.dt, episodes.t0),
                x0[idx],
                goal[idx],
                H,
                predictions.take(idx),
                restarts,
            )
            for idx in chunks
        ]
        try:
            parts = [f.result() for f in futures]
        except BrokenProcessPool as e:
            raise RuntimeError(
                f"a worker process of ipopt_closed_loop(processes={n}) died ({e}). Worker "
                "processes are spawned and re-import the main module: a script needs an `if "
                '__name__ == "__main__":` guard (or pass processes=1). A worker killed for '
                "memory gives the same error."
            ) from e
    return concatenate(parts)
