"""A control-barrier-function safety filter on a nominal go-to-goal controller.

Nominal: pure pursuit towards the goal, at the speed that covers the distance left in
the time left (the cheapest profile for J = Σ v²; the acceleration clipped to the
bounds). Filter: per episode the input
u = (φ, a) closest to the nominal (scaled by the bounds) such that, with u held for the
next ``horizon`` steps, the robot's predicted positions keep the discrete barrier
condition of every region:

    h_{i,j}(u) = ‖p_{t+i}(u) − Ŷ_{t+i|t,j}‖ − (ε + L·C_i)  ≥  (1 − γ)^i · max(h_{0,j}, 0),

h_{0,j} = ‖p_t − y_{t,j}‖ − ε the current margin to agent j, i = 2..horizon (p_{t+1}
does not depend on u_t: the bicycle's position has relative degree two). The barrier
is linearised at the nominal (finite differences of the rollout) and re-linearised at
the filtered input ``rounds`` times. Each episode's QP has two variables, so it is
solved exactly and vectorised over B by enumerating its candidate optima (the
nominal, projections onto one row, vertices of two); where no input keeps every row
the rows are relaxed by the smallest slack of :data:`SLACK_LEVELS` that admits one.

It keeps the regions at the sample times of its look-ahead (safety "samples": the
verdict's premise ``continuous_time`` breaks, at best CERTIFIED). Its slack is the
largest region violation of the held input's look-ahead against the predictions. A QP
that fails, or whose episode's rows are not met, brakes (status solver_error, a
fallback step). The open loop runs the filter forward on the model and the
predictions made at t = 0.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.episodes.planners.base import PlanReport, PlanSpec, Step, braking
from cpjax.episodes.planners.sampling import bicycle_rollout
from cpjax.planning.config import MPCConfig
from cpjax.types import STATUS_DTYPE, Mode, Status

#: the slack (m) the barrier rows are relaxed by, tried in order until the QP is feasible
SLACK_LEVELS = (0.0, 1e-3, 1e-2, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, np.inf)


@dataclasses.dataclass(frozen=True)
class CBFPlanner:
    """The CBF safety filter (see the module docstring).

    Attributes:
      cfg: the robot, its bounds, ε, L and the goal.
      gamma: the barrier's decay rate per step, in (0, 1].
      horizon: look-ahead steps the input is held for (≥ 2).
      rounds: linearisations of the barrier per step.
      lookahead: the nominal's pure-pursuit look-ahead floor (m).
      fd: the finite-difference step of the barrier's linearisation.
    """

    cfg: MPCConfig
    gamma: float = 0.5
    horizon: int = 4
    rounds: int = 2
    lookahead: float = 0.5
    fd: float = 1e-5
    name: str = "cbf"
    safety: str = "samples"

    def __post_init__(self):
        if self.cfg.model != "bicycle":
            raise ValueError(
                f"CBFPlanner steers the bicycle (its nominal and its filter read the inputs "
                f"as (φ, a)); got MPCConfig.model = {self.cfg.model!r}. Use SQPPlanner or "
                "IpoptPlanner for the unicycle."
            )
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must lie in (0, 1]; got {self.gamma}.")
        if int(self.horizon) != self.horizon or self.horizon < 2:
            raise ValueError(f"horizon must be an integer >= 2; got {self.horizon}.")
        if int(self.rounds) != self.rounds or self.rounds < 1:
            raise ValueError(f"rounds must be a positive integer; got {self.rounds}.")

    def init(self, B: int, x0: np.ndarray, goal: np.ndarray, T: int, spec: PlanSpec) -> str:
        return spec.mode

    def nominal(self, x: np.ndarray, goal: np.ndarray, M: int) -> np.ndarray:
        """f64[B, 2]: the go-to-goal input of states x f64[B, 4] with M steps left (the
        speed is that of the distance left over the time left)."""
        cfg = self.cfg
        to = goal - x[:, :2]
        e = np.arctan2(to[:, 1], to[:, 0]) - x[:, 2]
        e = np.arctan2(np.sin(e), np.cos(e))
        look = np.maximum(np.linalg.norm(to, axis=1), self.lookahead)
        phi = np.clip(np.arctan(2 * cfg.length * np.sin(e) / look), -cfg.phi_max, cfg.phi_max)
        d, v, dt = np.linalg.norm(to, axis=1), x[:, 3], cfg.dt
        a = (d / (M * dt) - v) / dt  # towards the speed that arrives as the mission ends
        return np.stack([phi, self._accel_bounds(v, np.clip(a, -cfg.a_max, cfg.a_max))], axis=1)

    def _accel_bounds(self, v, a=None):
        cfg = self.cfg
        lo = np.maximum(-cfg.a_max, (cfg.v_min - v) / cfg.dt)
        hi = np.minimum(cfg.a_max, (cfg.v_max - v) / cfg.dt)
        return (lo, hi) if a is None else np.clip(a, lo, hi)

    def _positions(self, x, u, n):
        """f64[B, n, 2]: positions p_{t+1..t+n} of x f64[B, 4] with u f64[B, 2] held."""
        held = np.repeat(u[:, None], n, axis=1)
        return bicycle_rollout(self.cfg, x, held)[:, 1:, :2]

    def filter(
        self,
        x: np.ndarray,
        goal: np.ndarray,
        Y: np.ndarray,
        C: np.ndarray,
        present: np.ndarray,
        Y0: np.ndarray | None,
        M: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u f64[B, 2], slack f64[B], ok bool[B]) of one step: the nominal filtered by
        the barrier rows of the predictions Y f[B, n_r, N, 2] with radii C f[B, n_r]."""
        cfg = self.cfg
        B, n_r, N = Y.shape[0], Y.shape[1], Y.shape[2]
        u_nom = self.nominal(x, goal, M)
        n = min(self.horizon, n_r)
        radius = cfg.eps + cfg.L * np.asarray(C, np.float64)[:, :n]  # [B, n]
        Yn = np.asarray(Y, np.float64)[:, :n]  # [B, n, N, 2]
        present = present & np.all(np.isfinite(Yn), axis=(1, 3))  # absent: NaN predictions
        Yn = np.where(present[:, None, :, None], Yn, 0.0)
        Y0 = np.asarray(Y0, np.float64)
        h0 = np.linalg.norm(x[:, None, :2] - Y0, axis=-1) - cfg.eps  # [B, N]
        h0 = np.where(np.isfinite(h0), np.maximum(h0, 0.0), 0.0)
        decay = (1 - self.gamma) ** np.arange(1, n + 1)
        rhs = decay[None, :, None] * h0[:, None, :]  # [B, n, N]
        act = np.broadcast_to(present[:, None, :], (B, n, N)).copy()
        act[:, 0] = False  # p_{t+1} does not depend on u_t
        u = u_nom.copy()
        ok = np.ones(B, bool)
        a_lo, a_hi = self._accel_bounds(x[:, 3])
        if n >= 2 and act.any():
            for _ in range(self.rounds):
                p = self._positions(x, u, n)  # [B, n, 2]
                Jc = np.zeros((B, n, 2, 2))  # ∂p_i / ∂u
                for k in range(2):
                    du = np.zeros(2)
                    du[k] = self.fd
                    Jc[..., k] = (self._positions(x, u + du, n) - self._positions(x, u - du, n)) / (
                        2 * self.fd
                    )
                D = p[:, :, None, :] - Yn  # [B, n, N, 2]
                # where the look-ahead sits on the prediction, the barrier's gradient is
                # the direction from the prediction to where the robot is now
                back = np.broadcast_to((x[:, None, None, :2] - Yn), D.shape)
                tiny = np.linalg.norm(D, axis=-1, keepdims=True) < 1e-6
                D = np.where(tiny, back, D)
                dist = np.maximum(np.linalg.norm(D, axis=-1), 1e-9)
                nrm = D / dist[..., None]
                dist = np.where(tiny[..., 0], 0.0, dist)
                h = dist - radius[:, :, None]
                G = np.einsum("bijd,bidk->bijk", nrm, Jc)  # [B, n, N, 2]
                G = np.where(act[..., None], G, 0.0)
                # G (u' − u) + h + s >= rhs  ->  G u' + s >= rhs − h + G u
                lo = rhs - h + np.einsum("bijk,bk->bij", G, u)
                lo = np.where(act, lo, -np.inf)
                # G u' >= lo, relaxed by the smallest slack level that is feasible
                u, ok_r = self._solve(G.reshape(B, -1, 2), lo.reshape(B, -1), u_nom, a_lo, a_hi)
                ok &= ok_r
        p = self._positions(x, u, n)
        d = np.linalg.norm(p[:, :, None, :] - Yn, axis=-1)
        viol = np.where(present[:, None, :], np.maximum(radius[:, :, None] - d, 0.0), 0.0)
        return u, viol.max(axis=(1, 2), initial=0.0), ok

    def _solve(self, G, lo, u_nom, a_lo, a_hi):
        """(u f64[B, 2], ok bool[B]): per episode the input closest to u_nom (scaled by
        the bounds) with G u ≥ lo − s (G f[B, R, 2], lo f[B, R], −∞: no row) and inside
        the bounds, for the smallest slack s of :data:`SLACK_LEVELS` that is feasible
        (ok: some level is). Exact: the optimum of a 2-variable QP is the unconstrained
        one, a projection onto one row's line, or a vertex of two rows; every candidate
        is enumerated and the cheapest feasible one taken."""
        cfg = self.cfg
        B = G.shape[0]
        sc = np.array([cfg.phi_max, cfg.a_max])  # z = u / sc: the cost is Euclidean in z
        box_g = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
        box_l = np.stack([-np.full(B, cfg.phi_max), -np.full(B, cfg.phi_max), a_lo, -a_hi], 1)
        Gz = np.concatenate([G * sc, np.broadcast_to(box_g * sc, (B, 4, 2))], axis=1)
        z_nom = u_nom / sc
        u = u_nom.copy()
        done = np.zeros(B, bool)
        for s in SLACK_LEVELS:
            L = np.concatenate([lo - s, box_l], axis=1)  # [B, R]
            act = np.isfinite(L)
            Lf = np.where(act, L, 0.0)
            Gf = np.where(act[..., None], Gz, 0.0)
            nn = np.maximum(np.sum(Gf * Gf, axis=-1), 1e-18)
            proj = z_nom[:, None] + ((Lf - np.einsum("brd,bd->br", Gf, z_nom)) / nn)[..., None] * Gf
            i, j = np.triu_indices(Gf.shape[1], 1)
            g1, g2 = Gf[:, i], Gf[:, j]
            det = g1[..., 0] * g2[..., 1] - g1[..., 1] * g2[..., 0]
            safe = np.where(np.abs(det) > 1e-12, det, 1.0)
            vx = (Lf[:, i] * g2[..., 1] - g1[..., 1] * Lf[:, j]) / safe
            vy = (g1[..., 0] * Lf[:, j] - Lf[:, i] * g2[..., 0]) / safe
            vert = np.stack([vx, vy], -1)
            vert = np.where((np.abs(det) > 1e-12)[..., None], vert, np.nan)
            cand = np.concatenate([z_nom[:, None], proj, vert], axis=1)  # [B, n_c, 2]
            resid = np.einsum("brd,bcd->bcr", Gf, cand) - Lf[:, None]
            feas = np.all((resid >= -1e-9) | ~act[:, None], axis=-1) & np.all(np.isfinite(cand), -1)
            cost = np.where(feas, np.sum((cand - z_nom[:, None]) ** 2, -1), np.inf)
            best = np.argmin(cost, axis=1)
            found = np.isfinite(cost[np.arange(B), best]) & ~done
            u[found] = cand[np.arange(B), best][found] * sc
            done |= found
            if done.all():
                break
        u[:, 0] = np.clip(u[:, 0], -cfg.phi_max, cfg.phi_max)
        u[:, 1] = np.clip(u[:, 1], a_lo, a_hi)
        return u, done

    def plan(self, state: str, step: Step) -> tuple[np.ndarray, str, PlanReport]:
        cfg, B = self.cfg, step.B
        if state == Mode.OPEN:  # the filter forward on the model, on the predictions at t = 0
            x, us, slack, ok = step.x.copy(), [], np.zeros(B), np.ones(B, bool)
            for k in range(step.M):
                Y0 = step.observed if k == 0 else step.Y[:, k - 1]
                u, s, o = self.filter(
                    x, step.goal, step.Y[:, k:], step.C[:, k:], step.present, Y0, step.M - k
                )
                us.append(u)
                slack, ok = np.maximum(slack, s), ok & o
                x = bicycle_rollout(cfg, x, u[:, None])[:, 1]
            u = np.stack(us, axis=1)
            for b in np.flatnonzero(~ok):
                u[b] = braking(cfg, step.M, step.x[b, 3])
        else:
            u, slack, ok = self.filter(
                step.x, step.goal, step.Y, step.C, step.present, step.observed, step.M
            )
            for b in np.flatnonzero(~ok):
                u[b] = braking(cfg, step.M, step.x[b, 3])[0]
        status = np.where(ok, Status.SOLVED.value, Status.SOLVER_ERROR.value).astype(STATUS_DTYPE)
        return u, state, PlanReport.make(B, status, slack, ~ok, iterations=self.rounds)
