"""The SQP: typed requests (:mod:`.requests`), the algorithm (:mod:`.core`), its drivers
(:mod:`.drivers`) and the jitted model functions (:mod:`.model`)."""

from cpjax.planning.sqp.core import initial_inputs, sqp, sqp_with_restarts
from cpjax.planning.sqp.drivers import (
    SEEDS,
    SeedCache,
    seed_first_solves,
    solve_mpc,
    solve_mpc_batch,
)
from cpjax.planning.sqp.model import MODELS, ModelCache
from cpjax.planning.sqp.requests import MPCProblem, QPWarmStart, Solution

__all__ = [
    "MODELS",
    "SEEDS",
    "SeedCache",
    "MPCProblem",
    "ModelCache",
    "QPWarmStart",
    "Solution",
    "initial_inputs",
    "seed_first_solves",
    "solve_mpc",
    "solve_mpc_batch",
    "sqp",
    "sqp_with_restarts",
]
