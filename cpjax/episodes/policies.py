"""Region policies: the radii C_{t+κ|t} a closed loop plans with at mission step t.

A policy answers for all B episodes of a batch at once. Its state is a pytree of arrays
over B (NamedTuples of numpy arrays), and each call is one vectorised step:

* ``init(B)`` gives the state before mission step 0;
* ``radii(state, t)`` gives ``(C f64[B, H], state)``: the radii of step t for κ = 1..H
  (the planner uses the first min(H_plan, T − t)), and the state that remembers them;
* ``update(state, t, scores, revealed)`` after the plant step of mission step t: the
  agents' positions at t + 1 are known, so the κ-step prediction made at t + 1 − κ can be
  scored; ``scores`` f64[B, H] holds R_{t+1 | t+1−κ} at column κ − 1, ``revealed``
  bool[B, H] says which of them exist (t + 1 − κ ≥ 0).

The policies:

* :class:`FixedTable` — a calibrated :class:`~cpjax.conformal.table.RegionTable`
  (Theorem 1's Bonferroni table, or a joint table): C[t, :H] for every episode; the
  runner's default, which reproduces the runner without policies bit for bit.
* :class:`AdaptiveACI` — adaptive conformal inference per horizon and per episode
  (Gibbs & Candès 2021 with the lag of Dixit et al. 2023, exactly as
  :func:`cpjax.conformal.aci.aci_stream`): each episode's own observed errors move its
  levels α^κ. Inside the runner's MPC this is ACP-MPC (Dixit et al., L4DC 2023).
* :class:`ConstantInflation` — the peers' simple baseline: one radius for every κ and t,
  e.g. tuned to the mean radius of a table (:meth:`ConstantInflation.matching`).

Policies are frozen dataclasses of arrays and floats, so they pickle and travel with a
chunk of episodes to a worker process; their state is per episode, so splitting a
batch splits the states.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from cpjax.conformal.aci import ACIState, aci_init, aci_regions, aci_update
from cpjax.conformal.quantile import check_delta, check_scores
from cpjax.conformal.table import RegionTable, regions_used
from cpjax.validate import check_int, check_real


@runtime_checkable
class RegionPolicy(Protocol):
    """What the closed loop asks of a policy (see the module docstring)."""

    @property
    def name(self) -> str:
        """The policy's name in tables and result files."""

    @property
    def H(self) -> int:
        """The horizons the policy gives radii for (κ = 1..H)."""

    def init(self, B: int) -> Any:
        """The state of B episodes before mission step 0."""

    def radii(self, state: Any, t: int) -> tuple[np.ndarray, Any]:
        """(C f64[B, H] for mission step t, the state after issuing them)."""

    def update(self, state: Any, t: int, scores: np.ndarray, revealed: np.ndarray) -> Any:
        """The state after the scores R_{t+1|t+1−κ} f64[B, H] (where ``revealed``)."""

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable description for result files."""


def revealed_cells(t: int, H: int) -> tuple[np.ndarray, np.ndarray]:
    """The cells scored after mission step t's plant step: for κ = 1..H the prediction
    made at t' = t + 1 − κ. Returns (t' i64[H], ok bool[H]: t' ≥ 0)."""
    src = t + 1 - np.arange(1, H + 1)
    return src, src >= 0


class BatchState(NamedTuple):
    """The state of a stateless policy: only the batch size B."""

    B: int


def _check_positive_int(name: str, v) -> int:
    return check_int(name, v, 1)


@dataclasses.dataclass(frozen=True, eq=False)
class FixedTable:
    """The radii of a calibrated table: C[t, :H] for every episode at step t.

    Attributes:
      table: a :class:`~cpjax.conformal.table.RegionTable` (Bonferroni, joint, or any
        other radii in that container).
    """

    table: RegionTable
    name: str = "fixed"

    def __post_init__(self):
        if not isinstance(self.table, RegionTable):
            raise ValueError(f"FixedTable needs a RegionTable; got {type(self.table).__name__}.")

    @property
    def H(self) -> int:
        return self.table.H

    def init(self, B: int) -> BatchState:
        return BatchState(_check_positive_int("B", B))

    def radii(self, state: BatchState, t: int) -> tuple[np.ndarray, BatchState]:
        return np.broadcast_to(self.table.C[t], (state.B, self.H)), state

    def update(
        self, state: BatchState, t: int, scores: np.ndarray, revealed: np.ndarray
    ) -> BatchState:
        return state

    def describe(self) -> dict[str, Any]:
        tb = self.table
        return {"policy": self.name, "method": tb.method, "delta": tb.delta, "T": tb.T}


