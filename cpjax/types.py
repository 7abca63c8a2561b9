"""Types shared across cpjax's layers: statuses and the array conventions.

Axis convention: the batch of episodes (B) or recordings (K) comes first, then time,
then agents, then xy: ``pos f32[K, S, N, 2]``, ``BatchResult.x f64[B, T+1, 4]``. Two
places differ on purpose and say so: the calibration sweep runs on *batch-last* arrays
(``Trajectories.batch_last_arrays()``, XLA on CPU vectorises the minor axis 2–10×
better), and a prediction sweep is ``f32[T, H, N, 2, B]`` for the same reason.

Shapes are named in docstrings as ``f32[B, T, 2]`` (dtype, then axes); ``f`` means any
float dtype.
"""

from __future__ import annotations

import enum


class Status(enum.Enum):
    """The outcome of one MPC solve (result arrays store its ``value``)."""

    SOLVED = "solved"  # converged; the plan meets the goal (and, without slack, regions)
    MAX_ITER = "max_iter"  # iteration cap with the constraints met: a usable plan
    RTI = "rti"  # a warm real-time iteration that passed its acceptance test: usable
    INFEASIBLE = "infeasible"  # no trajectory meeting the hard constraints was found
    SOLVER_ERROR = "solver_error"  # the QP solver failed
    INVALID = "invalid"  # the planner's inputs were unusable (not finite, out of bounds)


class Mode(str, enum.Enum):
    """How a run plans (the paper's two controllers): OPEN, Theorem 2's open loop (one
    plan at t = 0, applied whole), or CLOSED, Algorithm 1's closed loop (a new plan at
    every step, its first input applied). A ``str`` enum: ``Mode.OPEN == "open"``, and it
    writes itself as its value in JSON, TOML and f-strings, so files keep "open" and
    "closed". Compare with the members, never with the strings."""

    OPEN = "open"
    CLOSED = "closed"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    @classmethod
    def of(cls, value: Mode | str) -> Mode:
        """``value`` ("open" | "closed" or a Mode) as a Mode; anything else is refused by
        name."""
        try:
            return cls(value)
        except ValueError:
            raise ValueError(
                f"mode must be one of {[m.value for m in cls]}; got {value!r}."
            ) from None


#: the modes' values, in the order results list them
MODES = tuple(m.value for m in Mode)


#: statuses whose plan meets the constraints and may be applied
USABLE = (Status.SOLVED, Status.MAX_ITER, Status.RTI)
#: statuses after which an episode runs a fallback step
FAILED = (Status.INFEASIBLE, Status.SOLVER_ERROR, Status.INVALID)
#: their values, for the status string arrays of results (``np.isin(status, ...)``)
FAILED_VALUES = tuple(s.value for s in FAILED)
#: the widest status value, for fixed-width string arrays (npz without pickle)
STATUS_DTYPE = f"<U{max(len(s.value) for s in Status)}"


#: the built-in planners of :mod:`cpjax.episodes.planners`, by the name the command line
#: and a config's ``[planner]`` table use (or ``module:object``: one's own)
PLANNERS = ("sqp", "ipopt", "sampling", "cbf")


class QPStatus(enum.Enum):
    """The outcome of one QP solve, mapped from each backend's own codes."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    ERROR = "error"
