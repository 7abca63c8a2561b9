"""QP backends. OSQP: one workspace per sparsity pattern, updated and warm-started."""

from __future__ import annotations

import dataclasses
import enum
import functools
import time

import numpy as np
import scipy.sparse as sp

from cpjax.mpc.problem import QPData, QPStructure


class QPStatus(enum.Enum):
    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    ERROR = "error"


@dataclasses.dataclass
class QPResult:
    status: QPStatus
    x: np.ndarray | None
    y: np.ndarray | None
    iterations: int
    solve_time_s: float
    raw_status: str


@dataclasses.dataclass(frozen=True)
class OSQPSettings:
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 20_000
    polishing: bool = True
    adaptive_rho: bool = True

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _invalid(data: QPData) -> str:
    """Why the QP values are unusable ('' when they are fine)."""
    for name in ("P_diag", "q", "A_vals"):
        if not np.all(np.isfinite(getattr(data, name))):
            return f"non-finite {name}"
    if data.P_blocks is not None and not np.all(np.isfinite(data.P_blocks)):
        return "non-finite P_blocks"
    if np.any(np.isnan(data.l)) or np.any(np.isnan(data.u)):
        return "NaN in the constraint bounds"
    if np.any(data.l > data.u):
        i = int(np.argmax(data.l > data.u))
        return f"l > u in row {i}: {data.l[i]} > {data.u[i]}"
    return ""


