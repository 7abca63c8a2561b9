"""Sequential QP for the nonlinear MPC, with a trust region on the inputs.

Each iteration linearises the bicycle along the nominal trajectory (the nonlinear rollout
of the current inputs: single shooting, so accepted iterates satisfy the dynamics
exactly), linearises the region constraints as tangent half-planes at the nominal
positions, and solves an *elastic* QP: the region rows carry slack priced at rho (user
slack) or mu_hard (hard constraints). In the manner of SCvx (successive convexification
with a trust region), the step is judged by the ratio of the actual decrease of the
penalised merit J + mu (region + goal violation of the rollout) to the decrease the QP
predicted: accept above 0.1, shrink the trust region (a box on the inputs, scaled by
their bounds) below 0.25, grow it above 0.75 on the boundary. It stops when the QP
predicts no further decrease (stationary), when the step falls below ``tol``, or after
``max_iter`` iterations. With ``exact_hessian`` the QP Hessian also holds the dynamics'
Lagrangian curvature, −Σ_d λ_{k,d} ∇²f_d(x_k, u_k) per stage, from the previous QP's
duals (PSD-projected together with the stage's cost curvature); without it convergence
is linear (see docs/mpc.md).

The SQP of one problem is a generator (:func:`sqp`): it yields typed requests
(:mod:`.requests`: Evaluate, Linearise, SolveQP) and returns a Solution. The drivers
(:mod:`.drivers`) answer the requests; the logic lives here only, so one problem and a
lock-step batch follow the same iterates.
"""

from __future__ import annotations

import dataclasses
import enum
import time
from collections.abc import Generator
from typing import Any

import numpy as np

from cpjax.compile import cached
from cpjax.planning import dynamics, objective
from cpjax.planning.config import MPCConfig
from cpjax.planning.feasibility import feasible
from cpjax.planning.qp.assemble import QPInputs
from cpjax.planning.qp.layout import QPStructure, qp_structure, structure_for
from cpjax.planning.qp.shift import shift_qp
from cpjax.planning.sqp.requests import (
    Evaluate,
    Linearise,
    MPCProblem,
    QPWarmStart,
    Request,
    Scene,
    Solution,
    SolveQP,
    SolveSQP,
)
from cpjax.planning.timing import STEP_TIMES, now
from cpjax.types import USABLE, QPStatus, Status

SQP = Generator[Request, Any, Solution]


