"""Lock-step Monte Carlo episodes: B test episodes planned and simulated together.

One episode is a test recording of the agents (replayed: the agents do not react to the
robot, as in the paper) plus the robot's start state and goal. :func:`run_episodes`
drives any planner of the protocol (:mod:`cpjax.episodes.planners`; an MPCConfig means
cpjax's SQP): it checks its inputs, decides where the episodes run (this process, the
kept local pool, any executor: chunks of :func:`run_chunk`), and runs the open- or
closed-loop driver. Per mission step t the closed-loop driver

1. reads the predictions Ŷ_{t+κ|t} of all B episodes. A predictor is a function of the
   agents' past only, so with replayed agents the runner makes *one* batched sweep for
   every t up front (``prediction_sweep``: the encode-once path of recurrent
   predictors), which gives the same Ŷ as B·T separate calls; agents that react to the
   robot (``reactive=``, :mod:`cpjax.episodes.interactive`) are predicted each step from
   the history so far instead. The radii come from a region policy (``policy=``,
   :mod:`cpjax.episodes.policies`: the table by default, or adaptive ones that learn
   from each episode's revealed errors after every step);
2. hands the planner a :class:`~cpjax.episodes.planners.Step` and checks what it
   returns (:func:`~cpjax.episodes.planners.checked_plan`); the SQP planner solves the
   B MPC problems with :func:`~cpjax.planning.solve_mpc_batch` in lock-step, each
   warm-started from its episode's shifted previous plan;
3. steps the true nonlinear plant of all B robots with one vmapped call.

A failed solve (INFEASIBLE, SOLVER_ERROR, or inputs the runner cannot apply: INVALID)
never drops an episode: it falls back (the SQP: to the shifted previous plan, else to
braking) and the step is flagged in ``fallback``.

The per-episode controllers of :mod:`cpjax.episodes.controllers` are this runner with B = 1,
so the serial loop and the batch follow the same algorithm.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor
from types import EllipsisType
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.conformal.table import RegionTable, check_horizon
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.executors import chunks
from cpjax.episodes.interactive import ReactiveAgents, ReplayedAgents
from cpjax.episodes.planners.base import (  # noqa: F401 (braking, SLACK_TOL: re-exported)
    SLACK_TOL,
    Planner,
    PlanSpec,
    Step,
    braking,
    checked_plan,
)
from cpjax.episodes.planners.registry import as_planner
from cpjax.episodes.plant import PLANTS
from cpjax.episodes.policies import FixedTable, RegionPolicy, check_policy, revealed_cells
from cpjax.episodes.result import (  # noqa: F401 (re-exported: the runner's results)
    MODES,
    BatchResult,
    Predictions,
    Solves,
    concatenate,
)
from cpjax.episodes.safety import continuous_margin, sample_margin
from cpjax.planning import objective
from cpjax.planning.backends import OSQPSettings
from cpjax.planning.config import MPCConfig
from cpjax.predictors.base import Predictor
from cpjax.types import Mode

if TYPE_CHECKING:
    from cpjax.episodes.executors import WorkerSettings
    from cpjax.sim.reactive import ReactiveConfig


def _check_inputs(cfg, table, episodes, x0, goal, mode, H):
    """The run's inputs checked against the robot ``cfg`` (bad input raises at once):
    (x0 f64[B, 4], goal f64[B, 2], T, H)."""
    B = episodes.num_recordings
    if B < 1:
        raise ValueError("no episodes to run (the test recordings are empty).")
    x0 = np.broadcast_to(np.asarray(x0, np.float64), (B, 4)).copy()
    goal = np.broadcast_to(np.asarray(goal, np.float64), (B, 2)).copy()
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(goal))):
        raise ValueError("x0 and goal must be finite.")
    x_lo, x_hi, y_lo, y_hi = cfg.box
    for name, pts in (("x0", x0[:, :2]), ("goal", goal)):
        out = (pts[:, 0] < x_lo) | (pts[:, 0] > x_hi) | (pts[:, 1] < y_lo) | (pts[:, 1] > y_hi)
        if out.any():
            b = int(np.argmax(out))
            raise ValueError(
                f"{name}[{b}] = {tuple(float(v) for v in pts[b])} lies outside the planner's "
                f"workspace box (x in [{x_lo}, {x_hi}], y in [{y_lo}, {y_hi}]); every solve "
                "would be infeasible. Move it inside or widen MPCConfig.box."
            )
    speed = x0[:, 3]
    if ((speed < cfg.v_min) | (speed > cfg.v_max)).any():
        b = int(np.argmax((speed < cfg.v_min) | (speed > cfg.v_max)))
        raise ValueError(
            f"x0[{b}] has speed {speed[b]} outside [v_min, v_max] = [{cfg.v_min}, {cfg.v_max}]."
        )
    T = table.T
    check_horizon(table.H, T, "the table's H")  # it used to be cut to T without a word
    H = table.H if H is None else int(H)
    if not 1 <= H <= table.H:
        raise ValueError(f"H={H} must be in 1..{table.H} (the table's horizon).")
    if mode == Mode.OPEN and table.H < T:
        raise ValueError(
            f"open loop applies C_{{τ|0}} for τ = 1..T={T}; the table's horizon is only "
            f"H={table.H}. Calibrate with H = T."
        )
    if T > episodes.mission_steps:
        raise ValueError(
            f"the table has T={T} mission steps but the episodes hold only "
            f"{episodes.mission_steps} after t0={episodes.t0}."
        )
    return x0, goal, T, H


def _check_agents(mode, policy, reactive, predictions, executor, processes) -> None:
    """The region policy and the agents fit the mode and the execution."""
    if mode == Mode.OPEN and not isinstance(policy, FixedTable):
        raise ValueError(
            f"the open loop solves once at t = 0 and never observes an error, so a "
            f"{type(policy).__name__} policy has nothing to adapt to; pass policy=None or "
            "FixedTable (or use mode='closed')."
        )
    if reactive is None:
        return
    if mode != Mode.CLOSED:
        raise ValueError(
            "reactive agents need the closed loop (mode='closed'): the open loop's one "
            "plan at t = 0 never sees how they react."
        )
    if predictions is not None:
        raise ValueError(
            "reactive agents are predicted step by step from the history so far; an "
            "up-front prediction sweep (predictions=) cannot be used with them."
        )
    if executor is not None or processes > 1:
        raise ValueError(
            "reactive agents run in one process (the predictor is called every step "
            "and does not travel to workers); pass processes=1 and no executor."
        )


def execution(processes: int, executor: Executor | None, B: int) -> Executor | None:
    """Where a run's chunks go: ``executor`` if given, else the kept local pool of
    ``processes`` workers when the batch is worth splitting (B ≥ 2·processes), else
    None (this process)."""
    if executor is None and processes > 1 and B >= 2 * processes:
        from cpjax.episodes.executors import local_pool

        return local_pool(processes)
    return executor


@dataclasses.dataclass
class Trace:
    """What a driver records of B episodes: states x f64[B, T+1, 4], applied inputs u
    f64[B, T, 2], fallback bool[B, T], the per-solve records and the radii used
    C_used f64[B, T, H]."""

    x: np.ndarray
    u: np.ndarray
    fallback: np.ndarray
    solves: Solves
    C_used: np.ndarray
    policy_scores: np.ndarray | None = None

    @classmethod
    def empty(cls, B: int, T: int, H: int, n_solves: int, x0: np.ndarray) -> Trace:
        x = np.zeros((B, T + 1, 4))
        x[:, 0] = x0
        return cls(
            x,
            np.zeros((B, T, 2)),
            np.zeros((B, T), bool),
            Solves.empty(B, n_solves),
            np.zeros((B, T, H)),
        )


def _step(agents, t: int, n_r: int, x, goal, C, M: int) -> Step:
    """The planner's view of mission step t (see :class:`~cpjax.episodes.planners.Step`)."""
    hist, hist_valid = agents.history(t)
    return Step(
        t=t,
        M=M,
        x=x,
        goal=goal,
        Y=np.moveaxis(agents.forecast(t)[:n_r], -1, 0),
        C=C,
        present=agents.present(t),
        observed=agents.observed(t),
        history=hist,
        history_valid=hist_valid,
    )


