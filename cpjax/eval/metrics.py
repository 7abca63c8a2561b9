"""Statistics of a batch of episodes: safety, feasibility, cost and coverage, each with a
95 % interval and the bound the theory gives, plus a one-line verdict."""

from __future__ import annotations

from typing import Any

import numpy as np

from cpjax.conformal.coverage import RateEstimate, coverage_from_scores
from cpjax.conformal.table import RegionTable
from cpjax.eval.runner import BatchResult
from cpjax.stats import clopper_pearson

FAILED = ("infeasible", "solver_error")


def _rate(k: int, n: int, bound: float | None = None) -> dict[str, Any]:
    lo, hi = clopper_pearson(int(k), int(n))
    out = {"count": int(k), "n": int(n), "rate": k / n if n else float("nan"), "ci95": [lo, hi]}
    if bound is not None:
        out["bound"] = bound
    return out


def summarize(result: BatchResult, table: RegionTable, slack_tol: float = 1e-3) -> dict[str, Any]:
    """Metrics of one controller over B episodes.

    * violations: episodes with some τ where c = min_j ‖p_τ − Y_{τ,j}‖ − ε < 0 against the
      actual agents; Theorems 2 and 3 bound the rate by δ (when every solve is feasible
      without slack).
    * infeasible steps: solves that came back INFEASIBLE or SOLVER_ERROR (the episode ran
      on a fallback there), and the episodes with at least one.
    * slack steps: solves whose plan needed region slack > ``slack_tol`` (the guarantee
      assumes none).
    * cost: J over the episodes without a failed solve (mean, median, s.e.); also over
      all episodes and over those that reached the goal (a failed episode that braked
      has a small J, so the feasible-episode mean is the one to compare).
    * coverage: of the table by these episodes' test scores (joint at t = 0, one-step,
      all cells, marginal), from :func:`cpjax.conformal.coverage_from_scores`.
    """
    B = result.B
    delta = table.delta
    failed_solve = np.isin(result.status, FAILED)
    ok = ~result.failed
    cost = result.cost[ok]
    cov = coverage_from_scores(table, result.scores)
    viol = _rate(int(result.violated.sum()), B, delta)
    out: dict[str, Any] = {
        "mode": result.mode,
        "episodes": B,
        "violations": viol,
        "infeasible_steps": _rate(int(failed_solve.sum()), failed_solve.size),
        "episodes_with_fallback": _rate(int(result.failed.sum()), B),
        "slack_steps": _rate(int((result.slack > slack_tol).sum()), result.slack.size),
        "goal_reached": _rate(int(result.goal_reached.sum()), B),
        "cost": {
            "mean": float(cost.mean()) if cost.size else float("nan"),
            "median": float(np.median(cost)) if cost.size else float("nan"),
            "sem": float(cost.std(ddof=1) / np.sqrt(cost.size)) if cost.size > 1 else float("nan"),
            "n": int(cost.size),
        },
        "cost_all": {
            "mean": float(result.cost.mean()),
            "median": float(np.median(result.cost)),
        },
        "cost_goal_reached": {
            "mean": float(result.cost[result.goal_reached].mean())
            if result.goal_reached.any()
            else float("nan"),
            "n": int(result.goal_reached.sum()),
        },
        "min_margin": float(result.margin.min()),
        "sqp_iterations": {
            "mean": float(result.iterations.mean()),
            "p95": float(np.percentile(result.iterations, 95)),
        },
        "solve_time_s": {
            "median": float(np.median(result.solve_time_s)),
            "p95": float(np.percentile(result.solve_time_s, 95)),
        },
        "status_counts": {
            str(k): int(v)
            for k, v in zip(*np.unique(result.status, return_counts=True), strict=True)
        },
        "coverage": cov.to_dict(),
        "wall_s": result.wall_s,
    }
    out["verdict"] = verdict(out, cov.joint_t0, cov.one_step, delta)
    return out


def verdict(m: dict[str, Any], joint_t0: RateEstimate, one_step: RateEstimate, delta: float) -> str:
    """One line: did the guarantee hold on these episodes?

    "held" when the point estimates meet the bounds (violations ≤ δ, coverage ≥ 1 − δ);
    "within noise" when an estimate misses but its 95 % interval reaches the bound;
    "failed" otherwise. Fallback and slack steps are named, since the theorems assume
    every step feasible without slack.
    """
    v = m["violations"]
    parts = []
    checks = [
        ("violations", v["rate"] <= delta, v["ci95"][0] <= delta, f"{v['count']}/{v['n']}"),
        (
            "coverage(t=0)",
            joint_t0.rate >= 1 - delta,
            joint_t0.interval[1] >= 1 - delta,
            f"{joint_t0.covered}/{joint_t0.total}",
        ),
    ]
    worst = "held"
    for name, met, near, txt in checks:
        parts.append(f"{name} {txt}")
        if not met:
            worst = "within noise" if near and worst == "held" else "failed"
    line = f"guarantee {worst} at δ={delta:g}: " + ", ".join(parts)
    fb, sl = m["episodes_with_fallback"]["count"], m["slack_steps"]["count"]
    if fb or sl:
        line += (
            f" ({fb} episodes ran a fallback, {sl} solves needed slack: "
            "the theorems assume neither)"
        )
    return line


def table_rows(metrics: dict[str, dict[str, Any]]) -> list[str]:
    """A markdown table of several controllers' metrics (keys: row labels)."""
    head = (
        "| controller | episodes | violations | infeasible steps | slack steps | goal | "
        "cost mean | cost median | coverage t=0 |"
    )
    rows = [head, "|" + "---|" * 9]
    for name, m in metrics.items():
        c0 = m["coverage"]["joint_t0"]
        rows.append(
            f"| {name} | {m['episodes']} | {m['violations']['count']}/{m['violations']['n']} | "
            f"{m['infeasible_steps']['count']}/{m['infeasible_steps']['n']} | "
            f"{m['slack_steps']['count']} | {m['goal_reached']['count']}/{m['episodes']} | "
            f"{m['cost']['mean']:.1f} | {m['cost']['median']:.1f} | "
            f"{c0['covered']}/{c0['total']} |"
        )
    return rows