def terminal_sensitivity(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """∂p_M/∂u_k f64[..., 2, M, 2] of the linearised dynamics x_{k+1} = A_k x_k + B_k u_k
    (A f64[..., M, 4, 4], B f64[..., M, 4, 2]; x_0 is data, so A_0 does not enter; leading
    axes are a batch)."""
    A = np.asarray(A, np.float64)
    B = np.asarray(B, np.float64)
    M = B.shape[-3]
    lead = B.shape[:-3]
    G = np.empty(lead + (2, M, 2))
    Phi = np.broadcast_to(np.eye(4)[:2], lead + (2, 4))
    for k in range(M - 1, -1, -1):
        G[..., :, k, :] = Phi @ B[..., k, :, :]
        Phi = Phi @ A[..., k, :, :]
    return G


def initial_inputs(cfg: MPCConfig, x0: np.ndarray, goal: np.ndarray, M: int) -> np.ndarray:
    """A cold-start guess f64[M, 2]: no steering, the constant acceleration that would
    cover the distance to the goal in M steps, held only while the speed stays within
    [v_min, v_max] (then the acceleration that meets the bound). At rest the bicycle's
    linearisation has no steering authority (∂θ'/∂φ ∝ v), so a guess with v > 0 matters.

    The guess must keep the speed bounds: the SQP's merit prices regions and the goal,
    not the state bounds (its QPs keep those exactly), so a first iterate beyond them
    whose QP predicts no descent was returned as the plan (issue #28: the peers' robot,
    0.8 m/s, was driven at up to 6 m/s among the crowds).

    The unicycle's guess commands the speed that covers the distance in M steps, within
    [v_min, v_max], and no turn."""
    d = float(np.linalg.norm(np.asarray(goal) - x0[:2]))
    Tm = M * cfg.dt
    if cfg.model == "unicycle":
        u = np.zeros((M, 2))
        u[:, 1] = float(np.clip(d / Tm, max(cfg.v_min, 0.0), cfg.v_max))
        return u
    a = float(np.clip(2 * (d - x0[3] * Tm) / Tm**2, -cfg.a_max, cfg.a_max))
    u = np.zeros((M, 2))
    v = float(x0[3])
    for k in range(M):
        a_k = a
        if not cfg.v_min - GUESS_SPEED_TOL <= v + cfg.dt * a <= cfg.v_max + GUESS_SPEED_TOL:
            a_k = float(np.clip(a, (cfg.v_min - v) / cfg.dt, (cfg.v_max - v) / cfg.dt))
        u[k, 1] = np.clip(a_k, -cfg.a_max, cfg.a_max)
        v += cfg.dt * u[k, 1]
    return u


#: m/s: a cold guess's speed may pass a bound by this much (rounding) before its
#: acceleration is cut to meet the bound
GUESS_SPEED_TOL = 1e-9


@dataclasses.dataclass(frozen=True)
class _Prepared:
    """A validated problem in the SQP's own terms."""

    x0: np.ndarray
    Y: np.ndarray  # NaN-free (absent agents zeroed)
    present: np.ndarray
    goal: np.ndarray
    us: np.ndarray  # the first iterate f64[M, 2]
    radius: np.ndarray  # ε + L·C, finite (0 where no agent is present)
    Y0: np.ndarray | None  # f64[N, 2] observed positions (NaN: unknown), or None
    M: int
    n_r: int
    N: int


def prepare(cfg: MPCConfig, p: MPCProblem) -> _Prepared | None:
    """Check shapes and values; None when a region the problem needs is infinite."""
    x0 = np.asarray(p.x0, np.float64)
    Y = np.asarray(p.Y, np.float64)
    present = np.asarray(p.present, bool)
    goal = np.asarray(p.goal, np.float64)
    if Y.ndim != 3 or Y.shape[2] != 2 or x0.shape != (4,) or goal.shape != (2,):
        raise ValueError(
            f"need x0 f[4], Y f[n_r, N, 2], goal f[2]; got {x0.shape}, {Y.shape}, {goal.shape}."
        )
    n_r, N = Y.shape[:2]
    M = (p.steps or n_r) if p.u_init is None else len(p.u_init)
    if M < n_r:
        raise ValueError(f"u_init has {M} steps but Y has {n_r} region steps; need M >= n_r.")
    if p.u_init is None:
        us = initial_inputs(cfg, x0, goal, M)
    else:
        us = np.clip(np.asarray(p.u_init, np.float64), -cfg.input_scale, cfg.input_scale)
    C = np.asarray(p.C, np.float64)
    if C.shape != (n_r,) or present.shape != (n_r, N):
        raise ValueError(
            f"C must be f[n_r] and present bool[n_r, N] for Y of shape {Y.shape}; got "
            f"{C.shape}, {present.shape}."
        )
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(goal))):
        raise ValueError(f"x0 and goal must be finite; got x0={x0}, goal={goal}.")
    if np.any(~np.isfinite(Y) & present[..., None]):
        raise ValueError("Y holds NaN or inf for an agent marked present; mask it out.")
    Y = np.where(present[..., None], Y, 0.0)
    radius = cfg.eps + cfg.L * C
    if np.any(~np.isfinite(radius) & present.any(axis=1)):
        return None
    radius = np.where(np.isfinite(radius), radius, 0.0)
    Y0 = None
    if p.Y0 is not None:
        Y0 = np.asarray(p.Y0, np.float64)
        if Y0.shape != (N, 2):
            raise ValueError(
                f"Y0 (the agents' observed positions) must be f[N, 2] = f[{N}, 2] for Y of "
                f"shape {Y.shape}; got {Y0.shape}."
            )
        Y0 = np.where(np.isfinite(Y0).all(axis=1, keepdims=True), Y0, np.nan)
    return _Prepared(x0, Y, present, goal, us, radius, Y0, M, n_r, N)


