"""A sampling-based MPC (as ACP-MPC and ECP-MPC plan): candidate input sequences from a
lattice, the ones outside every region kept, the cheapest applied.

At each step every episode rolls out K candidates to the end of the mission, all B·K at
once (numpy, the bicycle of :mod:`cpjax.planning.dynamics` in float64):

* a lattice of detours: the robot steers by pure pursuit towards a waypoint beside the
  straight line to the goal (lateral ``offsets`` at ``fractions`` of the way), then
  towards the goal; its speed follows one of ``accels`` (× a_max) until the waypoint's
  step, then the constant acceleration that covers the rest of the path in the steps
  left (clipped to the input and speed bounds);
* the previous step's chosen plan, shifted one stage (its inputs as they were).

A candidate is kept when its first n_r intervals keep every region (ε + L·C against
the predictions, over each whole interval with ``cfg.safety = "continuous"``, as the
SQP: :func:`cpjax.planning.geometry.swept_terms`; at the samples with "samples") within
``feas_tol`` and it stays in the workspace box. The cheapest kept one by the planner's
J (:func:`cpjax.planning.objective.mpc_cost`) plus ``goal_weight`` × its miss of the goal
disc is applied. With none kept the robot brakes (status infeasible, a fallback step).
Its slack is the applied plan's largest region violation (≤ feas_tol by construction):
it always knows.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.episodes.planners.base import PlanReport, PlanSpec, Step, braking
from cpjax.planning.config import MPCConfig
from cpjax.planning.geometry import swept_terms
from cpjax.planning.objective import mpc_cost
from cpjax.types import STATUS_DTYPE, Mode, Status


def bicycle_rollout(cfg: MPCConfig, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """States f64[..., M+1, 4] of x0 f[..., 4] under inputs u f[..., M, 2] (x0 first)."""
    xs = [np.broadcast_to(np.asarray(x0, np.float64), u.shape[:-2] + (4,))]
    for k in range(u.shape[-2]):
        xs.append(_step(cfg, xs[-1], u[..., k, :]))
    return np.stack(xs, axis=-2)


def _step(cfg: MPCConfig, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    px, py, th, v = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    d = cfg.dt
    return np.stack(
        [
            px + d * v * np.cos(th),
            py + d * v * np.sin(th),
            th + d * v / cfg.length * np.tan(u[..., 0]),
            v + d * u[..., 1],
        ],
        axis=-1,
    )


def region_violation(
    cfg: MPCConfig,
    xs: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    C: np.ndarray,
    Y0: np.ndarray,
) -> np.ndarray:
    """f64[B, K]: the largest region violation (m) of K rollouts xs f64[B, K, M+1, 4] of
    each of B episodes against their predictions Y f[B, n_r, N, 2], radii C f[B, n_r]
    (r = ε + L·C), agents present bool[B, N] and observed Y0 f[B, N, 2] (NaN: unknown);
    over each interval (``cfg.safety == "continuous"``) or at the samples."""
    n_r = Y.shape[1]
    radius = cfg.eps + cfg.L * np.asarray(C, np.float64)
    Yb = np.asarray(Y, np.float64)[:, None]  # [B, 1, n_r, N, 2]
    with np.errstate(invalid="ignore"):  # an infinite radius: no plan keeps it
        if cfg.safety == "continuous":
            p0, p1 = xs[..., :n_r, :2], xs[..., 1 : n_r + 1, :2]
            _, f, _ = swept_terms(p0, p1, Yb, radius[:, None], cfg.eps, Y0[:, None])
            reg = np.maximum(-f, 0.0)
        else:
            d = np.linalg.norm(xs[..., 1 : n_r + 1, None, :2] - Yb, axis=-1)
            reg = np.maximum(radius[:, None, :, None] - d, 0.0)
    reg = np.where(np.isnan(reg), np.inf, reg)
    reg = np.where(present[:, None, None, :], reg, 0.0)
    return reg.max(axis=(-2, -1), initial=0.0)


@dataclasses.dataclass
class SamplingState:
    """plans: f64[B, M, 2] each episode's last applied plan (None before the first)."""

    plans: np.ndarray | None
    open_loop: bool


