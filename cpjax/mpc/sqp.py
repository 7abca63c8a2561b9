"""Sequential QP for the nonlinear MPC, with a trust region on the inputs.

Each iteration linearises the bicycle along the nominal trajectory (the nonlinear rollout
of the current inputs), linearises the region constraints as tangent half-planes at the
nominal positions, solves the QP, and rolls the new inputs out through the *nonlinear*
model. A two-criterion filter on (cost, nonlinear constraint violation) accepts the step
(while infeasible the violation must fall; once feasible it must stay within
``feas_tol`` and the cost must not rise); a rejected step halves the trust region, a box
on the inputs scaled by their bounds, and an accepted step on its boundary whose rollout
violates the constraints by < feas_tol/2 doubles it.
A filter rather than an L1 merit function: the merit rejected good steps near the
solution (the Maratos effect) and the SQP stalled. Because accepted iterates are nonlinear
rollouts, the dynamics hold exactly; the region and goal constraints are checked on
them. It stops when the accepted step is below ``tol`` or after ``max_iter`` iterations.
"""

from __future__ import annotations

import dataclasses
import enum
import time

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.dynamics import Bicycle
from cpjax.mpc.backend import OSQPBackend, QPStatus
from cpjax.mpc.problem import MPCConfig, assemble, goal_polygon, structure_for


class Status(enum.Enum):
    SOLVED = "solved"
    MAX_ITER = "max_iter"
    INFEASIBLE = "infeasible"
    SOLVER_ERROR = "solver_error"


@dataclasses.dataclass
class Solution:
    """One MPC solve.

    Attributes:
      status: SOLVED (converged, nonlinear constraints met within feas_tol, slack aside),
        MAX_ITER (iteration limit; ``u`` is the best accepted iterate), INFEASIBLE (the
        QP is infeasible even at the largest trust region, or a region is infinite),
        SOLVER_ERROR (the QP solver failed).
      u: f64[M, 2] inputs u_t..u_{T-1}; x: f64[M+1, 4] their nonlinear rollout (x_t
        first). None when no iterate exists.
      iterations: SQP iterations; qp_iterations: solver iterations summed.
      slack: largest region-constraint violation of the returned trajectory (m), the
        slack it needs; 0 when the regions are respected.
      cost: J of the returned trajectory. time_s: wall time.
    """

    status: Status
    u: np.ndarray | None
    x: np.ndarray | None
    iterations: int
    qp_iterations: int
    slack: float
    cost: float
    time_s: float
    qp_time_s: float = 0.0


_JIT: dict = {}


def _model_fns(cfg: MPCConfig):
    key = (cfg.dt, cfg.length)
    if key not in _JIT:
        bike = Bicycle(cfg.dt, cfg.length)
        _JIT[key] = (jax.jit(bike.rollout), jax.jit(bike.linearize), jax.jit(jax.vmap(bike.step)))
    return _JIT[key]


def _violations(cfg, xs, Y, present, radius, goal):
    """(region violation f64[n_r, N], goal violation f64[]) of a rollout (m)."""
    n_r = Y.shape[0]
    d = np.linalg.norm(xs[1 : n_r + 1, None, :2] - Y, axis=-1)
    reg = np.where(present, np.maximum(radius[:, None] - d, 0.0), 0.0)
    goal_v = 0.0
    if cfg.goal_mode == "terminal":
        normals, apothem = goal_polygon(cfg.goal_sides)
        goal_v = max(0.0, float(np.max(normals @ (xs[-1, :2] - goal))) - cfg.r_goal * apothem)
    return reg, goal_v


def _cost(cfg, xs, us, goal):
    J = cfg.w_v * float(np.sum(xs[1:, 3] ** 2)) + cfg.w_u * float(np.sum(us**2))
    if cfg.goal_mode == "cost":
        J += cfg.w_goal * float(np.sum((xs[-1, :2] - goal) ** 2))
    return J


def initial_inputs(cfg: MPCConfig, x0: np.ndarray, goal: np.ndarray, M: int) -> np.ndarray:
    """A cold-start guess f64[M, 2]: no steering, the constant acceleration that would
    cover the distance to the goal in M steps. At rest the bicycle's linearisation has
    no steering authority (∂θ'/∂φ ∝ v), so a guess with v > 0 matters."""
    d = float(np.linalg.norm(np.asarray(goal) - x0[:2]))
    Tm = M * cfg.dt
    a = 2 * (d - x0[3] * Tm) / Tm**2
    u = np.zeros((M, 2))
    u[:, 1] = np.clip(a, -cfg.a_max, cfg.a_max)
    return u


