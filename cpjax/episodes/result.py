"""What a batch of episodes produces, apart from how it was run: :class:`BatchResult`
(per-episode trajectories, solves, margins, scores), :class:`Predictions` (the up-front
prediction sweep) and :class:`Solves` (per-solve records), and :func:`concatenate`.

The runner (:mod:`cpjax.episodes.runner`) makes them; the metrics
(:mod:`cpjax.episodes.metrics`), the slack check and the studies read them. Keeping them
here, below all three, is what keeps ``episodes/`` free of import circles
(``tests/test_architecture.py``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.data.trajectories import Trajectories
from cpjax.episodes.planners.base import SLACK_TOL, PlanReport
from cpjax.predictors import prediction_sweep
from cpjax.predictors.base import Predictor
from cpjax.types import FAILED_VALUES, MODES, STATUS_DTYPE, Mode  # noqa: F401 (MODES)


@dataclasses.dataclass
class BatchResult:
    """B episodes of one controller. Arrays are per episode (leading axis B).

    Attributes:
      mode: "open" (Theorem 2: one solve at t = 0 with H = T, the whole sequence applied)
        or "closed" (Algorithm 1: re-solve every step, apply the first input).
      x: f64[B, T+1, 4] robot states (x_0 first); u: f64[B, T, 2] applied inputs.
      status: str[B, n] per solve (n = 1 open loop, T closed loop): a Status value.
      iterations, qp_iterations: int[B, n]; slack: f64[B, n] the largest region
        violation of each solve's own plan against its predictions (0: regions kept);
        solve_time_s: f64[B, n] amortised wall time per solve (batch time / B).
      fallback: bool[B, T] steps whose input came from a fallback (failed solve).
      margin: f64[B, T] the sample-time margin c(p_τ, Y_τ) = min_j ‖p_τ − Y_{τ,j}‖ − ε
        against the *actual* agents, τ = 1..T (+∞ where no agent is present).
      margin_cont: f64[B, T] the continuous margin: entry τ−1 is the minimum of c over
        the interval [τ−1, τ] with the robot and the agents moving linearly between
        samples (:func:`cpjax.episodes.safety.continuous_margin`); ≤ the sample margin.
        Violations count this one.
      eps: the safety distance ε both margins subtract (the planner's ``cfg.eps``);
        planner_eps: the planner's own ε where it differs (:meth:`judged_at`).
      H: the prediction horizon the closed loop planned with; L: the planner's L.
      cost: f64[B] J = Σ_τ v_τ² of the executed trajectory (the paper's J).
      goal_reached: bool[B] ‖p_T − g‖ ≤ r_goal + feas_tol.
      scores: f32[B, T, H] test nonconformity scores R_{t+κ|t} of the predictions used.
      covered: bool[B, T, H] R ≤ C_used cell by cell (True where the cell is undefined).
      wall_s: wall time of the run (predictions included).
      C_used: f64[B, T, H] the radii the region policy gave at each step (the planner
        used the first min(H, T − t) of row t); None in files written before policies
        (their radii were the table's). ``covered`` compares the scores with these.
      policy: the region policy's name ("fixed": the table).
      agent_pos: f32[B, T+1, N, 2] the agents' positions at mission steps 0..T when they
        reacted to the robot (the recordings they produced; margins and scores are
        measured against them); None for replayed recordings.
      safety: where the planner kept its regions (``MPCConfig.safety``): "continuous"
        (over each interval between samples) or "samples" (at the sample times only);
        None where unknown (files written before the option, planners that do not say).
      planner: the planner's name (:mod:`cpjax.episodes.planners`).
      policy_scores: f64[B, T, H] the scores a region policy that learns from the robot's
        plans (``needs_plans``: ECP-MPC's egocentric policy) was shown, cell (t, κ) the
        score of the prediction made at t for t + κ at the robot's planned position
        x_{t+κ|t} (NaN where not revealed in the mission); None for policies that learn
        from the position scores ``scores``.

    A solve's ``slack`` is NaN where the planner cannot say whether its plan used
    slack (:meth:`slack_unknown`): the verdict's premise ``slack_known`` then breaks.
    """

    mode: Mode
    x: np.ndarray
    u: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    qp_iterations: np.ndarray
    slack: np.ndarray
    solve_time_s: np.ndarray
    fallback: np.ndarray
    margin: np.ndarray
    margin_cont: np.ndarray
    cost: np.ndarray
    goal_reached: np.ndarray
    scores: np.ndarray
    covered: np.ndarray
    wall_s: float
    eps: float = 0.0
    planner_eps: float | None = None  # the planner's ε when it differs (see judged_at)
    H: int = 0  # the closed loop's prediction horizon (0: the table's)
    L: float = 1.0  # the planner's Lipschitz constant in c >= L·C
    C_used: np.ndarray | None = None  # f64[B, T, H] the radii planned with
    policy: str = "fixed"
    agent_pos: np.ndarray | None = None  # f32[B, T+1, N, 2] reactive agents only
    safety: str | None = None  # "continuous" | "samples" (MPCConfig.safety); None: unknown
    planner: str = "sqp"  # the planner's name (not saved: files hold the SQP's runs)
    policy_scores: np.ndarray | None = None  # f64[B, T, H] a plan-scored policy's scores

    def __post_init__(self):
        self.mode = Mode.of(self.mode)  # files and old callers pass "open" | "closed"

    @property
    def B(self) -> int:
        return self.x.shape[0]

    def mission_cells(self) -> np.ndarray:
        """bool[T, H]: the cells revealed inside the mission, t + κ ≤ T (every one is
        defined: the runner requires recordings that reach mission step T)."""
        T, H = self.scores.shape[1:]
        return np.arange(T)[:, None] + np.arange(1, H + 1)[None, :] <= T

    def miscoverage(self) -> np.ndarray:
        """f64[H]: per horizon κ, the fraction of the mission's cells (t + κ ≤ T, pooled
        over episodes and t) whose score exceeded the radius used, C_used. Column 0 is
        the one-step miscoverage, a Bonferroni table's target for it δ̄ = δ/T."""
        cells = self.mission_cells()
        miss = ~self.covered & cells[None]
        return miss.sum(axis=(0, 1)) / (self.B * cells.sum(axis=0))

    @property
    def violated(self) -> np.ndarray:
        """bool[B]: some instant with c < 0 against the actual agents (continuous margin:
        between samples too)."""
        return np.any(self.margin_cont < 0, axis=1)

    def judged_at(self, eps: float) -> BatchResult:
        """The same episodes with both margins measured at the safety distance ``eps``
        (the planner's own ε is kept in ``planner_eps``): e.g. a planner run with ε = 0
        judged at the bodies' 0.5 m."""
        if not (np.isfinite(eps) and eps >= 0):
            raise ValueError(f"eps must be finite and >= 0; got {eps}.")
        planner = self.eps if self.planner_eps is None else self.planner_eps
        shift = self.eps - eps
        return dataclasses.replace(
            self,
            margin=self.margin + shift,
            margin_cont=self.margin_cont + shift,
            eps=float(eps),
            planner_eps=None if planner == eps else float(planner),
        )

    @property
    def violated_at_samples(self) -> np.ndarray:
        """bool[B]: some sample time τ = 1..T with c < 0 (what the theorems speak of)."""
        return np.any(self.margin < 0, axis=1)

    @property
    def failed_solves(self) -> np.ndarray:
        """bool[B, n]: solves that failed (INFEASIBLE, SOLVER_ERROR): a fallback ran."""
        return np.isin(self.status, FAILED_VALUES)

    def slack_solves(self, tol: float = SLACK_TOL) -> np.ndarray:
        """bool[B, n]: solves whose plan, applied, needed region slack > ``tol`` (m)
        (a failed solve's plan never is applied)."""
        return (self.slack > tol) & ~self.failed_solves

    def slack_unknown(self) -> np.ndarray:
        """bool[B, n]: applied plans whose planner could not say whether they used
        region slack (slack NaN; a failed solve's plan never is applied)."""
        return np.isnan(self.slack) & ~self.failed_solves

    @property
    def failed(self) -> np.ndarray:
        """bool[B]: some step ran on a fallback."""
        return np.asarray(self.fallback.any(axis=1))

    @property
    def covered_t0(self) -> np.ndarray:
        """bool[B]: every region C_{τ|0} held (the event of Theorems 1 and 2)."""
        return np.asarray(self.covered[:, 0, :].all(axis=1))

    @property
    def covered_one_step(self) -> np.ndarray:
        """bool[B, T]: the one-step regions C_{t+1|t} (what Algorithm 1 relies on)."""
        return self.covered[:, :, 0]

    def save_npz(self, path: str | Path, **extra: Any) -> None:
        """All per-episode arrays (no pickle: status is a fixed-width string array), plus
        ``extra`` arrays (e.g. episode ids; :meth:`load_npz` leaves them out)."""
        arrays: dict[str, Any] = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), np.ndarray)
        }
        from cpjax.io import atomic_save_npz

        atomic_save_npz(
            path,
            mode=np.array(self.mode.value),
            wall_s=self.wall_s,
            eps=self.eps,
            planner_eps=np.nan if self.planner_eps is None else self.planner_eps,
            H=self.H,
            L=self.L,
            policy=np.array(self.policy),
            safety=np.array(self.safety or ""),
            **arrays,
            **extra,
        )

    @classmethod
    def load_npz(cls, path: str | Path) -> BatchResult:
        from cpjax.io import read_npz  # errors name the file and the missing arrays

        names = {f.name for f in dataclasses.fields(cls)}
        need = [f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING]
        z = read_npz(path, need, "an episodes file of cpjax (BatchResult.save_npz)")
        kw: dict[str, Any] = {k: v for k, v in z.items() if k in names}
        kw["mode"] = str(kw["mode"])
        kw["wall_s"] = float(kw["wall_s"])
        kw["eps"] = float(kw["eps"])
        pe = float(kw.pop("planner_eps", np.nan))
        kw["planner_eps"] = None if np.isnan(pe) else pe
        kw["H"] = int(kw.get("H", 0))
        kw["L"] = float(kw.get("L", 1.0))
        kw["policy"] = str(kw.get("policy", "fixed"))
        kw["safety"] = str(kw.get("safety", "")) or None
        return cls(**kw)

    def take(self, idx: np.ndarray | slice) -> BatchResult:
        """The episodes ``idx`` (an index array or slice) as a new result."""
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            kw[f.name] = v[idx] if isinstance(v, np.ndarray) else v
        return BatchResult(**kw)


