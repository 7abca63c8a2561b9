"""The planner protocol: what the episode runner hands a planner, and what it gets back.

A planner is a pair of functions in the manner of optax's ``init`` / ``update``:

    state = planner.init(B, x0, goal, T, spec)
    u, state, report = planner.plan(state, step)

``init`` starts the state of B episodes (robot starts x0 f64[B, 4], goals f64[B, 2],
T mission steps, a :class:`PlanSpec`); ``plan`` is called once per mission step of the
closed loop with a :class:`Step`: the B robots' states, the agents' observed history
and validity, the predictions Ŷ and the radii C the region policy chose. It returns
the inputs f64[B, 2], its new state and a :class:`PlanReport` per episode: the status,
the region slack of the applied plan (NaN: the planner cannot say) and whether it fell
back. In the open loop (Theorem 2) a planner sees only what is known at t = 0: it may
return its whole plan f64[B, T, 2] at t = 0 (one solve), or inputs f64[B, 2] step by
step, called at every t with the predictions made at t = 0 (Ŷ_{t+1..T|0}, C_{t+1..T|0},
the agents' positions Ŷ_{t|0} as ``observed``, the history up to t = 0).

A planner also names the robot it plans for (``cfg``: an :class:`MPCConfig`, whose
dynamics, input bounds, workspace, ε, L and goal radius the runner's plant and metrics
use, so every planner is measured alike), its ``name`` and ``safety``: what it keeps
between samples ("continuous", "samples", or None: unknown). The verdict's premises
read the report: a planner that cannot say whether it used slack (NaN) breaks the
premise ``slack_known``, so its verdict is at best CERTIFIED, never HELD; one whose
safety is not "continuous" breaks ``continuous_time`` likewise.

The runner never trusts a plan: inputs that are not finite or leave the input bounds
are replaced by braking in that episode (status ``invalid``, a fallback step), a wrong
shape or a planner that raises is an error naming the planner and the step
(:func:`checked_plan`). :func:`per_episode` turns a planner of one episode into a
batched one whose exception in one episode is that episode's fallback.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from cpjax.planning import dynamics
from cpjax.planning.config import MPCConfig
from cpjax.types import FAILED_VALUES, STATUS_DTYPE, Mode, Status

SLACK_TOL = 1e-3  # m: a plan "used slack" above this region violation
#: the tolerance on the input bounds of an applied plan (rad, m/s²)
BOUND_TOL = 1e-6
#: the tolerance on the speed bounds [v_min, v_max] of an applied plan (m/s; QP solvers
#: meet the speed rows to about 1e-4 at their default tolerances)
SPEED_TOL = 1e-3
SAFETY_MODES = ("continuous", "samples")


class PlanSpec(NamedTuple):
    """What a run fixes for every step: ``mode`` "open" | "closed", ``T`` mission steps,
    ``H`` the closed loop's prediction horizon, ``N`` agents per episode, ``dt`` (s)."""

    mode: str
    T: int
    H: int
    N: int
    dt: float


class Step(NamedTuple):
    """One mission step of B episodes, as a planner sees it.

    Attributes:
      t: the mission step; M = T − t steps are left (the open loop: t = 0, M = T).
      x: f64[B, 4] the robots' states (p_x, p_y, θ, v).
      goal: f64[B, 2].
      Y: f[B, n_r, N, 2] predictions Ŷ_{t+k|t}, k = 1..n_r (n_r = min(H, M); the open
        loop n_r = T).
      C: f64[B, n_r] the radii the region policy chose for them (the planner keeps
        ‖p_{t+k} − Ŷ_{t+k|t}‖ ≥ ε + L·C_k).
      present: bool[B, N] agents present now (to avoid).
      observed: f64[B, N, 2] the agents' positions now (NaN where absent).
      history: f32[B, S, N, 2] the agents' observed positions up to now (S = t0 + t + 1
        recorded steps); history_valid: bool[B, S, N].
    """

    t: int
    M: int
    x: np.ndarray
    goal: np.ndarray
    Y: np.ndarray
    C: np.ndarray
    present: np.ndarray
    observed: np.ndarray
    history: np.ndarray
    history_valid: np.ndarray

    @property
    def B(self) -> int:
        return self.x.shape[0]

    @property
    def n_r(self) -> int:
        return self.C.shape[1]


