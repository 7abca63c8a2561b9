"""Region policies of the conformal-MPC peers that cpjax lacked (issue #28): ECP-MPC's
egocentric regions and a conformal controller's risk update. Both answer the
:class:`~cpjax.episodes.policies.RegionPolicy` protocol (``init``, ``radii``,
``update``, ``describe``; state batched over B episodes), beside ACI
(:class:`~cpjax.episodes.policies.AdaptiveACI`, ACP-MPC's regions).

* :class:`EgocentricACI` — ECP-MPC (Shin, Lee and Yang 2025): ACI per horizon κ and per
  episode, as ACP-MPC, but on the *egocentric* scores
  s = [d(x_{τ|t}, Ŷ_{τ|t}) − d(x_{τ|t}, Y_τ)]_+ (:mod:`cpjax.conformal.egocentric`): how
  much closer the nearest pedestrian came to the robot's planned position than predicted.
  Its radius C is used as a margin on the predicted distance, d(x, Ŷ) ≥ r + C, which is
  the planner's per-pedestrian region of radius C. Its ``update`` takes the egocentric
  scores; :func:`egocentric_revealed` makes them from the robot's plans, the predictions
  and the recordings, as :func:`~cpjax.episodes.interactive.diagonal` does for position
  scores. ECP replaces an infinite quantile by a bound growing with κ; here
  ``infinite_radius`` (one, or one per κ) does that, and ``max_radius`` caps every radius.
* :class:`ConformalController` — Conformal Decision Theory (Lekeufack et al., ICRA
  2024): one conformal control variable λ per episode scales a radius profile,
  C_κ = λ · profile_κ, and moves with the loss the last step revealed,
  λ ← λ + η (L − ε) (:func:`cpjax.conformal.risk.risk_update`), which bounds the long-run
  average loss by ε plus O(1/(ηT)) for any sequence. The default loss is the fraction of
  the just-revealed predictions that fell outside the radius they were planned with;
  :meth:`ConformalController.update_loss` takes any other bounded loss (the peers'
  conformal controller uses the robot's negated distance to the nearest pedestrian).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

from cpjax.conformal.egocentric import egocentric_scores
from cpjax.conformal.quantile import check_delta
from cpjax.conformal.risk import risk_update
from cpjax.episodes.policies import ACIPolicyState, AdaptiveACI, revealed_cells
from cpjax.validate import check_int, check_real


def egocentric_revealed(
    t: int, plans: np.ndarray, pred: np.ndarray, pos: np.ndarray, valid: np.ndarray, t0: int
) -> tuple[np.ndarray, np.ndarray]:
    """The egocentric scores of the cells revealed after mission step t's plant step.

    Args:
      t: the mission step just taken (agents now known at t + 1).
      plans: f[B, T, H, 2] the robot's planned positions, plans[b, t', κ−1] = x_{t'+κ|t'}
        (NaN where the plan made at t' did not reach t' + κ: that cell is not revealed).
      pred: f[T, H, N, 2, B] the predictions (the runner's layout), pred[t', κ−1] =
        Ŷ_{t'+κ|t'}.
      pos: f[B, S, N, 2], valid bool[B, S, N]: the recordings; mission step t is
        absolute step t0 + t.
    Returns:
      (scores f64[B, H], revealed bool[B, H]): column κ − 1 holds the score of the
      prediction made at t + 1 − κ (0 and not revealed where that is before step 0).
    """
    plans = np.asarray(plans, np.float64)
    B, T, H, _ = plans.shape
    if np.shape(pred)[:2] != (T, H) or np.shape(pred)[-1] != B:
        raise ValueError(
            f"pred must be f[T, H, N, 2, B] = [{T}, {H}, N, 2, {B}] to match plans "
            f"f[B, T, H, 2]; got {np.shape(pred)}."
        )
    src, ok = revealed_cells(t, H)
    s = np.maximum(src, 0)
    k = np.arange(H)
    x = plans[:, s, k]  # [B, H, 2]
    rev = ok[None] & np.isfinite(x).all(axis=-1)  # a plan shorter than κ: not scored
    x = np.where(rev[..., None], x, 0.0)
    p = np.moveaxis(np.asarray(pred)[s, k], -1, 0)  # [B, H, N, 2]
    y = np.asarray(pos, np.float64)[:, t0 + t + 1]  # [B, N, 2]
    v = np.asarray(valid, bool)
    both = v[:, t0 + s] & v[:, t0 + t + 1][:, None]  # [B, H, N]
    y = np.broadcast_to(y[:, None], p.shape)
    R = egocentric_scores(x, p, y, both & rev[..., None])
    return np.where(rev, R, 0.0), rev


@dataclasses.dataclass(frozen=True, eq=False)
class EgocentricACI:
    """ECP-MPC's regions: ACI per horizon and episode on egocentric scores.

    Attributes (as :class:`~cpjax.episodes.policies.AdaptiveACI`, whose state and update
    it uses): delta the per-region target miscoverage; gamma ≥ 0 the step size; window
    the scores per quantile; warmup f[K, H] egocentric scores revealed before step 0
    (e.g. from calibration runs); horizons H; max_radius the cap of a radius, one or
    f[H] per horizon; infinite_radius the radius where the quantile is infinite (ECP
    replaces it by 0.5 m/s · κΔ); clip_levels α kept in [0, 1].
    """

    delta: float
    gamma: float
    window: int
    warmup: np.ndarray | None = None
    horizons: int | None = None
    max_radius: float | np.ndarray = math.inf
    name: str = "egocentric"
    clip_levels: bool = False
    infinite_radius: float | np.ndarray = math.inf
    _aci: AdaptiveACI = dataclasses.field(init=False, repr=False)  # set in __post_init__
    #: the closed loop passes it the egocentric scores of the robot's plans
    #: (:func:`cpjax.episodes.runner.plan_positions`), not the position scores
    needs_plans = True

    def __post_init__(self):
        n = type(self).__name__
        check_delta(self.delta, f"{n}.delta")
        check_real(f"{n}.gamma", self.gamma, 0.0)
        check_int(f"{n}.window", self.window, 1)
        if self.warmup is None and self.horizons is None:
            raise ValueError(f"{n} needs horizons=H when no warm-up is given.")
        try:
            aci = AdaptiveACI(
                self.delta, self.gamma, self.window, self.warmup, self.horizons,
                self.max_radius, clip_levels=self.clip_levels,
                infinite_radius=self.infinite_radius,
            )  # fmt: skip
        except ValueError as e:
            raise ValueError(str(e).replace("AdaptiveACI", n)) from None
        object.__setattr__(self, "_aci", aci)
        for f in ("max_radius", "infinite_radius", "clip_levels"):  # the checked values
            object.__setattr__(self, f, getattr(aci, f))

    @property
    def H(self) -> int:
        return self._aci.H

    def init(self, B: int) -> ACIPolicyState:
        return self._aci.init(B)

    def radii(self, state: ACIPolicyState, t: int) -> tuple[np.ndarray, ACIPolicyState]:
        return self._aci.radii(state, t)

    def update(
        self, state: ACIPolicyState, t: int, scores: np.ndarray, revealed: np.ndarray
    ) -> ACIPolicyState:
        """The state after the egocentric scores f64[B, H] of the cells revealed after
        step t (:func:`egocentric_revealed`); position scores would make this ACP-MPC."""
        return self._aci.update(state, t, scores, revealed)

    def describe(self) -> dict[str, Any]:
        return {**self._aci.describe(), "policy": self.name, "score": "egocentric"}


class RiskState(NamedTuple):
    """:class:`ConformalController`'s state over B episodes.

    lam: f64[B] the conformal control variables λ. issued: f64[B, H, H] the radii issued
    at the last H steps (ring buffer by step, as ACI's). loss_sum: f64[B] the losses
    observed so far, summed; observed: i64[B] how many steps gave a loss.
    """

    lam: np.ndarray
    issued: np.ndarray
    loss_sum: np.ndarray
    observed: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class ConformalController:
    """A conformal controller's risk update on the radii (see the module docstring).

    Attributes:
      epsilon: the target long-run average loss ε ∈ [0, 1) (with the default loss, the
        miscoverage the controller allows).
      eta: the step size η > 0 (in units of λ per unit of loss).
      profile: f[H] > 0, the radii at λ = 1 (e.g. a calibrated table's C[0], or ones for
        one radius in metres at every κ).
      lam_init: λ before step 0 (≥ lam_min).
      lam_min, lam_max: λ is clipped to [lam_min, lam_max] (lam_max = ∞: no cap).
    """

    epsilon: float
    eta: float
    profile: np.ndarray
    lam_init: float = 1.0
    lam_min: float = 0.0
    lam_max: float = math.inf
    name: str = "conformal-controller"

    def __post_init__(self):
        n = type(self).__name__
        object.__setattr__(
            self, "epsilon", check_real(f"{n}.epsilon", self.epsilon, 0.0, 1.0, hi_open=True)
        )
        object.__setattr__(self, "eta", check_real(f"{n}.eta", self.eta, 0.0, lo_open=True))
        prof = np.asarray(self.profile, np.float64)
        if prof.ndim != 1 or prof.size == 0 or not (np.isfinite(prof).all() and (prof > 0).all()):
            raise ValueError(
                f"{n}.profile must be f[H] of finite radii > 0 (e.g. a table's C[0] or "
                f"np.ones(H)); got {np.array2string(prof, threshold=8)}."
            )
        prof = prof.copy()
        prof.setflags(write=False)
        object.__setattr__(self, "profile", prof)
        lo = check_real(f"{n}.lam_min", self.lam_min, 0.0)
        hi = self.lam_max
        if not (isinstance(hi, float) and hi == math.inf):
            hi = check_real(f"{n}.lam_max (or inf)", hi, lo, lo_open=True)
        lam0 = check_real(f"{n}.lam_init", self.lam_init, lo, None if math.isinf(hi) else hi)
        object.__setattr__(self, "lam_min", lo)
        object.__setattr__(self, "lam_max", float(hi))
        object.__setattr__(self, "lam_init", lam0)

    @property
    def H(self) -> int:
        return int(self.profile.size)

    def init(self, B: int) -> RiskState:
        B = check_int("B", B, 1)
        H = self.H
        return RiskState(
            np.full(B, self.lam_init), np.full((B, H, H), np.nan), np.zeros(B), np.zeros(B, int)
        )

    def radii(self, state: RiskState, t: int) -> tuple[np.ndarray, RiskState]:
        C = state.lam[:, None] * self.profile[None]
        issued = state.issued.copy()
        issued[:, t % self.H] = C
        return C, state._replace(issued=issued)

    def update(
        self, state: RiskState, t: int, scores: np.ndarray, revealed: np.ndarray
    ) -> RiskState:
        """The loss of step t: the fraction of the revealed cells (κ = 1..H, made at
        t + 1 − κ) whose score exceeds the radius they were planned with; then the risk
        update (episodes with no revealed cell keep their λ)."""
        H = self.H
        B = state.lam.shape[0]
        if np.shape(scores) != (B, H) or np.shape(revealed) != (B, H):
            raise ValueError(
                f"{type(self).__name__}.update takes scores and revealed of shape (B, H) = "
                f"({B}, {H}); got {np.shape(scores)} and {np.shape(revealed)}."
            )
        src, ok = revealed_cells(t, H)
        rev = np.asarray(revealed, bool) & ok[None]
        R = np.where(rev, np.asarray(scores, np.float64), 0.0)
        if np.isnan(R).any() or (R < 0).any():
            raise ValueError("revealed scores must be non-negative numbers (they are distances).")
        used = state.issued[:, src % H, np.arange(H)]
        miss = rev & (R > used)
        n = rev.sum(axis=1)
        loss = np.where(n > 0, miss.sum(axis=1) / np.maximum(n, 1), 0.0)
        return self.update_loss(state, loss, n > 0)

    def update_loss(self, state: RiskState, loss: np.ndarray, observed: np.ndarray) -> RiskState:
        """The risk update with any bounded loss f[B] (where ``observed`` bool[B])."""
        obs = np.asarray(observed, bool)
        lam = risk_update(state.lam, loss, obs, self.epsilon, self.eta, self.lam_min, self.lam_max)
        L = np.where(obs, np.asarray(loss, np.float64), 0.0)
        return RiskState(lam, state.issued, state.loss_sum + L, state.observed + obs)

    def describe(self) -> dict[str, Any]:
        return {
            "policy": self.name,
            "epsilon": self.epsilon,
            "eta": self.eta,
            "profile": self.profile.tolist(),
            "lam_init": self.lam_init,
            "lam_min": self.lam_min,
            "lam_max": None if math.isinf(self.lam_max) else self.lam_max,
        }
