"""OSQP, the reference backend: one workspace per sparsity pattern, updated and
warm-started (primal and dual)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from cpjax.planning.backends.base import QPResult, Workspaces, checked, invalid, status_of
from cpjax.planning.qp.assemble import QPData
from cpjax.planning.qp.layout import QPStructure
from cpjax.types import QPStatus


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
    """OSQP workspaces keyed by pattern; ``solve`` sets up once, then updates values."""

    name = "osqp"
    returns_duals = True

    def __init__(self, settings: OSQPSettings = OSQPSettings(), max_workspaces: int | None = None):
        """``max_workspaces`` bounds the kept workspaces (oldest dropped first)."""
        import osqp

        self._osqp = osqp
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
        osqp = self._osqp
        start = time.perf_counter()
        bad = invalid(data)
        if bad:
            return QPResult(QPStatus.ERROR, None, None, 0, time.perf_counter() - start, bad)
        work = self.workspaces.get(st)
        if work is None:
            work = osqp.OSQP()
            work.setup(
                # P's upper triangle on the structure's fixed pattern (zeros stored too),
                # so the pattern never changes between updates
                P=st.P_csc(data),
                q=data.q,
                A=st.A_csc(data.A_vals),
                l=data.l,
                u=data.u,
                verbose=False,
                warm_starting=True,
                **self.settings.to_dict(),
            )
            self.workspaces.add(st, work)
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
        S = osqp.SolverStatus
        status = status_of(
            res.info.status_val,
            (S.OSQP_SOLVED, S.OSQP_SOLVED_INACCURATE),
            (S.OSQP_PRIMAL_INFEASIBLE, S.OSQP_PRIMAL_INFEASIBLE_INACCURATE),
        )
        status = checked(status, res.x)
        ok = status is QPStatus.SOLVED
        return QPResult(
            status,
            np.array(res.x) if ok else None,
            np.array(res.y) if ok else None,
            int(res.info.iter),
            time.perf_counter() - start,
            str(res.info.status),
        )
