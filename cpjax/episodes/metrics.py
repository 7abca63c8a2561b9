"""Statistics of a batch of episodes: safety, feasibility, cost and coverage, each with a
95 % interval and the bound the theory gives, plus the typed safety verdict
(:mod:`cpjax.episodes.safety`)."""

from __future__ import annotations

import dataclasses
import enum
import typing
from collections.abc import Mapping
from typing import Any

import numpy as np

from cpjax.conformal.coverage import CoverageReport, coverage_from_scores
from cpjax.conformal.table import RegionTable, planned_cells, regions_used  # noqa: F401
from cpjax.episodes.result import SLACK_TOL, BatchResult
from cpjax.episodes.safety import RateCheck, SafetyVerdict, Verdict, safety_verdict
from cpjax.stats import sign_test
from cpjax.types import Mode

COST_HEADLINE = "all"  # the cost the tables lead with: J over every episode


# --------------------------------------------------------------------------- the types


def _freeze(x: Any) -> Any:
    """JSON lists as tuples (nested), so a frozen field holds no mutable list."""
    return tuple(_freeze(v) for v in x) if isinstance(x, list | tuple) else x


def _thaw(x: Any) -> Any:
    """Tuples back to JSON lists (nested)."""
    return [_thaw(v) for v in x] if isinstance(x, list | tuple) else x