@dataclasses.dataclass(frozen=True, eq=False)
class ConstantInflation:
    """One radius for every horizon and step: the constant safety margin users compare
    against (no calibration, no guarantee).

    Attributes:
      radius: the radius (m), finite and ≥ 0.
      horizons: the H it gives radii for.
    """

    radius: float
    horizons: int
    name: str = "constant"

    def __post_init__(self):
        object.__setattr__(self, "radius", check_real("ConstantInflation.radius", self.radius, 0.0))
        H = _check_positive_int("ConstantInflation.horizons", self.horizons)
        object.__setattr__(self, "horizons", H)

    @property
    def H(self) -> int:
        return int(self.horizons)

    @classmethod
    def matching(cls, table: RegionTable, H: int | None = None) -> ConstantInflation:
        """The constant radius equal to the mean of the table's radii a closed loop with
        horizon ``H`` (default the table's) plans with: every finite, defined C_{t+κ|t}
        with κ ≤ min(H, T − t) (:func:`cpjax.episodes.metrics.regions_used`), each cell
        counted once."""
        H = table.H if H is None else _check_positive_int("H", H)
        if H > table.H:
            raise ValueError(f"H={H} exceeds the table's horizon {table.H}.")
        C = regions_used(table, "closed", H)
        C = C[np.isfinite(C)]
        if C.size == 0:
            raise ValueError("the table has no finite region to match a mean radius to.")
        return cls(float(C.mean()), table.H)

    def init(self, B: int) -> BatchState:
        return BatchState(_check_positive_int("B", B))

    def radii(self, state: BatchState, t: int) -> tuple[np.ndarray, BatchState]:
        return np.full((state.B, self.H), self.radius), state

    def update(
        self, state: BatchState, t: int, scores: np.ndarray, revealed: np.ndarray
    ) -> BatchState:
        return state

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "radius": self.radius}


