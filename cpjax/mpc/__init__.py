"""The MPC of the paper as sequential QPs solved with OSQP."""

from cpjax.mpc.backend import OSQPBackend, OSQPSettings, QPSolversBackend, QPStatus
from cpjax.mpc.controllers import EpisodeResult, closed_loop, open_loop
from cpjax.mpc.problem import MPCConfig, QPStructure, assemble, dense, structure_for
from cpjax.mpc.sqp import Solution, Status, solve_mpc

__all__ = [
    "EpisodeResult",
    "MPCConfig",
    "OSQPBackend",
    "OSQPSettings",
    "QPSolversBackend",
    "QPStatus",
    "QPStructure",
    "Solution",
    "Status",
    "assemble",
    "closed_loop",
    "dense",
    "open_loop",
    "solve_mpc",
    "structure_for",
]