def prepare_many(cfg: MPCConfig, problems: list[MPCProblem]) -> list[_Prepared | None]:
    """:func:`prepare` of many problems; where they share their shapes the checks run
    once on stacked arrays (the batched SQP's path), and any problem the stacked checks
    refuse is prepared alone, so that its error names it as :func:`prepare` would."""
    if len(problems) < 2:
        return [prepare(cfg, p) for p in problems]
    try:
        shapes = {
            (
                np.shape(p.x0),
                np.shape(p.Y),
                np.shape(p.present),
                np.shape(p.C),
                np.shape(p.goal),
                None if p.u_init is None else np.shape(p.u_init),
                p.steps if p.u_init is None else None,
                None if p.Y0 is None else np.shape(p.Y0),
            )
            for p in problems
        }
    except Exception:  # noqa: BLE001 - ragged input: the one-problem checks say why
        shapes = set()
    if len(shapes) != 1:
        return [prepare(cfg, p) for p in problems]
    (sx, sY, sp, sC, sg, su, steps, sY0) = shapes.pop()
    if len(sY) != 3 or sY[2] != 2 or sx != (4,) or sg != (2,) or sC != sY[:1] or sp != sY[:2]:
        return [prepare(cfg, p) for p in problems]
    n_r, N = sY[:2]
    M = (steps or n_r) if su is None else su[0]
    if M < n_r or (sY0 is not None and sY0 != (N, 2)):
        return [prepare(cfg, p) for p in problems]
    x0 = np.array([p.x0 for p in problems], np.float64)
    goal = np.array([p.goal for p in problems], np.float64)
    Y = np.array([p.Y for p in problems], np.float64)
    present = np.array([p.present for p in problems], bool)
    C = np.array([p.C for p in problems], np.float64)
    finite = np.isfinite(x0).all(1) & np.isfinite(goal).all(1)
    finite &= ~(~np.isfinite(Y) & present[..., None]).reshape(len(problems), -1).any(1)
    if not finite.all():
        return [prepare(cfg, p) for p in problems]
    Y = np.where(present[..., None], Y, 0.0)
    radius = cfg.eps + cfg.L * C
    infinite = np.asarray((~np.isfinite(radius) & present.any(axis=2)).any(axis=1))
    radius = np.where(np.isfinite(radius), radius, 0.0)
    us: list[np.ndarray] | np.ndarray
    if su is None:
        us = [initial_inputs(cfg, x0[i], goal[i], M) for i in range(len(problems))]
    else:
        scale = cfg.input_scale
        us = np.clip(np.array([p.u_init for p in problems], np.float64), -scale, scale)
    Y0 = None
    if sY0 is not None:
        Y0 = np.array([p.Y0 for p in problems], np.float64)
        Y0 = np.where(np.isfinite(Y0).all(axis=2, keepdims=True), Y0, np.nan)
    return [
        None
        if infinite[i]
        else _Prepared(
            x0[i],
            Y[i],
            present[i],
            goal[i],
            us[i],
            radius[i],
            None if Y0 is None else Y0[i],
            M,
            n_r,
            N,
        )
        for i in range(len(problems))
    ]


def _slack_model_bias(
    st, data, xs: np.ndarray, us: np.ndarray, dead: float, merit_regions: float
) -> float:
    """The QP model's region term at the current iterate (its slacks at the rows'
    misses, at their prices) minus the merit's ``merit_regions``; 0 for the sample-time
    rows, whose model is exact there (up to the merit's dead zone, which is kept)."""
    if not st.swept:
        return 0.0
    out = slack_model_bias(
        st, data.A_vals[None], data.l[None], data.q[None], xs[None], us[None], dead
    )
    return float(out[0]) - merit_regions


def slack_model_bias(
    st: QPStructure,
    A_vals: np.ndarray,
    lo: np.ndarray,
    q: np.ndarray,
    xs: np.ndarray,
    us: np.ndarray,
    dead: float,
) -> np.ndarray:
    """The model's region term f64[b] at iterates xs f64[b, M+1, 4], us f64[b, M, 2] of b
    QPs of the swept structure ``st`` (A's values, lower bounds and linear costs f64[b, ·]):
    Σ price · max(lo − A z − dead, 0) over the region rows."""
    b, M = len(xs), st.M
    z = np.zeros((b, st.n))
    z[:, st.xi(np.arange(1, M + 1)[:, None], np.arange(4)).ravel()] = xs[:, 1:].reshape(b, -1)
    z[:, st.n_x : st.n_x + st.n_u] = us.reshape(b, -1)
    r, c = st.coo
    R = st.rows_regions
    sel = (r >= R.start) & (r < R.stop)
    Az = np.zeros((b, R.stop - R.start))
    np.add.at(Az, (slice(None), r[sel] - R.start), A_vals[:, sel] * z[:, c[sel]])  # type: ignore[arg-type]  # numpy's stubs refuse a tuple index to ufunc.at; numpy takes it
    miss = np.maximum(lo[:, R] - Az - dead, 0.0)  # the merit's dead zone, as there
    prices = q[:, st.n_x + st.n_u : st.n_x + st.n_u + st.n_s]
    return np.sum(prices * miss, axis=1)


@cached("planning.sqp.core.elastic_view", maxsize=64)
def elastic_view(cfg: MPCConfig) -> MPCConfig:
    """The QP's view of ``cfg``: slack always on, priced at rho or mu_hard (cached: the
    SQP asks for it at every solve)."""
    if cfg.slack:
        return dataclasses.replace(cfg, slack=True)
    # hard regions: one elastic price, mu_hard, at every step
    return dataclasses.replace(cfg, slack=True, rho=cfg.mu_hard, slack_decay=1.0)


