"""The CasADi + Ipopt reference planner (#16): the same NLP as the SQP, solved by Ipopt.

Per mission step and episode: M = T − t steps, n_r = min(H, M) region steps with the
policy's radii, the agents present now, the predictions Ŷ_{t+1..t+n_r|t}
(:class:`~cpjax.planning.reference_ipopt.IpoptMPC`, hard or soft regions as
``cfg.slack`` says). Every solve but an episode's first starts from the previous plan
shifted one stage (u[1:], x[1:]) and the previous multipliers shifted with it
(:func:`~cpjax.planning.reference_ipopt.shift_duals`); the first from
:func:`~cpjax.planning.sqp.initial_inputs` rolled out on the plant. A failed solve
falls back to the shifted previous plan, else braking, and its next initial point is
that plan rolled out from the state the robot reached. The open loop solves once at
t = 0 and applies the plan whole. Its report's slack is the plan's largest region
violation (Ipopt's x).

Needs CasADi (``pip install -e ".[bench]"``).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.episodes.planners.base import SLACK_TOL, PlanReport, PlanSpec, Step, braking
from cpjax.episodes.plant import PLANTS
from cpjax.planning.config import MPCConfig
from cpjax.planning.sqp import initial_inputs
from cpjax.types import STATUS_DTYPE, Mode, Status
from cpjax.validate import check_int

if TYPE_CHECKING:
    from cpjax.planning.reference_ipopt import IpoptMPC


class IpoptSolvers:
    """The :class:`IpoptMPC` of each problem shape (M, n_r, N) for one planner, built on
    first use and kept: a closed loop of T steps builds T of them once and reuses them for
    every episode. ``options`` go to IpoptMPC (tol, max_iter, dual_warm_start)."""

    def __init__(self, cfg: MPCConfig, **options):
        self.cfg = cfg
        self.options = options
        self._mpcs: dict[tuple[int, int, int], Any] = {}

    def get(self, M: int, n_r: int, N: int) -> IpoptMPC:
        from cpjax.planning.reference_ipopt import IpoptMPC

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


#: the solvers of each (cfg, options) in this process, kept between runs and chunks
SOLVERS: dict[tuple, IpoptSolvers] = {}


@dataclasses.dataclass
class IpoptState:
    """Per episode: the next solve's initial inputs guess_u (f64[M, 2]) and states
    guess_x (f64[M, 4], x_1 first), multipliers (None: primal only), the last plan, and
    the episodes whose guess_x must be rolled out from the state they reach (pending)."""

    guess_u: list[np.ndarray]
    guess_x: list[np.ndarray]
    duals: list[Any]
    plans: list[np.ndarray | None]
    pending: list[int]
    open_loop: bool


@dataclasses.dataclass(frozen=True)
class IpoptPlanner:
    """CasADi + Ipopt on the MPC's NLP (see the module docstring).

    Attributes:
      cfg: the planner's NLP (cfg.slack: soft regions with L1 slack priced at cfg.rho).
      cold_restarts: an episode's first (cold) solve that fails, or whose plan needs
        region slack above ``SLACK_TOL``, is restarted from the detour guesses of
        ``cfg.cold_restarts`` (steer by ±φ in the first half, back in the second), until
        one is solved without slack; the best is kept (solved before failed, then the
        lower objective J + ρ Σ s), iterations and times summed.
      tol, max_iter, dual_warm_start: Ipopt's options (IpoptMPC).
      horizon: None: every closed-loop plan reaches the mission's end (M = T − t). An
        int h: a receding horizon of min(h, T − t) steps, as
        :class:`~cpjax.episodes.planners.sqp.SQPPlanner`'s ``horizon`` (the goal should
        then be a cost, ``MPCConfig.goal_mode = "cost"``): each solve starts from the
        previous plan shifted one stage and extended by the SQP's coasting input, rolled
        out from the robot's state, its multipliers shifted one stage (the new last
        stage's at 0), and the region steps are the first min(n_r, M).
    """

    cfg: MPCConfig
    cold_restarts: bool = True
    tol: float = 1e-8
    max_iter: int = 500
    dual_warm_start: bool = True
    horizon: int | None = None
    name: str = "ipopt"

    def __post_init__(self):
        if self.horizon is not None:
            check_int("IpoptPlanner.horizon (or None: plan to the mission's end)", self.horizon, 1)

    @property
    def safety(self) -> str:
        return self.cfg.safety

    @property
    def solvers(self) -> IpoptSolvers:
        """This planner's solvers in this process (built on first use, then kept)."""
        opts = {"tol": self.tol, "max_iter": self.max_iter, "dual_warm_start": self.dual_warm_start}
        key = (self.cfg, tuple(sorted(opts.items())))
        if key not in SOLVERS:
            SOLVERS[key] = IpoptSolvers(self.cfg, **opts)
        return SOLVERS[key]

    def init(self, B: int, x0: np.ndarray, goal: np.ndarray, T: int, spec: PlanSpec) -> IpoptState:
        plant = PLANTS.get(self.cfg)
        guess_u = np.stack([initial_inputs(self.cfg, x0[b], goal[b], T) for b in range(B)])
        guess_x = list(plant.rollout(x0, guess_u))
        return IpoptState(
            list(guess_u), guess_x, [None] * B, [None] * B, [], spec.mode == Mode.OPEN
        )

    def plan(self, state: IpoptState, step: Step) -> tuple[np.ndarray, IpoptState, PlanReport]:
        from cpjax.planning.reference_ipopt import shift_duals

        cfg, B, M, n_r, t = self.cfg, step.B, step.M, step.n_r, step.t
        N = step.present.shape[1]
        plant = PLANTS.get(cfg)
        h = None if state.open_loop else self.horizon  # the open loop plans it all
        receding = h is not None
        if h is not None:
            M = min(M, h)
            n_r = min(n_r, M)
            # every guess fitted to M steps and rolled out from where the robot is now
            state.guess_u = [_fit(cfg, gu, M) for gu in state.guess_u]
            state.pending = list(range(B))
        if state.pending:  # fallbacks: their next initial point, from where they are now
            idx = np.array(state.pending)
            xs = plant.rollout(step.x[idx], np.stack([state.guess_u[b] for b in state.pending]))
            for i, b in enumerate(state.pending):
                state.guess_x[b] = xs[i]
            state.pending = []
        mpc = self.solvers.get(M, n_r, N)
        status = np.zeros(B, STATUS_DTYPE)
        iters, slack, secs = np.zeros(B, np.int64), np.zeros(B), np.zeros(B)
        fallback = np.zeros(B, bool)
        u = np.zeros((B, M, 2))
        for b in range(B):
            duals = state.duals[b]
            lam = None if duals is None else shift_duals(duals, mpc.layout, moved=receding)
            present = np.broadcast_to(step.present[b], (n_r, N))
            Y, C, Y0, xb = step.Y[b, :n_r], step.C[b, :n_r], step.observed[b], step.x[b]
            gu, gx = state.guess_u[b], state.guess_x[b]
            r = mpc.solve(xb, Y, present, C, step.goal[b], gu, gx, lam, Y0)
            its, sec = r.iterations, r.time_s
            if t == 0 and self.cold_restarts and _needs_restart(r):
                for phi in cfg.cold_restarts:
                    ud = _detour(gu, phi)
                    xg = plant.rollout(xb[None], ud[None])[0]
                    r2 = mpc.solve(xb, Y, present, C, step.goal[b], ud, xg, None, Y0)
                    its, sec = its + r2.iterations, sec + r2.time_s
                    if _rank(r2) < _rank(r):
                        r = r2
                    if not _needs_restart(r):
                        break
            status[b], iters[b], slack[b], secs[b] = r.outcome.value, its, r.slack, sec
            if r.outcome is Status.SOLVED:
                state.plans[b], state.duals[b] = r.u, r.duals
                state.guess_x[b] = r.x[1:]
            else:
                fallback[b] = True
                prev = state.plans[b]
                if prev is not None and receding:
                    prev = _fit(cfg, prev, M + 1)  # a plan of another length, one step on
                state.plans[b] = prev[1:] if prev is not None else braking(cfg, M, xb[3])
                state.duals[b] = None
                if M > 1:
                    state.pending.append(b)
            plan = state.plans[b]
            assert plan is not None  # set in both branches above
            u[b] = plan
            state.guess_u[b] = plan[1:]
        report = PlanReport(status, slack, fallback, iters, np.zeros(B, np.int64), secs)
        return (u if state.open_loop else u[:, 0]), state, report


def _fit(cfg: MPCConfig, u: np.ndarray, M: int) -> np.ndarray:
    """Inputs u f64[K, 2] as M steps: the first M, or extended by coasting inputs."""
    from cpjax.episodes.planners.sqp import coasting

    if len(u) >= M:
        return u[:M]
    return np.concatenate([u, coasting(cfg, u, M - len(u))])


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
