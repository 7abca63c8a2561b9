"""The condensed backend: the states eliminated (:mod:`cpjax.planning.qp.condense`), the
hard QP over the inputs solved by DAQP (a dual active-set solver) warm-started from the
shifted previous working set, the elastic sparse QP (PIQP) where the hard one does not
answer it.

A round's QPs of one structure are condensed together (:meth:`CondensedBackend.
solve_batch`, one vectorised pass), solved one by one in DAQP's C code (a dense 2M × 2M
problem: n = 40 for scenario 1 against n = 240 sparse), and mapped back to the sparse
QP's primal and dual (:func:`~cpjax.planning.qp.condense.expand`) in one more pass, so
the SQP reads them as any backend's. A condensed answer is kept only when it is the
elastic QP's answer too: DAQP solved the hard QP and every region row's multiplier is
within its slack price (then zero slack is optimal, the exact-penalty argument). The
others, a hard QP that is infeasible (the trust region or the linearisation leaves no
slack-free step) or a multiplier above its price, are the elastic QP's to answer:

* ``elastic="piqp"`` (the default): each solved sparse by
  :class:`~cpjax.planning.backends.piqp.PIQPBackend`; ``fallbacks`` counts them;
* ``elastic="ipm"``: all of a round's at once by the batched interior point on the
  condensed elastic QP (:mod:`cpjax.planning.backends.elastic_ipm`, no Python per QP;
  ``elastic_solves`` counts them), mapped back as the condensed answers are, with the
  slacks max(0, lo − G u); one that does not converge still goes to PIQP.

docs/benchmarks.md measures the two forms against each other.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from cpjax.planning.backends.base import QPResult, invalid
from cpjax.planning.backends.elastic_ipm import IPMSettings, solve_elastic
from cpjax.planning.backends.piqp import PIQPBackend
from cpjax.planning.qp.assemble import QPData
from cpjax.planning.qp.condense import (
    BIG,
    Condensed,
    bad_values,
    condense,
    expand,
    index_of,
    stacked,
)
from cpjax.planning.qp.layout import QPStructure
from cpjax.planning.timing import STEP_TIMES
from cpjax.types import QPStatus

#: who answers the QPs whose hard form does not: the sparse PIQP one at a time, or the
#: batched elastic interior point
ELASTIC = ("piqp", "ipm")

#: a multiplier may exceed its slack price by this relative margin before the condensed
#: answer is refused (DAQP's duals are exact to its tolerances)
PRICE_TOL = 1e-6


@dataclasses.dataclass(frozen=True)
class DAQPSettings:
    primal_tol: float = 1e-6
    dual_tol: float = 1e-12
    iter_limit: int = 1000


class CondensedBackend:
    """Condensed hard QPs in DAQP; where they do not answer, the elastic QP in PIQP
    (sparse, one by one) or, ``elastic="ipm"``, in the batched interior point; the
    interface and dual convention of the other backends, plus
    :meth:`solve_batch` for a round's QPs of one structure."""

    name = "condensed"
    returns_duals = True

    def __init__(
        self,
        settings: DAQPSettings = DAQPSettings(),
        max_workspaces: int | None = 4,
        elastic: str = "piqp",
        ipm: IPMSettings | None = None,
    ):
        import daqp

        if elastic not in ELASTIC:
            raise ValueError(f"elastic must be one of {ELASTIC}; got {elastic!r}")
        self._daqp = daqp
        self.settings = settings
        self.elastic = elastic
        self.ipm = ipm or IPMSettings()
        self.sparse = PIQPBackend(max_workspaces=max_workspaces)
        self.fallbacks = 0
        self.elastic_solves = 0
        self.solves = 0

    @property
    def setups(self) -> int:
        return self.sparse.setups

    def solve(
        self,
        st: QPStructure,
        data: QPData,
        warm_x: np.ndarray | None = None,
        warm_y: np.ndarray | None = None,
    ) -> QPResult:
        return self.solve_batch(st, [data], [warm_y])[0]

    def solve_batch(
        self,
        st: QPStructure,
        datas: list,
        warm_ys: list | None = None,
        arrays: dict | None = None,
    ) -> list[QPResult]:
        """The QPs ``datas`` of structure ``st``, with optional sparse warm duals (one
        per QP, None for none); results in order. ``arrays``: the same values already
        stacked (:func:`~cpjax.planning.qp.assemble.assemble_arrays`), so they are not
        stacked again."""
        start = time.perf_counter()
        b = len(datas)
        warm_ys = warm_ys or [None] * b
        out: list[QPResult | None] = [None] * b
        sd = stacked(datas) if arrays is None else arrays
        bad = bad_values(sd)
        for i in np.nonzero(bad)[0]:
            out[i] = QPResult(QPStatus.ERROR, None, None, 0, 0.0, invalid(datas[i]))
        good = np.nonzero(~bad)[0]
        if len(good):
            if len(good) < b:
                sd = {k: (None if v is None else v[good]) for k, v in sd.items()}
            self._solve_good(st, sd, datas, warm_ys, good, out, start)
        results = [r for r in out if r is not None]
        assert len(results) == b, "every QP has a result"
        return results

    def _solve_good(self, st, sd, datas, warm_ys, good, out, start) -> None:
        daqp = self._daqp
        s = self.settings
        t0 = time.perf_counter()
        c = condense(st, sd)
        n = c.H.shape[1]
        ix = index_of(st)
        rows_i = ix.ineq_rows[c.ineq_used]
        bnd = st.rows_bounds.start
        state_rows = bnd + 4 * (c.state_rows[:, 0] - 1) + c.state_rows[:, 1]
        u_rows = np.arange(bnd + st.n_x, bnd + st.n_x + st.n_u)
        warm_rows = np.concatenate([u_rows, rows_i, state_rows])
        bu = np.concatenate([c.u_hi, np.minimum(c.hi, BIG)], axis=1)
        bl = np.concatenate([c.u_lo, np.maximum(c.lo, -BIG)], axis=1)
        sense = np.zeros(bu.shape[1], np.int32)
        feasible_now = np.all(c.stateless_lo <= 0.0, axis=1)  # rows no input moves
        t1 = time.perf_counter()
        X = np.zeros((len(good), n))
        lam = np.zeros((len(good), bu.shape[1]))
        ok = np.zeros(len(good), bool)
        infeasible = np.zeros(len(good), bool)
        # the rows that carry no slack (goal, state bounds): where the hard QP has no
        # solution, the elastic one has none either if these alone admit no point
        region = np.isin(rows_i, np.arange(st.rows_regions.start, st.rows_regions.stop))
        keep = np.concatenate([np.ones(n, bool), ~region, np.ones(len(state_rows), bool)])
        iters = np.zeros(len(good), np.int64)
        settings = dict(primal_tol=s.primal_tol, dual_tol=s.dual_tol, iter_limit=s.iter_limit)
        for k, i in enumerate(good):
            if not feasible_now[k]:
                continue
            wy = warm_ys[i]
            kw = settings
            if wy is not None and len(wy) == st.m:
                kw = dict(settings, dual_start=wy[warm_rows])
            x, _, flag, info = daqp.solve(c.H[k], c.g[k], c.G[k], bu[k], bl[k], sense, **kw)
            iters[k] = info["iterations"]
            if flag == 1:
                X[k], lam[k], ok[k] = x, info["lam"], True
                continue
            Gk = c.G[k][keep[n:]]
            _, _, flag2, info2 = daqp.solve(
                c.H[k], c.g[k], Gk, bu[k][keep], bl[k][keep], sense[keep], **settings
            )
            iters[k] += info2["iterations"]
            infeasible[k] = flag2 == -1
        t2 = time.perf_counter()
        z, y = expand(st, c, X, lam[:, n:], lam[:, :n])
        t3 = time.perf_counter()
        STEP_TIMES.add("condense", (t1 - t0) + (t3 - t2))
        STEP_TIMES.add("qp_solver", t2 - t1)
        if st.slack:
            # the elastic QP's answer only if every region multiplier is within its price
            used_slack = ix.ineq_slack >= 0
            rows_s, sv = ix.ineq_rows[used_slack], ix.ineq_slack[used_slack]
            price = sd["q"][:, sv]
            ok &= np.all(-y[:, rows_s] <= price * (1 + PRICE_TOL) + PRICE_TOL, axis=1)
        pending = [k for k in range(len(good)) if not ok[k] and not infeasible[k]]
        answers: dict[int, tuple[np.ndarray, np.ndarray, int]] = {}
        if self.elastic == "ipm" and st.slack and pending:
            t4 = time.perf_counter()
            answers = self._solve_elastic(st, c, np.asarray(pending))
            STEP_TIMES.add("qp_elastic", time.perf_counter() - t4)
        share = (time.perf_counter() - start) / len(out)  # this call's time per QP
        for k, i in enumerate(good):
            self.solves += 1
            if ok[k]:
                out[i] = QPResult(QPStatus.SOLVED, z[k], y[k], int(iters[k]), share, "daqp: solved")
            elif infeasible[k]:
                # the goal and bounds alone admit no input: the elastic QP is infeasible
                out[i] = QPResult(
                    QPStatus.INFEASIBLE,
                    None,
                    None,
                    int(iters[k]),
                    share,
                    "daqp: infeasible without the region rows",
                )
            elif k in answers:
                self.elastic_solves += 1
                zk, yk, it = answers[k]
                out[i] = QPResult(QPStatus.SOLVED, zk, yk, int(iters[k]) + it, share, "ipm: solved")
            else:
                self.fallbacks += 1
                r = self.sparse.solve(st, datas[i])
                STEP_TIMES.add("qp_fallback", r.solve_time_s)
                out[i] = dataclasses.replace(r, raw_status=f"sparse: {r.raw_status}")

    def _solve_elastic(
        self, st: QPStructure, c: Condensed, ks: np.ndarray
    ) -> dict[int, tuple[np.ndarray, np.ndarray, int]]:
        """The elastic QPs of the condensed problems ``ks`` (positions in ``c``) in one
        batched interior point: {k: (sparse z, sparse y, iterations)} for those that
        converged."""
        ix = index_of(st)
        sub = c.take(ks)
        sd = sub.data
        slack_used = ix.ineq_slack[c.ineq_used]
        n_state = len(c.state_rows)
        elastic = np.concatenate([slack_used >= 0, np.zeros(n_state, bool)])
        sv = slack_used[slack_used >= 0]
        rho = sd["q"][:, sv]
        # the region rows that read no input (an interval's start at p_0): their slack is
        # max(0, lo), priced ρ; a row without a slack there must already hold
        used = ix.ineq_state > 0
        sv_free = ix.ineq_slack[~used]
        rows_free = ix.ineq_rows[~used]
        lo_free = sub.stateless_lo
        hard_free = sv_free < 0
        usable = np.all(rho > 0, axis=1) & np.all(lo_free[:, hard_free] <= 0.0, axis=1)
        if not usable.any():
            return {}
        if not usable.all():
            ks, sub = ks[usable], sub.take(np.nonzero(usable)[0])
            sd, rho, lo_free = sub.data, rho[usable], lo_free[usable]
        try:
            sol = solve_elastic(
                sub.H, sub.g, sub.G, sub.lo, sub.hi, sub.u_lo, sub.u_hi, elastic, rho, self.ipm
            )
        except np.linalg.LinAlgError:  # a singular Newton system: PIQP answers them all
            return {}
        z, y = expand(st, sub, sol.u, sol.y_g, sol.y_u)
        z[:, sv] = sol.s
        bnd = st.rows_bounds.start
        soft = sv_free >= 0
        if soft.any():
            sv_f, rows_f, lo_f = sv_free[soft], rows_free[soft], lo_free[:, soft]
            price = sd["q"][:, sv_f]
            z[:, sv_f] = np.maximum(lo_f, 0.0)
            y[:, rows_f] = np.where(lo_f > 0.0, -price, 0.0)
            y[:, bnd + sv_f] = -price - y[:, rows_f]
        return {
            int(k): (z[j], y[j], int(sol.iterations[j]))
            for j, k in enumerate(ks)
            if sol.converged[j]
        }
