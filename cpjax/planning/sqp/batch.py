"""The SQP of many problems at once: :func:`~cpjax.planning.sqp.core.sqp`'s iterations
written on arrays over a batch, so that a round of B problems costs a few vectorised
calls instead of B passes of Python.

Each iteration of :func:`sqp_batch` runs, for every problem still iterating, the same
steps as the one-problem generator: the linearisation (one jitted call), the curvature
from the accepted QP's duals, the QPs (assembled in one pass and solved in one call on a
backend with ``solve_batch``, :class:`~cpjax.planning.backends.CondensedBackend`), the
merit's predicted decrease, the rollouts of the steps and their second-order
corrections (one jitted call each, judged by one vectorised
:func:`~cpjax.planning.feasibility.violations`), and the trust-region, real-time-
iteration and stopping decisions as masks. The generator stays the reference: a test
runs both on the same problems (``tests/test_batch_sqp.py``).

The cold restarts and the slack rescue (:func:`~cpjax.planning.sqp.core.
sqp_with_restarts`) ask for SQPs through :class:`~cpjax.planning.sqp.requests.SolveSQP`
requests, which :func:`~cpjax.planning.sqp.drivers.solve_mpc_batch` answers here in bulk.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cpjax.planning import objective
from cpjax.planning.config import MPCConfig
from cpjax.planning.feasibility import violations
from cpjax.planning.qp.assemble import assemble_arrays, qp_datas
from cpjax.planning.qp.layout import qp_structure, structure_for
from cpjax.planning.qp.shift import shift_qp
from cpjax.planning.sqp.core import (
    QP_ERROR_RETRIES,
    curvature,
    elastic_view,
    prepare_many,
    slack_model_bias,
    terminal_sensitivity,
)
from cpjax.planning.sqp.model import linearise_stages, rollouts
from cpjax.planning.sqp.requests import MPCProblem, QPWarmStart, Solution
from cpjax.planning.timing import STEP_TIMES, now
from cpjax.types import QPStatus, Status


def linearise(model: Callable[..., Any], xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, ...]:
    """(A, B, c, Hf) per stage, f64[b, M, ...], of nominals xs f64[b, M, 4], us f64[b, M, 2],
    in one jitted call over all b·M stages."""
    b, M = us.shape[:2]
    outs = linearise_stages(model, xs.reshape(b * M, 4), us.reshape(b * M, 2))
    return tuple(o.reshape((b, M) + o.shape[1:]) for o in outs)


def sqp_batch(
    cfg: MPCConfig,
    problems: list[MPCProblem],
    backends: list,
    models: Any,
    cold: bool | list[bool] = False,
    u_inits: list[np.ndarray | None] | None = None,
) -> list[Solution]:
    """:func:`~cpjax.planning.sqp.core.sqp` for many problems in lock-step; Solutions in
    problem order. ``cold`` and ``u_inits`` (per problem, or one for all) as there."""
    start = time.perf_counter()
    problems = list(problems)
    b = len(problems)
    colds = [cold] * b if isinstance(cold, bool) else list(cold)
    u_inits = u_inits or [None] * b
    out: list[Solution | None] = [None] * b
    groups: dict = {}
    for i, p in enumerate(problems):
        if u_inits[i] is not None:
            problems[i] = dataclasses.replace(p, u_init=u_inits[i], warm=None)
    preps = prepare_many(cfg, problems)
    for i, pr in enumerate(preps):
        if pr is None:
            inf = float("inf")
            out[i] = Solution(Status.INFEASIBLE, None, None, 0, 0, inf, inf, 0.0)
            continue
        groups.setdefault((pr.M, pr.n_r, pr.N, colds[i]), []).append(i)
    rollout, model = models.get(cfg)
    for (*_, c), idx in groups.items():
        sols = _sqp_group(
            start,
            cfg,
            [problems[i] for i in idx],
            [preps[i] for i in idx],
            [backends[i] for i in idx],
            rollout,
            model,
            c,
        )
        for i, s in zip(idx, sols, strict=True):
            out[i] = s
    done = [s for s in out if s is not None]
    assert len(done) == b, "every problem has a Solution"
    return done


def _sqp_group(
    start: float,
    cfg: MPCConfig,
    problems: list[MPCProblem],
    preps: list,
    backends: list,
    rollout: Any,
    model: Any,
    cold: bool,
) -> list[Solution]:
    """The SQP of problems of one shape (M, n_r, N) and one ``cold`` flag."""
    g = _Group.of(cfg, preps, rollout, model)
    s = _Rows.start(g, problems, preps, cold)
    while True:
        act = np.nonzero(~s.done & (s.it < s.cap))[0]
        if len(act) == 0:
            break
        s.it[act] += 1
        use_blocks = _linearise_rows(g, s, act)
        trust_qp = s.trust.copy()
        arrays, results = _solve_qps(g, s, act, use_blocks, backends)
        solved = _after_failures(g, s, act, [r.status for r in results])
        if not solved.any():
            continue
        sj = np.nonzero(solved)[0]
        rows = act[sj]
        Z, Yd, y_ok = _take_qps(g, s, rows, [results[j] for j in sj])
        u_new, predicted = _predicted(g, s, rows, sj, Z, arrays, use_blocks)
        go = ~_stationary(g, s, rows, predicted)
        if not go.any():
            continue
        gr = rows[go]
        trial = _corrected_steps(g, s, gr, Z[go], u_new[go])
        _judge_rows(g, s, gr, trial, predicted[go], trust_qp, Yd[go], y_ok[go])
    return _solutions(g, s, start)


def _row_sumsq(a: np.ndarray) -> np.ndarray:
    """f64[r]: the sum of squares of each row of a f[r, ...] (the batch's ``sumsq`` for
    :func:`~cpjax.planning.objective.mpc_cost`)."""
    return np.sum(np.square(a), axis=tuple(range(1, a.ndim)))


@dataclasses.dataclass(frozen=True)
class _Group:
    """What a group's SQP iterations share: the config and the elastic QP's view and
    structure, the problems' data stacked f64[b, ...], the objective's constants, the
    merit's prices, and the jitted rollout and model."""

    cfg: MPCConfig
    qcfg: MPCConfig
    st: Any
    mu: float
    x0: np.ndarray
    Y: np.ndarray
    present: np.ndarray
    radius: np.ndarray
    goal: np.ndarray
    Y0: np.ndarray
    const: np.ndarray
    w_p: np.ndarray
    rollout: Any
    model: Any

    @classmethod
    def of(cls, cfg: MPCConfig, preps: list, rollout: Any, model: Any) -> _Group:
        pr0 = preps[0]
        M, n_r, N = pr0.M, pr0.n_r, pr0.N
        mu = cfg.rho if cfg.slack else cfg.mu_hard
        qcfg = elastic_view(cfg)
        st = structure_for(qcfg, M, n_r, N)
        if M == 1 and st.goal_rows:
            st = qp_structure(M, n_r, N, True, 0, st.swept)
        x0 = np.stack([p.x0 for p in preps])
        Y = np.stack([p.Y for p in preps])
        present = np.stack([p.present for p in preps])
        radius = np.stack([p.radius for p in preps])
        goal = np.stack([p.goal for p in preps])
        Y0 = np.stack([np.full((N, 2), np.nan) if p.Y0 is None else p.Y0 for p in preps])
        const = np.array([objective.cost_constant(cfg, g, st.M) for g in goal])
        w_p = objective.prox_weights(cfg)
        return cls(cfg, qcfg, st, mu, x0, Y, present, radius, goal, Y0, const, w_p, rollout, model)

    @property
    def M(self) -> int:
        return self.st.M

    @property
    def dead(self) -> float:
        return 0.5 * self.cfg.feas_tol

    def judge(self, rows: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """(xs, reg, gv, J) of the rollouts of inputs u f64[r, M, 2] of problems ``rows``."""
        cfg, goal_posed = self.cfg, self.st.goal_rows > 0
        t = now()
        xs_ = rollouts(self.rollout, self.x0[rows], u)
        reg_, gv_ = violations(
            cfg, xs_, self.Y[rows], self.present[rows], self.radius[rows], self.goal[rows],
            goal_posed, self.Y0[rows],
        )  # fmt: skip
        g = self.goal[rows]
        J_ = objective.mpc_cost(
            cfg, xs_[:, 1:, 3], u, xs_[:, -1, :2], g, sumsq=_row_sumsq,
            path_miss=xs_[:, 1:-1, :2] - g[:, None],
        )  # fmt: skip
        STEP_TIMES.add("judge", now() - t)
        return xs_, reg_, np.asarray(gv_, np.float64).reshape(len(rows)), J_

    def merit_of(
        self, J_: np.ndarray, reg_: np.ndarray, gv_: np.ndarray, mg: np.ndarray
    ) -> np.ndarray:
        dead = self.dead
        pen_r = np.sum(objective.weighted_misses(self.cfg, reg_, dead), axis=(1, 2))
        return J_ + self.mu * pen_r + mg * np.maximum(gv_ - dead, 0.0)

    def feasible(self, reg_: np.ndarray, gv_: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        ok = gv_ <= cfg.feas_tol
        if not cfg.slack:
            ok &= reg_.reshape(len(reg_), -1).max(axis=1, initial=0.0) <= cfg.feas_tol
        return ok


@dataclasses.dataclass
class _Rows:
    """The per-problem state of a group's SQP, f[b, ...] each: the iterates and their
    merits, trust radii, linearisations, curvature blocks and the duals they come from,
    QP warm starts, counts, flags, and the per-problem caps, RTI flags and funnels."""

    xs: np.ndarray
    us: np.ndarray
    reg: np.ndarray
    gv: np.ndarray
    J: np.ndarray
    merit: np.ndarray
    mu_goal: np.ndarray
    trust: np.ndarray
    blocks: np.ndarray
    has_blocks: np.ndarray
    pending: np.ndarray
    has_pending: np.ndarray
    warm_x: np.ndarray
    warm_y: np.ndarray
    has_warm: np.ndarray
    A: np.ndarray
    Bm: np.ndarray
    cc: np.ndarray
    lin_ok: np.ndarray
    it: np.ndarray
    qp_it: np.ndarray
    qp_time: np.ndarray
    qp_errors: np.ndarray
    converged: np.ndarray
    rti_done: np.ndarray
    done: np.ndarray
    cap: np.ndarray
    rti: np.ndarray
    funnel: np.ndarray
    failed: dict[int, Status] = dataclasses.field(default_factory=dict)

    @classmethod
    def start(cls, g: _Group, problems: list[MPCProblem], preps: list, cold: bool) -> _Rows:
        """The first iterates (the problems' initial inputs, judged) and warm starts."""
        cfg, st, M, b = g.cfg, g.st, g.M, len(problems)
        us = np.stack([p.us for p in preps])
        mu_goal = np.full(b, 1.0 if cfg.adaptive_penalty else g.mu)
        xs, reg, gv, J = g.judge(np.arange(b), us)
        merit = g.merit_of(J, reg, gv, mu_goal)
        continues = np.array([p.continues and not cold for p in problems])
        if cfg.max_iter_warm is not None:
            cap = np.where(continues, cfg.max_iter_warm, cfg.max_iter)
        else:
            cap = np.full(b, cfg.max_iter)
        rti = np.array([cfg.rti and (p.continues or p.first) and not cold for p in problems])
        funnel = np.where(continues, cfg.feas_tol, cfg.cold_funnel)
        s = cls(
            xs, us, reg, gv, J, merit, mu_goal, np.full(b, cfg.trust_init),
            np.zeros((b, M, 6, 6)), np.zeros(b, bool), np.zeros((b, st.m)), np.zeros(b, bool),
            np.zeros((b, st.n)), np.zeros((b, st.m)), np.zeros(b, bool),
            np.zeros((b, M, 4, 4)), np.zeros((b, M, 4, 2)), np.zeros((b, M, 4)),
            np.zeros(b, bool), np.zeros(b, np.int64), np.zeros(b, np.int64), np.zeros(b),
            np.zeros(b, np.int64), np.zeros(b, bool), np.zeros(b, bool), np.zeros(b, bool),
            cap, rti, funnel,
        )  # fmt: skip
        for i, p in enumerate(problems):
            w = p.warm
            if w is not None and p.u_init is not None:
                if w.structure == st:
                    wx, wy = np.array(w.x), np.array(w.y)
                else:
                    wx, wy = shift_qp(w.structure, w.x, w.y, st)
                s.warm_x[i], s.warm_y[i], s.has_warm[i] = wx, wy, True
                s.pending[i], s.has_pending[i] = wy, True
                s.trust[i] = min(cfg.trust_max, max(2 * w.trust, 1e-3))
        return s


def _linearise_rows(g: _Group, s: _Rows, act: np.ndarray) -> np.ndarray:
    """Linearise the active problems whose iterate moved (one jitted call), with the
    curvature from their accepted QPs' duals; which problems' QPs carry curvature."""
    cfg = g.cfg
    nl = act[~s.lin_ok[act]]
    t = now()
    if len(nl):
        A_n, B_n, c_n, Hf = linearise(g.model, s.xs[nl, :-1], s.us[nl])
        s.A[nl], s.Bm[nl], s.cc[nl] = A_n, B_n, c_n
        s.lin_ok[nl] = True
        if cfg.exact_hessian:
            hp = s.has_pending[nl]
            if hp.any():
                rows = nl[hp]
                s.blocks[rows] = curvature(cfg, g.M, Hf[hp], s.pending[rows])
                s.has_blocks[rows] = True
    use_blocks = s.has_blocks & cfg.exact_hessian
    STEP_TIMES.add("linearise", now() - t)
    return use_blocks


def _solve_qps(
    g: _Group, s: _Rows, act: np.ndarray, use_blocks: np.ndarray, backends: list
) -> tuple[dict[str, np.ndarray], list]:
    """The active problems' QPs, assembled in one pass and solved (in one call where the
    problems share a backend with ``solve_batch``): (the assembled arrays, the results)."""
    st = g.st
    shared = backends[0] if all(be is backends[0] for be in backends) else None
    t1 = now()
    ub_act = use_blocks[act]
    arrays = assemble_arrays(
        g.qcfg, st, g.x0[act], s.A[act], s.Bm[act], s.cc[act], s.xs[act], s.us[act], g.Y[act],
        g.present[act], g.radius[act], g.goal[act], s.trust[act],
        s.blocks[act] if ub_act.any() else None, ub_act, g.Y0[act],
    )  # fmt: skip
    datas = qp_datas(arrays, [s.blocks[i] if use_blocks[i] else None for i in act])
    wys = [s.warm_y[i] if s.has_warm[i] else None for i in act]
    t2 = now()
    STEP_TIMES.add("assemble", t2 - t1)
    if shared is not None and hasattr(shared, "solve_batch"):
        results = shared.solve_batch(st, datas, wys, arrays)  # reports its own parts
    else:
        results = [
            backends[i].solve(st, d, s.warm_x[i] if s.has_warm[i] else None, wy)
            for i, d, wy in zip(act, datas, wys, strict=True)
        ]
        STEP_TIMES.add("qp_solver", now() - t2)
    s.qp_it[act] += np.array([r.iterations for r in results], np.int64)
    s.qp_time[act] += np.array([r.solve_time_s for r in results])
    return arrays, results


def _after_failures(g: _Group, s: _Rows, act: np.ndarray, status: list) -> np.ndarray:
    """Where a QP did not solve: a wider trust region (infeasible), a smaller step (a
    numerical failure), the last good iterate, or a failed problem. Which solved."""
    cfg = g.cfg
    solved = np.array([st_ is QPStatus.SOLVED for st_ in status])
    for j in np.nonzero(~solved)[0]:
        i = act[j]
        if status[j] is QPStatus.INFEASIBLE and s.trust[i] < cfg.trust_max:
            s.trust[i] = min(cfg.trust_max, 2 * s.trust[i])
            continue
        if status[j] is QPStatus.ERROR:
            s.qp_errors[i] += 1
            if s.it[i] > 1 and s.qp_errors[i] <= QP_ERROR_RETRIES:
                s.trust[i] *= 0.5
                s.has_warm[i] = False
                continue
            if s.it[i] > 1 and g.feasible(s.reg[i : i + 1], s.gv[i : i + 1])[0]:
                s.done[i] = True  # keep the last good iterate: MAX_ITER below
                continue
        s.failed[i] = Status.INFEASIBLE if status[j] is QPStatus.INFEASIBLE else Status.SOLVER_ERROR
        s.done[i] = True
    return solved


def _take_qps(g: _Group, s: _Rows, rows: np.ndarray, results: list) -> tuple[np.ndarray, ...]:
    """The solved QPs' primal Z f64[r, n] and dual Yd f64[r, m] solutions (whether a dual
    came: y_ok bool[r]) as the next warm starts; the goal's merit price raised to the
    exact-penalty rule's."""
    cfg, st = g.cfg, g.st
    Z = np.stack([r.x for r in results])
    y_ok = np.array([r.y is not None for r in results])
    Yd = np.stack([r.y if r.y is not None else np.zeros(st.m) for r in results])
    s.warm_x[rows], s.warm_y[rows] = Z, Yd
    s.has_warm[rows] = y_ok
    if cfg.adaptive_penalty and st.goal_rows:
        need = np.minimum(g.mu, 2.0 * np.abs(Yd[:, st.rows_goal]).max(axis=1, initial=0.0) + 1.0)
        up = y_ok & (need > s.mu_goal[rows])
        if up.any():
            s.mu_goal[rows[up]] = need[up]
            s.merit[rows] = g.merit_of(s.J[rows], s.reg[rows], s.gv[rows], s.mu_goal[rows])
    return Z, Yd, y_ok


def _predicted(
    g: _Group,
    s: _Rows,
    rows: np.ndarray,
    sj: np.ndarray,
    Z: np.ndarray,
    arrays: dict[str, np.ndarray],
    use_blocks: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The solved QPs' inputs f64[r, M, 2] and the merit decreases their models predict
    (proximal terms excluded; the swept rows' own region penalty, as the generator's)."""
    st, M, w_p, scale, dead = g.st, g.M, g.w_p, g.cfg.input_scale, g.dead
    stage_idx = st.stage_index
    P_d, q_d, c_d = arrays["P_diag"][sj], arrays["q"][sj], arrays["const"][sj]
    u_new = np.clip(Z[:, st.n_x : st.n_x + st.n_u].reshape(-1, M, 2), -scale, scale)
    prox = np.sum(w_p * (u_new - s.us[rows]) ** 2, axis=(1, 2))
    zk = np.zeros((len(rows), M, 6))
    zk[:, :, 4:] = Z[:, stage_idx[:, 4:]]
    zk[:, 1:, :4] = Z[:, stage_idx[1:, :4]]
    quad = 0.5 * np.sum(P_d * Z * Z, axis=1)
    ub = use_blocks[rows]
    if ub.any():
        quad[ub] += 0.5 * np.einsum("bki,bkij,bkj->b", zk[ub], s.blocks[rows[ub]], zk[ub])
    model_v = quad + np.sum(q_d * Z, axis=1) + g.const[rows] + c_d
    model_v += np.sum(w_p * s.us[rows] ** 2, axis=(1, 2)) - prox
    bias = np.zeros(len(rows))
    if st.swept:
        A_d, l_d = arrays["A_vals"][sj], arrays["l"][sj]
        reg_now = g.mu * np.sum(objective.weighted_misses(g.cfg, s.reg[rows], dead), axis=(1, 2))
        bias = slack_model_bias(st, A_d, l_d, q_d, s.xs[rows], s.us[rows], dead) - reg_now
    return u_new, s.merit[rows] + bias - model_v


def _stationary(g: _Group, s: _Rows, rows: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """Where the QPs predict no further decrease: converged if feasible, else the trust
    region shrunk (converged once below 1e-6). Which were."""
    cfg = g.cfg
    small = predicted <= cfg.tol_merit * np.maximum(1.0, np.abs(s.J[rows]))
    if small.any():
        feas = g.feasible(s.reg[rows], s.gv[rows])
        stop = small & feas
        s.converged[rows[stop]] = True
        s.done[rows[stop]] = True
        shrink = rows[small & ~feas]
        s.trust[shrink] *= 0.5
        tiny = shrink[s.trust[shrink] < 1e-6]
        s.converged[tiny] = True
        s.done[tiny] = True
    return small


def _corrected_steps(
    g: _Group, s: _Rows, gr: np.ndarray, Zg: np.ndarray, un: np.ndarray
) -> tuple[np.ndarray, ...]:
    """The rollouts of the steps un f64[r, M, 2] of problems ``gr`` and their second-order
    corrections of p_M, each kept where the merit drops: (un, xs, reg, gv, J, merit)."""
    cfg, st, M, scale = g.cfg, g.st, g.M, g.cfg.input_scale
    pM = [int(st.xi(M, 0)), int(st.xi(M, 1))]
    xs_n, reg_n, gv_n, J_n = g.judge(gr, un)
    merit_n = g.merit_of(J_n, reg_n, gv_n, s.mu_goal[gr])
    soc = np.ones(len(gr), bool) if st.goal_rows else np.zeros(len(gr), bool)
    Gs = None
    for _ in range(cfg.soc_steps if st.goal_rows else 0):
        soc &= gv_n > g.dead
        if not soc.any():
            break
        if Gs is None:
            Gs = (terminal_sensitivity(s.A[gr], s.Bm[gr]) * scale).reshape(len(gr), 2, -1)
        r = np.nonzero(soc)[0]
        e = xs_n[r, -1, :2] - Zg[r][:, pM]
        Gr = Gs[r]
        GG = Gr @ np.swapaxes(Gr, 1, 2) + 1e-12 * np.eye(2)
        du = -np.einsum(
            "bnk,bk->bn", np.swapaxes(Gr, 1, 2), np.linalg.solve(GG, e[..., None])[..., 0]
        )
        u_c = np.clip(un[r] + du.reshape(-1, M, 2) * scale, -scale, scale)
        xs_c, reg_c, gv_c, J_c = g.judge(gr[r], u_c)
        merit_c = g.merit_of(J_c, reg_c, gv_c, s.mu_goal[gr[r]])
        better = merit_c < merit_n[r]
        rb = r[better]
        un[rb], xs_n[rb], reg_n[rb], gv_n[rb], J_n[rb], merit_n[rb] = (
            u_c[better],
            xs_c[better],
            reg_c[better],
            gv_c[better],
            J_c[better],
            merit_c[better],
        )
        soc[r[~better]] = False
    return un, xs_n, reg_n, gv_n, J_n, merit_n


def _judge_rows(
    g: _Group,
    s: _Rows,
    gr: np.ndarray,
    trial: tuple[np.ndarray, ...],
    pred: np.ndarray,
    trust_qp: np.ndarray,
    Yg: np.ndarray,
    y_ok: np.ndarray,
) -> None:
    """The trust region's verdicts on the steps of problems ``gr``: taken by the
    real-time iteration's test, accepted (the trust region grown or shrunk) or rejected
    (shrunk); converged where the step or the trust region is tiny."""
    cfg = g.cfg
    un, xs_n, reg_n, gv_n, J_n, merit_n = trial
    ratio = (s.merit[gr] - merit_n) / pred
    if cfg.adaptive_penalty:
        ratio = np.where(gv_n > np.maximum(s.funnel[gr], s.gv[gr]), -np.inf, ratio)
    step = np.max(np.abs(un - s.us[gr]) / cfg.input_scale, axis=(1, 2))
    full = step < 0.9 * trust_qp[gr]
    feas_n = g.feasible(reg_n, gv_n)
    take_rti = s.rti[gr] & (ratio >= cfg.rti_ratio) & full & feas_n
    accept = ~take_rti & (ratio > 0.1)
    moved = take_rti | accept
    mv = gr[moved]
    s.us[mv], s.xs[mv], s.J[mv], s.reg[mv], s.gv[mv], s.merit[mv] = (
        un[moved],
        xs_n[moved],
        J_n[moved],
        reg_n[moved],
        gv_n[moved],
        merit_n[moved],
    )
    rt = gr[take_rti]
    s.rti_done[rt] = True
    s.done[rt] = True
    ac = gr[accept]
    s.lin_ok[ac] = False
    s.pending[ac], s.has_pending[ac] = Yg[accept], y_ok[accept]
    r_a, st_a = ratio[accept], step[accept]
    grow = (r_a > 0.75) & (st_a >= 0.9 * s.trust[ac])
    s.trust[ac] = np.where(
        grow,
        np.minimum(cfg.trust_max, 2 * s.trust[ac]),
        np.where(r_a < 0.25, 0.5 * s.trust[ac], s.trust[ac]),
    )
    small_step = ac[st_a < cfg.tol]
    s.converged[small_step] = True
    s.done[small_step] = True
    rj = ~moved
    gj = gr[rj]
    s.trust[gj] = 0.5 * np.minimum(s.trust[gj], np.maximum(step[rj], cfg.tol))
    tiny = gj[s.trust[gj] < 1e-6]
    s.converged[tiny] = True
    s.done[tiny] = True


def _solutions(g: _Group, s: _Rows, start: float) -> list[Solution]:
    """Each problem's Solution (a failed solve hands on no warm start, as the
    generator's)."""
    sols = []
    b = len(s.it)
    feas_all = g.feasible(s.reg, s.gv)
    share = (time.perf_counter() - start) / b  # the wall time per problem so far
    for i in range(b):
        if i in s.failed:
            stt, qp = s.failed[i], None
        else:
            if not feas_all[i]:
                stt = Status.INFEASIBLE
            elif s.converged[i]:
                stt = Status.SOLVED
            elif s.rti_done[i]:
                stt = Status.RTI
            else:
                stt = Status.MAX_ITER
            qp = (
                QPWarmStart(g.st, s.warm_x[i].copy(), s.warm_y[i].copy(), float(s.trust[i]))
                if s.has_warm[i]
                else None
            )
        sols.append(
            Solution(
                stt,
                s.us[i].copy(),
                s.xs[i].copy(),
                int(s.it[i]),
                int(s.qp_it[i]),
                float(s.reg[i].max(initial=0.0)),
                float(s.J[i]),
                share,
                float(s.qp_time[i]),
                qp,
            )  # fmt: skip
        )
    return sols