def open_loop_driver(
    planner: Planner,
    agents: ReplayedAgents | ReactiveAgents,
    policy: RegionPolicy,
    x0: np.ndarray,
    goal: np.ndarray,
    spec: PlanSpec,
    H_table: int,
    bar: Any,
) -> Trace:
    """Theorem 2: the planner plans on what is known at t = 0 (the predictions Ŷ_{τ|0}
    and radii C_{τ|0}, τ = 1..T, of the policy's table). One that returns its whole plan
    at t = 0 has it applied whole (one solve); one that returns an input is asked again
    at every step, still with the t = 0 information (Ŷ_{t+1..T|0}, C_{t+1..T|0}, the
    agents' positions Ŷ_{t|0}, the history up to t = 0): T solves."""
    B, T = x0.shape[0], spec.T
    tr = Trace.empty(B, T, H_table, 1, x0)
    assert isinstance(policy, FixedTable)  # _check_agents: the open loop's only policy
    tr.C_used[:] = policy.table.C
    plant = PLANTS.get(planner.cfg)
    state = planner.init(B, x0, goal, T, spec)
    try:
        step = _step(agents, 0, T, x0, goal, tr.C_used[:, 0, :T], T)
        u, state, report, _ = checked_plan(planner, state, step, spec)
        if u.shape[1] == T:  # the whole plan
            tr.solves.record(0, report)
            tr.fallback[:] = report.fallback[:, None]
            tr.u = u
            tr.x = plant.rollout(x0, u)
        else:
            tr.solves = Solves.empty(B, T)
            for t in range(T):
                if t > 0:
                    Y_t = np.asarray(step.Y[:, 0], np.float64)  # Ŷ_{t|0}: where it is now
                    seen = np.where(step.present[..., None], Y_t, np.nan)
                    step = step._replace(
                        t=t, M=T - t, x=tr.x[:, t], Y=step.Y[:, 1:], C=step.C[:, 1:], observed=seen
                    )
                    u, state, report, _ = checked_plan(planner, state, step, spec)
                tr.solves.record(t, report)
                tr.fallback[:, t] = report.fallback
                tr.u[:, t] = u[:, 0]
                tr.x[:, t + 1] = plant.rollout(tr.x[:, t], tr.u[:, t, None])[:, 1]
    finally:
        _close(planner, state)
    bar.update(1)
    return tr


