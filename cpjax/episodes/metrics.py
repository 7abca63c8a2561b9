"""Statistics of a batch of episodes: safety, feasibility, cost and coverage, each with a
95 % interval and the bound the theory gives, plus the typed safety verdict
(:mod:`cpjax.episodes.safety`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from cpjax.conformal.coverage import CoverageReport, coverage_from_scores
from cpjax.conformal.table import RegionTable, planned_cells, regions_used  # noqa: F401
from cpjax.episodes.result import SLACK_TOL, BatchResult
from cpjax.episodes.safety import RateCheck, SafetyVerdict, Verdict, safety_verdict
from cpjax.types import Mode

COST_HEADLINE = "all"  # the cost the tables lead with: J over every episode


def _rate(k: int, n: int, bound: float | None = None) -> dict[str, Any]:
    out = RateCheck(int(k), int(n)).to_dict()
    if bound is not None:
        out["bound"] = bound
    return out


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


def summarize(
    result: BatchResult, table: RegionTable, slack_tol: float = SLACK_TOL
) -> dict[str, Any]:
    """Metrics of one controller over B episodes.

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
    * verdict: :class:`~cpjax.episodes.safety.SafetyVerdict` as a dict (value, reasons,
      counts); ``verdict_line``: the same in one line.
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
    return out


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


def fmt_rate(r: dict[str, Any], digits: int = 3) -> str:
    """ "k/n = rate [lo, hi]" of a :func:`_rate` dict."""
    lo, hi = r["ci95"]
    rate = r["rate"]
    rate_s = "—" if rate is None else f"{rate:.{digits}f}"
    return f"{r['count']}/{r['n']} = {rate_s} [{lo:.{digits}f}, {hi:.{digits}f}]"


def guarantee_text(g: float | None) -> str:
    return "no guarantee" if g is None else f"guaranteed ≥ {g:.3f}"


def _num(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def table_rows(metrics: dict[str, dict[str, Any]]) -> list[str]:
    """A markdown table of several controllers' metrics (keys: row labels)."""
    head = (
        "| controller | ε (m) | episodes | violations (95 % CI) | at samples | coverage event "
        "(95 % CI) | fallback episodes | slack episodes | goal | cost J, all | cost J, goal "
        "reached | verdict |"
    )
    rows = [head, "|" + "---|" * 12]
    for name, m in metrics.items():
        ev = m["coverage_event"]
        eps = m["eps"]
        viol = fmt_rate(m["violations"]) if eps > 0 else "not measurable at ε = 0"
        samples = (
            f"{m['violations_at_samples']['count']}/{m['violations_at_samples']['n']}"
            if eps > 0
            else "—"
        )
        rows.append(
            f"| {name} | {eps:g} | {m['episodes']} | {viol} | {samples} | "
            f"{fmt_rate(ev)} ({guarantee_text(ev['guaranteed'])}) | "
            f"{m['episodes_with_fallback']['count']} | {_slack_cell(m)} | "
            f"{m['goal_reached']['count']}/{m['episodes']} | {_num(m['cost']['all']['mean'])} | "
            f"{_num(m['cost']['goal_reached']['mean'])} | {m['verdict']['value']} |"
        )
    return rows


def _slack_cell(m: dict[str, Any]) -> str:
    from cpjax.episodes.slack_check import slack_text

    return slack_text(m)


def legend_md() -> str:
    """One markdown line: the four verdicts and what each means."""
    from cpjax.episodes.safety import VERDICT_MEANING

    return "Verdicts: " + "; ".join(f"**{v.value}**: {t}" for v, t in VERDICT_MEANING.items()) + "."


def reason_line(label: str, m: dict[str, Any]) -> str:
    """One markdown bullet: a cell's verdict and its reasons."""
    v = m["verdict"]
    why = "; ".join(v["reasons"]) or "every premise held"
    return f"- {label}: **{v['value']}** — {why}."


def verdict_md(name: str, m: dict[str, Any]) -> list[str]:
    """Markdown lines: a controller's verdict, its reasons, premise counts and the
    certification count."""
    v = m["verdict"]
    c = v["certification"]
    lines = [f"**{name}: {v['value']}** — {v['theorem']}."]
    lines += [f"- {r}" for r in v["reasons"]] or ["- every premise held"]
    lines.append(
        f"- certifying “violation rate ≤ δ = {v['delta']:g}” at 95 % takes "
        f"{c['violation_free_needed']} violation-free episodes when none violates; this "
        f"run has {c['violation_free_episodes']} violation-free of {v['violations']['n']} "
        f"and {v['violations']['count']} with a violation, so its one-sided 95 % upper "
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
