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
"""

from __future__ import annotations

import dataclasses
import enum
import time
from collections.abc import Generator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.dynamics import Bicycle
from cpjax.mpc.backend import OSQPBackend, QPStatus
from cpjax.mpc.problem import (
    MPCConfig,
    _structure,
    assemble,
    goal_polygon,
    shift_qp,
    structure_for,
)


class Status(enum.Enum):
    SOLVED = "solved"
    MAX_ITER = "max_iter"
    INFEASIBLE = "infeasible"
    SOLVER_ERROR = "solver_error"


#: statuses whose plan meets the constraints and may be applied
USABLE = (Status.SOLVED, Status.MAX_ITER)


@dataclasses.dataclass
class Solution:
    """One MPC solve.

    Attributes:
      status: SOLVED (converged; the rollout meets the goal and, without slack, the
        regions within feas_tol), MAX_ITER (iteration limit, constraints met: ``u`` is a
        usable, not fully converged plan), INFEASIBLE (no trajectory meeting the hard
        constraints was found, the QP is infeasible at the largest trust region, or a
        region is infinite), SOLVER_ERROR (the QP solver failed).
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
    qp: tuple | None = None  # (QPStructure, x, y, trust) of the last QP: the next warm start


_JIT: dict = {}


def _model_fns(cfg: MPCConfig):
    """Jitted batched (rollout, model) of the bicycle.

    rollout(x0 f32[b, 4], us f32[b, M, 2]) -> xs f32[b, M+1, 4];
    model(x f32[n, 4], u f32[n, 2]) -> (A [n, 4, 4], B [n, 4, 2], c [n, 4],
    Hf [n, 4, 6, 6]): per stage, the linearisation and ∇²_{(x,u)} f_d, d = 0..3.
    """
    key = (cfg.dt, cfg.length)
    if key not in _JIT:
        bike = Bicycle(cfg.dt, cfg.length)

        def stage_hessian(x, u):  # ∇²_{(x,u)} f_d, d = 0..3: f32[4, 6, 6]
            return jax.hessian(lambda xu: bike.step(xu[:4], xu[4:]))(jnp.concatenate([x, u]))

        def model(xs, us):
            A, B, c = bike.linearize(xs, us)
            return A, B, c, jax.vmap(stage_hessian)(xs, us)

        _JIT[key] = (jax.jit(jax.vmap(bike.rollout)), jax.jit(model))
    return _JIT[key]


def _violations(cfg, xs, Y, present, radius, goal, goal_rows=True):
    """(region violation f64[n_r, N], goal violation f64[]) of a rollout (m)."""
    n_r = Y.shape[0]
    d = np.linalg.norm(xs[1 : n_r + 1, None, :2] - Y, axis=-1)
    reg = np.where(present, np.maximum(radius[:, None] - d, 0.0), 0.0)
    goal_v = 0.0
    if cfg.goal_mode == "terminal" and goal_rows:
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