def closed_loop_driver(
    planner: Planner,
    agents: ReplayedAgents | ReactiveAgents,
    policy: RegionPolicy,
    x0: np.ndarray,
    goal: np.ndarray,
    spec: PlanSpec,
    H_table: int,
    bar: Any,
) -> Trace:
    """Algorithm 1: at every mission step the policy gives the radii, the planner plans
    and its first input is applied to the true plant; the agents move and the policy
    learns from the errors revealed."""
    B, T, H = x0.shape[0], spec.T, spec.H
    tr = Trace.empty(B, T, H_table, T, x0)
    plant = PLANTS.get(planner.cfg)  # the true nonlinear plant, batched
    pstate = policy.init(B)
    state = planner.init(B, x0, goal, T, spec)
    planned = plan_positions(planner, policy)
    if planned is not None:
        plans = np.full((B, T, H_table, 2), np.nan)  # x_{t+κ|t}: the policy's scores need them
        tr.policy_scores = np.full((B, T, H_table), np.nan)
    try:
        for t in range(T):
            M = T - t
            n_r = min(H, M)
            C_t, pstate = policy.radii(pstate, t)
            tr.C_used[:, t] = C_t
            step = _step(agents, t, n_r, tr.x[:, t], goal, tr.C_used[:, t, :n_r], M)
            u, state, report, _ = checked_plan(planner, state, step, spec)
            tr.solves.record(t, report)
            tr.fallback[:, t] = report.fallback
            tr.u[:, t] = u[:, 0]
            tr.x[:, t + 1] = plant.rollout(tr.x[:, t], tr.u[:, t, None])[:, 1]
            if planned is not None:
                P = np.asarray(planned(state), np.float64)
                n = min(H_table, P.shape[1])
                plans[:, t, :n] = P[:, :n]
                plans[:, t, 0] = tr.x[:, t + 1, :2]  # the step applied (a fallback's too)
            # the agents move to t + 1: the predictions whose target that is get scored
            agents.advance(t, tr.x[:, t], tr.x[:, t + 1])
            if planned is None:
                pstate = policy.update(pstate, t, *agents.revealed(t))
            else:
                R, rev = agents.egocentric_revealed(t, plans)
                assert tr.policy_scores is not None  # made with the plans above
                src, _ = revealed_cells(t, H_table)
                k = np.flatnonzero(rev.any(axis=0))
                tr.policy_scores[:, src[k], k] = np.where(rev[:, k], R[:, k], np.nan)
                pstate = policy.update(pstate, t, R, rev)
            bar.update(1)
    finally:
        _close(planner, state)
    return tr