@dataclasses.dataclass(frozen=True)
class Predictions:
    """A prediction sweep over the test episodes, shared by every cell of a sweep that
    changes only δ (the tables) or the controller: pred f32[T, H, N, 2, B], scores
    f32[B, T, H], defined bool[T, H]."""

    pred: np.ndarray
    scores: np.ndarray
    defined: np.ndarray

    def take(self, idx: np.ndarray | slice) -> Predictions:
        """The predictions of episodes ``idx``."""
        return Predictions(self.pred[..., idx], self.scores[idx], self.defined)

    @classmethod
    def of(cls, predictor: Predictor, episodes: Trajectories, T: int, H: int) -> Predictions:
        pred, scores, defined = prediction_sweep(predictor, episodes, T, H)
        return cls(np.asarray(pred), np.asarray(scores), defined)


@dataclasses.dataclass(frozen=True)
class Solves:
    """Per-solve records of B episodes (n solves each): status str[B, n], iterations and
    qp_iterations int[B, n], slack f64[B, n], solve_time_s f64[B, n]."""

    status: np.ndarray
    iterations: np.ndarray
    qp_iterations: np.ndarray
    slack: np.ndarray
    solve_time_s: np.ndarray

    def record(self, j: int, report: PlanReport) -> None:
        """Solve j of every episode from a :class:`~cpjax.episodes.planners.PlanReport`."""
        self.status[:, j] = report.status
        self.iterations[:, j] = report.iterations
        self.qp_iterations[:, j] = report.qp_iterations
        self.slack[:, j] = report.slack
        self.solve_time_s[:, j] = report.time_s

    @classmethod
    def empty(cls, B: int, n: int) -> Solves:
        """Records of B episodes with n solves each, to be filled in."""
        ints = np.zeros((B, n), np.int64)
        return cls(
            np.full((B, n), "", dtype=STATUS_DTYPE),
            ints,
            ints.copy(),
            np.zeros((B, n)),
            np.zeros((B, n)),
        )


def concatenate(parts: list[BatchResult]) -> BatchResult:
    """Episodes of several results (same mode and T) as one result."""
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(BatchResult):
        vals = [getattr(p, f.name) for p in parts]
        if isinstance(vals[0], np.ndarray):
            kw[f.name] = np.concatenate(vals)
        else:
            kw[f.name] = vals[0]
    kw["wall_s"] = max(p.wall_s for p in parts)
    return BatchResult(**kw)