class ACIPolicyState(NamedTuple):
    """:class:`AdaptiveACI`'s state over B episodes.

    aci: the :class:`~cpjax.conformal.aci.ACIState` with batch shape (B,): levels
      α f64[B, H], the windowed score histories f64[B, H, W], their counts i64[B, H].
    issued: f64[B, H, H] the radii issued at the last H steps, a ring buffer by step:
      issued[b, t % H, κ−1] = C_{t+κ|t} of episode b. The κ-step prediction made at t is
      scored at t + κ ≤ t + H, against the radius it was planned with, so the state must
      keep those radii until then.
    """

    aci: ACIState
    issued: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class AdaptiveACI:
    """Online ACI per horizon κ and per episode (ACP-MPC's regions, Dixit et al. 2023).

    Each episode b keeps, for every κ, a level α^κ_b and the window of its revealed
    κ-step scores (after the warm-up rows). At step t its radius is the (1 − α) conformal
    quantile of that window (:func:`~cpjax.conformal.aci.aci_regions`); the κ-step
    prediction made at t is scored at t + κ against the radius it was planned with,
    and then α^κ += γ (δ − err) and the score joins the window
    (:func:`~cpjax.conformal.aci.aci_update`): the same δ, γ and lag as
    :func:`~cpjax.conformal.aci.aci_stream` over one episode's steps.

    Attributes:
      delta: the per-region target miscoverage (ACI's δ). To match a Bonferroni table
        use its δ̄ = δ/T (:meth:`matching` does).
      gamma: the step size γ ≥ 0 (0: the levels never move, a fixed quantile of the
        window).
      window: how many of the most recent scores form each quantile (warm-up included).
      warmup: f[K, H] scores revealed before mission step 0 (e.g. calibration scores at
        t = 0), so the first radii are finite; None: no warm-up (the first radii are +∞).
      horizons: H; default the warm-up's width (required without a warm-up).
      max_radius: radii above it are clipped to it (default +∞: none; α ≤ 0 gives an
        infinite radius, which makes every solve with an agent infeasible): one cap, or
        f[H], a cap per horizon κ. The radius a prediction is scored against is the
        clipped one, the one planned with.
      infinite_radius: the radius used where the quantile is infinite (α ≤ 0, or too
        few scores for the level), before the clip: one, or f[H] per horizon; +∞ (the
        default) keeps it infinite. The peers' codes do this with a known bound of the
        score that grows with κ: ECP-MPC replaces an infinite quantile by
        0.5 m/s · κΔ, ACP-MPC a level α ≤ 0 by its interval's largest length; finite
        quantiles above it are kept.
      clip_levels: keep every level α in [0, 1] after each update (ACP-MPC's code
        does). With a finite radius for α ≤ 0 a miss there still lowers α, and each
        such miss costs (1 − δ)/δ covered steps before α is back at 0; clipped, α
        never sinks below 0, and the radius is finite again once α ≥ 1/(n+1) (n the
        scores in the window) and the window's quantile is. False (the default):
        Gibbs and Candès' update, whose long-run bound holds for any sequence.
    """

    delta: float
    gamma: float
    window: int
    warmup: np.ndarray | None = None
    horizons: int | None = None
    max_radius: float | np.ndarray = math.inf
    name: str = "aci"
    clip_levels: bool = False
    infinite_radius: float | np.ndarray = math.inf

    def __post_init__(self):
        d = float(check_delta(self.delta, "AdaptiveACI.delta"))
        object.__setattr__(self, "delta", d)
        object.__setattr__(self, "gamma", check_real("AdaptiveACI.gamma", self.gamma, 0.0))
        object.__setattr__(self, "window", _check_positive_int("AdaptiveACI.window", self.window))
        if not isinstance(self.clip_levels, bool | np.bool_):
            raise ValueError(
                f"AdaptiveACI.clip_levels must be True or False; got {self.clip_levels!r}."
            )
        object.__setattr__(self, "clip_levels", bool(self.clip_levels))
        H = self.horizons
        if self.warmup is not None:
            w = check_scores(np.asarray(self.warmup, np.float64), "AdaptiveACI warm-up scores")
            if w.ndim != 2 or w.shape[0] < 1:
                raise ValueError(f"AdaptiveACI.warmup must be f[K, H]; got shape {w.shape}.")
            if H is not None and w.shape[1] != H:
                raise ValueError(f"AdaptiveACI.warmup has {w.shape[1]} horizons but horizons={H}.")
            w = w.copy()
            w.setflags(write=False)
            object.__setattr__(self, "warmup", w)
            H = w.shape[1]
        if H is None:
            raise ValueError("AdaptiveACI needs horizons=H when no warm-up is given.")
        object.__setattr__(self, "horizons", _check_positive_int("AdaptiveACI.horizons", H))
        for f in ("max_radius", "infinite_radius"):
            object.__setattr__(self, f, _check_caps(getattr(self, f), int(H), f))

    @property
    def H(self) -> int:
        return int(self.horizons)  # type: ignore[arg-type]

    @classmethod
    def matching(
        cls,
        table: RegionTable,
        cal_scores: np.ndarray,
        gamma: float,
        window: int | None = None,
        max_radius: float | np.ndarray = math.inf,
        **kw: Any,
    ) -> AdaptiveACI:
        """ACI with the table's per-region target δ̄ (δ/T for Theorem 1's table), warmed
        up with the calibration scores at t = 0, ``cal_scores[:, 0, :H]`` of scores
        f[K, T, H] (the scores the table was calibrated on). With ``window`` ≥ K (the
        default, K) its radii at t = 0 are the table's C[0] — the same rank of the same
        scores — and then move with each episode's own errors. ``kw``: the other
        fields (``clip_levels``, ``infinite_radius``, ``name``)."""
        R = np.asarray(cal_scores, np.float64)
        if R.ndim != 3 or R.shape[2] < table.H:
            raise ValueError(
                f"cal_scores must be f[K, T, H>={table.H}] (calibration scores); got {R.shape}."
            )
        warm = R[:, 0, : table.H]
        W = warm.shape[0] if window is None else window
        return cls(table.delta_bar, gamma, W, warm, table.H, max_radius, **kw)

    def init(self, B: int) -> ACIPolicyState:
        B = _check_positive_int("B", B)
        state = aci_init(self.delta, self.H, self.window, self.warmup, (B,))
        return ACIPolicyState(state, np.full((B, self.H, self.H), np.nan))

    def radii(self, state: ACIPolicyState, t: int) -> tuple[np.ndarray, ACIPolicyState]:
        C = aci_regions(state.aci)
        if _is_set(self.infinite_radius):
            C = np.where(np.isinf(C), self.infinite_radius, C)
        C = np.minimum(C, self.max_radius)
        issued = state.issued.copy()
        issued[:, t % self.H] = C
        return C, ACIPolicyState(state.aci, issued)

    def update(
        self, state: ACIPolicyState, t: int, scores: np.ndarray, revealed: np.ndarray
    ) -> ACIPolicyState:
        H = self.H
        B = state.issued.shape[0]
        if np.shape(scores) != (B, H) or np.shape(revealed) != (B, H):
            raise ValueError(
                f"AdaptiveACI.update takes scores and revealed of shape (B, H) = ({B}, {H}); "
                f"got {np.shape(scores)} and {np.shape(revealed)} (a sweep wider than the "
                "policy's horizons must be cut to its H)."
            )
        src, ok = revealed_cells(t, H)
        rev = np.asarray(revealed, bool) & ok[None]
        # the radius each revealed prediction was planned with: issued at step t + 1 − κ
        used = state.issued[:, src % H, np.arange(H)]
        aci = aci_update(state.aci, scores, rev, used, self.delta, self.gamma)
        if self.clip_levels:
            aci = aci._replace(alpha=np.clip(aci.alpha, 0.0, 1.0))
        return ACIPolicyState(aci, state.issued)

    def describe(self) -> dict[str, Any]:
        return {
            "policy": self.name,
            "delta": self.delta,
            "gamma": self.gamma,
            "window": int(self.window),
            "warmup": None if self.warmup is None else int(self.warmup.shape[0]),
            "max_radius": _describe_caps(self.max_radius),
            **({"clip_levels": True} if self.clip_levels else {}),
            **(
                {"infinite_radius": _describe_caps(self.infinite_radius)}
                if _is_set(self.infinite_radius)
                else {}
            ),
        }