def plan_positions(planner: Planner, policy: RegionPolicy) -> Callable[[Any], np.ndarray] | None:
    """The planner's ``planned(state)`` (f64[B, n, 2]: x_{t+1..t+n|t}, the positions its
    last plan reaches) when the region policy learns from the robot's plans
    (``policy.needs_plans``), else None. A planner without it is refused by name."""
    if not getattr(policy, "needs_plans", False):
        return None
    fn = getattr(planner, "planned", None)
    if not callable(fn):
        name = getattr(planner, "name", type(planner).__name__)
        raise ValueError(
            f"the {policy.name!r} region policy scores the robot's planned positions, and "
            f"planner {name!r} has no planned(state) method giving them; use the SQP "
            "planner, or add planned(state) -> f64[B, n, 2] to yours."
        )
    return fn


def _close(planner, state) -> None:
    close = getattr(planner, "close", None)
    if close is not None:
        close(state)


def run_episodes(
    planner: Planner | MPCConfig | Callable[[Step], Any],
    predictor: Predictor | None,
    table: RegionTable,
    episodes: Trajectories,
    x0: np.ndarray,
    goal: np.ndarray,
    *,
    mode: Mode | str = Mode.CLOSED,
    H: int | None = None,
    workers: int = 2,
    predictions: Predictions | None = None,
    solver: str = "osqp",
    osqp: OSQPSettings | None = None,
    processes: int = 1,
    executor: Executor | None = None,
    chunk: int | None = None,
    policy: RegionPolicy | None = None,
    reactive: ReactiveConfig | None = None,
    progress: bool = False,
) -> BatchResult:
    """Run B episodes of one planner in lock-step.

    Args:
      planner: any :class:`~cpjax.episodes.planners.Planner` (the SQP, Ipopt, sampling,
        CBF planners of :mod:`cpjax.episodes.planners`, or one's own), or an
        :class:`MPCConfig`: cpjax's SQP of that config (``solver``, ``osqp`` and
        ``workers`` configure it; other planners take their own settings).
      predictor: any Predictor. table: the C table (RegionTable with C f64[T, H]; T is
        the mission length).
      episodes: B recordings (mission step 0 at ``episodes.t0``; T steps after it).
      x0: f64[4] or f64[B, 4] robot start; goal: f64[2] or f64[B, 2].
      mode: "closed" (Algorithm 1) or "open" (Theorem 2).
      H: the closed loop's prediction horizon (default: the table's).
      workers: threads for the SQP's QPs (1: serial).
      predictions: a precomputed :class:`Predictions` of these episodes for (T, table.H).
      solver: the SQP's QP backend, "osqp" (warm-started ADMM, settings ``osqp``) or
        "piqp" (interior point; several times faster on these QPs, see docs/mpc.md).
      processes: split the batch over this many local worker processes
        (:func:`~cpjax.episodes.executors.local_pool`: spawned once and kept, so later
        calls reuse their compiled code, and rebuilt if a worker dies). The episodes are
        independent, so the result is the same as one process; it pays when B is large,
        since each worker starts JAX and compiles once (seconds; less with the
        persistent compilation cache). The planner must pickle.
      executor: or run the chunks on any ``concurrent.futures.Executor`` (a Dask
        cluster's, :func:`~cpjax.episodes.executors.dask_executor`); overrides
        ``processes``.
      chunk: episodes per task (default: B / the executor's width).
      policy: the region policy (:mod:`cpjax.episodes.policies`) the closed loop asks
        for the radii at each step and updates with each episode's revealed scores;
        None: :class:`~cpjax.episodes.policies.FixedTable` of ``table`` (the table's
        radii). The open loop plans once, so it takes the table only.
      reactive: a :class:`~cpjax.sim.reactive.ReactiveConfig`: the agents react to the
        robot (scenario 1's ORCA pedestrians with the robot among them, starting from
        each recorded episode's scene); the predictor is called each step on the
        history so far, margins and coverage are measured against what the agents did
        (returned in ``agent_pos``). Closed loop, one process. None: the recordings.
    """
    start = time.perf_counter()
    planner = as_planner(planner, solver=solver, osqp=osqp, workers=workers)
    mode = Mode.of(mode)
    x0, goal, T, H = _check_inputs(planner.cfg, table, episodes, x0, goal, mode, H)
    B = episodes.num_recordings
    policy = check_policy(policy, table)
    _check_agents(mode, policy, reactive, predictions, executor, processes)
    predictions = _replayed(predictor, predictions, reactive, episodes, T, table.H)
    executor = execution(processes, executor, B)
    if executor is not None:
        assert predictions is not None  # _check_agents: reactive agents run in-process
        shared = SharedEpisodes.of(episodes, x0, goal, predictions)
        spec = ChunkSpec(planner, table, mode, H, policy=policy)
        merged = concatenate(
            run_chunks(executor, shared, [(spec, c) for c in chunks(B, chunk, executor)])
        )
        merged.wall_s = time.perf_counter() - start
        return merged
    return run_in_process(
        planner, predictor, table, episodes, x0, goal, mode, T, H, predictions, policy,
        reactive, progress, start,
    )  # fmt: skip