def _sqp(
    cfg: MPCConfig,
    x0: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    C: np.ndarray,
    goal: np.ndarray,
    u_init: np.ndarray | None,
    backend: OSQPBackend,
    warm_qp: tuple | None = None,
    steps: int | None = None,
    cold: bool = False,
) -> Generator[tuple, Any, Solution]:
    """The SQP of one problem, written as a generator of requests.

    It yields ``("rollout", x0, us)`` (answer: the states f64[M+1, 4]), ``("model", xs,
    us)`` (answer: A, B, c, Hf, see :func:`_model_fns`) and ``("qp", backend, st, data,
    warm_x, warm_y)`` (answer: a QPResult), and returns the Solution. A driver answers the
    requests: :func:`solve_mpc` one by one, :func:`solve_mpc_batch` for many problems in
    lock-step (one batched JAX call per request kind, QPs over a thread pool). The SQP
    logic lives here only, so both drivers follow the same iterates.
    """
    start = time.perf_counter()
    x0 = np.asarray(x0, np.float64)
    Y = np.asarray(Y, np.float64)
    present = np.asarray(present, bool)
    goal = np.asarray(goal, np.float64)
    if Y.ndim != 3 or Y.shape[2] != 2 or x0.shape != (4,) or goal.shape != (2,):
        raise ValueError(
            f"need x0 f[4], Y f[n_r, N, 2], goal f[2]; got {x0.shape}, {Y.shape}, {goal.shape}."
        )
    n_r, N = Y.shape[:2]
    M = (steps or n_r) if u_init is None else len(u_init)
    if M < n_r:
        raise ValueError(f"u_init has {M} steps but Y has {n_r} region steps; need M >= n_r.")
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
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(goal))):
        raise ValueError(f"x0 and goal must be finite; got x0={x0}, goal={goal}.")
    if np.any(~np.isfinite(Y) & present[..., None]):
        raise ValueError("Y holds NaN or inf for an agent marked present; mask it out.")
    Y = np.where(present[..., None], Y, 0.0)
    radius = cfg.eps + cfg.L * C
    if np.any(~np.isfinite(radius) & present.any(axis=1)):
        inf = float("inf")
        return Solution(Status.INFEASIBLE, None, None, 0, 0, inf, inf, time.perf_counter() - start)
    radius = np.where(np.isfinite(radius), radius, 0.0)
    # Elastic QP: the region rows always carry slack, priced at rho (the user's slack
    # penalty) or at mu_hard for hard constraints; a hard problem whose solution still
    # needs slack is reported INFEASIBLE below.
    mu = cfg.rho if cfg.slack else cfg.mu_hard
    qcfg = dataclasses.replace(cfg, slack=True, rho=mu)
    st = structure_for(qcfg, M, n_r, N)
    if M == 1 and st.goal_rows:
        # p_T = p_{T-1} + Δ v cos θ is fixed by the current state: no input moves it, so
        # the terminal constraint is data, not a constraint (it is still reported by the
        # episode's goal_reached)
        st = _structure(M, n_r, N, True, 0)
    const = cfg.w_goal * float(goal @ goal) if cfg.goal_mode == "cost" else 0.0
    w_p = cfg.w_prox / cfg.input_scale**2
    stage_idx = st.stage_index

    def feasible(reg, gv):
        """The hard constraints within feas_tol (the regions count only without slack)."""
        return gv <= cfg.feas_tol and (cfg.slack or float(reg.max(initial=0.0)) <= cfg.feas_tol)

    def merit_of(xs, us):
        reg, gv = _violations(cfg, xs, Y, present, radius, goal, st.goal_rows > 0)
        J = _cost(cfg, xs, us, goal)
        # misses within half the tolerance are not penalised: the QP meets the goal polygon
        # and the region half-planes exactly in its linearised states, and the rollout then
        # misses them by the linearisation error (~1e-4 m), which, priced at mu, posed as
        # a descent the QP predicted and never delivered (it stalled the SQP at tiny trust
        # radii). SOLVED still needs the full misses within feas_tol.
        dead = 0.5 * cfg.feas_tol
        pen = float(np.maximum(reg - dead, 0.0).sum()) + max(gv - dead, 0.0)
        return J, reg, gv, J + mu * pen

    def curvature(Hf, y):
        """Per-stage Lagrangian Hessian blocks of the dynamics, −Σ_d y_{k,d} ∇²f_d,
        plus the stage's cost curvature, projected to PSD; returned without the cost
        part (which P's diagonal already holds)."""
        lam = y[: 4 * M].reshape(M, 4)
        Bk = -np.einsum("kd,kdij->kij", lam, Hf)
        D = np.zeros((M, 6))
        D[:, 3] = 2 * cfg.w_v
        D[:, 4:] = 2 * cfg.w_u + 2 * w_p
        D[0, :4] = 0.0
        S = Bk + np.einsum("ki,ij->kij", D, np.eye(6))
        S[0, :4, :] = 0.0
        S[0, :, :4] = 0.0
        w, V = np.linalg.eigh(S)
        S = np.einsum("kij,kj,klj->kil", V, np.maximum(w, 0.0), V)
        return S - np.einsum("ki,ij->kij", D, np.eye(6))

    xs = yield ("rollout", x0, us)
    J, reg, gv, merit = merit_of(xs, us)
    blocks = None
    trust = cfg.trust_init
    pending_y = None  # duals of the QP whose step was accepted: curvature at the new point
    warm_x = warm_y = None
    if warm_qp is not None and u_init is not None:
        # the previous step's QP solution, shifted one stage: a primal-dual warm start
        # for OSQP and dynamics multipliers for the curvature of the first QP
        if warm_qp[0] == st:  # the same problem shape: a re-solve, nothing to shift
            warm_x, warm_y = np.array(warm_qp[1]), np.array(warm_qp[2])
        else:
            warm_x, warm_y = shift_qp(warm_qp[:3], st)
        pending_y = warm_y
        if len(warm_qp) > 3:  # the trust radius the previous solve ended with
            trust = min(cfg.trust_max, max(2 * warm_qp[3], 1e-3))
    lin = None  # (A, B, c) at the current iterate; reused after a rejected step
    it, qp_it, qp_time = 0, 0, 0.0
    qp_errors = 0
    converged = False
    warm = u_init is not None and not cold and cfg.max_iter_warm is not None
    cap = cfg.max_iter_warm if warm else cfg.max_iter
    while it < cap:
        it += 1
        if lin is None:
            A, B, c, Hf = yield ("model", xs[:-1], us)
            lin = (A, B, c)
            if pending_y is not None and cfg.exact_hessian:
                blocks = curvature(Hf, pending_y)
        A, B, c = lin
        data = assemble(qcfg, st, x0, A, B, c, xs, us, Y, present, radius, goal, trust)
        use_blocks = blocks is not None and cfg.exact_hessian
        if use_blocks:
            # ½ (z − z̄)ᵀ B (z − z̄): the blocks, the linear term −B z̄ and a constant
            data.P_blocks = blocks
            zbar_k = np.concatenate([xs[:-1], us], axis=1)  # (x_k, u_k), x_0 rows unused
            Bz = np.einsum("kij,kj->ki", blocks, zbar_k)  # [M, 6]
            data.q[stage_idx[:, 4:]] -= Bz[:, 4:]
            data.q[stage_idx[1:, :4]] -= Bz[1:, :4]
            hess_const = 0.5 * float(np.sum(zbar_k * Bz))
        else:
            hess_const = 0.0
        res = yield ("qp", backend, st, data, warm_x, warm_y)
        qp_it += res.iterations
        qp_time += res.solve_time_s
        if res.status is not QPStatus.SOLVED:
            if res.status is QPStatus.INFEASIBLE and trust < cfg.trust_max:
                trust = min(cfg.trust_max, 2 * trust)  # maybe the trust region is too tight
                continue
            if res.status is QPStatus.ERROR:
                qp_errors += 1
                if it > 1 and qp_errors <= 2:
                    # a numerical failure of the QP solver on one subproblem: retry a
                    # smaller step from the current iterate (and drop the warm start)
                    trust *= 0.5
                    warm_x = warm_y = None
                    continue
                if it > 1 and feasible(reg, gv):
                    break  # keep the last good iterate; reported MAX_ITER below
            failed = Status.INFEASIBLE if res.status is QPStatus.INFEASIBLE else Status.SOLVER_ERROR
            elapsed = time.perf_counter() - start
            slack_now = float(reg.max(initial=0))
            return Solution(failed, us, xs, it, qp_it, slack_now, J, elapsed, qp_time, None)
        warm_x, warm_y = res.x, res.y
        z = res.x
        u_new = np.clip(
            z[st.n_x : st.n_x + st.n_u].reshape(M, 2), -cfg.input_scale, cfg.input_scale
        )
        prox = float(np.sum(w_p * (u_new - us) ** 2))
        # the QP's model of the merit at its solution (proximal term excluded)
        zk = np.zeros((M, 6))
        zk[:, 4:] = z[stage_idx[:, 4:]]
        zk[1:, :4] = z[stage_idx[1:, :4]]
        quad = 0.5 * float(np.sum(data.P_diag * z * z))
        if use_blocks:
            quad += 0.5 * float(np.einsum("ki,kij,kj->", zk, blocks, zk))
        model = quad + float(data.q @ z) + const + hess_const
        model += float(np.sum(w_p * us**2)) - prox  # undo the prox terms in P and q
        predicted = merit - model
        if predicted <= cfg.tol_merit * max(1.0, abs(merit)):
            if feasible(reg, gv):
                converged = True  # the linearisation sees no more descent: stationary
                break
            # infeasible yet no predicted descent: the model (curvature included) is too
            # pessimistic at this radius; shrink and retry rather than give up
            trust *= 0.5
            if trust < 1e-6:
                converged = True
                break
            continue
        xs_n = yield ("rollout", x0, u_new)
        J_n, reg_n, gv_n, merit_n = merit_of(xs_n, u_new)
        ratio = (merit - merit_n) / predicted
        step = float(np.max(np.abs(u_new - us) / cfg.input_scale))
        if ratio > 0.1:  # accept
            us, xs, J, reg, gv, merit = u_new, xs_n, J_n, reg_n, gv_n, merit_n
            lin, pending_y = None, res.y
            if ratio > 0.75 and step >= 0.9 * trust:
                trust = min(cfg.trust_max, 2 * trust)
            elif ratio < 0.25:
                trust *= 0.5
            if step < cfg.tol:
                converged = True
                break
        else:
            trust = 0.5 * min(trust, max(step, cfg.tol))
            if trust < 1e-6:
                converged = True
                break
    # xs is the nonlinear rollout of us (every accepted iterate is rolled out)
    slack = float(reg.max(initial=0.0))
    if not feasible(reg, gv):
        status = Status.INFEASIBLE  # no trajectory meeting the hard constraints was found
    elif converged:
        status = Status.SOLVED
    else:
        status = Status.MAX_ITER
    qp = (st, warm_x, warm_y, trust) if warm_x is not None else None
    elapsed = time.perf_counter() - start
    return Solution(status, us, xs, it, qp_it, slack, J, elapsed, qp_time, qp)


