"""Any solver behind ``qpsolvers`` (e.g. "clarabel", "piqp"): the independent cross-check
of the other backends (no workspaces, no warm start, no duals)."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from cpjax.planning.backends.base import QPResult
from cpjax.planning.qp.assemble import QPData
from cpjax.planning.qp.layout import QPStructure
from cpjax.types import QPStatus


class QPSolversBackend:
    returns_duals = False

    def __init__(self, solver: str = "clarabel"):
        self.name = solver

    def solve(
        self,
        st: QPStructure,
        data: QPData,
        warm_x: np.ndarray | None = None,
        warm_y: np.ndarray | None = None,
    ) -> QPResult:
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