def _replayed(
    predictor: Predictor | None,
    predictions: Predictions | None,
    reactive: ReactiveConfig | None,
    episodes: Trajectories,
    T: int,
    H: int,
) -> Predictions | None:
    """The predictions of the recorded agents (``predictions``, or made by ``predictor``);
    None for reactive agents, whose predictions are made as they move."""
    if reactive is not None or predictions is not None:
        return predictions
    if predictor is None:
        raise ValueError("run_episodes needs a predictor, or the predictions it makes.")
    return Predictions.of(predictor, episodes, T, H)


def run_in_process(
    planner: Planner,
    predictor: Predictor | None,
    table: RegionTable,
    episodes: Trajectories,
    x0: np.ndarray,
    goal: np.ndarray,
    mode: Mode,
    T: int,
    H: int,
    predictions: Predictions | None,
    policy: RegionPolicy,
    reactive: ReactiveConfig | None,
    progress: bool,
    start: float,
) -> BatchResult:
    """:func:`run_episodes` in this process, on checked inputs: the agents (replayed or
    reactive), the open- or closed-loop driver, then the :class:`BatchResult`."""
    B, N = episodes.num_recordings, episodes.num_agents
    if reactive is None:
        assert predictions is not None  # made by run_episodes
        pred = predictions.pred
        if pred.shape[0] != T or pred.shape[1] < table.H or pred.shape[-1] != B:
            raise ValueError(
                f"predictions of shape {pred.shape} do not match T={T}, H>={table.H}, B={B}."
            )
        agents: ReplayedAgents | ReactiveAgents = ReplayedAgents(episodes, predictions, table.H)
    else:
        agents = ReactiveAgents(predictor, episodes, T, table.H, reactive)
    spec = PlanSpec(mode, T, H, N, float(planner.cfg.dt))
    drive = open_loop_driver if mode == Mode.OPEN else closed_loop_driver
    bar = _bar(progress, 1 if mode == Mode.OPEN else T, mode)
    try:
        trace = drive(planner, agents, policy, x0, goal, spec, table.H, bar)
    finally:
        bar.close()
    agent_pos = None
    if isinstance(agents, ReactiveAgents):
        episodes, (p, sc, d) = agents.finish()
        predictions = Predictions(p, sc, d)
        agent_pos = np.asarray(episodes.pos[:, episodes.t0 : episodes.t0 + T + 1])
    assert predictions is not None
    result = batch_result(
        planner.cfg,
        mode,
        episodes,
        predictions,
        table,
        goal,
        H,
        trace.solves,
        trace.x,
        trace.u,
        trace.fallback,
        time.perf_counter() - start,
        C_used=trace.C_used,
        safety=planner.safety or "unknown",
    )
    result.policy = policy.name
    result.agent_pos = agent_pos
    result.planner = planner.name
    result.policy_scores = trace.policy_scores
    return result


