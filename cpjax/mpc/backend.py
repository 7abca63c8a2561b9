"""QP backends. OSQP: one workspace per sparsity pattern, updated and warm-started."""

from __future__ import annotations

import dataclasses
import enum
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


class OSQPBackend:
    """OSQP workspaces keyed by pattern; ``solve`` sets up once, then updates values.

    A thin stateful shell: it owns the workspaces and counts, nothing else.
    """

    name = "osqp"

    def __init__(self, settings: OSQPSettings = OSQPSettings()):
        import osqp

        self._osqp = osqp
        self.settings = settings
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
        else:
            _, perm = st.csc_pattern
            Ax = np.asarray(data.A_vals, np.float64)[perm]
            work.update(q=data.q, l=data.l, u=data.u, Px=st.P_values(data), Ax=Ax)
        if warm_x is not None:
            if warm_y is not None:
                work.warm_start(x=warm_x, y=warm_y)
            else:
                work.warm_start(x=warm_x)
        res = work.solve()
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
