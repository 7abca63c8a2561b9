"""The typed hand-offs of the SQP: its problem, its warm start, its requests, its result.

The SQP of one problem (:mod:`.core`) is a generator that yields requests and receives
their answers; a driver (:mod:`.drivers`) answers them, one problem at a time or many in
lock-step (one batched JAX call per request kind).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cpjax.planning.backends.base import QPResult
from cpjax.planning.qp.assemble import QPData, QPInputs
from cpjax.planning.qp.layout import QPStructure
from cpjax.types import Status


@dataclasses.dataclass(frozen=True)
class QPWarmStart:
    """The last QP of a solve: its structure, primal x f64[n] and dual y f64[m], and the
    trust radius the solve ended with. The next step's solve shifts it one stage."""

    structure: QPStructure
    x: np.ndarray
    y: np.ndarray
    trust: float


@dataclasses.dataclass(frozen=True)
class MPCProblem:
    """One MPC solve.

    Attributes:
      x0: f64[4] current state. Y: f64[n_r, N, 2] predictions Ŷ_{t+k|t}, k = 1..n_r;
        present: bool[n_r, N] agents to avoid. C: f64[n_r] region radii (+∞: INFEASIBLE).
      goal: f64[2]. u_init: f64[M, 2] initial inputs (a warm start: the shifted previous
        plan), or None for a cold solve of ``steps`` steps (default n_r) from
        :func:`~cpjax.planning.sqp.core.initial_inputs`.
      warm: the previous step's :class:`QPWarmStart` (with ``u_init``).
      first: ``u_init`` (and ``warm``) seed a *first* solve rather than continue a
        previous step's plan, e.g. the agent-free plan every episode of a study shares
        (:func:`~cpjax.planning.sqp.drivers.seed_first_solves`): the cold iteration cap,
        no real-time-iteration stop, and the cold restarts when it fails.
      Y0: f64[N, 2] the agents' observed positions at the current step (NaN where
        unknown), where the first interval between samples starts under
        ``MPCConfig.safety == "continuous"``; None: unknown, the first interval is then
        kept at its end only.
    """

    x0: np.ndarray
    Y: np.ndarray
    present: np.ndarray
    C: np.ndarray
    goal: np.ndarray
    u_init: np.ndarray | None = None
    warm: QPWarmStart | None = None
    steps: int | None = None
    first: bool = False
    Y0: np.ndarray | None = None

    @property
    def continues(self) -> bool:
        """Whether this solve continues a previous step's plan (a warm re-solve)."""
        return self.u_init is not None and not self.first


@dataclasses.dataclass(frozen=True)
class Solution:
    """One MPC solve.

    Attributes:
      status: SOLVED (converged; the rollout meets the goal and, without slack, the
        regions within feas_tol), MAX_ITER (iteration limit, constraints met: ``u`` is a
        usable, not fully converged plan), RTI (a warm real-time iteration that passed
        its acceptance test, see MPCConfig.rti: usable), INFEASIBLE (no trajectory meeting the hard
        constraints was found, the QP is infeasible at the largest trust region, or a
        region is infinite), SOLVER_ERROR (the QP solver failed).
      u: f64[M, 2] inputs u_t..u_{T-1}; x: f64[M+1, 4] their nonlinear rollout (x_t
        first). None when no iterate exists.
      iterations: SQP iterations; qp_iterations: solver iterations summed.
      slack: largest region-constraint violation of the returned trajectory (m), the
        slack it needs; 0 when the regions are respected.
      cost: the planner's J of the returned trajectory (objective.mpc_cost).
      time_s: wall time (amortised over a batch); qp_time_s: time in the QP solver.
      qp: the warm start for the next step's solve.
    """

    status: Status
    u: np.ndarray | None
    x: np.ndarray | None
    iterations: int
    qp_iterations: int
    slack: float
    cost: float
    time_s: float
    qp_time_s: float = 0.0
    qp: QPWarmStart | None = None


@dataclasses.dataclass(frozen=True)
class Rollout:
    """Request: the nonlinear rollout of ``us`` f64[M, 2] from ``x0`` f64[4]. Answer:
    the states f64[M+1, 4]."""

    x0: np.ndarray
    us: np.ndarray


@dataclasses.dataclass(frozen=True)
class Linearise:
    """Request: the model along the nominal states xs f64[M, 4] and inputs us f64[M, 2].
    Answer: (A, B, c, Hf) per stage (see :class:`~cpjax.planning.sqp.model.ModelCache`)."""

    xs: np.ndarray
    us: np.ndarray


@dataclasses.dataclass(frozen=True)
class SolveQP:
    """Request: one QP on the problem's backend, built from ``inputs`` under the QP's
    view of the config. Answer: ``(QPResult, QPData)``, the
    :class:`~cpjax.planning.backends.QPResult` and the values it solved. The driver
    assembles the QPs of one structure together (:func:`~cpjax.planning.qp.assemble_batch`)."""

    backend: Any
    structure: QPStructure
    cfg: Any
    inputs: QPInputs
    warm_x: np.ndarray | None
    warm_y: np.ndarray | None

    def run(self, data: QPData) -> tuple[QPResult, QPData]:
        return self.backend.solve(self.structure, data, self.warm_x, self.warm_y), data


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """What a problem's rollouts are judged against (:func:`~cpjax.planning.feasibility.
    violations`): the config, predictions Y f64[n_r, N, 2] (NaN-free), present
    bool[n_r, N], radii f64[n_r], goal f64[2], whether the goal rows are posed, and the
    agents' observed positions Y0 f64[N, 2] (or None). One per problem, shared by all
    of its :class:`Evaluate` requests."""

    cfg: Any
    Y: np.ndarray
    present: np.ndarray
    radius: np.ndarray
    goal: np.ndarray
    goal_rows: bool
    Y0: np.ndarray | None

    @property
    def key(self) -> tuple:
        """Scenes with equal keys are judged in one batched call."""
        return (self.cfg, self.Y.shape, self.goal_rows, self.Y0 is None)


@dataclasses.dataclass(frozen=True)
class Evaluate:
    """Request: the nonlinear rollout of ``us`` f64[M, 2] from ``x0`` f64[4], judged
    against ``scene``. Answer: (states f64[M+1, 4], region violation f64[n_r, N], goal
    violation float), as :func:`~cpjax.planning.feasibility.violations` gives them; the
    lock-step driver judges every rollout of a round that shares a scene key at once."""

    x0: np.ndarray
    us: np.ndarray
    scene: Scene


@dataclasses.dataclass(frozen=True, eq=False)
class SolveSQP:
    """Request: a whole SQP of ``problem`` on ``backend`` under ``cfg`` (``cold`` and
    ``u_init`` as :func:`~cpjax.planning.sqp.core.sqp` takes them). Answer: its
    :class:`Solution`. The lock-step driver answers a round's SolveSQP requests with one
    batched SQP (:func:`~cpjax.planning.sqp.batch.sqp_batch`)."""

    cfg: Any
    problem: MPCProblem
    backend: Any
    cold: bool = False
    u_init: np.ndarray | None = None


Request = Rollout | Evaluate | Linearise | SolveQP | SolveSQP