class OSQPBackend:
    """OSQP workspaces keyed by pattern; ``solve`` sets up once, then updates values.

    A thin stateful shell: it owns the workspaces and counts, nothing else.
    """

    name = "osqp"

    def __init__(self, settings: OSQPSettings = OSQPSettings(), max_workspaces: int | None = None):
        """``max_workspaces`` bounds the kept workspaces (oldest dropped first): a closed
        loop changes pattern every step, so a batch runner keeps one or two per episode."""
        import osqp

        self._osqp = osqp
        self.settings = settings
        self.max_workspaces = max_workspaces
        self._work: dict[QPStructure, object] = {}
        self.setups = 0

    @staticmethod
    def _P(st: QPStructure, data: QPData) -> sp.csc_matrix:
        """P's upper triangle on the structure's fixed pattern (zeros stored too), so the
        pattern never changes between updates."""
        return st.P_csc(data)

    def solve(
        self,
        st: QPStructure,
        data: QPData,
        warm_x: np.ndarray | None = None,
        warm_y: np.ndarray | None = None,
    ) -> QPResult:
        osqp = self._osqp
        start = time.perf_counter()
        bad = _invalid(data)
        if bad:  # OSQP would reject the update and keep solving the previous data
            return QPResult(QPStatus.ERROR, None, None, 0, time.perf_counter() - start, bad)
        work = self._work.get(st)
        if work is None:
            A = st.A_csc(data.A_vals)
            work = osqp.OSQP()
            work.setup(
                P=self._P(st, data),
                q=data.q,
                A=A,
                l=data.l,
                u=data.u,
                verbose=False,
                warm_starting=True,
                **self.settings.to_dict(),
            )
            self._work[st] = work
            self.setups += 1
            if self.max_workspaces is not None and len(self._work) > self.max_workspaces:
                del self._work[next(iter(self._work))]
        else:
            _, perm = st.csc_pattern
            Ax = np.asarray(data.A_vals, np.float64)[perm]
            work.update(q=data.q, l=data.l, u=data.u, Px=st.P_values(data), Ax=Ax)
        if warm_x is not None:
            if warm_y is not None:
                work.warm_start(x=warm_x, y=warm_y)
            else:
                work.warm_start(x=warm_x)
        res = work.solve(raise_error=False)
        st_val = res.info.status_val
        S = osqp.SolverStatus
        if st_val in (S.OSQP_SOLVED, S.OSQP_SOLVED_INACCURATE):
            status = QPStatus.SOLVED
        elif st_val in (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            status = QPStatus.INFEASIBLE
        else:
            status = QPStatus.ERROR
        ok = status is QPStatus.SOLVED and res.x is not None and np.all(np.isfinite(res.x))
        if status is QPStatus.SOLVED and not ok:
            status = QPStatus.ERROR
        return QPResult(
            status,
            np.array(res.x) if ok else None,
            np.array(res.y) if ok else None,
            int(res.info.iter),
            time.perf_counter() - start,
            str(res.info.status),
        )


class QPSolversBackend:
    """Any solver behind ``qpsolvers`` (e.g. "piqp", "clarabel"): the cross-check."""

    def __init__(self, solver: str = "clarabel"):
        self.name = solver

    def solve(self, st, data, warm_x=None, warm_y=None) -> QPResult:
        import qpsolvers

        start = time.perf_counter()
        Pu = st.P_csc(data)
        P = (Pu + Pu.T - sp.diags(Pu.diagonal())).tocsc()
        A = st.A_csc(data.A_vals)
        eq = np.isfinite(data.l) & np.isfinite(data.u) & (data.l == data.u)
        G = sp.vstack([A[~eq & np.isfinite(data.u)], -A[~eq & np.isfinite(data.l)]]).tocsc()
        h = np.concatenate([data.u[~eq & np.isfinite(data.u)], -data.l[~eq & np.isfinite(data.l)]])
        x = qpsolvers.solve_qp(
            P, data.q, G, h, A[eq].tocsc(), data.l[eq], solver=self.name, verbose=False
        )
        status = QPStatus.SOLVED if x is not None else QPStatus.INFEASIBLE
        return QPResult(status, x, None, 0, time.perf_counter() - start, str(status))


@dataclasses.dataclass(frozen=True)
class PIQPSettings:
    eps_abs: float = 1e-6
    eps_rel: float = 1e-7
    max_iter: int = 250


class PIQPBackend:
    """PIQP (a sparse proximal interior-point QP solver) with its native ``update``.

    The same interface and dual convention as :class:`OSQPBackend` (y = y_upper −
    y_lower per row of the stacked A, so the SQP's curvature from the dynamics duals is
    unchanged). Interior-point methods take no useful warm start, so ``warm_x`` and
    ``warm_y`` are ignored; in exchange a solve is ~10 iterations to 1e-6 where OSQP
    takes hundreds to 1e-4 on these QPs (docs/mpc.md). Rows are split into the dynamics
    equalities, the region/goal inequalities and the variable bounds PIQP takes natively.
    """

    name = "piqp"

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
        self._osqp_backend = None
        self.fallbacks = 0
        self.settings = settings
        self.max_workspaces = max_workspaces
        self._work: dict[QPStructure, tuple] = {}
        self.setups = 0

    @staticmethod
    @functools.lru_cache(maxsize=256)
    def _split(st: QPStructure):
        """Row-sliced A templates and the COO entries that fill them, per structure."""
        A, perm = st.csc_pattern
        tagged = A.copy()
        tagged.data = perm.astype(np.float64) + 1.0  # COO position + 1 of each CSC entry
        m_eq, B0 = 4 * st.M, st.m - st.n
        out = []
        for rows in (slice(0, m_eq), slice(m_eq, B0)):
            sub = tagged[rows].tocsc()
            sub.sort_indices()
            out.append((sub, sub.data.astype(np.int64) - 1))
        return out, m_eq, B0

    def solve(self, st, data, warm_x=None, warm_y=None) -> QPResult:
        piqp = self._piqp
        start = time.perf_counter()
        bad = _invalid(data)
        if bad:
            return QPResult(QPStatus.ERROR, None, None, 0, time.perf_counter() - start, bad)
        entry = self._work.get(st)
        fresh = entry is None
        if fresh:
            split, m_eq, B0 = self._split(st)
            solver = piqp.SparseSolver()
            solver.settings.verbose = False
            solver.settings.eps_abs = self.settings.eps_abs
            solver.settings.eps_rel = self.settings.eps_rel
            solver.settings.max_iter = self.settings.max_iter
            split = [(sub.copy(), idx) for sub, idx in split]
            entry = (solver, split, m_eq, B0, st.P_pattern[0].copy())
            self._work[st] = entry
            self.setups += 1
            if self.max_workspaces is not None and len(self._work) > self.max_workspaces:
                del self._work[next(iter(self._work))]
        solver, ((Aeq, eq_idx), (G, g_idx)), m_eq, B0, P = entry
        # refill this workspace's own matrices in place (PIQP copies what it is given)
        vals = np.asarray(data.A_vals, np.float64)
        Aeq.data[:] = vals[eq_idx]
        G.data[:] = vals[g_idx]
        P.data[:] = st.P_values(data)
        args = dict(
            P=P,
            c=data.q,
            A=Aeq,
            b=data.l[:m_eq],
            G=G,
            h_l=data.l[m_eq:B0],
            h_u=data.u[m_eq:B0],
            x_l=data.l[B0:],
            x_u=data.u[B0:],
        )
        if fresh:
            solver.setup(**args)
        else:
            solver.update(**args)
        status_val = solver.solve()
        S = piqp.Status
        if status_val == S.PIQP_SOLVED:
            status = QPStatus.SOLVED
        elif status_val == S.PIQP_PRIMAL_INFEASIBLE:
            status = QPStatus.INFEASIBLE
        else:
            status = QPStatus.ERROR
        res = solver.result
        x = np.array(res.x)
        ok = status is QPStatus.SOLVED and np.all(np.isfinite(x))
        if status is QPStatus.SOLVED and not ok:
            status = QPStatus.ERROR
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
        y = None
        if ok:
            y = np.concatenate([res.y, res.z_u - res.z_l, res.z_bu - res.z_bl])
        return QPResult(
            status,
            x if ok else None,
            y,
            int(res.info.iter),
            time.perf_counter() - start,
            str(status_val),
        )