def solve_mpc(
    cfg: MPCConfig,
    x0: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    C: np.ndarray,
    goal: np.ndarray,
    u_init: np.ndarray | None = None,
    backend: OSQPBackend | None = None,
    warm_qp: tuple | None = None,
    steps: int | None = None,
) -> Solution:
    """Solve the MPC at one step.

    Args:
      x0: f64[4] current state. Y: f64[n_r, N, 2] predictions Ŷ_{t+k|t}, k = 1..n_r
        (n_r = min(H, M)); present: bool[n_r, N] agents to avoid (others may be NaN).
      C: f64[n_r] region radii C_{t+k|t} (+∞ allowed: reported INFEASIBLE).
      goal: f64[2]. u_init: f64[M, 2] initial inputs (warm start); M is its length, or
        ``steps`` (default n_r) when None, when :func:`initial_inputs` gives the guess.
      backend: a QP backend (kept across calls to reuse workspaces).
      warm_qp: ``Solution.qp`` of an earlier solve, with ``u_init``: its QP solution
        (shifted one stage when that solve had one more step) warm-starts the QP solver
        and gives the first QP its curvature and trust radius.
    """
    backend = backend or OSQPBackend()
    problem = dict(
        x0=x0, Y=Y, present=present, C=C, goal=goal, u_init=u_init, warm_qp=warm_qp, steps=steps
    )
    return solve_mpc_batch(cfg, [problem], [backend])[0]