class PlanReport(NamedTuple):
    """Per episode, what the verdict's premises need from one ``plan`` call.

    Attributes:
      status: str[B] :class:`~cpjax.types.Status` values ("solved", "infeasible", ...);
        a failed one (infeasible, solver_error, invalid) makes the step a fallback.
      slack: f64[B] the largest region violation (m) of the applied plan against its
        predictions (0: every region kept); NaN where the planner cannot say.
      fallback: bool[B] the applied input came from the planner's own fallback.
      iterations, qp_iterations: int[B]; time_s: f64[B] (the planner's accounting;
        0 where it has none).
    """

    status: np.ndarray
    slack: np.ndarray
    fallback: np.ndarray
    iterations: np.ndarray
    qp_iterations: np.ndarray
    time_s: np.ndarray

    @classmethod
    def make(
        cls,
        B: int,
        status: Any = Status.SOLVED,
        slack: Any = np.nan,
        fallback: Any = False,
        iterations: Any = 0,
        qp_iterations: Any = 0,
        time_s: Any = 0.0,
    ) -> PlanReport:
        """A report of B episodes; each argument is one value for all or an array[B]
        (a Status or its value; slack NaN by default: "cannot say")."""
        st = np.asarray(
            [
                s.value if isinstance(s, Status) else s
                for s in np.broadcast_to(np.asarray(status, object), (B,))
            ],
            STATUS_DTYPE,
        )
        return cls(
            st,
            np.broadcast_to(np.asarray(slack, np.float64), (B,)).copy(),
            np.broadcast_to(np.asarray(fallback, bool), (B,)).copy(),
            np.broadcast_to(np.asarray(iterations, np.int64), (B,)).copy(),
            np.broadcast_to(np.asarray(qp_iterations, np.int64), (B,)).copy(),
            np.broadcast_to(np.asarray(time_s, np.float64), (B,)).copy(),
        )


@runtime_checkable
class Planner(Protocol):
    """The planner protocol (see the module docstring). ``close(state)``, if defined, is
    called once after the last step (threads, workspaces)."""

    @property
    def name(self) -> str:
        """The planner's name in tables and result files."""

    @property
    def cfg(self) -> MPCConfig:
        """The robot it plans for (bounds, ε, L, dt)."""

    @property
    def safety(self) -> str | None:
        """What it keeps between samples ("continuous", "samples", or None: unknown)."""

    def init(self, B: int, x0: np.ndarray, goal: np.ndarray, T: int, spec: PlanSpec) -> Any: ...

    def plan(self, state: Any, step: Step) -> tuple[np.ndarray, Any, PlanReport]: ...


def is_planner(obj: Any) -> bool:
    """Whether ``obj`` has the protocol's ``init`` and ``plan`` (an instance, not a class)."""
    return (
        not isinstance(obj, type)
        and callable(getattr(obj, "init", None))
        and callable(getattr(obj, "plan", None))
    )


def braking(cfg: MPCConfig, M: int, v0: float) -> np.ndarray:
    """Inputs f64[M, 2] that brake from speed v0 to a stop (never reversing: from a
    negative speed, the robot driving backwards, they brake towards 0 too; the unicycle
    stops at once): :func:`cpjax.planning.dynamics.braking`."""
    return dynamics.braking(cfg, M, v0)


VALID_STATUS = tuple(s.value for s in Status)


def checked_plan(
    planner: Planner, state: Any, step: Step, spec: PlanSpec
) -> tuple[np.ndarray, Any, PlanReport, np.ndarray]:
    """Call ``planner.plan(state, step)`` and check what comes back.

    Returns (u f64[B, M_u, 2], state, report, invalid bool[B]) with M_u = 1, or T where
    the open loop's planner returned its whole plan at t = 0. Episodes whose inputs are
    not finite or leave the input bounds (by more than :data:`BOUND_TOL`) get braking
    instead, status ``invalid``, a fallback step, slack NaN; so do episodes whose inputs
    drive the speed beyond [v_min, v_max] (by more than :data:`SPEED_TOL`; a speed
    already beyond them may only return towards them). A failed status is always a
    fallback step.
    A planner that raises, returns the wrong shapes or unknown statuses is an error
    naming it and the step (a batch cannot be told apart by episode).
    """
    name = getattr(planner, "name", type(planner).__name__)
    B = step.B
    where = f"planner {name!r} at mission step t = {step.t}"
    try:
        out = planner.plan(state, step)
    except Exception as e:
        raise RuntimeError(f"{where} raised {type(e).__name__}: {e}") from e
    if not (isinstance(out, tuple) and len(out) == 3):
        raise ValueError(f"{where} must return (u, state, report); got {type(out).__name__}.")
    u, state, report = out
    u = np.asarray(u, np.float64)
    u = u.reshape(B, 2) if u.shape == (B, 1, 2) else u
    whole = (B, spec.T, 2)
    if u.shape != (B, 2) and not (spec.mode == Mode.OPEN and step.t == 0 and u.shape == whole):
        also = f" or {whole} (the open loop's whole plan)" if spec.mode == Mode.OPEN else ""
        raise ValueError(
            f"{where} returned u of shape {u.shape}; expected {(B, 2)} (B, 2 inputs){also}."
        )
    if not isinstance(report, PlanReport):
        raise ValueError(
            f"{where} returned a {type(report).__name__} as its report; expected a PlanReport "
            "(PlanReport.make(B, ...))."
        )
    for f in PlanReport._fields:
        if np.shape(getattr(report, f)) != (B,):
            raise ValueError(
                f"{where}: report.{f} has shape {np.shape(getattr(report, f))}; expected ({B},)."
            )
    status = np.asarray(report.status).astype(STATUS_DTYPE)
    unknown = sorted(set(status.tolist()) - set(VALID_STATUS))
    if unknown:
        raise ValueError(f"{where}: unknown statuses {unknown}; use cpjax.types.Status values.")
    cfg = planner.cfg
    u3 = u.reshape(B, -1, 2)
    bad = ~np.all(np.isfinite(u3), axis=(1, 2))
    with np.errstate(invalid="ignore"):
        scale = cfg.input_scale
        out_of_bounds = (np.abs(u3[..., 0]) > scale[0] + BOUND_TOL) | (
            np.abs(u3[..., 1]) > scale[1] + BOUND_TOL
        )
        v_was = np.asarray(step.x, np.float64)[:, 3:4]
        v = dynamics.speeds(cfg, v_was[:, 0], u3)  # the speeds the inputs reach
        v_was = np.concatenate([v_was, v[:, :-1]], axis=1)
        too_fast = ((v > cfg.v_max + SPEED_TOL) & (v > v_was)) | (
            (v < cfg.v_min - SPEED_TOL) & (v < v_was)
        )
    invalid = bad | out_of_bounds.any(axis=1) | too_fast.any(axis=1)
    slack = np.asarray(report.slack, np.float64).copy()
    fallback = np.asarray(report.fallback, bool) | np.isin(status, FAILED_VALUES)
    if invalid.any():
        u3 = u3.copy()
        for b in np.flatnonzero(invalid):
            u3[b] = braking(cfg, step.M, step.x[b, 3])[: u3.shape[1]]
        status[invalid] = Status.INVALID.value
        slack[invalid] = np.nan
        fallback = fallback | invalid
    report = report._replace(
        status=status,
        slack=slack,
        fallback=fallback,
        iterations=np.asarray(report.iterations, np.int64),
        qp_iterations=np.asarray(report.qp_iterations, np.int64),
        time_s=np.asarray(report.time_s, np.float64),
    )
    return u3, state, report, invalid