def _check_caps(m: Any, H: int, name: str = "max_radius") -> float | np.ndarray:
    """A radius bound: one float > 0 (+∞: none) or f64[H] of finite ones, one per
    horizon."""
    if np.ndim(m) == 0:
        if isinstance(m, float) and m == math.inf:  # +inf: none
            return math.inf
        return float(check_real(f"AdaptiveACI.{name} (or inf)", m, 0.0, lo_open=True))
    try:
        a = np.array(m, np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (H,) or not np.isfinite(a).all() or not (a > 0).all():
        raise ValueError(
            f"AdaptiveACI.{name} must be one radius > 0 (or inf) or f[{H}] finite radii > 0, "
            f"one per horizon; got {m!r}."
        )
    a.setflags(write=False)
    return a


def _is_set(m: float | np.ndarray) -> bool:
    """Whether a checked radius bound (:func:`_check_caps`) is one (+∞: none)."""
    return bool(np.ndim(m)) or not math.isinf(m)


def _describe_caps(m: float | np.ndarray) -> float | list[float] | None:
    if np.ndim(m) == 1:
        return [float(v) for v in np.asarray(m)]
    return None if math.isinf(float(m)) else float(m)


def check_policy(policy: Any, table: RegionTable) -> RegionPolicy:
    """``policy`` (None: :class:`FixedTable` of ``table``), checked to give radii for the
    table's horizons."""
    if policy is None:
        return FixedTable(table)
    if not isinstance(policy, RegionPolicy):
        raise ValueError(
            f"policy must be a region policy (FixedTable, AdaptiveACI, ConstantInflation or "
            f"any RegionPolicy); got {type(policy).__name__}."
        )
    if policy.H != table.H:
        raise ValueError(
            f"the policy gives radii for H={policy.H} horizons but the table (and the "
            f"predictions scored against them) has H={table.H}."
        )
    if isinstance(policy, FixedTable) and policy.table.C.shape != table.C.shape:
        raise ValueError(
            f"FixedTable's table has shape {policy.table.C.shape}; the run's table {table.C.shape}."
        )
    return policy