def solve_mpc(
    cfg: MPCConfig,
    x0: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    C: np.ndarray,
    goal: np.ndarray,
    u_init: np.ndarray | None = None,
    backend: OSQPBackend | None = None,
) -> Solution:
    """Solve the MPC at one step.

    Args:
      x0: f64[4] current state. Y: f64[n_r, N, 2] predictions Ŷ_{t+k|t}, k = 1..n_r
        (n_r = min(H, M)); present: bool[n_r, N] agents to avoid.
      C: f64[n_r] region radii C_{t+k|t} (+∞ allowed: reported INFEASIBLE).
      goal: f64[2]. u_init: f64[M, 2] initial inputs (warm start); M is its length, or
        n_r when None, when :func:`initial_inputs` gives the guess.
      backend: a QP backend (kept across calls to reuse workspaces).
    """
    start = time.perf_counter()
    backend = backend or OSQPBackend()
    x0 = np.asarray(x0, np.float64)
    Y = np.asarray(Y, np.float64)
    present = np.asarray(present, bool)
    n_r, N = Y.shape[:2]
    M = n_r if u_init is None else len(u_init)
    if u_init is None:
        us = initial_inputs(cfg, x0, goal, M)
    else:
        us = np.clip(np.asarray(u_init, np.float64), -cfg.input_scale, cfg.input_scale)
    C = np.asarray(C, np.float64)
    if C.shape != (n_r,) or present.shape != (n_r, N):
        raise ValueError(
            f"C must be f[n_r] and present bool[n_r, N] for Y of shape {Y.shape}; got "
            f"{C.shape}, {present.shape}."
        )
    radius = cfg.eps + cfg.L * C
    if np.any(~np.isfinite(radius) & present.any(axis=1)):
        return Solution(
            Status.INFEASIBLE,
            None,
            None,
            0,
            0,
            float("inf"),
            float("inf"),
            time.perf_counter() - start,
        )
    radius = np.where(np.isfinite(radius), radius, 0.0)
    st = structure_for(cfg, M, n_r, N)
    rollout, linearize, step_all = _model_fns(cfg)
    small = cfg.feas_tol

    def evaluate(xs, us):
        """Cost and violation of an iterate (states and inputs: multiple shooting, so
        the dynamics defects count towards the violation)."""
        fx = np.asarray(step_all(jnp.asarray(xs[:-1]), jnp.asarray(us)), np.float64)
        defect = float(np.abs(xs[1:] - fx).sum())
        reg, gv = _violations(cfg, xs, Y, present, radius, goal)
        # with slack, region violations are priced in the cost (rho per metre), as in
        # the QP; without, they count towards the violation theta
        J = _cost(cfg, xs, us, goal) + (cfg.rho * float(reg.sum()) if cfg.slack else 0.0)
        theta = defect + gv + (0.0 if cfg.slack else float(reg.sum()))
        return J, reg, gv, theta

    def acceptable(J, theta, J_n, theta_n):
        """A two-criterion filter: while infeasible, the violation must fall (or hold
        with a lower cost); once feasible, stay feasible and lower the cost."""
        if theta > small:
            return theta_n < 0.9 * theta or (theta_n <= theta and J_n < J)
        return theta_n <= small and J_n <= J + 1e-9 * max(1.0, abs(J))

    xs = np.asarray(rollout(jnp.asarray(x0), jnp.asarray(us)), np.float64)
    J, reg, gv, theta = evaluate(xs, us)
    trust = cfg.trust_init
    it, qp_it, qp_time = 0, 0, 0.0
    warm_x = warm_y = None
    converged = False
    while it < cfg.max_iter:
        it += 1
        A, B, c = (
            np.asarray(a, np.float64) for a in linearize(jnp.asarray(xs[:-1]), jnp.asarray(us))
        )
        data = assemble(cfg, st, x0, A, B, c, xs, us, Y, present, radius, goal, trust)
        res = backend.solve(st, data, warm_x, warm_y)
        qp_it += res.iterations
        qp_time += res.solve_time_s
        if res.status is not QPStatus.SOLVED:
            if res.status is QPStatus.INFEASIBLE and trust < cfg.trust_max:
                trust = min(cfg.trust_max, 2 * trust)  # maybe the trust region is too tight
                continue
            failed = Status.INFEASIBLE if res.status is QPStatus.INFEASIBLE else Status.SOLVER_ERROR
            elapsed = time.perf_counter() - start
            slack_now = float(reg.max(initial=0))
            return Solution(failed, us, xs, it, qp_it, slack_now, J, elapsed, qp_time)
        warm_x, warm_y = res.x, res.y
        u_new = res.x[st.n_x : st.n_x + st.n_u].reshape(M, 2)
        xs_n = np.concatenate([x0[None], res.x[: st.n_x].reshape(M, 4)])
        step = float(np.max(np.abs(u_new - us) / cfg.input_scale))
        J_n, reg_n, gv_n, theta_n = evaluate(xs_n, u_new)
        if acceptable(J, theta, J_n, theta_n):
            us, xs, J, reg, gv, theta = u_new, xs_n, J_n, reg_n, gv_n, theta_n
            # grow only when the linear model predicted the nonlinear rollout well
            if step >= 0.9 * trust and theta_n <= 0.5 * small:
                trust = min(cfg.trust_max, 2 * trust)
            if step < cfg.tol and theta <= small:
                converged = True
                break
        else:
            trust = 0.5 * min(trust, max(step, cfg.tol))
            if trust < cfg.tol:
                converged = True  # no acceptable step at this resolution
                break
    # report the true (nonlinear rollout) trajectory of the final inputs
    xs = np.asarray(rollout(jnp.asarray(x0), jnp.asarray(us)), np.float64)
    reg, gv = _violations(cfg, xs, Y, present, radius, goal)
    J = _cost(cfg, xs, us, goal)
    slack = float(reg.max(initial=0.0))
    feasible = gv <= cfg.feas_tol and (cfg.slack or slack <= cfg.feas_tol)
    if converged and feasible:
        status = Status.SOLVED
    elif converged:
        status = Status.INFEASIBLE
    else:
        status = Status.MAX_ITER
    return Solution(status, us, xs, it, qp_it, slack, J, time.perf_counter() - start, qp_time)