@dataclasses.dataclass(frozen=True)
class FunctionPlanner:
    """A plain function as a planner: ``fn(step) -> u`` f64[B, 2] (or ``(u, report)``),
    stateless. Without a report it says nothing about slack (NaN: the verdict is at best
    CERTIFIED) and reports every step SOLVED.

    Attributes:
      fn: the function; cfg: the robot it plans for (bounds, ε); name; safety: what it
        keeps between samples (None: unknown).
    """

    fn: Callable[[Step], Any]
    cfg: MPCConfig = MPCConfig()
    name: str = ""
    safety: str | None = None

    def init(self, B: int, x0: np.ndarray, goal: np.ndarray, T: int, spec: PlanSpec) -> Any:
        return None

    def plan(self, state: Any, step: Step) -> tuple[np.ndarray, Any, PlanReport]:
        out = self.fn(step)
        if isinstance(out, tuple) and len(out) == 2:
            return out[0], state, out[1]
        return out, state, PlanReport.make(step.B)


@dataclasses.dataclass(frozen=True)
class PerEpisode:
    """A planner of one episode, batched by a loop (see :func:`per_episode`)."""

    fn: Callable[..., Any]
    cfg: MPCConfig = MPCConfig()
    name: str = ""
    safety: str | None = None

    def init(self, B: int, x0: np.ndarray, goal: np.ndarray, T: int, spec: PlanSpec) -> Any:
        return None

    def plan(self, state: Any, step: Step) -> tuple[np.ndarray, Any, PlanReport]:
        B = step.B
        u = np.zeros((B, 2))
        status = np.full(B, Status.SOLVED.value, STATUS_DTYPE)
        slack = np.full(B, np.nan)
        fallback = np.zeros(B, bool)
        for b in range(B):
            one = Step(
                step.t,
                step.M,
                step.x[b],
                step.goal[b],
                step.Y[b],
                step.C[b],
                step.present[b],
                step.observed[b],
                step.history[b],
                step.history_valid[b],
            )
            try:
                out = self.fn(one)
                ub, sb = out if isinstance(out, tuple) else (out, np.nan)
                u[b] = np.asarray(ub, np.float64).reshape(2)
                slack[b] = sb
            except Exception:  # this episode's fallback, flagged: never a silent input
                u[b] = braking(self.cfg, step.M, step.x[b, 3])[0]
                status[b] = Status.SOLVER_ERROR.value
                fallback[b] = True
        return u, state, PlanReport.make(B, status, slack, fallback)


def per_episode(
    fn: Callable[[Step], Any],
    cfg: MPCConfig | None = None,
    name: str = "",
    safety: str | None = None,
) -> PerEpisode:
    """A batched planner from ``fn(step_b) -> u f64[2]`` (or ``(u, slack)``), called on
    each episode's :class:`Step` (its arrays without the leading B). An exception in one
    episode makes that episode brake (status ``solver_error``, a fallback step); the
    others plan on. Closed loop only."""
    cfg = MPCConfig() if cfg is None else cfg
    return PerEpisode(fn, cfg, name or getattr(fn, "__name__", "per_episode"), safety)
