"""The QP backend protocol, the result every backend returns, and what they share.

A backend solves the QP of one :class:`~cpjax.planning.qp.QPStructure` from its
:class:`~cpjax.planning.qp.QPData`, optionally warm-started, and keeps per-pattern
workspaces (a thin stateful shell around a solver). Backends: OSQP (the reference),
PIQP (the fast one on CPU), any ``qpsolvers`` solver (the cross-check). A batched JAX
solver for a GPU would be one more implementation of :class:`Backend`.

Dual convention: ``y`` has one entry per row of A (stacked as in the layout), with
y = y_upper − y_lower, so the SQP's exact-Hessian curvature reads the dynamics
multipliers the same way from every backend that returns duals.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Hashable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from cpjax.types import QPStatus

if TYPE_CHECKING:
    from cpjax.planning.qp.assemble import QPData
    from cpjax.planning.qp.layout import QPStructure


@dataclasses.dataclass(frozen=True)
class QPResult:
    """One QP solve: status, primal x f64[n] and dual y f64[m] (None unless SOLVED;
    y None for a backend without duals), solver iterations, wall time, and the
    solver's own status text."""

    status: QPStatus
    x: np.ndarray | None
    y: np.ndarray | None
    iterations: int
    solve_time_s: float
    raw_status: str


@runtime_checkable
class Backend(Protocol):
    """What the SQP needs of a QP solver."""

    name: str
    #: whether ``solve`` returns duals (the exact-Hessian curvature needs them)
    returns_duals: bool

    def solve(
        self,
        st: QPStructure,
        data: QPData,
        warm_x: np.ndarray | None = None,
        warm_y: np.ndarray | None = None,
    ) -> QPResult: ...


def invalid(data: QPData) -> str:
    """Why the QP values are unusable ('' when they are fine): checked before a solver
    sees them (OSQP would reject an update and silently keep the previous data)."""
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


def status_of(code: Any, solved: tuple, infeasible: tuple) -> QPStatus:
    """A solver's status code mapped to :class:`QPStatus` (anything else: ERROR)."""
    if code in solved:
        return QPStatus.SOLVED
    if code in infeasible:
        return QPStatus.INFEASIBLE
    return QPStatus.ERROR


def checked(status: QPStatus, x: np.ndarray | None) -> QPStatus:
    """SOLVED only with a finite primal solution; a SOLVED without one is an ERROR."""
    if status is QPStatus.SOLVED and (x is None or not np.all(np.isfinite(x))):
        return QPStatus.ERROR
    return status


class Workspaces:
    """Solver workspaces keyed by sparsity pattern, the oldest dropped beyond ``limit``
    (a closed loop changes pattern every step, so a runner keeps one per episode).
    ``setups`` counts the workspaces built."""

    def __init__(self, limit: int | None = None):
        self.limit = limit
        self._items: dict[Hashable, Any] = {}
        self.setups = 0

    def get(self, key: Hashable) -> Any:
        return self._items.get(key)

    def add(self, key: Hashable, item: Any) -> Any:
        self._items[key] = item
        self.setups += 1
        if self.limit is not None and len(self._items) > self.limit:
            del self._items[next(iter(self._items))]
        return item

    def __len__(self) -> int:
        return len(self._items)
