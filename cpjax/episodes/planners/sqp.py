"""The SQP planner (the default): cpjax's MPC of :mod:`cpjax.planning` behind the planner
protocol.

Per step it builds each episode's :class:`~cpjax.planning.sqp.MPCProblem` (x0 = x_t,
Ŷ_{t+1..t+n_r|t}, the policy's radii, the shifted previous plan and QP warm start, a
plan to the end of the mission), seeds the first solves from the shared library
(``MPCConfig.shared_cold_start``) and solves them in lock-step with
:func:`~cpjax.planning.solve_mpc_batch`. A failed solve falls back to the shifted
previous plan, else to braking. The open loop solves once, to convergence (no real-time
iterations: its one plan is applied whole). It reports the SQP's own slack: the
largest region violation of the applied plan.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from cpjax.compile import cached
from cpjax.episodes.planners.base import PlanReport, PlanSpec, Step, braking
from cpjax.episodes.plant import PLANTS
from cpjax.planning.backends import SHARED, OSQPSettings, make_backend
from cpjax.planning.config import MPCConfig
from cpjax.planning.dynamics import first_step_reach
from cpjax.planning.qp.shift import select_agents, shift_qp
from cpjax.planning.screen import agent_columns, reachable_agents
from cpjax.planning.sqp import MPCProblem, QPWarmStart, seed_first_solves, solve_mpc_batch
from cpjax.types import STATUS_DTYPE, USABLE, Mode
from cpjax.validate import check_int


@cached("episodes.planners.sqp.converged", maxsize=16)
def converged(cfg: MPCConfig) -> MPCConfig:
    """``cfg`` without real-time iterations (the open loop's one plan is applied whole)."""
    return dataclasses.replace(cfg, rti=False)


@dataclasses.dataclass
class SQPState:
    """The SQP's per-episode memory: plans (the last plan of each episode, f64[M, 2]),
    qps (its QP solution, the next warm start), backends (QP workspaces), pool (QP
    threads, None: serial), open_loop (the run's mode is "open": one converged plan);
    x and last: the last step's states and plans, as :meth:`SQPPlanner.planned` reads
    them."""

    plans: list[np.ndarray | None]
    qps: list[QPWarmStart | None]
    backends: list
    pool: ThreadPoolExecutor | None
    open_loop: bool = False
    x: np.ndarray | None = None  # f64[B, 4] the states the last plans start from
    last: np.ndarray | None = None  # f64[B, M, 2] the last plans (fallbacks included)
    cols: list[np.ndarray | None] | None = None  # screened: each problem's agent columns


@dataclasses.dataclass(frozen=True)
class SQPPlanner:
    """cpjax's SQP (see the module docstring).

    Attributes:
      cfg: the planner's settings. solver: the QP backend, "osqp" (warm-started ADMM,
        settings ``osqp``), "piqp" (sparse interior point), "condensed" (the condensed
        QPs in DAQP and the batched SQP, issue #26) or "condensed_ipm" (the same, the
        QPs that need region slack in one batched interior point instead of PIQP one by
        one). workers: threads for the QPs (1: serial).
      horizon: None (the paper's planner): every closed-loop plan reaches the mission's
        end, M = T − t steps (a shrinking horizon; the goal is a terminal constraint).
        An int h: a receding horizon of min(h, T − t) steps, as the conformal-MPC peers
        plan among crowds (h = 12); the goal should then be a cost
        (``MPCConfig.goal_mode = "cost"``), since a far goal cannot be reached in h
        steps. Each step's plan starts from the previous one shifted one step and
        extended by a coasting input (no steering, no acceleration; the unicycle: no
        turn, its last speed command), and its QP warm
        start is shifted the same way. The open loop always plans the whole mission.
      screen: build each episode's problem from only the agents a plan of the robot can
        reach (:mod:`cpjax.planning.screen`: the same feasible set and cost; the far
        agents' constraints cannot bind), padded to a power of two of columns, the last
        QP solution's slacks and multipliers following their agents
        (:func:`~cpjax.planning.qp.shift.select_agents`). Among crowds most pedestrians
        are out of reach, and every QP shrinks with them. False: every agent column.
    """

    cfg: MPCConfig
    solver: str = "osqp"
    osqp: OSQPSettings | None = None
    workers: int = 1
    horizon: int | None = None
    screen: bool = False
    name: str = "sqp"

    def __post_init__(self):
        if self.horizon is not None:
            check_int("SQPPlanner.horizon (or None: plan to the mission's end)", self.horizon, 1)

    @property
    def safety(self) -> str:
        return self.cfg.safety

    def init(self, B: int, x0: np.ndarray, goal: np.ndarray, T: int, spec: PlanSpec) -> SQPState:
        if self.solver in SHARED and self.workers <= 1:
            # PIQP takes no warm start, so the episodes' QPs (solved one after another)
            # share one backend: one workspace set up per step's QP shape; the condensed
            # backend solves a round's QPs in one call (and the SQPs run batched)
            backends = [make_backend(self.solver, self.osqp, max_workspaces=4)] * B
        else:  # OSQP keeps each episode's warm-started workspace; threads need their own
            backends = [make_backend(self.solver, self.osqp) for _ in range(B)]
        pool = ThreadPoolExecutor(self.workers) if self.workers > 1 else None
        state = SQPState([None] * B, [None] * B, backends, pool, spec.mode == Mode.OPEN)
        state.cols = [None] * B if self.screen else None
        return state

    def close(self, state: SQPState) -> None:
        if state.pool is not None:
            state.pool.shutdown()

    def plan(self, state: SQPState, step: Step) -> tuple[np.ndarray, SQPState, PlanReport]:
        cfg, B, n_r = self.cfg, step.B, step.n_r
        N = step.present.shape[1]
        open_loop = state.open_loop
        M = step.M if open_loop or self.horizon is None else min(step.M, self.horizon)
        known = state.cols  # the agent columns each episode's last problem had (screen)
        cols = self._columns(step) if known is not None else None
        problems = []
        for b in range(B):
            prev = state.plans[b]
            u_init, warm = None, state.qps[b]
            Y, present, Y0 = step.Y[b], np.broadcast_to(step.present[b], (n_r, N)), step.observed[b]
            if cols is not None and known is not None:
                Y, present, Y0 = _columns_of(cols[b], Y, present, Y0)
                kb = known[b]
                if warm is not None and kb is not None:
                    warm = _followed(warm, kb, cols[b])
                known[b] = cols[b]
            if prev is not None:
                u_init = prev[1 : M + 1]
                if len(u_init) < M:  # a receding horizon: coast one step further
                    u_init = np.concatenate([u_init, coasting(cfg, u_init, M - len(u_init))])
                    warm = _shifted(warm)
            problems.append(
                MPCProblem(
                    x0=step.x[b],
                    Y=Y,
                    present=present,
                    C=step.C[b],
                    goal=step.goal[b],
                    u_init=u_init,
                    warm=warm,
                    steps=None if open_loop else M,  # cold: to the mission's end (or h)
                    Y0=Y0,
                )
            )
        if step.t == 0 and cfg.shared_cold_start:
            problems = seed_first_solves(cfg, problems, self.solver, self.osqp)
        solve_cfg = converged(cfg) if open_loop else cfg
        sols = solve_mpc_batch(solve_cfg, problems, state.backends, state.pool)
        status = np.zeros(B, STATUS_DTYPE)
        iters, qp_iters = np.zeros(B, np.int64), np.zeros(B, np.int64)
        slack, secs, fallback = np.zeros(B), np.zeros(B), np.zeros(B, bool)
        plans = np.zeros((B, M, 2))
        for b, s in enumerate(sols):
            status[b], iters[b], qp_iters[b] = s.status.value, s.iterations, s.qp_iterations
            slack[b], secs[b] = s.slack, s.time_s
            shifted = problems[b].u_init if problems[b].continues else None
            if s.status in USABLE and s.u is not None:
                state.plans[b], state.qps[b] = s.u, s.qp
            else:
                state.qps[b] = None
                fallback[b] = True
                state.plans[b] = shifted if shifted is not None else braking(cfg, M, step.x[b, 3])
            plan = state.plans[b]
            assert plan is not None  # set in both branches above
            plans[b] = plan[:M]
        report = PlanReport(status, slack, fallback, iters, qp_iters, secs)
        state.x, state.last = np.array(step.x, np.float64), plans
        u = plans if open_loop else plans[:, 0]
        return u, state, report

    def _columns(self, step: Step) -> list[np.ndarray]:
        """Each episode's agent columns after the reach screen (:mod:`cpjax.planning.screen`)."""
        cfg = self.cfg
        radius = cfg.eps + cfg.L * np.asarray(step.C, np.float64)
        keep = reachable_agents(
            step.x, step.Y, step.present, radius, step.observed, cfg.dt,
            max(abs(cfg.v_min), abs(cfg.v_max)),
            first_speed=first_step_reach(cfg, np.asarray(step.x, np.float64)[:, 3]),
        )  # fmt: skip
        return [agent_columns(k) for k in keep]

    def planned(self, state: SQPState) -> np.ndarray:
        """f64[B, M, 2]: the positions x_{t+1..t+M|t} the last step's plans reach (their
        rollout on the model the SQP plans with; a fallback's plan where the solve
        failed)."""
        if state.last is None or state.x is None:
            raise ValueError("SQPPlanner.planned: no step has been planned yet.")
        return PLANTS.get(self.cfg).rollout(state.x, state.last)[:, 1:, :2]


def coasting(cfg: MPCConfig, u: np.ndarray, n: int) -> np.ndarray:
    """n coasting inputs f64[n, 2] after inputs u f64[M, 2]: the bicycle's keep its speed
    (no steering, no acceleration), the unicycle's repeat its last speed command (no
    turn; 0 after no input)."""
    out = np.zeros((n, 2))
    if cfg.model == "unicycle" and len(u):
        out[:, 1] = u[-1, 1]
    return out


def _columns_of(
    cols: np.ndarray, Y: np.ndarray, present: np.ndarray, Y0: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """One problem's Ŷ f64[n_r, W, 2], present bool[n_r, W] and observed positions
    f64[W, 2] on agent columns ``cols`` int[W] (−1: an absent column)."""
    have = cols >= 0
    j = np.maximum(cols, 0)
    Yc = np.where(have[None, :, None], np.asarray(Y, np.float64)[:, j], 0.0)
    Pc = np.asarray(present, bool)[:, j] & have[None, :]
    Y0c = None if Y0 is None else np.where(have[:, None], np.asarray(Y0, np.float64)[j], np.nan)
    return Yc, Pc, Y0c


def _followed(warm: QPWarmStart, old: np.ndarray, new: np.ndarray) -> QPWarmStart:
    """The warm start on agent columns ``new`` (agent ids) of one on columns ``old``: each
    agent's slacks and multipliers move with it, an agent new to the problem starts at 0."""
    if np.array_equal(old, new):
        return warm
    pos = {int(a): i for i, a in enumerate(old) if a >= 0}
    where = np.array([pos.get(int(a), -1) if a >= 0 else -1 for a in new], np.int64)
    st, x, y = select_agents(warm.structure, warm.x, warm.y, where)
    return QPWarmStart(st, x, y, warm.trust)


def _shifted(warm: QPWarmStart | None) -> QPWarmStart | None:
    """A receding horizon's warm start: the last QP solution shifted one stage onto the
    same shape (the SQP shifts a warm start only when the shape changes; for a shape it
    keeps, it takes the warm start as a re-solve's)."""
    if warm is None:
        return None
    x, y = shift_qp(warm.structure, warm.x, warm.y, warm.structure)
    return QPWarmStart(warm.structure, x, y, warm.trust)


def sqp_planner(cfg: MPCConfig, **kw: Any) -> SQPPlanner:
    """The SQP planner of ``cfg`` (keywords: solver, osqp, workers, horizon)."""
    return SQPPlanner(cfg, **kw)
