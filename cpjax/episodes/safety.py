"""Safety margins and the typed safety verdict of a batch of episodes.

The safety distance
-------------------
The paper's constraint is c(p, Y) = min_j ‖p − Y_j‖ − ε ≥ 0. With ε = 0 the margin is a
distance and can never be negative, so a violation count at ε = 0 measures nothing.
cpjax's studies use ε = the sum of the two bodies' radii (:mod:`cpjax.bodies`): ORCA's
pedestrians have radius 0.3 m, the robot is a disc of radius 0.2 m, so
ε = :data:`SAFETY_DISTANCE` = 0.5 m: the paper's own example c(x, y) = ‖x − y‖ − 0.5.
The planner keeps ‖p − Ŷ‖ ≥ ε + L·C with the same ε the metric uses (one
:class:`~cpjax.planning.MPCConfig` field).

Margins between samples
-----------------------
The theorems speak of the sample times τ = 1..T. Between two samples the robot and an
agent can pass closer, so cpjax also reports the *continuous* margin: over each interval
[τ−1, τ] both move linearly between their samples, their difference is d(s) = d₀ + s·Δ,
s ∈ [0, 1], and min ‖d(s)‖ is the minimum of a quadratic in s, attained at
s* = clip(−d₀·Δ / ‖Δ‖², 0, 1). Violations count the continuous margin; the sample-time
margin is reported beside it. The first interval starts at the robot's start state and
the agents' positions at mission step 0.

The verdict
-----------
:func:`safety_verdict` gives one typed verdict per controller, with its reasons and
counts: ``HELD`` (proven: the rate is certified ≤ δ, the coverage event is consistent with
its guarantee and every premise of the theorem held), ``CERTIFIED`` (measured: the same
certificate, but a premise broke, so the claim is the measurement's, not the theorem's),
``NOT_ESTABLISHED`` (neither refuted nor certified) or ``VIOLATED`` (refuted). See its
docstring for the rules.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import numpy as np

from cpjax.bodies import PEDESTRIAN_RADIUS, ROBOT_RADIUS, SAFETY_DISTANCE
from cpjax.stats import clopper_pearson

__all__ = [
    "PEDESTRIAN_RADIUS",
    "ROBOT_RADIUS",
    "SAFETY_DISTANCE",
    "SafetyVerdict",
    "VERDICT_MEANING",
    "Verdict",
    "continuous_margin",
    "episodes_to_certify",
    "one_sided_upper",
    "safety_verdict",
    "sample_margin",
    "segment_min_distance",
    "verdict_legend",
]


# ---------------------------------------------------------------------------- margins


def segment_min_distance(d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """min over s ∈ [0, 1] of ‖d0 + s (d1 − d0)‖ for difference vectors f[..., 2]."""
    D = d1 - d0
    DD = np.sum(D * D, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(DD > 0, -np.sum(d0 * D, axis=-1) / np.where(DD > 0, DD, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(d0 + s[..., None] * D, axis=-1)


def sample_margin(p: np.ndarray, Y: np.ndarray, present: np.ndarray, eps: float) -> np.ndarray:
    """c(p_τ, Y_τ) = min_j ‖p_τ − Y_{τ,j}‖ − ε at the sample times.

    Args:
      p: f[B, T, 2] robot positions; Y: f[B, T, N, 2] agents; present: bool[B, T, N].
    Returns f64[B, T] (+∞ where no agent is present).
    """
    d = np.linalg.norm(np.asarray(p, np.float64)[:, :, None] - Y, axis=-1)
    return np.where(present, d, np.inf).min(axis=2, initial=np.inf) - eps


def continuous_margin(p: np.ndarray, Y: np.ndarray, present: np.ndarray, eps: float) -> np.ndarray:
    """The margin over each interval between samples, both moving linearly.

    Args:
      p: f[B, T+1, 2] robot positions at τ = 0..T; Y: f[B, T+1, N, 2] agents at the same
        steps; present: bool[B, T+1, N].
    Returns f64[B, T]: entry τ−1 is min over [τ−1, τ] of min_j ‖p(s) − Y_j(s)‖ − ε. An
      agent present at only one end of an interval counts at that end alone; +∞ where no
      agent is present at either end.
    """
    p = np.asarray(p, np.float64)
    Y = np.asarray(Y, np.float64)
    d = p[:, :, None, :] - Y  # [B, T+1, N, 2]
    both = present[:, :-1] & present[:, 1:]
    seg = segment_min_distance(d[:, :-1], d[:, 1:])
    end = np.linalg.norm(d, axis=-1)
    inf = np.inf
    dist = np.where(
        both,
        seg,
        np.minimum(
            np.where(present[:, :-1], end[:, :-1], inf), np.where(present[:, 1:], end[:, 1:], inf)
        ),
    )
    return dist.min(axis=2, initial=np.inf) - eps


# ---------------------------------------------------------------------------- verdict


class Verdict(str, enum.Enum):
    """What a batch of episodes says about the theorem a controller relies on, from the
    strongest claim to its refutation (:data:`VERDICT_MEANING`)."""

    HELD = "HELD"  # rate certified ≤ δ, coverage consistent, every premise held: proven
    CERTIFIED = "CERTIFIED"  # rate certified ≤ δ, coverage consistent, a premise broke
    NOT_ESTABLISHED = "NOT_ESTABLISHED"  # neither refuted nor certified
    VIOLATED = "VIOLATED"  # the data refute the claim (violations or coverage)


_VERDICTS = {v.value for v in Verdict}

#: each verdict in one phrase, for the tables' and the report's legends
VERDICT_MEANING = {
    Verdict.HELD: "every premise of the theorem held, the violation rate is certified ≤ δ "
    "(one-sided 95 % upper bound) and the coverage event is consistent with its guarantee",
    Verdict.CERTIFIED: "the rate is certified ≤ δ and the coverage event is consistent, but "
    "a premise of the theorem broke (named with its count): the claim is the "
    "measurement's, not the theorem's",
    Verdict.NOT_ESTABLISHED: "neither refuted nor certified (too few episodes, margins not "
    "measurable, infinite regions)",
    Verdict.VIOLATED: "the data refute the claim (the violation rate's 95 % lower bound "
    "exceeds δ, or the coverage event's upper bound lies below its guarantee)",
}


def verdict_legend() -> str:
    """The four verdicts and what each means, in one line of text."""
    return "; ".join(f"{v.value}: {text}" for v, text in VERDICT_MEANING.items()) + "."


THEOREMS = {
    "open": "Theorem 2 (open loop): all regions C_{τ|0}, τ = 1..T, hold jointly",
    "closed": "Theorem 3 (closed loop): all one-step regions C_{t+1|t}, t = 0..T-1, hold jointly",
}


def episodes_to_certify(delta: float, confidence: float = 0.95) -> int:
    """Violation-free episodes needed to certify "violation rate ≤ δ" at ``confidence``:
    the smallest n with (1 − δ)^n ≤ 1 − confidence, n ≥ ln(1 − conf) / ln(1 − δ)."""
    if not 0 < delta < 1:
        raise ValueError(f"delta must be in (0, 1); got {delta}.")
    n = math.log(1 - confidence) / math.log(1 - delta)
    return int(math.ceil(n - 1e-12))


def one_sided_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """The one-sided Clopper–Pearson upper bound of a rate k/n (1 when n = 0)."""
    return clopper_pearson(k, n, level=2 * confidence - 1)[1]


@dataclasses.dataclass(frozen=True)
class RateCheck:
    """k of n with its 95 % Clopper–Pearson interval."""

    count: int
    n: int

    @property
    def rate(self) -> float | None:
        return self.count / self.n if self.n else None

    @property
    def ci95(self) -> tuple[float, float]:
        return clopper_pearson(self.count, self.n)

    def to_dict(self) -> dict[str, Any]:
        return {"count": self.count, "n": self.n, "rate": self.rate, "ci95": list(self.ci95)}


@dataclasses.dataclass(frozen=True)
class SafetyVerdict:
    """One controller's verdict.

    Attributes:
      value: HELD, CERTIFIED, NOT_ESTABLISHED or VIOLATED (read back from a file a newer
        cpjax wrote, a verdict this version does not know stays its text: :attr:`text`).
      reasons: why (every failed check and broken premise, in words).
      theorem: the theorem the controller relies on (``THEOREMS``).
      delta: the failure probability the claim is about.
      violations: episodes with a continuous-margin violation, of B.
      coverage_event: episodes inside the theorem's coverage event, of B.
      coverage_guaranteed: the level the theorem gives that event, None where no theorem
        gives one (then the coverage figure is reported but not judged).
      premises: premise name → episodes breaking it (run-level premises: B or 0).
      infinite_regions: how many of the regions the controller uses are infinite.
      certification: episodes needed to certify "rate ≤ δ" at 95 % with no violation,
        the violation-free episodes of this run, and whether the one-sided upper bound
        is ≤ δ.
      planner_safety: what the planner keeps between samples ("continuous", "samples",
        or None where unknown).
    """

    value: Verdict | str
    reasons: tuple[str, ...]
    theorem: str
    delta: float
    violations: RateCheck
    coverage_event: RateCheck
    coverage_guaranteed: float | None
    premises: dict[str, int]
    certification: dict[str, Any]
    infinite_regions: int = 0
    planner_safety: str | None = None

    @property
    def text(self) -> str:
        """The verdict's word ("HELD", ...), as tables and files show it."""
        return self.value.value if isinstance(self.value, Verdict) else str(self.value)

    def to_dict(self) -> dict[str, Any]:
        return {
            "value": self.text,
            "reasons": list(self.reasons),
            "theorem": self.theorem,
            "delta": self.delta,
            "violations": self.violations.to_dict(),
            "coverage_event": {
                **self.coverage_event.to_dict(),
                "guaranteed": self.coverage_guaranteed,
            },
            "premises_broken_episodes": dict(self.premises),
            "infinite_regions": self.infinite_regions,
            "certification": dict(self.certification),
            "planner_safety": self.planner_safety,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SafetyVerdict:
        """The verdict of its :meth:`to_dict` (the counts' rates and intervals are
        recomputed from count and n, and must agree with the stored ones)."""
        try:
            v = cls(
                value=Verdict(d["value"]) if d["value"] in _VERDICTS else str(d["value"]),
                reasons=tuple(d["reasons"]),
                theorem=d["theorem"],
                delta=d["delta"],
                violations=RateCheck(d["violations"]["count"], d["violations"]["n"]),
                coverage_event=RateCheck(d["coverage_event"]["count"], d["coverage_event"]["n"]),
                coverage_guaranteed=d["coverage_event"]["guaranteed"],
                premises=dict(d["premises_broken_episodes"]),
                certification=dict(d["certification"]),
                infinite_regions=d.get("infinite_regions", 0),
                planner_safety=d.get("planner_safety"),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"not a safety verdict ({type(e).__name__}: {e}).") from None
        if v.to_dict() != d:
            raise ValueError("a safety verdict whose rates or intervals disagree with its counts.")
        return v

    def line(self) -> str:
        """One line for a table or a terminal."""
        v, c = self.violations, self.coverage_event
        lo, hi = v.ci95
        g = (
            "no guarantee"
            if self.coverage_guaranteed is None
            else (f"guaranteed ≥ {self.coverage_guaranteed:.3f}")
        )
        text = (
            f"{self.text} at δ={self.delta:g}: violations {v.count}/{v.n} "
            f"[{lo:.3f}, {hi:.3f}], coverage event {c.count}/{c.n} ({g})"
        )
        if self.value is not Verdict.HELD:
            text += " — " + "; ".join(self.reasons)
        return text


PREMISE_TEXT = {
    "eps_positive": "ε = {eps:g}: the margin min‖p − Y‖ − ε cannot be negative, so "
    "violations are not measurable at ε = 0",
    "guarantee_defined": "no theorem gives the coverage event a level for this table "
    "(method {method})",
    "regions_finite": "{infinite} regions the controller uses are infinite (too little "
    "calibration data for δ/T)",
    "lipschitz": "L = {L:g} < 1 underestimates the Lipschitz constant of c = ‖p − Y‖ − ε (1): "
    "the constraint c ≥ L·C no longer implies safety",
    "continuous_time": "the planner keeps the regions only at the sample times; the "
    "theorem covers the samples, not the motion between them",
    "margins_finite": "{n} episodes have a non-finite margin (no agent measured, or NaN)",
    "no_fallback": "{n} episodes ran a fallback step (a failed solve)",
    "no_slack": "{n} episodes applied a plan that used region slack",
    "slack_known": "{n} episodes applied a plan whose planner cannot say whether it used "
    "region slack",
    "planner_eps_matches": "the planner kept ε = {planner_eps:g} from the predictions, the "
    "metric uses ε = {eps:g}",
}
#: the texts that differ when the radii came from a region policy (``method`` "<name>
#: policy": ACI, a constant inflation) rather than a calibrated table
POLICY_PREMISE_TEXT = {
    "guarantee_defined": "no theorem gives the coverage event a level for radii chosen by "
    "the {method} (the paper's theorems cover calibrated tables)",
    "regions_finite": "{infinite} radii the {method} gave were infinite (an adaptive "
    "level α ≤ 0, or too little calibration data)",
}
#: premises without which nothing is certified: violations cannot be measured (ε = 0, a
#: non-finite margin), or a region is infinite (its coverage holds by construction)
MEASUREMENT_PREMISES = ("eps_positive", "margins_finite", "regions_finite")
#: what a planner keeps between two samples (``planner_safety``)
PLANNER_SAFETY = ("continuous", "samples", "unknown")
#: the premise's text for a planner that does not say what it keeps between samples
UNKNOWN_SAFETY_TEXT = (
    "the planner does not say that it keeps the regions between samples; the theorem "
    "covers the samples, not the motion between them"
)


def safety_verdict(
    *,
    mode: str,
    delta: float,
    eps: float,
    violated: np.ndarray,
    covered_event: np.ndarray,
    guaranteed: float | None,
    regions_used: np.ndarray,
    margin: np.ndarray,
    fallback_episodes: np.ndarray,
    slack_episodes: np.ndarray,
    method: str = "bonferroni",
    planner_eps: float | None = None,
    L: float = 1.0,
    violated_at_samples: np.ndarray | None = None,
    planner_safety: str | None = None,
    slack_unknown_episodes: np.ndarray | None = None,
) -> SafetyVerdict:
    """The verdict of one controller on B episodes.

    Args:
      mode: "open" (Theorem 2) or "closed" (Theorem 3).
      delta: the claimed failure probability.
      eps: the safety distance the margins used.
      violated: bool[B] episodes with a (continuous-margin) violation.
      covered_event: bool[B] episodes inside the theorem's coverage event.
      guaranteed: that event's guaranteed level (None: no theorem gives one).
      regions_used: f[...] the region radii the controller plans with.
      margin: f[B, T] the continuous margins.
      fallback_episodes, slack_episodes: bool[B].
      method: the table's method (named in a reason), or "<name> policy" for radii a
        region policy chose (its own reason texts, :data:`POLICY_PREMISE_TEXT`).
      planner_eps: the planner's ε when it differs from the metric's (an ablation; the
        theorem needs the same ε).
      L: the planner's Lipschitz constant in c ≥ L·C (the theorems need L ≥ 1 for this c).
      violated_at_samples: bool[B] episodes with a violation at a sample time (named in
        the reason beside the continuous count).
      planner_safety: "continuous" (the planner keeps ε + L·C over each whole interval
        between samples), "samples" (only at the sample times, the paper's planner: the
        premise "continuous_time" breaks in every episode), "unknown" (a planner that
        does not say: the premise breaks too) or None (files that predate the option,
        not applicable: no premise is judged).
      slack_unknown_episodes: bool[B] episodes that applied a plan whose planner cannot
        say whether it used region slack (premise "slack_known"; None: every planner
        said).

    Run-level premises (ε, the guarantee, the regions, L, continuous time) count B or 0
    episodes; the number of infinite regions is in ``infinite_regions``. Episodes with a
    non-finite margin are not counted as violation-free, and nothing is certified when
    violations were not measurable (ε = 0 or such an episode).

    Rules, in order:
      * VIOLATED when the violation rate's 95 % lower bound exceeds δ, or the coverage
        event's 95 % upper bound lies below its guarantee (the regions failed, whatever
        the collisions did). Where no theorem gives the event a level (``guaranteed``
        None: a min-over-t table, radii a region policy chose) coverage cannot refute.
      * NOT_ESTABLISHED when the rate is not certified ≤ δ (its one-sided 95 % upper
        bound exceeds δ: too few episodes, or some violations within noise; or the
        violations were not measurable: ε = 0, a non-finite margin), or a region used is
        infinite (its coverage holds by construction). A reason says what the
        certificate lacked: the violation-free episodes of the
        :func:`episodes_to_certify` needed and the upper bound.
      * CERTIFIED when the rate is certified ≤ δ and the coverage is consistent, but a
        premise of the theorem broke: the planner kept another ε, L < 1, no theorem gives
        the event a level, the planner keeps the regions only at the sample times,
        episodes ran a fallback step or applied a plan with region slack (or one whose
        planner cannot say whether it used slack). The claim is
        the measurement's, not the theorem's.
      * HELD when the rate is certified ≤ δ, the coverage event is consistent with its
        guarantee and every premise held.

    Every verdict but HELD lists each broken premise with the episodes that broke it.
    """
    if mode not in THEOREMS:
        raise ValueError(f"mode must be one of {tuple(THEOREMS)}; got {mode!r}.")
    if not (np.isfinite(eps) and eps >= 0):
        raise ValueError(f"eps (the safety distance) must be finite and >= 0; got {eps}.")
    if planner_safety is not None and planner_safety not in PLANNER_SAFETY:
        raise ValueError(
            f"planner_safety must be one of {PLANNER_SAFETY} or None; got {planner_safety!r}."
        )
    violated = np.asarray(violated, bool)
    B = int(violated.size)
    if B == 0:
        raise ValueError("no episode to judge (B = 0).")
    viol = RateCheck(int(violated.sum()), B)
    cov = RateCheck(int(np.asarray(covered_event, bool).sum()), B)
    margin = np.asarray(margin, np.float64).reshape(B, -1)
    unmeasured = ~np.isfinite(margin.min(axis=1, initial=np.inf))  # NaN, or no agent seen
    infinite = int(np.size(regions_used) - np.isfinite(regions_used).sum())
    premises = {
        "eps_positive": B if not eps > 0 else 0,
        "planner_eps_matches": B if planner_eps is not None and planner_eps != eps else 0,
        "lipschitz": B if L < 1 else 0,
        "guarantee_defined": B if guaranteed is None else 0,
        "regions_finite": B if infinite else 0,
        "continuous_time": B if planner_safety in ("samples", "unknown") else 0,
        "margins_finite": int(unmeasured.sum()),
        "no_fallback": int(np.asarray(fallback_episodes, bool).sum()),
        "no_slack": int(np.asarray(slack_episodes, bool).sum()),
        "slack_known": 0
        if slack_unknown_episodes is None
        else int(np.asarray(slack_unknown_episodes, bool).sum()),
    }
    measurable = eps > 0 and not unmeasured.any()
    free = int((~violated & ~unmeasured).sum())
    # an unmeasured episode counts against the rate: the bound assumes it violated
    upper = one_sided_upper(B - free, B)
    need = episodes_to_certify(delta)
    certified = bool(measurable and upper <= delta)
    certification = {
        "violation_free_needed": need,
        "violation_free_episodes": free,
        "enough_episodes": bool(free >= need),
        "upper_one_sided95": upper,
        "certified_rate_le_delta": certified,
        "measurable": bool(measurable),
    }

    reasons: list[str] = []
    refuted = False
    if viol.ci95[0] > delta:
        refuted = True
        at = ""
        if violated_at_samples is not None:
            at = f" ({int(np.asarray(violated_at_samples, bool).sum())} at the sample times)"
        reasons.append(
            f"violation rate {viol.count}/{viol.n}{at}: its 95 % lower bound "
            f"{viol.ci95[0]:.4f} exceeds δ = {delta:g}"
        )
    if guaranteed is not None and cov.n and cov.ci95[1] < guaranteed:
        refuted = True
        reasons.append(
            f"coverage event {cov.count}/{cov.n}: its 95 % upper bound {cov.ci95[1]:.4f} lies "
            f"below the guarantee {guaranteed:.4f} (the regions failed)"
        )
    broken = [k for k, n in premises.items() if n]
    blocked = any(k in MEASUREMENT_PREMISES for k in broken)
    if refuted:
        value = Verdict.VIOLATED
    elif not certified or blocked:
        value = Verdict.NOT_ESTABLISHED
        if not measurable:
            where = "at ε = 0" if not eps > 0 else f"in {int(unmeasured.sum())} episodes"
            reasons.append(
                f"rate ≤ δ = {delta:g} is not certified: violations were not measurable {where}"
            )
        elif viol.count == 0 and not certified:
            reasons.append(
                f"{free} violation-free episodes of the {need} needed to certify rate ≤ "
                f"δ = {delta:g} (one-sided 95 % upper bound {upper:.3g} > δ)"
            )
        elif not certified:
            reasons.append(
                f"{viol.count} of {B} episodes violated: rate ≤ δ = {delta:g} is neither "
                f"refuted (95 % lower bound {viol.ci95[0]:.3g} ≤ δ) nor certified "
                f"(one-sided 95 % upper bound {upper:.3g} > δ)"
            )
        else:
            reasons.append(
                f"the rate is within δ = {delta:g} (one-sided 95 % upper bound {upper:.3g}), "
                "but some regions are infinite and cover by construction: the coverage is "
                "no test of the calibration"
            )
    elif broken:
        value = Verdict.CERTIFIED
        reasons.append(
            f"rate ≤ δ = {delta:g} certified by the measurement ({free} violation-free of "
            f"{B} episodes, one-sided 95 % upper bound {upper:.3g} ≤ δ), not by the "
            "theorem: a premise broke"
        )
    else:
        value = Verdict.HELD
    policy = method.endswith(" policy")  # radii from a region policy, not a table
    for k in broken:
        text = POLICY_PREMISE_TEXT.get(k, PREMISE_TEXT[k]) if policy else PREMISE_TEXT[k]
        if k == "continuous_time" and planner_safety == "unknown":
            text = UNKNOWN_SAFETY_TEXT
        text = text.format(
            n=premises[k], eps=eps, method=method, planner_eps=planner_eps, L=L, infinite=infinite
        )
        reasons.append(f"{text} [premise {k}: {premises[k]} of {B} episodes]")
    return SafetyVerdict(
        value,
        tuple(reasons),
        THEOREMS[mode],
        float(delta),
        viol,
        cov,
        guaranteed,
        premises,
        certification,
        infinite,
        planner_safety,
    )
