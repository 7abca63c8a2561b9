"""PIQP, the fast backend on CPU: a sparse proximal interior-point solver with its native
``update`` (docs/mpc.md measures it against OSQP)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp

from cpjax.compile import cached
from cpjax.planning.backends.base import QPResult, Workspaces, checked, invalid, status_of
from cpjax.planning.backends.osqp import OSQPBackend
from cpjax.planning.qp.assemble import QPData
from cpjax.planning.qp.layout import QPStructure
from cpjax.types import QPStatus


@dataclasses.dataclass(frozen=True)
class PIQPSettings:
    eps_abs: float = 1e-6
    eps_rel: float = 1e-7
    max_iter: int = 250


@cached("planning.backends.piqp.row_split", maxsize=256)
def row_split(st: QPStructure) -> list[tuple[sp.csc_matrix, np.ndarray]]:
    """A's rows as PIQP takes them: the dynamics equalities (A x = b), the region and goal
    inequalities (h_l ≤ G x ≤ h_u), and the bounds (native x_l ≤ x ≤ x_u). Returns the
    CSC templates of the first two with the COO entries that fill them."""
    A, perm = st.csc_pattern
    tagged = A.copy()
    tagged.data = perm.astype(np.float64) + 1.0  # COO position + 1 of each CSC entry
    ineq = slice(st.rows_regions.start, st.rows_goal.stop)
    out = []
    for rows in (st.rows_dynamics, ineq):
        sub = tagged[rows].tocsc()
        sub.sort_indices()
        out.append((sub, sub.data.astype(np.int64) - 1))
    return out


PIQP_INF = 1e30  # PIQP's infinity: bounds beyond it are "no bound"


def free_rows_off(
    G: sp.csc_matrix, h_l: np.ndarray, h_u: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of h_l ≤ G x ≤ h_u with both bounds infinite (an absent agent's region, an
    infinite radius) turned off the way PIQP does it itself (the row of G zeroed in
    place, bounds −1 ≤ 0 ≤ 1), before PIQP sees them: PIQP would do the same but print
    three lines to stderr on every setup and update, from library code."""
    free = (h_l <= -PIQP_INF) & (h_u >= PIQP_INF)
    if not free.any():
        return h_l, h_u
    G.data[free[G.indices]] = 0.0
    return np.where(free, -1.0, h_l), np.where(free, 1.0, h_u)


class PIQPBackend:
    """PIQP with the interface and dual convention of :class:`OSQPBackend`.

    Interior-point methods take no useful warm start, so ``warm_x`` and ``warm_y`` are
    ignored; in exchange a solve is ~10 iterations to 1e-6 where OSQP takes hundreds to
    1e-4 on these QPs.
    """

    name = "piqp"
    returns_duals = True

    def __init__(
        self,
        settings: PIQPSettings = PIQPSettings(),
        max_workspaces: int | None = None,
        fallback_osqp: bool = True,
    ):
        """``fallback_osqp``: retry a QP that PIQP fails on (max iterations, numerics)
        with OSQP; ``fallbacks`` counts those retries."""
        import piqp

        self._piqp = piqp
        self.fallback_osqp = fallback_osqp
        self._osqp_backend: OSQPBackend | None = None
        self.fallbacks = 0
        self.settings = settings
        self.workspaces = Workspaces(max_workspaces)

    @property
    def setups(self) -> int:
        return self.workspaces.setups

    def solve(
        self,
        st: QPStructure,
        data: QPData,
        warm_x: np.ndarray | None = None,
        warm_y: np.ndarray | None = None,
    ) -> QPResult:
        piqp = self._piqp
        start = time.perf_counter()
        bad = invalid(data)
        if bad:
            return QPResult(QPStatus.ERROR, None, None, 0, time.perf_counter() - start, bad)
        entry = self.workspaces.get(st)
        fresh = entry is None
        if fresh:
            solver = piqp.SparseSolver()
            solver.settings.verbose = False
            solver.settings.eps_abs = self.settings.eps_abs
            solver.settings.eps_rel = self.settings.eps_rel
            solver.settings.max_iter = self.settings.max_iter
            split = [(sub.copy(), idx) for sub, idx in row_split(st)]
            entry = self.workspaces.add(st, (solver, split, st.P_pattern[0].copy()))
        solver, ((Aeq, eq_idx), (G, g_idx)), P = entry
        # refill this workspace's own matrices in place (PIQP copies what it is given)
        vals = np.asarray(data.A_vals, np.float64)
        Aeq.data[:] = vals[eq_idx]
        G.data[:] = vals[g_idx]
        P.data[:] = st.P_values(data)
        ineq = slice(st.rows_regions.start, st.rows_goal.stop)
        h_l, h_u = free_rows_off(G, data.l[ineq], data.u[ineq])
        args = dict(
            P=P,
            c=data.q,
            A=Aeq,
            b=data.l[st.rows_dynamics],
            G=G,
            h_l=h_l,
            h_u=h_u,
            x_l=data.l[st.rows_bounds],
            x_u=data.u[st.rows_bounds],
        )
        if fresh:
            solver.setup(**args)
        else:
            solver.update(**args)
        status_val = solver.solve()
        S = piqp.Status
        res = solver.result
        x = np.array(res.x)
        status = checked(status_of(status_val, (S.PIQP_SOLVED,), (S.PIQP_PRIMAL_INFEASIBLE,)), x)
        if status is QPStatus.ERROR and self.fallback_osqp:
            # PIQP stalls (max iterations) on a few near-degenerate subproblems; OSQP
            # solves or classifies them, so one QP is retried there before giving up
            if self._osqp_backend is None:
                self._osqp_backend = OSQPBackend(max_workspaces=1)
            r = self._osqp_backend.solve(st, data)
            self.fallbacks += 1
            return dataclasses.replace(
                r, solve_time_s=time.perf_counter() - start, raw_status=f"osqp: {r.raw_status}"
            )
        ok = status is QPStatus.SOLVED
        y = np.concatenate([res.y, res.z_u - res.z_l, res.z_bu - res.z_bl]) if ok else None
        return QPResult(
            status,
            x if ok else None,
            y,
            int(res.info.iter),
            time.perf_counter() - start,
            str(status_val),
        )