@dataclasses.dataclass(frozen=True)
class SamplingPlanner:
    """A sampling-based MPC (see the module docstring).

    Attributes:
      cfg: the robot, its bounds, ε, L, the goal and the safety mode.
      offsets: lateral waypoint offsets (m) beside the straight line to the goal.
      fractions: where along that line the waypoint lies (0..1).
      accels: first-phase accelerations as fractions of a_max.
      lookahead: pure-pursuit look-ahead floor (m).
      goal_weight: the price (per m) of a plan's miss of the goal disc (terminal goal).
      chunk: episodes rolled out together (memory: chunk·K·M·N floats per array).
    """

    cfg: MPCConfig
    offsets: tuple[float, ...] = (0.0, 0.5, -0.5, 1.0, -1.0, 1.5, -1.5, 2.0, -2.0, 3.0, -3.0)
    fractions: tuple[float, ...] = (0.3, 0.5, 0.7)
    accels: tuple[float, ...] = (-1.0, -0.5, -0.25, 0.0, 0.25, 0.5, 1.0)
    lookahead: float = 0.5
    goal_weight: float = 1e4
    chunk: int = 32
    name: str = "sampling"

    def __post_init__(self):
        if self.cfg.model != "bicycle":
            raise ValueError(
                f"SamplingPlanner's lattice steers the bicycle (inputs (φ, a)); got "
                f"MPCConfig.model = {self.cfg.model!r}. Use SQPPlanner or IpoptPlanner for "
                "the unicycle."
            )
        if not (self.offsets and self.fractions and self.accels):
            raise ValueError("SamplingPlanner needs at least one offset, fraction and accel.")
        if any(not 0 < f < 1 for f in self.fractions):
            raise ValueError(f"fractions must lie in (0, 1); got {self.fractions}.")
        if int(self.chunk) != self.chunk or self.chunk < 1:
            raise ValueError(f"chunk must be a positive integer; got {self.chunk}.")

    @property
    def safety(self) -> str:
        return self.cfg.safety

    @property
    def K(self) -> int:
        """Lattice candidates per episode (the shifted previous plan comes on top)."""
        return len(self.offsets) * len(self.fractions) * len(self.accels)

    def init(
        self, B: int, x0: np.ndarray, goal: np.ndarray, T: int, spec: PlanSpec
    ) -> SamplingState:
        return SamplingState(None, spec.mode == Mode.OPEN)

    def lattice(self, x: np.ndarray, goal: np.ndarray, M: int) -> np.ndarray:
        """Inputs f64[B, K, M, 2] of the lattice's candidates from states x f64[B, 4]."""
        cfg = self.cfg
        B = x.shape[0]
        off, frac, acc = (
            np.asarray(a, np.float64).reshape(-1)
            for a in np.meshgrid(self.offsets, self.fractions, self.accels, indexing="ij")
        )
        K = off.size
        p, g = x[:, None, :2], goal[:, None, :]
        line = g - p
        dist = np.linalg.norm(line, axis=-1, keepdims=True)
        along = line / np.maximum(dist, 1e-9)
        normal = np.stack([-along[..., 1], along[..., 0]], axis=-1)
        W = p + frac[None, :, None] * line + off[None, :, None] * normal  # [B, K, 2]
        path = np.linalg.norm(W - p, axis=-1) + np.linalg.norm(g - W, axis=-1)
        k1 = np.clip(np.round(frac * M).astype(int), 0, M)[None].repeat(B, 0)  # [B, K]
        a1 = acc[None] * cfg.a_max
        dt = cfg.dt
        v0 = x[:, None, 3]
        # phase 2's constant acceleration: the path left, in the steps left
        d1 = dt * (k1 * v0 + dt * a1 * k1 * (k1 - 1) / 2)
        v1 = v0 + k1 * dt * a1
        m2 = M - k1
        with np.errstate(divide="ignore", invalid="ignore"):
            a2 = (path - d1 - dt * m2 * v1) / (dt * dt * m2 * (m2 - 1) / 2)
        a2 = np.where(m2 >= 2, a2, 0.0)
        state = np.broadcast_to(x[:, None], (B, K, 4)).copy()
        u = np.zeros((B, K, M, 2))
        passed = np.zeros((B, K), bool)
        for k in range(M):
            pk = state[..., :2]
            passed |= np.sum((pk - W) * along, axis=-1) >= 0  # beside or past the waypoint
            target = np.where(passed[..., None], g, W)
            to = target - pk
            e = np.arctan2(to[..., 1], to[..., 0]) - state[..., 2]
            e = np.arctan2(np.sin(e), np.cos(e))
            look = np.maximum(np.linalg.norm(to, axis=-1), self.lookahead)
            phi = np.clip(np.arctan(2 * cfg.length * np.sin(e) / look), -cfg.phi_max, cfg.phi_max)
            a = np.where(k < k1, a1, a2)
            v = state[..., 3]
            a = np.clip(a, (cfg.v_min - v) / dt, (cfg.v_max - v) / dt)
            a = np.clip(a, -cfg.a_max, cfg.a_max)
            u[..., k, 0], u[..., k, 1] = phi, a
            state = _step(cfg, state, u[..., k, :])
        return u

    def costs(self, xs: np.ndarray, u: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """f64[b, K]: the planner's J of candidates with rollouts xs f[b, K, M+1, 4] of
        inputs u f[b, K, M, 2] towards goals f[b, 2], plus ``goal_weight`` × the miss of
        a terminal goal's disc."""
        cfg, lead = self.cfg, xs.shape[:2]

        def sumsq(a):
            return np.sum(np.square(a).reshape(*lead, -1), axis=-1)

        g = goal[:, None]
        miss = xs[..., 1:-1, :2] - g[..., None, :]
        J = mpc_cost(cfg, xs[..., 1:, 3], u, xs[..., -1, :2], g, sumsq, path_miss=miss)
        if cfg.goal_mode == "terminal":
            off = np.linalg.norm(xs[..., -1, :2] - g, axis=-1) - cfg.r_goal
            J = J + self.goal_weight * np.maximum(off, 0.0)
        return J

    def plan(
        self, state: SamplingState, step: Step
    ) -> tuple[np.ndarray, SamplingState, PlanReport]:
        cfg, B, M = self.cfg, step.B, step.M
        cand = self.lattice(step.x, step.goal, M)
        if state.plans is not None and state.plans.shape[1] == M + 1:
            cand = np.concatenate([cand, state.plans[:, None, 1:]], axis=1)
        status = np.full(B, Status.SOLVED.value, STATUS_DTYPE)
        slack = np.zeros(B)
        fallback = np.zeros(B, bool)
        chosen = np.zeros((B, M, 2))
        x_lo, x_hi, y_lo, y_hi = cfg.box
        for lo in range(0, B, self.chunk):
            sl = slice(lo, min(B, lo + self.chunk))
            u = cand[sl]
            xs = bicycle_rollout(cfg, step.x[sl, None], u)  # [b, K, M+1, 4]
            viol = region_violation(
                cfg, xs, step.Y[sl], step.present[sl], step.C[sl], step.observed[sl]
            )
            p = xs[..., 1:, :2]
            inside = np.all(
                (p[..., 0] >= x_lo)
                & (p[..., 0] <= x_hi)
                & (p[..., 1] >= y_lo)
                & (p[..., 1] <= y_hi),
                axis=-1,
            )
            J = self.costs(xs, u, step.goal[sl])
            ok = (viol <= cfg.feas_tol) & inside
            J = np.where(ok, J, np.inf)
            best = np.argmin(J, axis=1)
            for i, b in enumerate(range(sl.start, sl.stop)):
                if ok[i].any():
                    chosen[b] = u[i, best[i]]
                    slack[b] = viol[i, best[i]]
                else:
                    chosen[b] = braking(cfg, M, step.x[b, 3])
                    status[b] = Status.INFEASIBLE.value
                    fallback[b] = True
        state.plans = chosen
        K = cand.shape[1]
        report = PlanReport.make(B, status, slack, fallback, iterations=K)
        return (chosen if state.open_loop else chosen[:, 0]), state, report
