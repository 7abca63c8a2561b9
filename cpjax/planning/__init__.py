"""The planner: the kinematic bicycle, the MPC's objective and constraints as sequential
sparse QPs, QP backends behind one protocol, and the CasADi + Ipopt reference.

Nothing here imports :mod:`cpjax.episodes`, :mod:`cpjax.studies` or the CLI: data flow
one way, from the planner to its consumers.
"""

from cpjax.planning.backends import (
    Backend,
    OSQPBackend,
    OSQPSettings,
    PIQPBackend,
    QPSolversBackend,
    make_backend,
)
from cpjax.planning.config import MPCConfig
from cpjax.planning.dynamics import Bicycle
from cpjax.planning.qp import QPData, QPStructure, assemble, dense, structure_for
from cpjax.planning.sqp import MPCProblem, QPWarmStart, Solution, solve_mpc, solve_mpc_batch
from cpjax.types import QPStatus, Status

__all__ = [
    "Backend",
    "Bicycle",
    "MPCConfig",
    "MPCProblem",
    "OSQPBackend",
    "OSQPSettings",
    "PIQPBackend",
    "QPData",
    "QPSolversBackend",
    "QPStatus",
    "QPStructure",
    "QPWarmStart",
    "Solution",
    "Status",
    "assemble",
    "dense",
    "make_backend",
    "solve_mpc",
    "solve_mpc_batch",
    "structure_for",
]