def batch_result(
    cfg: MPCConfig,
    mode: Mode,
    episodes: Trajectories,
    predictions: Predictions,
    table: RegionTable,
    goal: np.ndarray,
    H: int,
    solves: Solves,
    x: np.ndarray,
    u: np.ndarray,
    fallback: np.ndarray,
    wall_s: float,
    C_used: np.ndarray | None = None,
    safety: str | None | EllipsisType = ...,
) -> BatchResult:
    """The :class:`BatchResult` of executed trajectories x f64[B, T+1, 4] (inputs u
    f64[B, T, 2], fallback bool[B, T]) against the episodes' actual agents: margins,
    cost, goal, coverage of the radii used, ``C_used`` f64[B, T, H] (None: the table's
    for every episode), ``safety`` what the planner kept between samples (default: the
    SQP's ``cfg.safety``). Every planner's episodes are reported through it, so all are
    measured alike."""
    T = table.T
    t0 = episodes.t0
    valid = np.asarray(episodes.valid)
    pos = np.asarray(episodes.pos, np.float64)
    Y_true = pos[:, t0 : t0 + T + 1]  # [B, T+1, N, 2], mission steps 0..T
    present = valid[:, t0 : t0 + T + 1]
    margin = sample_margin(x[:, 1:, :2], Y_true[:, 1:], present[:, 1:], cfg.eps)
    margin_cont = continuous_margin(x[:, :, :2], Y_true, present, cfg.eps)
    B = x.shape[0]
    if C_used is None:
        C_used = np.broadcast_to(table.C, (B, *table.C.shape)).copy()
    C = np.where(predictions.defined[None, :, : table.H], C_used, np.inf)
    scores = np.asarray(predictions.scores)[:, :, : table.H]
    covered = scores <= C
    return BatchResult(
        mode=mode,
        x=x,
        u=u,
        status=solves.status,
        iterations=solves.iterations,
        qp_iterations=solves.qp_iterations,
        slack=solves.slack,
        solve_time_s=solves.solve_time_s,
        fallback=fallback,
        margin=margin,
        margin_cont=margin_cont,
        cost=objective.paper_cost(x),
        goal_reached=np.linalg.norm(x[:, -1, :2] - goal, axis=-1) <= cfg.r_goal + cfg.feas_tol,
        scores=scores,
        covered=covered,
        wall_s=float(wall_s),
        eps=float(cfg.eps),
        H=int(H),
        L=float(cfg.L),
        C_used=C_used,
        safety=cfg.safety if isinstance(safety, EllipsisType) else safety,
    )


@dataclasses.dataclass(frozen=True)
class SharedEpisodes:
    """What every chunk of a run (every cell of a sweep) reads: the test recordings
    (pos f32[B, S, N, 2], valid bool[B, S, N], dt, t0), the robot's x0 f64[B, 4] and goal
    f64[B, 2], and the prediction sweep. On Dask it is scattered to the workers once
    (:func:`~cpjax.episodes.executors.share`); other executors get each chunk's slice."""

    pos: np.ndarray
    valid: np.ndarray
    dt: float
    t0: int
    x0: np.ndarray
    goal: np.ndarray
    predictions: Predictions

    @classmethod
    def of(
        cls, episodes: Trajectories, x0: np.ndarray, goal: np.ndarray, predictions: Predictions
    ) -> SharedEpisodes:
        return cls(
            np.asarray(episodes.pos),
            np.asarray(episodes.valid),
            float(episodes.dt),
            int(episodes.t0),
            np.asarray(x0),
            np.asarray(goal),
            predictions,
        )

    def take(self, idx: range | np.ndarray) -> SharedEpisodes:
        """The episodes ``idx`` (a range or index array)."""
        idx = np.asarray(idx)
        return dataclasses.replace(
            self,
            pos=self.pos[idx],
            valid=self.valid[idx],
            x0=self.x0[idx],
            goal=self.goal[idx],
            predictions=self.predictions.take(idx),
        )


