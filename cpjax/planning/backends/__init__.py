"""QP backends behind one protocol (:class:`Backend`); :func:`make_backend` by name."""

from __future__ import annotations

from cpjax.planning.backends.base import Backend, QPResult, Workspaces, invalid
from cpjax.planning.backends.condensed import CondensedBackend, DAQPSettings
from cpjax.planning.backends.osqp import OSQPBackend, OSQPSettings
from cpjax.planning.backends.piqp import PIQPBackend, PIQPSettings
from cpjax.planning.backends.qpsolvers import QPSolversBackend

#: the backends a runner can make per episode
SOLVERS = ("osqp", "piqp", "condensed", "condensed_ipm")

#: the backends whose one instance serves every episode of a batch (no warm start kept
#: per episode; the condensed ones solve a round's QPs in one call)
SHARED = ("piqp", "condensed", "condensed_ipm")


def make_backend(solver: str, osqp: OSQPSettings | None = None, max_workspaces: int = 1) -> Backend:
    """A fresh backend for one episode, keeping ``max_workspaces`` workspaces (a closed
    loop's pattern changes every step)."""
    if solver == "osqp":
        return OSQPBackend(osqp or OSQPSettings(), max_workspaces=max_workspaces)
    if solver == "piqp":
        return PIQPBackend(max_workspaces=max_workspaces)
    if solver in ("condensed", "condensed_ipm"):
        elastic = "ipm" if solver == "condensed_ipm" else "piqp"
        return CondensedBackend(max_workspaces=max(max_workspaces, 4), elastic=elastic)
    raise ValueError(f"solver must be one of {SOLVERS}; got {solver!r}.")


__all__ = [
    "SHARED",
    "SOLVERS",
    "Backend",
    "CondensedBackend",
    "DAQPSettings",
    "OSQPBackend",
    "OSQPSettings",
    "PIQPBackend",
    "PIQPSettings",
    "QPResult",
    "QPSolversBackend",
    "Workspaces",
    "invalid",
    "make_backend",
]