def _curvature(cfg: MPCConfig, M: int, Hf: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per-stage Lagrangian Hessian blocks f64[M, 6, 6] of the dynamics (see
    :func:`curvature`)."""
    return curvature(cfg, M, Hf[None], y[None])[0]


def curvature(cfg: MPCConfig, M: int, Hf: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per-stage Lagrangian Hessian blocks f64[b, M, 6, 6] of the dynamics, −Σ_d y_{k,d}
    ∇²f_d (Hf f64[b, M, 4, 6, 6], duals y f64[b, m]), plus the stage's cost curvature,
    projected to PSD; returned without the cost part (which P's diagonal already holds)."""
    b = len(Hf)
    lam = y[:, : 4 * M].reshape(b, M, 4)
    Bk = -np.einsum("bkd,bkdij->bkij", lam, Hf)
    D = objective.stage_cost_hessian(cfg, M)
    S = Bk + np.einsum("ki,ij->kij", D, np.eye(6))
    S[:, 0, :4, :] = 0.0
    S[:, 0, :, :4] = 0.0
    w, V = np.linalg.eigh(S)
    S = np.einsum("bkij,bkj,bklj->bkil", V, np.maximum(w, 0.0), V)
    return S - np.einsum("ki,ij->kij", D, np.eye(6))


class _Loop(enum.Enum):
    """What an SQP iteration tells the loop: iterate again, or stop."""

    NEXT = enum.auto()
    STOP = enum.auto()


@dataclasses.dataclass(frozen=True)
class _Context:
    """What one SQP's iterations share: the prepared problem, the elastic QP's view of
    the config and structure, the merit's region price ``mu``, the objective's constant
    and proximal weights, the scene its rollouts are judged against, the iteration cap,
    whether the real-time iteration's acceptance applies, and the goal funnel."""

    cfg: MPCConfig
    pr: _Prepared
    backend: Any
    qcfg: MPCConfig
    st: Any
    mu: float
    const: float
    w_p: np.ndarray
    scene: Scene
    cap: int
    rti: bool
    funnel: float
    start: float

    @classmethod
    def of(
        cls,
        cfg: MPCConfig,
        pr: _Prepared,
        backend: Any,
        problem: MPCProblem,
        cold: bool,
        start: float,
    ) -> _Context:
        M, n_r, N = pr.M, pr.n_r, pr.N
        # Elastic QP: the region rows always carry slack, priced at rho (the user's slack
        # penalty) or at mu_hard for hard constraints; a hard problem whose solution still
        # needs slack is reported INFEASIBLE below.
        mu = cfg.rho if cfg.slack else cfg.mu_hard
        qcfg = elastic_view(cfg)
        st = structure_for(qcfg, M, n_r, N)
        if M == 1 and st.goal_rows:
            # p_T = p_{T-1} + Δ v cos θ is fixed by the current state: no input moves it, so
            # the terminal constraint is data, not a constraint (it is still reported by the
            # episode's goal_reached)
            st = qp_structure(M, n_r, N, True, 0, st.swept)
        const = objective.cost_constant(cfg, pr.goal, st.M)
        w_p = objective.prox_weights(cfg)
        scene = Scene(cfg, pr.Y, pr.present, pr.radius, pr.goal, st.goal_rows > 0, pr.Y0)
        continues = problem.continues and not cold
        cap = cfg.max_iter_warm if continues and cfg.max_iter_warm is not None else cfg.max_iter
        rti = cfg.rti and (continues or problem.first) and not cold
        # the goal funnel: with adaptive_penalty no step may take the goal violation beyond
        # max(funnel, its current value): feas_tol for a warm solve, cold_funnel for a
        # first solve (whose plan the corrections and later iterations still pull in)
        funnel = cfg.feas_tol if continues else cfg.cold_funnel
        return cls(cfg, pr, backend, qcfg, st, mu, const, w_p, scene, cap, rti, funnel, start)

    def merit_of(
        self, mu_goal: float, xs: np.ndarray, us: np.ndarray, reg: np.ndarray, gv: float
    ) -> tuple[float, np.ndarray, float, float]:
        """(J, reg, gv, merit) of a rollout xs of us with region and goal misses reg, gv."""
        cfg = self.cfg
        J = objective.plan_cost(cfg, xs, us, self.pr.goal)
        # misses within half the tolerance are not penalised: the QP meets the goal polygon
        # and the region half-planes exactly in its linearised states, and the rollout then
        # misses them by the linearisation error (~1e-4 m), which, priced at mu, posed as
        # a descent the QP predicted and never delivered (it stalled the SQP at tiny trust
        # radii). SOLVED still needs the full misses within feas_tol.
        dead = 0.5 * cfg.feas_tol
        pen_r = float(objective.weighted_misses(cfg, reg, dead).sum())
        pen_g = max(gv - dead, 0.0)
        return J, reg, gv, J + self.mu * pen_r + mu_goal * pen_g

    def merit_of_reg(self, reg: np.ndarray) -> float:
        return self.mu * float(
            objective.weighted_misses(self.cfg, reg, 0.5 * self.cfg.feas_tol).sum()
        )


@dataclasses.dataclass
class _Iterate:
    """The SQP's state: the iterate (inputs us, their rollout xs, its J, misses reg and
    gv, merit), the trust radius, the linearisation at the iterate (None: to redo), the
    curvature blocks and the duals they come from, the QP warm start, the goal's merit
    price ``mu_goal``, and the counts."""

    xs: np.ndarray
    us: np.ndarray
    J: float
    reg: np.ndarray
    gv: float
    merit: float
    trust: float
    mu_goal: float
    blocks: np.ndarray | None = None
    pending_y: np.ndarray | None = None  # duals of the accepted QP: curvature at the new point
    warm_x: np.ndarray | None = None
    warm_y: np.ndarray | None = None
    lin: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (A, B, c) at the iterate
    it: int = 0
    qp_it: int = 0
    qp_time: float = 0.0
    qp_errors: int = 0
    converged: bool = False
    rti_done: bool = False

    def take(
        self,
        xs: np.ndarray,
        us: np.ndarray,
        J: float,
        reg: np.ndarray,
        gv: float,
        merit: float,
    ) -> None:
        """Move to the iterate us (its rollout xs, J, misses and merit)."""
        self.us, self.xs, self.J, self.reg, self.gv, self.merit = us, xs, J, reg, gv, merit


def sqp(
    cfg: MPCConfig,
    problem: MPCProblem,
    backend: Any,
    cold: bool = False,
    u_init: np.ndarray | None = None,
) -> SQP:
    """The SQP of one problem as a generator of requests; returns its Solution.

    ``u_init`` overrides the problem's initial inputs (a cold restart's guess); ``cold``
    marks such a restart (the warm iteration cap does not apply).
    """
    start = time.perf_counter()
    if u_init is not None:
        problem = dataclasses.replace(problem, u_init=u_init, warm=None)
    pr = prepare(cfg, problem)
    if pr is None:
        inf = float("inf")
        return Solution(Status.INFEASIBLE, None, None, 0, 0, inf, inf, time.perf_counter() - start)
    ctx = _Context.of(cfg, pr, backend, problem, cold, start)
    # the goal's penalty in the merit: mu, or with adaptive_penalty the classic exact-
    # penalty rule, twice the largest goal multiplier of the QPs so far plus one (kept
    # nondecreasing, at most mu); a goal penalty of 1e4 against multipliers of ~100 made
    # every linearisation error of p_M (~1 mm) read as an ascent (the Maratos effect)
    mu_goal = 1.0 if cfg.adaptive_penalty else ctx.mu
    xs, reg0, gv0 = yield Evaluate(pr.x0, pr.us, ctx.scene)
    J, reg, gv, merit = ctx.merit_of(mu_goal, xs, pr.us, reg0, gv0)
    s = _Iterate(xs, pr.us, J, reg, gv, merit, cfg.trust_init, mu_goal)
    warm = problem.warm
    if warm is not None and problem.u_init is not None:
        # the previous step's QP solution, shifted one stage: a primal-dual warm start
        # for OSQP and dynamics multipliers for the curvature of the first QP
        if warm.structure == ctx.st:  # the same problem shape: a re-solve, nothing to shift
            s.warm_x, s.warm_y = np.array(warm.x), np.array(warm.y)
        else:
            s.warm_x, s.warm_y = shift_qp(warm.structure, warm.x, warm.y, ctx.st)
        s.pending_y = s.warm_y
        s.trust = min(cfg.trust_max, max(2 * warm.trust, 1e-3))  # where the last solve ended
    while s.it < ctx.cap:
        s.it += 1
        out = yield from _iteration(ctx, s)
        if isinstance(out, Solution):
            return out
        if out is _Loop.STOP:
            break
    return _solution(ctx, s)


def _iteration(ctx: _Context, s: _Iterate) -> Generator[Request, Any, _Loop | Solution]:
    """One SQP iteration: the QP at the iterate, its predicted decrease, the step (with
    second-order corrections) and the trust region's verdict on it."""
    cfg = ctx.cfg
    if s.lin is None:
        A, B, c, Hf = yield Linearise(s.xs[:-1], s.us)
        s.lin = (A, B, c)
        if s.pending_y is not None and cfg.exact_hessian:
            t_c = now()
            s.blocks = _curvature(cfg, ctx.pr.M, Hf, s.pending_y)
            STEP_TIMES.add("linearise", now() - t_c)
    A, B, c = s.lin
    use_blocks = s.blocks is not None and cfg.exact_hessian
    pr = ctx.pr
    inputs = QPInputs(
        pr.x0, A, B, c, s.xs, s.us, pr.Y, pr.present, pr.radius, pr.goal, s.trust,
        s.blocks if use_blocks else None, pr.Y0,
    )  # fmt: skip
    trust_qp = s.trust
    res, data = yield SolveQP(ctx.backend, ctx.st, ctx.qcfg, inputs, s.warm_x, s.warm_y)
    s.qp_it += res.iterations
    s.qp_time += res.solve_time_s
    if res.status is not QPStatus.SOLVED:
        return _qp_failed(ctx, s, res.status)
    s.warm_x, s.warm_y = res.x, res.y
    if cfg.adaptive_penalty and res.y is not None and ctx.st.goal_rows:
        need = min(ctx.mu, 2.0 * float(np.abs(res.y[ctx.st.rows_goal]).max(initial=0.0)) + 1.0)
        if need > s.mu_goal:
            s.mu_goal = need
            s.J, s.reg, s.gv, s.merit = ctx.merit_of(s.mu_goal, s.xs, s.us, s.reg, s.gv)
    u_new, predicted = _predicted_decrease(ctx, s, res.x, data, s.blocks if use_blocks else None)
    if predicted <= cfg.tol_merit * max(1.0, abs(s.J)):
        if feasible(cfg, s.reg, s.gv):
            s.converged = True  # the linearisation sees no more descent: stationary
            return _Loop.STOP
        # infeasible yet no predicted descent: the model (curvature included) is too
        # pessimistic at this radius; shrink and retry rather than give up
        s.trust *= 0.5
        if s.trust < 1e-6:
            s.converged = True
            return _Loop.STOP
        return _Loop.NEXT
    trial = yield from _corrected_step(ctx, s, u_new, res.x, A, B)
    return _judge(ctx, s, trial, predicted, trust_qp, res.y)


#: how many numerical QP failures (QPStatus.ERROR: OSQP at its iteration cap, say) a
#: solve retries with a halved trust region before it gives up. It was 2 until
#: 2026-12-22: on a fresh install the hard continuous crossing of
#: tests/test_reference_ipopt.py had OSQP hit its cap on three subproblems in a row
#: (SOLVER_ERROR), and with 5 it is SOLVED at both 20 000 and 100 000 OSQP iterations.
QP_ERROR_RETRIES = 5


def _qp_failed(ctx: _Context, s: _Iterate, status: QPStatus) -> _Loop | Solution:
    """After a QP that did not solve: a wider trust region (infeasible), a smaller step
    (a numerical failure), the last good iterate, or the failed Solution."""
    cfg = ctx.cfg
    if status is QPStatus.INFEASIBLE and s.trust < cfg.trust_max:
        s.trust = min(cfg.trust_max, 2 * s.trust)  # maybe the trust region is too tight
        return _Loop.NEXT
    if status is QPStatus.ERROR:
        s.qp_errors += 1
        if s.it > 1 and s.qp_errors <= QP_ERROR_RETRIES:
            # a numerical failure of the QP solver on one subproblem: retry a
            # smaller step from the current iterate (and drop the warm start)
            s.trust *= 0.5
            s.warm_x = s.warm_y = None
            return _Loop.NEXT
        if s.it > 1 and feasible(cfg, s.reg, s.gv):
            return _Loop.STOP  # keep the last good iterate; reported MAX_ITER below
    failed = Status.INFEASIBLE if status is QPStatus.INFEASIBLE else Status.SOLVER_ERROR
    elapsed = time.perf_counter() - ctx.start
    slack_now = float(s.reg.max(initial=0))
    return Solution(failed, s.us, s.xs, s.it, s.qp_it, slack_now, s.J, elapsed, s.qp_time, None)


def _predicted_decrease(
    ctx: _Context, s: _Iterate, z: np.ndarray, data: Any, blocks: np.ndarray | None
) -> tuple[np.ndarray, float]:
    """The QP solution z's inputs f64[M, 2] and the merit decrease the QP's model (with
    the curvature ``blocks`` the QP had) predicts for them (proximal term excluded)."""
    cfg, st, M, w_p, us = ctx.cfg, ctx.st, ctx.pr.M, ctx.w_p, s.us
    u_new = np.clip(z[st.n_x : st.n_x + st.n_u].reshape(M, 2), -cfg.input_scale, cfg.input_scale)
    prox = float(np.sum(w_p * (u_new - us) ** 2))
    # the QP's model of the merit at its solution (proximal term excluded)
    stage_idx = st.stage_index
    zk = np.zeros((M, 6))
    zk[:, 4:] = z[stage_idx[:, 4:]]
    zk[1:, :4] = z[stage_idx[1:, :4]]
    quad = 0.5 * float(np.sum(data.P_diag * z * z))
    if blocks is not None:
        quad += 0.5 * float(np.einsum("ki,kij,kj->", zk, blocks, zk))
    model = quad + float(data.q @ z) + ctx.const + data.const
    model += float(np.sum(w_p * us**2)) - prox  # undo the prox terms in P and q
    # the model's own region penalty at the current point replaces the merit's: the
    # swept rows price an interval's miss at both ends (MPCConfig.safety), which at
    # the nominal can exceed the merit's ρ·(violation) (a price floor, a rotated
    # first-interval normal), and a predicted decrease measured from the merit would
    # then read as none (the SQP stopped early under forced slack, issue #25)
    bias = _slack_model_bias(st, data, s.xs, us, 0.5 * cfg.feas_tol, ctx.merit_of_reg(s.reg))
    return u_new, s.merit + bias - model


def _corrected_step(
    ctx: _Context, s: _Iterate, u_new: np.ndarray, z: np.ndarray, A: np.ndarray, B: np.ndarray
) -> Generator[Request, Any, tuple]:
    """The rollout of the step u_new and its second-order corrections: (J, reg, gv,
    merit, u, xs) of the step kept."""
    cfg, st, M = ctx.cfg, ctx.st, ctx.pr.M
    xs_n, reg_n, gv_n = yield Evaluate(ctx.pr.x0, u_new, ctx.scene)
    J_n, reg_n, gv_n, merit_n = ctx.merit_of(s.mu_goal, xs_n, u_new, reg_n, gv_n)
    G = None
    for _ in range(cfg.soc_steps if st.goal_rows else 0):
        if gv_n <= 0.5 * cfg.feas_tol:
            break
        # second-order correction of the terminal position (no QP): the minimum-norm
        # change of the scaled inputs that moves the rollout's p_M back to the QP's,
        # through the linearisation's sensitivity ∂p_M/∂u; kept if the merit drops
        if G is None:
            G = (terminal_sensitivity(A, B) * cfg.input_scale).reshape(2, -1)
        e = xs_n[-1, :2] - z[[st.xi(M, 0), st.xi(M, 1)]]
        du = -(G.T @ np.linalg.solve(G @ G.T + 1e-12 * np.eye(2), e)).reshape(M, 2)
        u_c = np.clip(u_new + du * cfg.input_scale, -cfg.input_scale, cfg.input_scale)
        xs_c, reg_c, gv_c = yield Evaluate(ctx.pr.x0, u_c, ctx.scene)
        c_parts = ctx.merit_of(s.mu_goal, xs_c, u_c, reg_c, gv_c)
        if c_parts[3] < merit_n:
            u_new, xs_n = u_c, xs_c
            J_n, reg_n, gv_n, merit_n = c_parts
        else:
            break
    return J_n, reg_n, gv_n, merit_n, u_new, xs_n


def _judge(
    ctx: _Context, s: _Iterate, trial: tuple, predicted: float, trust_qp: float, y: Any
) -> _Loop:
    """The trust region's verdict on a step: taken by the real-time iteration's test,
    accepted (the trust region grown or shrunk), or rejected (shrunk)."""
    cfg = ctx.cfg
    J_n, reg_n, gv_n, merit_n, u_new, xs_n = trial
    ratio = (s.merit - merit_n) / predicted
    if cfg.adaptive_penalty and gv_n > max(ctx.funnel, s.gv):
        ratio = -np.inf  # outside the goal funnel: rejected
    step = float(np.max(np.abs(u_new - s.us) / cfg.input_scale))
    full_step = step < 0.9 * trust_qp  # not cut by the trust region
    if ctx.rti and ratio >= cfg.rti_ratio and full_step and feasible(cfg, reg_n, gv_n):
        # the real-time iteration's acceptance test (MPCConfig.rti): a full step that
        # the quadratic model predicted well, meeting the hard constraints
        s.take(xs_n, u_new, J_n, reg_n, gv_n, merit_n)
        s.rti_done = True
        return _Loop.STOP
    if ratio > 0.1:  # accept
        s.take(xs_n, u_new, J_n, reg_n, gv_n, merit_n)
        s.lin, s.pending_y = None, y
        if ratio > 0.75 and step >= 0.9 * s.trust:
            s.trust = min(cfg.trust_max, 2 * s.trust)
        elif ratio < 0.25:
            s.trust *= 0.5
        if step < cfg.tol:
            s.converged = True
            return _Loop.STOP
    else:
        s.trust = 0.5 * min(s.trust, max(step, cfg.tol))
        if s.trust < 1e-6:
            s.converged = True
            return _Loop.STOP
    return _Loop.NEXT


def _solution(ctx: _Context, s: _Iterate) -> Solution:
    """The Solution at the last iterate (xs is the nonlinear rollout of us: every
    accepted iterate is rolled out)."""
    cfg = ctx.cfg
    slack = float(s.reg.max(initial=0.0))
    if not feasible(cfg, s.reg, s.gv):
        status = Status.INFEASIBLE  # no trajectory meeting the hard constraints was found
    elif s.converged:
        status = Status.SOLVED
    elif s.rti_done:
        status = Status.RTI
    else:
        status = Status.MAX_ITER
    qp = None  # a backend without duals hands on no warm start (shift_qp needs them)
    if s.warm_x is not None and s.warm_y is not None:
        qp = QPWarmStart(ctx.st, s.warm_x, s.warm_y, s.trust)
    elapsed = time.perf_counter() - ctx.start
    return Solution(status, s.us, s.xs, s.it, s.qp_it, slack, s.J, elapsed, s.qp_time, qp)


_RANK = {Status.SOLVED: 0, Status.MAX_ITER: 1, Status.INFEASIBLE: 2, Status.SOLVER_ERROR: 3}


def rescue_guesses(cfg: MPCConfig, x0: np.ndarray, goal: np.ndarray, M: int) -> list[np.ndarray]:
    """Initial inputs f64[M, 2] of the slack rescue from state x0 f[4] to goal f[2]: the
    straight cold guess, the cold restarts' detours, and braking to a stop."""
    x0, goal = np.asarray(x0, np.float64), np.asarray(goal, np.float64)
    base = initial_inputs(cfg, x0, goal, M)
    out = [base]
    for phi in cfg.cold_restarts:
        guess = base.copy()
        guess[: M // 2, 0] = phi
        guess[M // 2 :, 0] = -phi
        out.append(guess)
    if cfg.model == "unicycle":
        out.append(dynamics.braking(cfg, M, float(x0[3])))
        return out
    brake = np.zeros((M, 2))
    v = max(float(x0[3]), 0.0)
    for k in range(M):
        brake[k, 1] = -min(cfg.a_max, v / cfg.dt)
        v += cfg.dt * brake[k, 1]
    out.append(brake)
    return out


@cached("planning.sqp.core.hard", maxsize=64)
def _hard(cfg: MPCConfig) -> MPCConfig:
    """``cfg`` with hard regions (the slack rescue's view: elastic QPs priced at mu_hard,
    INFEASIBLE unless the plan keeps every region)."""
    return dataclasses.replace(cfg, slack=False)


def _uses_slack(cfg: MPCConfig, s: Solution) -> bool:
    return cfg.slack and s.status in USABLE and s.slack > cfg.feas_tol


def _one(cfg, problem, backend, batched: bool, cold: bool = False, u_init=None) -> SQP:
    """One SQP: run here (the generator) or, ``batched``, asked of the driver as a
    :class:`SolveSQP` request that it answers with the batched SQP."""
    if batched:
        return (yield SolveSQP(cfg, problem, backend, cold, u_init))
    return (yield from sqp(cfg, problem, backend, cold=cold, u_init=u_init))


def sqp_with_restarts(
    cfg: MPCConfig, problem: MPCProblem, backend: Any, batched: bool = False
) -> SQP:
    """:func:`sqp`, and for a cold solve that fails (INFEASIBLE, SOLVER_ERROR), the
    restarts of ``cfg.cold_restarts``; the best solution is returned (iterations and
    times summed).

    With soft regions (``cfg.slack``) a usable plan that still needs region slack
    (> feas_tol) gets a *slack rescue* (``cfg.slack_rescue``): the problem is solved
    again with hard regions (elastic QPs priced at ``mu_hard``, a plan only if it keeps
    every region), to convergence, from the straight cold guess, the cold restarts'
    detours and braking; the first slack-free plan replaces the slack one. Slack is then
    applied only where none of these starts finds a plan without it: the SQP is a local
    method, and under the high slack price ρ it can settle on a plan that rides into a
    region where the hard problem, priced lower, finds a way out (measured on scenario
    1, issue #25; :mod:`cpjax.episodes.slack_check` asks Ipopt the same question).

    ``batched``: each SQP is a :class:`SolveSQP` request (the lock-step driver runs a
    round's SQPs as one batched SQP) instead of the generator run here.
    """
    best = yield from _one(cfg, problem, backend, batched)
    its, qp_its, qp_time = best.iterations, best.qp_iterations, best.qp_time_s
    cold = not problem.continues and best.status not in USABLE and bool(cfg.cold_restarts)
    if cold and best.u is not None:  # (no iterate: an infinite region, no restart helps)
        M = len(best.u)
        x0, goal = np.asarray(problem.x0, np.float64), np.asarray(problem.goal, np.float64)
        base = initial_inputs(cfg, x0, goal, M)
        for phi in cfg.cold_restarts:
            guess = base.copy()
            guess[: M // 2, 0] = phi
            guess[M // 2 :, 0] = -phi
            s = yield from _one(cfg, problem, backend, batched, cold=True, u_init=guess)
            its, qp_its, qp_time = (
                its + s.iterations,
                qp_its + s.qp_iterations,
                qp_time + s.qp_time_s,
            )
            if (_RANK[s.status], s.cost) < (_RANK[best.status], best.cost):
                best = s
            if best.status in USABLE:
                break
    if cfg.slack_rescue and _uses_slack(cfg, best) and best.u is not None:
        hard = _hard(cfg)
        for guess in rescue_guesses(cfg, problem.x0, problem.goal, len(best.u)):
            s = yield from _one(hard, problem, backend, batched, cold=True, u_init=guess)
            its, qp_its, qp_time = (
                its + s.iterations,
                qp_its + s.qp_iterations,
                qp_time + s.qp_time_s,
            )
            if s.status in USABLE and s.slack <= cfg.feas_tol:
                best = s  # a plan that keeps every region: no slack needed
                break
    if its == best.iterations:
        return best
    return dataclasses.replace(best, iterations=its, qp_iterations=qp_its, qp_time_s=qp_time)