def _bucket(n: int) -> int:
    """Pad sizes to powers of two so the batched calls compile a few shapes only."""
    return 1 << max(0, (n - 1).bit_length())


def _pad0(a: np.ndarray, n: int) -> np.ndarray:
    """Pad axis 0 to length n by repeating the first row."""
    return a if len(a) == n else np.concatenate([a, np.repeat(a[:1], n - len(a), 0)])


def _batched_rollouts(rollout, reqs: list[tuple]) -> list[np.ndarray]:
    """All ("rollout", x0, us) requests in one call: inputs padded to a common length
    (extra steps do not change the earlier states), batch padded to a bucket."""
    Mb = _bucket(max(len(r[2]) for r in reqs))
    us = np.zeros((len(reqs), Mb, 2))
    for i, r in enumerate(reqs):
        us[i, : len(r[2])] = r[2]
    x0 = np.stack([r[1] for r in reqs])
    nb = _bucket(len(reqs))
    f32 = np.float32  # numpy straight into the jitted call: no op-by-op conversions
    xs = np.asarray(rollout(_pad0(x0, nb).astype(f32), _pad0(us, nb).astype(f32)), np.float64)
    return [xs[i, : len(r[2]) + 1] for i, r in enumerate(reqs)]


def _batched_models(model, reqs: list[tuple]) -> list[list[np.ndarray]]:
    """All ("model", xs, us) requests in one call: the stages of every problem stacked
    on one axis (the model is per stage), padded to a bucket."""
    sizes = [len(r[2]) for r in reqs]
    xs = np.concatenate([r[1] for r in reqs])
    us = np.concatenate([r[2] for r in reqs])
    nb = _bucket(len(xs))
    outs = model(_pad0(xs, nb).astype(np.float32), _pad0(us, nb).astype(np.float32))
    outs = [np.asarray(o, np.float64) for o in outs]
    cuts = np.cumsum([0] + sizes)
    return [[o[a:b] for o in outs] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


_RANK = {Status.SOLVED: 0, Status.MAX_ITER: 1, Status.INFEASIBLE: 2, Status.SOLVER_ERROR: 3}


def _sqp_restarts(cfg, x0, Y, present, C, goal, u_init, backend, warm_qp=None, steps=None):
    """:func:`_sqp`, and for a cold solve that fails (INFEASIBLE, SOLVER_ERROR), the restarts of
    ``cfg.cold_restarts``; the best solution is returned (iterations and times summed)."""
    best = yield from _sqp(cfg, x0, Y, present, C, goal, u_init, backend, warm_qp, steps)
    if u_init is not None or best.status in USABLE or not cfg.cold_restarts:
        return best  # a usable plan (MAX_ITER included) is kept: restarts cost time
    if best.u is None:  # an infinite region: no restart can help
        return best
    M = len(best.u)
    base = initial_inputs(cfg, np.asarray(x0, np.float64), np.asarray(goal, np.float64), M)
    its, qp_its, qp_time = best.iterations, best.qp_iterations, best.qp_time_s
    for phi in cfg.cold_restarts:
        guess = base.copy()
        guess[: M // 2, 0] = phi
        guess[M // 2 :, 0] = -phi
        s = yield from _sqp(cfg, x0, Y, present, C, goal, guess, backend, None, steps, cold=True)
        its, qp_its, qp_time = its + s.iterations, qp_its + s.qp_iterations, qp_time + s.qp_time_s
        if (_RANK[s.status], s.cost) < (_RANK[best.status], best.cost):
            best = s
        if best.status in USABLE:
            break
    return dataclasses.replace(best, iterations=its, qp_iterations=qp_its, qp_time_s=qp_time)


def solve_mpc_batch(
    cfg: MPCConfig,
    problems: list[dict],
    backends: list,
    pool: ThreadPoolExecutor | None = None,
) -> list[Solution]:
    """Solve many MPC problems in lock-step; the same iterates as :func:`solve_mpc`.

    Each round gathers every unfinished problem's request and answers them by kind: one
    vmapped JAX call for all rollouts of the same length, one for all linearisations, and
    the QPs over ``pool`` (OSQP releases the GIL, so threads run them in parallel).

    Args:
      problems: one dict per problem with the keyword arguments of :func:`solve_mpc`
        (x0, Y, present, C, goal, optional u_init).
      backends: one QP backend per problem (a backend must not be shared between
        threads; each holds that problem's warm-started workspace).
      pool: optional thread pool for the QPs.
    Returns:
      Solutions in problem order. ``time_s`` is the batch's wall time divided by the
      number of problems (the amortised time per solve); ``qp_time_s`` stays per problem.
    """
    if len(backends) != len(problems):
        raise ValueError(f"need one backend per problem; got {len(backends)} for {len(problems)}.")
    start = time.perf_counter()
    rollout, model = _model_fns(cfg)
    gens = [
        _sqp_restarts(
            cfg,
            p["x0"],
            p["Y"],
            p["present"],
            p["C"],
            p["goal"],
            p.get("u_init"),
            b,
            p.get("warm_qp"),
            p.get("steps"),
        )
        for p, b in zip(problems, backends, strict=True)
    ]
    results: list[Solution | None] = [None] * len(gens)
    pending: dict[int, tuple] = {}

    def advance(i, value, first=False):
        try:
            pending[i] = next(gens[i]) if first else gens[i].send(value)
        except StopIteration as stop:
            results[i] = stop.value
            pending.pop(i, None)

    for i in range(len(gens)):
        advance(i, None, first=True)
    while pending:
        groups: dict[str, list[int]] = {}
        for i, req in pending.items():
            groups.setdefault(req[0], []).append(i)
        answers: dict[int, Any] = {}
        for kind, idx in groups.items():
            if kind == "rollout":
                outs = _batched_rollouts(rollout, [pending[i] for i in idx])
            elif kind == "model":
                outs = _batched_models(model, [pending[i] for i in idx])
            else:

                def solve(i):
                    return pending[i][1].solve(*pending[i][2:])

                outs = list(pool.map(solve, idx)) if pool is not None else [solve(i) for i in idx]
            answers.update(zip(idx, outs, strict=True))
        for i, out in answers.items():
            advance(i, out)
    share = (time.perf_counter() - start) / max(1, len(gens))
    return [dataclasses.replace(s, time_s=share) for s in results]