class _Json:
    """to_json / from_json of a frozen dataclass whose fields are JSON values, tuples
    (lists in JSON), mappings or other ``_Json`` types (nested objects), in field order.
    A field whose metadata has ``omit_none`` is left out of the JSON when None (the
    blocks only some studies add)."""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if v is None and f.metadata.get("omit_none"):
                continue
            out[f.metadata.get("key", f.name)] = _encode(v)
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]):
        return cls._from_fields(d)

    @classmethod
    def _from_fields(cls, d: Mapping[str, Any]):
        if not isinstance(d, Mapping):
            raise ValueError(f"{cls.__name__}: expected a JSON object, got {type(d).__name__}.")
        hints = typing.get_type_hints(cls)
        known = {f.metadata.get("key", f.name) for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown keys {unknown}.")
        kw = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            key = f.metadata.get("key", f.name)
            if key not in d:
                if f.default is dataclasses.MISSING:
                    raise ValueError(f"{cls.__name__}: missing key {key!r}.")
                continue
            kw[f.name] = _decode(hints[f.name], d[key])
        return cls(**kw)


def _encode(v: Any) -> Any:
    if isinstance(v, _Json):
        return v.to_json()
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, Mapping):
        return {k: _encode(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return _thaw(v)
    return v


def _decode(hint: Any, v: Any) -> Any:
    if v is None:
        return None
    for t in typing.get_args(hint) or (hint,):  # X | None: the X
        if isinstance(t, type) and issubclass(t, _Json):
            return t.from_json(v)
    if isinstance(v, list):
        return _freeze(v)
    if isinstance(v, Mapping):
        return dict(v)
    return v


@dataclasses.dataclass(frozen=True)
class Rate(_Json):
    """k of n with its 95 % Clopper–Pearson interval, and the bound a theorem puts on the
    rate where one does (``bound``: δ for the violations)."""

    count: int
    n: int
    rate: float | None
    ci95: tuple[float, float]
    bound: float | None = dataclasses.field(default=None, metadata={"omit_none": True})

    @classmethod
    def of(cls, k: int, n: int, bound: float | None = None) -> Rate:
        c = RateCheck(int(k), int(n))
        lo, hi = c.ci95
        return cls(c.count, c.n, c.rate, (float(lo), float(hi)), bound)


@dataclasses.dataclass(frozen=True)
class Split(_Json):
    """Violations among some episodes."""

    violations: int
    episodes: int


@dataclasses.dataclass(frozen=True)
class BySlack(_Json):
    """Violations among the episodes that applied a plan with region slack and among the
    others (:func:`violations_by_slack`)."""

    with_slack: Split
    without_slack: Split


@dataclasses.dataclass(frozen=True)
class CostStats(_Json):
    """Mean, median and standard error of J over n episodes (None where n is too small)."""

    mean: float | None
    median: float | None
    sem: float | None
    n: int


@dataclasses.dataclass(frozen=True)
class Costs(_Json):
    """The paper's J over every episode (the headline, ``COST_HEADLINE``), over those
    that reached the goal, and over those without a fallback step."""

    headline: str
    all: CostStats
    goal_reached: CostStats
    no_fallback: CostStats


@dataclasses.dataclass(frozen=True)
class Margins(_Json):
    """The smallest continuous and sample-time margins (m; None where none is finite)."""

    continuous: float | None
    at_samples: float | None


@dataclasses.dataclass(frozen=True)
class Iterations(_Json):
    mean: float
    p95: float


@dataclasses.dataclass(frozen=True)
class SolveTimes(_Json):
    median: float
    p95: float


@dataclasses.dataclass(frozen=True)
class CoverageRate(_Json):
    """covered / total of one coverage event, its interval, the level a theorem gives it
    (None where none does) and whether the data are consistent with that level."""

    covered: int
    total: int
    rate: float | None
    ci95: tuple[float, float]
    guaranteed: float | None
    consistent: bool | None


@dataclasses.dataclass(frozen=True)
class CoverageMean(_Json):
    mean: float | None
    sem: float | None
    n: int
    ci95: tuple[float | None, float | None]
    guaranteed: float | None
    consistent: bool | None


@dataclasses.dataclass(frozen=True)
class Coverage(_Json):
    """The table's coverage by the episodes' test scores
    (:class:`~cpjax.conformal.coverage.CoverageReport` as numbers)."""

    joint_t0: CoverageRate
    one_step: CoverageRate
    joint_all: CoverageRate
    marginal_pooled: CoverageMean
    marginal_upper: float | None
    marginal_rate: tuple[tuple[float | None, ...], ...]


@dataclasses.dataclass(frozen=True)
class Radii(_Json):
    """Mean and max of the finite radii planned with (m), how many were infinite or
    undefined, of how many cells."""

    mean: float | None
    max: float | None
    infinite: int
    cells: int


@dataclasses.dataclass(frozen=True)
class Miscoverage(_Json):
    """The long-run miscoverage of the radii used, per horizon κ, the one-step one with
    its (cell-level) interval, and the table's per-cell level δ̄ (:func:`miscoverage_used`)."""

    per_horizon: tuple[float, ...]
    one_step: Rate
    target: float


@dataclasses.dataclass(frozen=True)
class CoverageEvent(_Json):
    """The episodes inside the coverage event a controller's theorem rests on, with the
    level the theorem gives it (None where none does) and the theorem's name."""

    count: int
    n: int
    rate: float | None
    ci95: tuple[float, float]
    guaranteed: float | None
    theorem: str


def _opt(default: Any = None) -> Any:
    """A field only some studies fill (left out of the JSON when None)."""
    return dataclasses.field(default=default, metadata={"omit_none": True})


@dataclasses.dataclass(frozen=True)
class Metrics(_Json):
    """Metrics of one controller over B episodes (:func:`summarize`): typed, frozen, and
    written as one JSON object (``to_json``; ``from_json`` reads it back exactly).

    The verdict is the typed :class:`~cpjax.episodes.safety.SafetyVerdict`; the coverage
    event, the certification and the verdict line are read from it (properties) and
    written beside it. The last fields are the blocks a study adds to its cells
    (``dataclasses.replace``): the slack check, scenario 2's pooled one-step coverage, the
    planner's name and speed, the episodes whose planner cannot say whether it used
    slack; each is None (and absent from the JSON) where the study adds none.
    """

    mode: Mode
    episodes: int
    eps: float
    planner_eps: float
    violations: Rate
    violations_at_samples: Rate
    infeasible_steps: Rate
    episodes_with_fallback: Rate
    slack_steps: Rate
    episodes_with_slack: Rate
    violations_by_slack: BySlack
    goal_reached: Rate
    cost: Costs
    min_margin: Margins
    sqp_iterations: Iterations
    solve_time_s: SolveTimes
    status_counts: Mapping[str, int]
    coverage: Coverage
    policy: str
    regions_planned: Radii
    miscoverage_used: Miscoverage
    verdict: SafetyVerdict
    wall_s: float | None
    slack_check: Mapping[str, Any] | None = _opt()
    one_step_pooled: Mapping[str, Any] | None = _opt()
    planner: str | None = _opt()
    episodes_per_s: float | None = _opt()
    episodes_slack_unknown: int | None = _opt()

    @property
    def coverage_event(self) -> CoverageEvent:
        """The event the controller's theorem rests on: count, n, interval, guaranteed
        level and the theorem's name."""
        v = self.verdict
        c = v.coverage_event
        lo, hi = c.ci95
        return CoverageEvent(c.count, c.n, c.rate, (lo, hi), v.coverage_guaranteed, v.theorem)

    @property
    def certification(self) -> dict[str, Any]:
        return dict(self.verdict.certification)

    @property
    def verdict_line(self) -> str:
        return self.verdict.line()

    @property
    def delta(self) -> float:
        return float(self.verdict.delta)

    def to_json(self) -> dict[str, Any]:
        """The JSON object, in the order the files have always listed it (the verdict's
        derived blocks before it)."""
        out: dict[str, Any] = {}
        for k, v in super().to_json().items():
            if k == "verdict":
                out["coverage_event"] = self.coverage_event.to_json()
                out["certification"] = self.certification
                out["verdict"] = self.verdict.to_dict()
                out["verdict_line"] = self.verdict_line
            else:
                out[k] = v
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Metrics:
        """The metrics of a JSON object (what ``to_json`` wrote); the derived blocks
        (coverage event, certification, verdict line) must agree with the verdict."""
        if not isinstance(d, Mapping):
            raise ValueError(f"Metrics: expected a JSON object, got {type(d).__name__}.")
        derived = {k: d[k] for k in ("coverage_event", "certification", "verdict_line") if k in d}
        rest = {k: v for k, v in d.items() if k not in derived}
        if "verdict" in rest:
            rest["verdict"] = SafetyVerdict.from_dict(rest["verdict"])
        if "mode" in rest:
            rest["mode"] = Mode.of(rest["mode"])
        m = cls._from_fields(rest)
        for k, v in derived.items():
            if _encode(getattr(m, k)) != v:
                raise ValueError(f"Metrics: {k!r} does not agree with the verdict.")
        return m


def _rate(k: int, n: int, bound: float | None = None) -> dict[str, Any]:
    return Rate.of(k, n, bound).to_json()


def violations_by_slack(result: BatchResult, slack_tol: float = SLACK_TOL) -> dict[str, Any]:
    """Violation counts among the episodes that applied a plan with region slack and
    among the others (what keeps a closed loop's violations down)."""
    slack = result.slack_solves(slack_tol).any(axis=1)
    v = result.violated
    return {
        "with_slack": {"violations": int(v[slack].sum()), "episodes": int(slack.sum())},
        "without_slack": {"violations": int(v[~slack].sum()), "episodes": int((~slack).sum())},
    }


def _cost(c: np.ndarray) -> dict[str, Any]:
    n = int(c.size)
    return {
        "mean": float(c.mean()) if n else None,
        "median": float(np.median(c)) if n else None,
        "sem": float(c.std(ddof=1) / np.sqrt(n)) if n > 1 else None,
        "n": n,
    }


def _finite_min(a: np.ndarray) -> float | None:
    m = float(np.min(a, initial=np.inf))
    return m if np.isfinite(m) else None


def radii_planned(result: BatchResult, table: RegionTable) -> np.ndarray:
    """f64[B, n]: the radii each episode planned with, from the policy's ``C_used``
    (a fixed table's radii where the result has none)."""
    cells = planned_cells(table, result.mode, result.H)
    if result.C_used is None:
        return np.broadcast_to(table.C[cells], (result.B, int(cells.sum())))
    return result.C_used[:, cells]


def adaptive(result: BatchResult) -> bool:
    """Whether the radii came from a policy other than the fixed table (ACI, a constant
    inflation): no theorem of the paper covers those."""
    return result.policy != "fixed"


def event_cells(table: RegionTable, mode: str) -> np.ndarray:
    """bool[T, H]: the regions of the coverage event a controller's theorem rests on:
    row 0, τ = 1..T (Theorem 2, open loop) or column 0, the one-step regions (Theorem 3,
    closed loop)."""
    cells = np.zeros(table.C.shape, bool)
    if mode == Mode.OPEN:
        cells[0, : table.T] = True
    else:
        cells[:, 0] = True
    return cells


def verdict_of(
    result: BatchResult, table: RegionTable, slack_tol: float = SLACK_TOL
) -> SafetyVerdict:
    """The typed safety verdict of one controller's episodes (see
    :func:`cpjax.episodes.safety.safety_verdict` for the rules). What the planner keeps
    between samples is the result's ``safety`` ("continuous" or "samples"), None for a
    result that does not record it."""
    cells = event_cells(table, result.mode)
    policy = adaptive(result)
    return safety_verdict(
        mode=result.mode,
        delta=table.delta,
        eps=result.eps,
        violated=result.violated,
        covered_event=np.asarray(result.covered[:, cells].all(axis=1)),
        # a policy's radii (ACI, a constant) carry no theorem's level: at best CERTIFIED
        guaranteed=None if policy else table.event_level(cells),
        regions_used=radii_planned(result, table)
        if policy
        else regions_used(table, result.mode, result.H),
        margin=result.margin_cont,
        fallback_episodes=result.failed,
        slack_episodes=np.asarray(result.slack_solves(slack_tol).any(axis=1)),
        method=f"{result.policy} policy" if policy else table.method,
        planner_eps=result.planner_eps,
        L=result.L,
        violated_at_samples=result.violated_at_samples,
        planner_safety=getattr(result, "safety", None),
        slack_unknown_episodes=np.asarray(result.slack_unknown().any(axis=1)),
    )


def summarize(result: BatchResult, table: RegionTable, slack_tol: float = SLACK_TOL) -> Metrics:
    """Metrics of one controller over B episodes (a frozen :class:`Metrics`; its
    ``to_json()`` is the object every study's cells hold).

    * violations: episodes where c = min_j ‖p − Y_j‖ − ε < 0 against the actual agents at
      some instant (the continuous margin, between samples too); ``violations_at_samples``
      counts the sample times τ = 1..T only. Theorems 2 and 3 bound the rate by δ when
      their premises hold. ε is recorded beside them: at ε = 0 they cannot be measured.
    * infeasible steps: solves that came back INFEASIBLE or SOLVER_ERROR (the episode ran
      on a fallback there), and the episodes with at least one.
    * slack: solves whose applied plan needed region slack > ``slack_tol``, and the
      episodes with at least one (the guarantee assumes none).
    * cost: the paper's J = Σ v² over all episodes (the headline, ``COST_HEADLINE``), over
      the episodes that reached the goal, and over those without a fallback step.
    * coverage: of the table by these episodes' test scores (joint at t = 0, one-step,
      all cells, marginal), each with the level a theorem guarantees (None where none
      does); ``coverage_event``: the event the controller's theorem rests on.
    * verdict: :class:`~cpjax.episodes.safety.SafetyVerdict` (value, reasons, counts);
      ``verdict_line``: the same in one line.

    The numbers are assembled as the JSON object the files hold and read into the typed
    value (:meth:`Metrics.from_json`), so the two cannot drift apart.
    """
    _check_table(result, table)
    B = result.B
    delta = table.delta
    failed_solve = result.failed_solves
    slack_solve = result.slack_solves(slack_tol)
    cov = coverage_of_used(result, table)
    v = verdict_of(result, table, slack_tol)
    goal = result.goal_reached
    margin_c = result.margin_cont
    out: dict[str, Any] = {
        "mode": result.mode,
        "episodes": B,
        "eps": result.eps,
        "planner_eps": result.eps if result.planner_eps is None else result.planner_eps,
        "violations": _rate(int(result.violated.sum()), B, delta),
        "violations_at_samples": _rate(int(result.violated_at_samples.sum()), B, delta),
        "infeasible_steps": _rate(int(failed_solve.sum()), failed_solve.size),
        "episodes_with_fallback": _rate(int(result.failed.sum()), B),
        "slack_steps": _rate(int(slack_solve.sum()), slack_solve.size),
        "episodes_with_slack": _rate(int(slack_solve.any(axis=1).sum()), B),
        "violations_by_slack": violations_by_slack(result, slack_tol),
        "goal_reached": _rate(int(goal.sum()), B),
        "cost": {
            "headline": COST_HEADLINE,
            "all": _cost(result.cost),
            "goal_reached": _cost(result.cost[goal]),
            "no_fallback": _cost(result.cost[~result.failed]),
        },
        # None where no finite margin exists (no agent measured, or NaN)
        "min_margin": {
            "continuous": _finite_min(margin_c),
            "at_samples": _finite_min(result.margin),
        },
        "sqp_iterations": {
            "mean": float(result.iterations.mean()),
            "p95": float(np.percentile(result.iterations, 95)),
        },
        "solve_time_s": {
            "median": float(np.median(result.solve_time_s)),
            "p95": float(np.percentile(result.solve_time_s, 95)),
        },
        "status_counts": {
            str(k): int(n)
            for k, n in zip(*np.unique(result.status, return_counts=True), strict=True)
        },
        "coverage": cov.to_dict(),
        "policy": result.policy,
        "regions_planned": _radii(radii_planned(result, table)),
        "miscoverage_used": miscoverage_used(result, table),
        "coverage_event": v.to_dict()["coverage_event"] | {"theorem": v.theorem},
        "certification": v.certification,
        "verdict": v.to_dict(),
        "verdict_line": v.line(),
        "wall_s": result.wall_s,
    }
    return Metrics.from_json(out)


def without_timings(m: Any) -> Any:
    """A metrics document without its wall and solve times (which differ between runs
    of the same episodes): what two runs must agree on."""
    if isinstance(m, dict):
        return {k: without_timings(v) for k, v in m.items() if "time" not in k and k != "wall_s"}
    if isinstance(m, list):
        return [without_timings(v) for v in m]
    return m


def _check_table(result: BatchResult, table: RegionTable) -> None:
    """A fixed-table result must be summarised with the table it planned with (its
    coverage and verdict are the table's)."""
    if adaptive(result) or result.C_used is None:
        return
    C = np.where(np.isnan(table.C), 0.0, table.C)
    used = np.where(np.isnan(result.C_used), 0.0, result.C_used)
    if used.shape[1:] != C.shape or not np.array_equal(used, np.broadcast_to(C, used.shape)):
        raise ValueError(
            "summarize got a table other than the one these episodes planned with "
            f"(table {table.method}, δ = {table.delta:g}, C of shape {table.C.shape}; the "
            f"radii used have shape {result.C_used.shape[1:]}); pass the run's own table."
        )


def coverage_of_used(result: BatchResult, table: RegionTable) -> CoverageReport:
    """The coverage report of the radii the episodes planned with: the table's
    (:func:`~cpjax.conformal.coverage.coverage_from_scores`) for the fixed table, else
    the same events of ``result.covered`` (scores against ``C_used``) with no theorem's
    level (``guaranteed`` None)."""
    import dataclasses

    if not adaptive(result):
        return coverage_from_scores(table, result.scores)
    defined = table.defined
    # each cell as covered (0 ≤ 1) or not (2 > 1) against a unit table no theorem covers
    unit = dataclasses.replace(
        table,
        C=np.where(defined, 1.0, np.nan),
        method=f"{result.policy}-policy",
        joint=False,
        K_cell=None,
    )
    return coverage_from_scores(unit, np.where(result.covered, 0.0, 2.0))


def _radii(r: np.ndarray) -> dict[str, Any]:
    """Mean and max of the finite radii a controller planned with (m), and how many
    were infinite or undefined."""
    finite = np.isfinite(r)
    return {
        "mean": float(r[finite].mean()) if finite.any() else None,
        "max": float(r[finite].max()) if finite.any() else None,
        "infinite": int((~finite).sum()),
        "cells": int(r.size),
    }


def miscoverage_used(result: BatchResult, table: RegionTable) -> dict[str, Any]:
    """The long-run miscoverage of the radii actually used (``C_used``): the share of
    the mission's cells (t + κ ≤ T, pooled over episodes and t) whose score exceeded
    its radius, per horizon κ (:meth:`BatchResult.miscoverage`), and the one-step one
    (κ = 1) with its 95 % Clopper–Pearson interval over the cells (cell-level: the cells
    of one episode are dependent, so it is optimistic) against the table's per-cell
    level δ̄ (δ/T for a Bonferroni table)."""
    cells = result.mission_cells()
    n = result.B * cells.sum(axis=0)
    miss_one = int((~result.covered[:, :, 0] & cells[None, :, 0]).sum())
    return {
        "per_horizon": [float(x) for x in result.miscoverage()],
        # a cell-level interval: the T cells of one episode are not independent, so it
        # is narrower than an episode-level one would be
        "one_step": _rate(miss_one, int(n[0]), table.delta_bar),
        "target": float(table.delta_bar),
    }


def fmt_rate(r: Rate | CoverageEvent, digits: int = 3) -> str:
    """ "k/n = rate [lo, hi]" of a :class:`Rate` (or the coverage event)."""
    lo, hi = r.ci95
    rate_s = "—" if r.rate is None else f"{r.rate:.{digits}f}"
    return f"{r.count}/{r.n} = {rate_s} [{lo:.{digits}f}, {hi:.{digits}f}]"


def guarantee_text(g: float | None) -> str:
    return "no guarantee" if g is None else f"guaranteed ≥ {g:.3f}"


def _num(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def table_rows(metrics: Mapping[str, Metrics]) -> list[str]:
    """A markdown table of several controllers' metrics (keys: row labels)."""
    head = (
        "| controller | ε (m) | episodes | violations (95 % CI) | at samples | coverage event "
        "(95 % CI) | fallback episodes | slack episodes | goal | cost J, all | cost J, goal "
        "reached | verdict |"
    )
    rows = [head, "|" + "---|" * 12]
    for name, m in metrics.items():
        ev = m.coverage_event
        eps = m.eps
        viol = fmt_rate(m.violations) if eps > 0 else "not measurable at ε = 0"
        samples = f"{m.violations_at_samples.count}/{m.violations_at_samples.n}" if eps > 0 else "—"
        rows.append(
            f"| {name} | {eps:g} | {m.episodes} | {viol} | {samples} | "
            f"{fmt_rate(ev)} ({guarantee_text(ev.guaranteed)}) | "
            f"{m.episodes_with_fallback.count} | {_slack_cell(m)} | "
            f"{m.goal_reached.count}/{m.episodes} | {_num(m.cost.all.mean)} | "
            f"{_num(m.cost.goal_reached.mean)} | {m.verdict.text} |"
        )
    return rows


def _slack_cell(m: Metrics) -> str:
    from cpjax.episodes.slack_check import slack_text

    return slack_text(m)


def legend_md() -> str:
    """One markdown line: the four verdicts and what each means."""
    from cpjax.episodes.safety import VERDICT_MEANING

    return "Verdicts: " + "; ".join(f"**{v.value}**: {t}" for v, t in VERDICT_MEANING.items()) + "."


def reason_line(label: str, m: Metrics) -> str:
    """One markdown bullet: a cell's verdict and its reasons."""
    v = m.verdict
    why = "; ".join(v.reasons) or "every premise held"
    return f"- {label}: **{v.text}** — {why}."


def verdict_md(name: str, m: Metrics) -> list[str]:
    """Markdown lines: a controller's verdict, its reasons, premise counts and the
    certification count."""
    v = m.verdict
    c = v.certification
    lines = [f"**{name}: {v.text}** — {v.theorem}."]
    lines += [f"- {r}" for r in v.reasons] or ["- every premise held"]
    lines.append(
        f"- certifying “violation rate ≤ δ = {v.delta:g}” at 95 % takes "
        f"{c['violation_free_needed']} violation-free episodes when none violates; this "
        f"run has {c['violation_free_episodes']} violation-free of {v.violations.n} "
        f"and {v.violations.count} with a violation, so its one-sided 95 % upper "
        f"bound is {c['upper_one_sided95']:.4f}: "
        + (
            "certified."
            if c["certified_rate_le_delta"]
            else "not certified"
            + ("" if c["measurable"] else " (violations were not measurable)")
            + "."
        )
    )
    return lines


__all__ = [
    "COST_HEADLINE",
    "Coverage",
    "CoverageEvent",
    "Costs",
    "Metrics",
    "Rate",
    "Verdict",
    "event_cells",
    "fmt_rate",
    "guarantee_text",
    "legend_md",
    "reason_line",
    "regions_used",
    "summarize",
    "table_rows",
    "verdict_md",
    "verdict_of",
    "violations_by_slack",
]


def paired_tests(ref: Any, other: Any) -> dict[str, Any]:  # two BatchResults
    """Sign tests of ``other`` against ``ref`` (two BatchResults of the same episodes)."""
    if ref.B != other.B:
        raise ValueError(f"paired results must hold the same episodes; got {ref.B}, {other.B}.")
    va, vb = other.violated, ref.violated
    ga, gb = other.goal_reached, ref.goal_reached
    cheaper = int((other.cost < ref.cost).sum())
    dearer = int((other.cost > ref.cost).sum())
    return {
        "violations": {
            "only_planner": int((va & ~vb).sum()),
            "only_reference": int((~va & vb).sum()),
            "p_value": sign_test(int((va & ~vb).sum()), int((~va & vb).sum())),
        },
        "cost": {
            "cheaper": cheaper,
            "dearer": dearer,
            "p_value": sign_test(cheaper, dearer),
            # None where the reference's mean cost is 0 (it never moved)
            "mean_ratio": float(np.mean(other.cost) / np.mean(ref.cost))
            if np.mean(ref.cost) > 0
            else None,
        },
        "goal": {
            "only_planner": int((ga & ~gb).sum()),
            "only_reference": int((~ga & gb).sum()),
            "p_value": sign_test(int((ga & ~gb).sum()), int((~ga & gb).sum())),
        },
    }
