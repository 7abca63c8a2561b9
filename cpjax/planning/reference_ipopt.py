"""The same MPC as a nonlinear program in CasADi, solved with Ipopt (the paper's solver).

For the reference check and the benchmarks only: CasADi is an optional dependency
(``pip install -e ".[bench]"``), imported when an :class:`IpoptMPC` is built. The NLP
matches :mod:`cpjax.planning.qp` and the SQP (:mod:`cpjax.planning.sqp.core`): the
bicycle as equality constraints (multiple shooting), the same bounds, the same inscribed
goal polygon (or goal cost) and the same J (:func:`cpjax.planning.objective.mpc_cost`).
It has no trust region or proximal term. The regions, r_k = ε + L·C_k for present agents:

* hard (``cfg.slack`` False): ‖p_k − Ŷ_{k,j}‖² ≥ r_k², the smooth squared form;
* soft (``cfg.slack`` True), the SQP's elastic formulation with L1 slack: variables
  s_{k,j} ≥ 0, √(‖p_k − Ŷ_{k,j}‖² + τ) + s_{k,j} ≥ r_k (τ = 1e-6 m² keeps the root
  smooth at 0), and the cost J + ρ Σ s. At the optimum s = max(0, r − ‖p − Ŷ‖), so this
  is the SQP's merit J + ρ Σ (region violation).

With ``cfg.safety == "continuous"`` the regions hold over each whole interval between
samples (:mod:`cpjax.planning.geometry`), as a smooth NLP with one more variable per
interval and agent, the angle θ_{k,j} of a separating direction n = (cos θ, sin θ):
nᵀ(p_{k−1} − Ŷ_{k−1,j}) ≥ r_{k−1} and nᵀ(p_k − Ŷ_{k,j}) ≥ r_k (+ s_{k,j} in the soft
form). Both are linear in s along the interval, so they hold over it; conversely the
direction of the interval's closest point separates whenever the interval keeps out
(min_s ‖D(s)‖ − r(s) = max_n min over the two ends of nᵀD − r, by the minimax theorem),
so the formulation is exact, and at the optimum s = max(0, −min_s (‖D(s)‖ − r(s))), the
SQP's continuous violation. The first interval starts at x_0 and the agents' observed
positions Y0 (radius ε); without them it is kept at its end only.

A solve reports its :class:`~cpjax.types.Status` mapped from Ipopt's return status
(:func:`ipopt_status`), and its multipliers (:class:`IpoptDuals`), which
:func:`shift_duals` moves one stage on for the next closed-loop step.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from cpjax.planning import objective
from cpjax.planning.config import MPCConfig
from cpjax.planning.feasibility import violations
from cpjax.planning.geometry import swept_terms
from cpjax.planning.qp.assemble import goal_polygon
from cpjax.types import Status

#: m²: added under the root of the soft region constraint, √(d² + τ), smooth at d = 0
ROOT_SMOOTHING = 1e-6

_SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
_INFEASIBLE = ("Infeasible_Problem_Detected",)

# Ipopt's warm start of a primal-dual point: the point kept (almost) where it is instead
# of pushed into the interior, and a small initial barrier parameter
_WARM_OPTIONS: dict[str, Any] = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_frac": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
    "ipopt.mu_init": 1e-4,
}


def ipopt_status(return_status: str) -> Status:
    """The Status of an Ipopt return status: SOLVED (Solve_Succeeded,
    Solved_To_Acceptable_Level), INFEASIBLE (Infeasible_Problem_Detected), else
    SOLVER_ERROR (iteration limit, restoration failure, numerical trouble)."""
    if return_status in _SOLVED:
        return Status.SOLVED
    if return_status in _INFEASIBLE:
        return Status.INFEASIBLE
    return Status.SOLVER_ERROR


@dataclasses.dataclass(frozen=True)
class NLPLayout:
    """Where the blocks of one problem shape sit in the NLP.

    Variables w = [u f[M, 2], x_1..x_M f[M, 4], s f[n_r, N] (soft regions only),
    θ f[n_r, N] (continuous safety only)]; constraints g = [dynamics f[M, 4], regions
    f[n_r, N] (at the intervals' ends), regions at the intervals' starts f[n_r, N]
    (continuous safety only), goal f[goal_rows]], each block flattened row-major (stage
    first).
    """

    M: int
    n_r: int
    N: int
    slack: bool
    goal_rows: int
    swept: bool = False

    @property
    def n_s(self) -> int:
        return self.n_r * self.N if self.slack else 0

    @property
    def n_th(self) -> int:
        return self.n_r * self.N if self.swept else 0

    @property
    def n_w(self) -> int:
        return 6 * self.M + self.n_s + self.n_th

    @property
    def n_g(self) -> int:
        return 4 * self.M + self.n_r * self.N + self.n_th + self.goal_rows

    def w_blocks(self) -> tuple[tuple[int, int, bool], ...]:
        """(stages, width, staged) of u, x, s, θ in w's order (staged: one row a stage)."""
        return (
            (self.M, 2, True),
            (self.M, 4, True),
            (self.n_r if self.slack else 0, self.N, True),
            (self.n_r if self.swept else 0, self.N, True),
        )

    def g_blocks(self) -> tuple[tuple[int, int, bool], ...]:
        """(stages, width, staged) of the dynamics, region (ends, starts) and goal rows in
        g's order."""
        return (
            (self.M, 4, True),
            (self.n_r, self.N, True),
            (self.n_r if self.swept else 0, self.N, True),
            (1, self.goal_rows, False),
        )


def nlp_layout(cfg: MPCConfig, M: int, n_r: int, N: int) -> NLPLayout:
    """The layout of shape (M, n_r, N). As in the SQP, M = 1 has no goal rows: p_1 is fixed
    by the current state, so the terminal constraint is data (the episode's goal_reached
    still reports it)."""
    if not 1 <= n_r <= M or N < 0:
        raise ValueError(f"need 1 <= n_r <= M and N >= 0; got M={M}, n_r={n_r}, N={N}.")
    goal_rows = cfg.goal_sides if cfg.goal_mode == "terminal" and M > 1 else 0
    return NLPLayout(M, n_r, N, bool(cfg.slack), goal_rows, cfg.safety == "continuous")


@dataclasses.dataclass(frozen=True)
class IpoptDuals:
    """Multipliers of one solve: lam_w f64[n_w] (of the variable bounds) and lam_g
    f64[n_g] (of the constraints), in ``layout``'s order."""

    layout: NLPLayout
    lam_w: np.ndarray
    lam_g: np.ndarray


def _shift_blocks(v: np.ndarray, old, new) -> np.ndarray:
    """The blocks of v (``old``: (stages, width, staged) each) one stage on, laid out as
    ``new``: new stage k is old stage k + 1 where that exists, else 0. A block that is not
    staged (the goal rows) is kept where its width is unchanged, else 0."""
    out, i = [], 0
    for (ks, w, staged), (kn, wn, _) in zip(old, new, strict=True):
        blk = v[i : i + ks * w].reshape(ks, w)
        i += ks * w
        nb = np.zeros((kn, wn))
        if w == wn:
            m = max(0, min(kn, ks - 1)) if staged else kn
            nb[:m] = blk[1 : 1 + m] if staged else blk
        out.append(nb.ravel())
    return np.concatenate(out)


def shift_duals(duals: IpoptDuals, layout: NLPLayout, moved: bool = False) -> IpoptDuals:
    """The multipliers of a solve one stage on (the closed loop's next step), in the
    layout of the next problem: stage k + 1's multipliers become stage k's; stages the old
    solve did not have (a region step that enters the horizon, a receding horizon's new
    last stage) start at 0. Multipliers of the same layout are returned as they are (a
    re-solve) unless ``moved``: a receding horizon's next problem has the same layout
    one stage on."""
    old = duals.layout
    if old == layout and not moved:
        return duals
    if old.N != layout.N or old.slack != layout.slack or old.swept != layout.swept:
        raise ValueError(f"cannot shift the multipliers of {old} to {layout}.")
    return IpoptDuals(
        layout,
        _shift_blocks(duals.lam_w, old.w_blocks(), layout.w_blocks()),
        _shift_blocks(duals.lam_g, old.g_blocks(), layout.g_blocks()),
    )


@dataclasses.dataclass
class IpoptResult:
    """One Ipopt solve.

    Attributes:
      success: Ipopt's own success flag; status: its return status (str); outcome: the
        :class:`~cpjax.types.Status` it maps to (:func:`ipopt_status`).
      u: f64[M, 2] inputs; x: f64[M+1, 4] states (x_0 first), Ipopt's last iterate.
      cost: the planner's J (objective.mpc_cost) of (u, x), NaN for a failed solve;
        objective: Ipopt's objective, J + ρ Σ s with soft regions.
      slack: the largest region violation max(0, r − ‖p − Ŷ‖) of x over present agents
        (m; the SQP's Solution.slack); s: f64[n_r, N] the slack variables (soft regions),
        else None.
      iterations: Ipopt iterations; time_s: wall time of the solve.
      duals: the multipliers (a warm start for the next solve), None for a failed solve.
    """

    success: bool
    status: str
    u: np.ndarray
    x: np.ndarray
    cost: float
    iterations: int
    time_s: float
    outcome: Status = Status.SOLVER_ERROR
    objective: float = float("nan")
    slack: float = 0.0
    s: np.ndarray | None = None
    duals: IpoptDuals | None = None


class IpoptMPC:
    """The NLP of one shape (M steps, n_r region steps, N agents), built once in CasADi;
    :meth:`solve` sets the parameters and the initial point. A thin shell: the NLP's
    expressions are built here, the numbers come from Ipopt.

    Args:
      cfg: the planner (``cfg.slack`` picks hard or soft regions, ``cfg.rho`` their price).
      tol: Ipopt's convergence tolerance; max_iter: its iteration limit.
      dual_warm_start: solves given multipliers (``lam_init``) start Ipopt from the
        primal-dual point (warm_start_init_point, small bound push and initial barrier);
        otherwise only the primal point is used.
    """

    def __init__(
        self,
        cfg: MPCConfig,
        M: int,
        n_r: int,
        N: int,
        *,
        tol: float = 1e-8,
        max_iter: int = 500,
        dual_warm_start: bool = True,
    ):
        import casadi as ca

        lay = nlp_layout(cfg, M, n_r, N)
        self.cfg, self.M, self.n_r, self.N, self.layout = cfg, M, n_r, N, lay
        self.dual_warm_start = dual_warm_start
        U = ca.SX.sym("u", 2, M)  # column k: u_k
        X = ca.SX.sym("x", 4, M)  # column k: x_{k+1}
        # (the slacks and separating angles enter the NLP only with slack / swept rows)
        S = ca.SX.sym("s", N, n_r)  # column k: s_{k, :}
        Th = ca.SX.sym("th", N, n_r)  # column k: θ_{k, :}
        x0 = ca.SX.sym("x0", 4)
        g = ca.SX.sym("goal", 2)
        R = ca.SX.sym("r", n_r)
        act = ca.SX.sym("act", N, n_r)
        Y = ca.SX.sym("Y", 2 * N, n_r)  # column k: (x, y) of agent 0, 1, ...
        Y0 = ca.SX.sym("Y0", 2 * N)  # the agents' observed positions (interval 1's start)
        act0 = ca.SX.sym("act0", N)  # 1 where Y0 is known
        d, ell = cfg.dt, cfg.length
        dyn = []
        prev = x0
        for k in range(M):
            px, py, th, v = prev[0], prev[1], prev[2], prev[3]
            if cfg.model == "unicycle":  # planning.dynamics.Unicycle: u = (ω, v_cmd)
                w, vc = U[0, k], U[1, k]
                nxt = ca.vertcat(px + d * vc * ca.cos(th), py + d * vc * ca.sin(th), th + d * w, vc)
            else:
                phi, a = U[0, k], U[1, k]
                nxt = ca.vertcat(
                    px + d * v * ca.cos(th),
                    py + d * v * ca.sin(th),
                    th + d * v / ell * ca.tan(phi),
                    v + d * a,
                )
            dyn.append(X[:, k] - nxt)
            prev = X[:, k]
        reg, reg_start = [], []
        for k in range(n_r):
            for j in range(N):
                dx = X[0, k] - Y[2 * j, k]
                dy = X[1, k] - Y[2 * j + 1, k]
                s_kj = S[j, k] if lay.slack else 0
                if lay.swept:
                    # a separating direction for the whole interval (module docstring);
                    # inactive agents get act = 0: the rows read s >= 0
                    c, sn = ca.cos(Th[j, k]), ca.sin(Th[j, k])
                    reg.append(act[j, k] * (c * dx + sn * dy - R[k]) + s_kj)
                    r0: float | ca.SX
                    if k == 0:
                        px, py = x0[0] - Y0[2 * j], x0[1] - Y0[2 * j + 1]
                        a0, r0 = act[j, 0] * act0[j], cfg.eps
                    else:
                        px, py = X[0, k - 1] - Y[2 * j, k - 1], X[1, k - 1] - Y[2 * j + 1, k - 1]
                        a0, r0 = act[j, k] * act[j, k - 1], R[k - 1]
                    reg_start.append(a0 * (c * px + sn * py - r0) + s_kj)
                elif lay.slack:
                    reg.append(ca.sqrt(dx**2 + dy**2 + ROOT_SMOOTHING) + S[j, k] - act[j, k] * R[k])
                else:
                    # inactive agents get act = 0: the constraint reads 0 >= 0
                    reg.append(act[j, k] * (dx**2 + dy**2 - R[k] ** 2))
        goal = []
        if lay.goal_rows:
            normals, apothem = goal_polygon(cfg.goal_sides)
            for nrm in normals:
                goal.append(
                    nrm[0] * (X[0, M - 1] - g[0])
                    + nrm[1] * (X[1, M - 1] - g[1])
                    - cfg.r_goal * apothem
                )
        # the planner's J, the same expression the SQP evaluates (objective.mpc_cost)
        path = X[0:2, : M - 1] - ca.repmat(g, 1, M - 1) if M > 1 else ca.DM.zeros(2, 0)
        J = objective.mpc_cost(cfg, X[3, :], U, X[0:2, M - 1], g, sumsq=ca.sumsqr, path_miss=path)
        if lay.slack and cfg.slack_decay != 1.0:  # step k's slack priced ρ·w_k
            w_k = ca.DM(objective.region_weights(cfg, S.shape[1]))
            f = J + cfg.rho * ca.mtimes(ca.sum1(S), w_k)
        else:
            f = J + cfg.rho * ca.sum1(ca.vec(S)) if lay.slack else J
        self._J = ca.Function("J", [U, X, g], [J])
        w = ca.vertcat(
            ca.vec(U),
            ca.vec(X),
            *([ca.vec(S)] if lay.slack else []),
            *([ca.vec(Th)] if lay.swept else []),
        )
        p = ca.vertcat(x0, g, R, ca.vec(act), ca.vec(Y), Y0, act0)
        nlp = {"x": w, "p": p, "f": f, "g": ca.vertcat(*dyn, *reg, *reg_start, *goal)}
        opts: dict[str, Any] = {
            "print_time": False,
            "error_on_fail": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": max_iter,
            "ipopt.tol": tol,
        }
        self._solver = ca.nlpsol("ipopt_mpc", "ipopt", nlp, opts)
        self._warm = (
            ca.nlpsol("ipopt_mpc_warm", "ipopt", nlp, {**opts, **_WARM_OPTIONS})
            if dual_warm_start
            else self._solver
        )
        # bounds: u, x_1..x_M (box on p, speed on v), s >= 0; g: dynamics = 0,
        # regions >= 0, goal <= 0. w's blocks are column-major over (dim, stage).
        lo_u = np.tile(-cfg.input_scale, M)
        hi_u = -lo_u
        lo_x = np.tile([cfg.box[0], cfg.box[2], -np.inf, cfg.v_min], M)
        hi_x = np.tile([cfg.box[1], cfg.box[3], np.inf, cfg.v_max], M)
        free = np.full(lay.n_th, np.inf)
        self._lbw = np.concatenate([lo_u, lo_x, np.zeros(lay.n_s), -free])
        self._ubw = np.concatenate([hi_u, hi_x, np.full(lay.n_s, np.inf), free])
        n_reg = n_r * N + lay.n_th
        self._lbg = np.concatenate(
            [np.zeros(4 * M), np.zeros(n_reg), np.full(lay.goal_rows, -np.inf)]
        )
        self._ubg = np.concatenate(
            [np.zeros(4 * M), np.full(n_reg, np.inf), np.zeros(lay.goal_rows)]
        )
        self._last: IpoptDuals | None = None

    def solve(
        self,
        x0: np.ndarray,
        Y: np.ndarray,
        present: np.ndarray,
        C: np.ndarray,
        goal: np.ndarray,
        u_init: np.ndarray,
        x_init: np.ndarray,
        lam_init: IpoptDuals | None = None,
        Y0: np.ndarray | None = None,
    ) -> IpoptResult:
        """Solve from an initial point.

        Args:
          x0: f[4] current state. Y: f[n_r, N, 2] predictions (absent agents may be NaN);
            present: bool[n_r, N]; C: f[n_r] region radii (+∞ for a present agent:
            INFEASIBLE without a solve). goal: f[2].
          u_init: f[M, 2], x_init: f[M+1, 4] (x_0 first) the initial point; the slacks
            start at max(0, r − ‖p − Ŷ‖) of x_init.
          lam_init: :class:`IpoptDuals` of this shape (e.g. :func:`shift_duals` of the
            previous step's), or None.
          Y0: f[N, 2] the agents' observed positions now (NaN where unknown), where the
            first interval starts under continuous safety; None: unknown.
        """
        start = time.perf_counter()
        cfg, lay = self.cfg, self.layout
        x0 = np.asarray(x0, np.float64)
        goal = np.asarray(goal, np.float64)
        present = np.asarray(present, bool)
        Y = np.where(present[..., None], np.asarray(Y, np.float64), 0.0)
        radius = cfg.eps + cfg.L * np.asarray(C, np.float64)
        u_init, x_init = np.asarray(u_init, np.float64), np.asarray(x_init, np.float64)
        if np.any(~np.isfinite(radius)[:, None] & present):
            elapsed = time.perf_counter() - start
            nan = float("nan")
            return IpoptResult(
                False, "infinite_region", u_init, x_init, nan, 0, elapsed, Status.INFEASIBLE
            )
        radius = np.where(np.isfinite(radius), radius, 0.0)
        N = self.N
        Y0 = np.full((N, 2), np.nan) if Y0 is None else np.asarray(Y0, np.float64)
        known0 = np.isfinite(Y0).all(axis=1)
        p = np.concatenate(
            [
                x0,
                goal,
                radius,
                present.ravel(),
                Y.reshape(self.n_r, -1).ravel(),
                np.where(known0[:, None], Y0, 0.0).ravel(),
                known0.astype(np.float64),
            ]
        )  # act and Y are (agent[, xy]) x stage, column-major: stage-major rows here
        reg0, _ = violations(cfg, x_init, Y, present, radius, goal, False, Y0)
        th0 = np.zeros(lay.n_th)
        if lay.swept:
            _, _, Ds = swept_terms(
                x_init[: self.n_r, :2], x_init[1 : self.n_r + 1, :2], Y, radius, cfg.eps, Y0
            )
            th0 = np.arctan2(Ds[..., 1], Ds[..., 0]).ravel()
        w0 = np.concatenate([u_init.ravel(), x_init[1:].ravel(), reg0.ravel()[: lay.n_s], th0])
        args = dict(x0=w0, p=p, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg)
        solver = self._solver
        if lam_init is not None:
            if lam_init.layout != lay:
                raise ValueError(f"lam_init is of {lam_init.layout}; this problem is {lay}.")
            args.update(lam_x0=lam_init.lam_w, lam_g0=lam_init.lam_g)
            solver = self._warm
        sol = solver(**args)
        st = solver.stats()
        w = sol["x"].full().ravel()
        u = w[: 2 * self.M].reshape(self.M, 2)
        x = np.vstack([x0, w[2 * self.M : 6 * self.M].reshape(self.M, 4)])
        s = w[6 * self.M : 6 * self.M + lay.n_s].reshape(self.n_r, self.N) if lay.slack else None
        status = str(st.get("return_status"))
        outcome = ipopt_status(status)
        ok = outcome is Status.SOLVED
        reg, _ = violations(cfg, x, Y, present, radius, goal, False, Y0)
        duals = None
        if ok:
            duals = IpoptDuals(lay, sol["lam_x"].full().ravel(), sol["lam_g"].full().ravel())
            self._last = duals
        return IpoptResult(
            success=bool(st.get("success", ok)),
            status=status,
            u=u,
            x=x,
            cost=float(self._J(u.T, x[1:].T, goal)) if ok else float("nan"),
            iterations=int(st.get("iter_count", -1)),
            time_s=time.perf_counter() - start,
            outcome=outcome,
            objective=float(sol["f"]),
            slack=float(reg.max(initial=0.0)),
            s=s,
            duals=duals,
        )

    @property
    def last_multipliers(self) -> IpoptDuals | None:
        """The multipliers of the last successful solve (``lam_init`` of a re-solve)."""
        return self._last
