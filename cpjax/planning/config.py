"""The planner's settings: one frozen dataclass, validated on construction."""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Planner settings. Defaults follow the paper's scenario 1 where it gives them.

    Attributes:
      dt, length: the bicycle's Δ and l (Sec. 5: l = 1).
      eps: the safety distance ε in c(p, Y) = min_j ‖p − Y_j‖ − ε; L: Lipschitz constant
        of c (1 for this c).
      safety: where the regions are kept. "continuous" (the default): over each whole
        interval between two samples, with the robot and the predictions moving linearly
        and the radius interpolated, starting from the agents' observed positions (radius
        ε) at the current step, so that the chords between samples keep ε from every
        agent that stays inside its regions (planning.feasibility; docs/safety.md).
        "samples": at the sample times only (the paper's planner, kept for the ablation;
        the robot can cut corners, or tunnel through an agent, between samples).
      model: the robot the planner plans for (planning.dynamics): "bicycle" (the
        paper's kinematic bicycle, inputs (φ, a)) or "unicycle" (the conformal-MPC
        peers' robot, inputs (ω, v_cmd): the speed command moves the robot along the
        old heading; issue #28).
      phi_max, a_max: steering (rad) and acceleration (m/s²) bounds of the bicycle. The
        unicycle reads phi_max as its turn-rate bound |ω| (rad/s) and has no a_max (its
        speed command is bounded by [v_min, v_max]).
      v_min, v_max: speed bounds (m/s). box: workspace (x_min, x_max, y_min, y_max).
      w_v: weight of Σ v² (the paper's J). w_u: small input regularisation.
      goal_mode: "terminal" (‖p_T − g‖ ≤ r_goal as a polygon, scenario 1) or "cost"
        (w_goal ‖p_T − g‖² in J, scenario 2). goal_sides: polygon sides.
      w_goal_path: with the goal as a cost, w_goal_path Σ_{k=1..M−1} ‖p_k − g‖² on the
        plan's positions before the last one too (the conformal-MPC peers' stage cost,
        weight 1 beside their terminal 10: their plans are pulled to the goal at every
        step, so a far region that covers the goal does not hold the near plan away from
        it). 0 (the default): the last position only. Needs goal_mode "cost".
      slack: slack variables on the region constraints with L1 penalty rho.
      slack_decay: with slack on, the price of region slack at the plan's step k
        (k = 1..n_r) is rho · slack_decay^(k−1), in the QPs, the SQP's merit and the
        Ipopt reference alike. Below 1, regions far ahead yield to the cost (the goal)
        before near ones, while the first step's region, the one the closed loop's
        guarantee rests on (Theorem 3's one-step regions), keeps the full price. In
        (0, 1]; 1 (the default): one price for every step. Ignored with hard regions
        (their elastic penalty mu_hard is one price).
      mu_hard: without slack, the SQP still solves elastic QPs with this penalty and
        reports INFEASIBLE when the converged solution needs slack.
      w_prox: proximal weight of the SQP: w_prox Σ ((u − ū) / u_max)² in each QP, which
        damps the iterates and vanishes at convergence (u = ū).
      max_iter, tol: SQP iterations and step tolerance (on inputs). From rest a cold
        solve needs ~25–50 iterations (docs/mpc.md), hence 80.
      max_iter_warm: the iteration cap of a warm-started solve (the closed loop's
        re-solves from the shifted plan, in the manner of real-time iteration schemes);
        None: max_iter. A capped solve whose plan meets the constraints is MAX_ITER,
        a usable plan.
      rti: real-time iteration (as acados' RTI): a warm solve (the closed loop's
        re-solve from the shifted primal-dual solution) or a seeded first solve stops
        at the first step that passes the acceptance test: the QP step was not cut by
        the trust region, the merit ratio (actual / predicted decrease) is at least
        ``rti_ratio`` (the quadratic model is accurate there, the iterate is in the
        region of fast local convergence) and the rollout meets the hard constraints.
        Such a solve is Status.RTI, a usable plan; one that fails the test goes on
        iterating (warm: up to max_iter_warm). The runner turns it off for the open
        loop, whose one plan is applied whole. docs/benchmarks.md measures its cost
        against the converged closed loop.
      rti_ratio: the acceptance test's merit ratio, in (0.1, 1].
      shared_cold_start: the episode runner starts each first solve (t = 0, both loops)
        from the best plan of a small library solved once per start and goal and shared
        by every episode (planning.sqp.seed_first_solves: the agent-free plan and
        detours), instead of the ≈ 50-iteration cold solve from rest.
      adaptive_penalty: the merit prices the goal violation at twice the largest goal
        multiplier seen plus one (nondecreasing, at most rho / mu_hard) instead of
        rho / mu_hard, with a funnel: no step may take the goal violation beyond
        max(feas_tol, its current value) in a warm solve, or beyond ``cold_funnel`` in
        a first solve.
      cold_funnel: that funnel's width in first solves (m).
      soc_steps: second-order corrections per SQP step: after the QP step, up to this
        many minimum-norm input corrections (no QP, a rollout each) move the rollout's
        final position back to the QP's, through the linearisation's ∂p_M/∂u; each is
        kept if it lowers the merit.
      cold_restarts: when a cold solve (no u_init) fails (INFEASIBLE, SOLVER_ERROR), it is
        restarted from guesses that steer by ±these angles (rad) in the first half of the
        mission and back in the second (a detour left or right); the best result is
        kept (SOLVED over MAX_ITER over failures, then lower cost). From rest the
        straight guess can leave the SQP in a poor basin next to an agent.
      slack_rescue: with slack on, a usable plan that still needs region slack is solved
        again with hard regions, to convergence, from the straight guess, the cold
        restarts' detours and braking, and the first slack-free plan replaces it
        (planning.sqp.core.sqp_with_restarts): slack only where none of them finds a
        plan without it. On in :meth:`realtime`.
      exact_hessian: add the dynamics' Lagrangian curvature (from the QP duals, per
        stage, PSD-projected) to the QP Hessian; needs a backend that returns duals
        (OSQP). Without it the SQP is Gauss-Newton-like and converges linearly.
      tol_merit: stop when the QP predicts a relative merit decrease below this (it
        should sit above the QP solver's accuracy).
      trust_init, trust_max: trust-region radius on the inputs (scaled by the bounds).
      feas_tol: nonlinear constraint tolerance for SOLVED (m).
    """

    dt: float = 0.125
    length: float = 1.0
    eps: float = 0.0
    L: float = 1.0
    safety: str = "continuous"
    phi_max: float = 0.6
    a_max: float = 8.0
    v_min: float = 0.0
    v_max: float = 8.0
    box: tuple[float, float, float, float] = (-10.0, 10.0, -10.0, 10.0)
    w_v: float = 1.0
    w_u: float = 1e-3
    goal_mode: str = "terminal"
    r_goal: float = 0.25
    goal_sides: int = 16
    w_goal: float = 10.0
    slack: bool = False
    rho: float = 1e3
    mu_hard: float = 1e3
    exact_hessian: bool = True
    tol_merit: float = 5e-5
    w_prox: float = 1.0
    max_iter: int = 80
    max_iter_warm: int | None = None
    rti: bool = False
    rti_ratio: float = 0.5
    shared_cold_start: bool = False
    adaptive_penalty: bool = False
    cold_funnel: float = 0.03
    soc_steps: int = 0
    cold_restarts: tuple[float, ...] = (0.15, -0.15, 0.3, -0.3)
    slack_rescue: bool = False
    tol: float = 1e-3
    trust_init: float = 0.5
    trust_max: float = 2.0
    feas_tol: float = 1e-3
    slack_decay: float = 1.0
    model: str = "bicycle"
    w_goal_path: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                real = isinstance(x, numbers.Real) and not isinstance(x, bool | np.bool_)
                if real and not np.isfinite(x):
                    raise ValueError(
                        f"MPCConfig.{f.name} must be finite; got {v!r}. (For the safety "
                        "distance use eps = cpjax.episodes.safety.SAFETY_DISTANCE.)"
                        if f.name == "eps"
                        else f"MPCConfig.{f.name} must be finite; got {v!r}."
                    )
        if self.eps < 0:
            raise ValueError(
                f"MPCConfig.eps (the safety distance ε in c = min‖p − Y‖ − ε) must be >= 0; "
                f"got {self.eps}. A negative ε shifts the margin so that no collision can be "
                "counted; use the bodies' radii (cpjax.episodes.safety.SAFETY_DISTANCE = 0.5 m)."
            )
        for name in (
            "L",
            "rho",
            "mu_hard",
            "w_v",
            "w_u",
            "w_goal",
            "w_goal_path",
            "w_prox",
            "r_goal",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"MPCConfig.{name} must be >= 0; got {getattr(self, name)}.")
        for name in ("tol", "tol_merit", "trust_init", "trust_max", "feas_tol"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MPCConfig.{name} must be > 0; got {getattr(self, name)}.")
        if self.max_iter < 1 or (self.max_iter_warm is not None and self.max_iter_warm < 1):
            raise ValueError(
                f"MPCConfig.max_iter and max_iter_warm must be >= 1; got {self.max_iter}, "
                f"{self.max_iter_warm}."
            )
        if self.soc_steps < 0 or self.cold_funnel < 0:
            raise ValueError(
                f"MPCConfig.soc_steps and cold_funnel must be >= 0; got {self.soc_steps}, "
                f"{self.cold_funnel}."
            )
        if not 0.0 < self.slack_decay <= 1.0:
            raise ValueError(
                f"MPCConfig.slack_decay must be in (0, 1] (the region slack's price falls by "
                f"this factor per plan step; 1: one price); got {self.slack_decay}."
            )
        if not 0.1 < self.rti_ratio <= 1.0:
            raise ValueError(f"MPCConfig.rti_ratio must be in (0.1, 1]; got {self.rti_ratio}.")
        bx = self.box
        if len(bx) != 4 or not (bx[0] < bx[1] and bx[2] < bx[3]):
            raise ValueError(
                f"MPCConfig.box must be (x_min, x_max, y_min, y_max) with min < max; got {bx}."
            )
        if self.model not in ("bicycle", "unicycle"):
            raise ValueError(
                f"MPCConfig.model must be 'bicycle' or 'unicycle'; got {self.model!r}."
            )
        if self.safety not in SAFETY_MODES:
            raise ValueError(
                f"MPCConfig.safety must be one of {SAFETY_MODES}; got {self.safety!r} "
                '("continuous": the regions kept between samples too; "samples": the paper\'s '
                "sample-time planner)."
            )
        if self.goal_mode not in ("terminal", "cost"):
            raise ValueError(f"goal_mode must be 'terminal' or 'cost'; got {self.goal_mode!r}.")
        if self.w_goal_path > 0 and self.goal_mode != "cost":
            raise ValueError(
                f"MPCConfig.w_goal_path = {self.w_goal_path} is a goal cost on the plan's "
                f"positions and needs goal_mode = 'cost'; got {self.goal_mode!r} (set "
                "w_goal_path = 0 with a terminal goal)."
            )
        if self.dt <= 0 or self.length <= 0:
            raise ValueError(f"dt and length must be positive; got {self.dt}, {self.length}.")
        if self.v_min > self.v_max or self.phi_max <= 0 or self.a_max <= 0:
            raise ValueError("need v_min <= v_max and positive phi_max, a_max.")
        if self.goal_sides < 3:
            raise ValueError(f"goal_sides must be >= 3; got {self.goal_sides}.")

    @classmethod
    def realtime(cls, **kw: Any) -> MPCConfig:
        """The fast closed-loop planner (issue #16): real-time iterations, the shared
        cold start, the adaptive goal penalty with its funnel and three second-order
        corrections per step; ``kw`` sets any other field."""
        return cls(**{**REALTIME, **kw})

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict (config files, provenance and cell ids hash it). A field
        added after results were first written (:data:`LATER_FIELDS`) is left out at its
        default, so runs that predate it keep their ids; at another value it is kept."""
        d = dataclasses.asdict(self)
        for name, default in LATER_FIELDS.items():
            if d[name] == default:
                del d[name]
        return d

    @property
    def input_scale(self) -> np.ndarray:
        """The inputs' symmetric bounds f64[2]: (φ, a) of the bicycle, (ω, v_cmd) of the
        unicycle (its speed command's asymmetric bounds are the speed rows)."""
        if self.model == "unicycle":
            return np.array([self.phi_max, max(abs(self.v_min), abs(self.v_max))])
        return np.array([self.phi_max, self.a_max])


#: the fields added after cell ids were first written, with their defaults
#: (:meth:`MPCConfig.to_dict` leaves them out at these values)
LATER_FIELDS: dict[str, Any] = {"slack_decay": 1.0, "model": "bicycle", "w_goal_path": 0.0}

#: the planner's safety modes (:attr:`MPCConfig.safety`)
SAFETY_MODES = ("continuous", "samples")

#: the fields :meth:`MPCConfig.realtime` sets
REALTIME = dict(
    rti=True, shared_cold_start=True, adaptive_penalty=True, soc_steps=3, slack_rescue=True
)