@dataclasses.dataclass(frozen=True)
class ChunkSpec:
    """One controller run of a chunk: the planner, table, mode, horizon, QP settings and
    region policy of :func:`run_episodes` (the policy's state is per episode, so a
    chunk starts its own). ``planner`` is a Planner, or an MPCConfig: the SQP of that
    config with ``workers``, ``solver`` and ``osqp``."""

    planner: Any
    table: RegionTable
    mode: str
    H: int
    workers: int = 1
    solver: str = "osqp"
    osqp: OSQPSettings | None = None
    policy: RegionPolicy | None = None  # None: FixedTable(table)


def run_chunk(
    shared: SharedEpisodes,
    idx: range | np.ndarray | None,
    spec: ChunkSpec,
    settings: WorkerSettings | None = None,
) -> BatchResult:
    """The task a worker runs: the episodes ``idx`` of ``shared`` (None: all of them,
    when the driver already sent only the chunk) under ``spec``. ``settings``
    (:class:`~cpjax.episodes.executors.WorkerSettings`) configure the worker first."""
    from cpjax.episodes.executors import configure_worker

    if settings is not None:
        configure_worker(settings)
    part = shared if idx is None else shared.take(idx)
    episodes = Trajectories(part.pos, part.valid, part.dt, part.t0)
    return run_episodes(
        spec.planner,
        None,
        spec.table,
        episodes,
        part.x0,
        part.goal,
        mode=spec.mode,
        H=spec.H,
        workers=spec.workers,
        predictions=part.predictions,
        solver=spec.solver,
        osqp=spec.osqp,
        policy=spec.policy,
    )


def iter_chunks(
    executor: Executor | None,
    shared: SharedEpisodes,
    tasks: Sequence[tuple[ChunkSpec, range]],
    labels: list[str] | None = None,
) -> Iterator[tuple[int, BatchResult]]:
    """Run ``tasks`` (a list of (ChunkSpec, episode range)) on ``executor`` (None: here,
    in order); yield (task index, BatchResult) as each finishes. ``shared`` goes to Dask
    workers once; other executors are sent each chunk's slice. A failed task cancels the rest and
    raises, naming the chunk (and its ``labels[i]``, e.g. the sweep cell)."""
    from concurrent.futures import as_completed

    from cpjax.episodes.executors import share, worker_settings

    if executor is None:  # in this process, one chunk after another
        for i, (spec, rng) in enumerate(tasks):
            yield i, run_chunk(shared, rng, spec)
        return
    settings = worker_settings(executor)
    placed = share(executor, shared)
    futures, slices = {}, {}
    for i, (spec, rng) in enumerate(tasks):
        if placed is shared:  # no scatter: send the slice (one per range, not per cell)
            key = (rng.start, rng.stop)
            if key not in slices:
                slices[key] = shared.take(rng)
            f = executor.submit(run_chunk, slices[key], None, spec, settings)
        else:
            f = executor.submit(run_chunk, placed, rng, spec, settings)
        futures[f] = i
    try:
        for f in as_completed(futures):
            i = futures[f]
            try:
                r = f.result()
            except Exception as e:
                rng = tasks[i][1]
                of = f" of {labels[i]}" if labels else ""
                raise RuntimeError(
                    f"the chunk of episodes {rng.start}..{rng.stop - 1}{of} failed: {e}"
                ) from e
            yield i, r
    finally:
        for f in futures:
            f.cancel()


def run_chunks(
    executor: Executor | None, shared: SharedEpisodes, tasks: Sequence[tuple[ChunkSpec, range]]
) -> list[BatchResult]:
    """:func:`iter_chunks`' results in task order."""
    out: list[BatchResult | None] = [None] * len(tasks)
    for i, r in iter_chunks(executor, shared, tasks):
        out[i] = r
    return out  # type: ignore[return-value]


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _bar(progress: bool, total: int, mode: str) -> Any:
    if not progress:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=f"{mode}-loop steps", unit="step", leave=False)
