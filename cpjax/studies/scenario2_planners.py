"""Scenario 2's planners: the converged SQP against the fast planner
(:class:`~cpjax.studies.config.Scenario2PlannersConfig`).

The converged SQP (every step solved from rest: no real-time iterations, no shared cold
start; the study's planner until issue #25) against ``MPCConfig.realtime``'s real-time
iterations and shared cold start, both with the base's continuous-time safety, on the
same test episodes, predictions and mission table (scenario 2's data, LSTM and
calibration, :class:`~cpjax.studies.scenario2.Scenario2Study`). Per planner: the mean
cost (the paper's J = Σ v²), QPs per episode, violations, episodes with slack or a
fallback, goals and wall time; the fast planner's per-episode cost ratio to the
converged one (median, mean, 90th percentile, max, episodes above 1.01).

``metrics.json`` has one cell per planner (its :class:`~cpjax.episodes.metrics.Metrics`);
``scenario2_planners.json`` keeps the layout ``experiments/scenario2_planners.py`` wrote
to results/bench/.

    cpjax reproduce scenario2-planners [--quick] [--solver S] [--recordings FILE]
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from cpjax.planning.config import MPCConfig
from cpjax.predictors.base import Predictor
from cpjax.studies.base import Calibration, Context, Data, Prepared, Report, TrainedStudy
from cpjax.studies.cache import PredictorSpec
from cpjax.studies.config import Scenario2PlannersConfig
from cpjax.studies.scenario2 import Scenario2Study, mission_table, run_closed_loop

__all__ = ["PLANNERS", "Scenario2PlannerRuns", "Scenario2PlannersStudy", "planner_pair"]

TITLE = "Scenario 2: the converged SQP against the fast planner"
#: how the tables name the two planners
PLANNERS = {
    "converged": "SQP solved to convergence from rest",
    "fast": "real-time iterations + shared cold start",
}


def planner_pair(mpc: MPCConfig) -> dict[str, MPCConfig]:
    """The two planners of ``mpc`` (:data:`PLANNERS`): converged (``rti`` and
    ``shared_cold_start`` off) and fast (both on), the rest of ``mpc`` unchanged."""
    converged = dataclasses.replace(mpc, rti=False, shared_cold_start=False)
    return {
        "converged": converged,
        "fast": dataclasses.replace(converged, rti=True, shared_cold_start=True),
    }


@dataclasses.dataclass(frozen=True)
class Scenario2PlannerRuns:
    """Per planner: its metrics (``metrics``) and its row of ``scenario2_planners.json``
    (``rows``: wall time, mean cost, QPs per episode, counts; the fast row with its cost
    ratio to the converged one)."""

    metrics: dict[str, Any]  # name → Metrics
    rows: dict[str, dict[str, Any]]


@dataclasses.dataclass(frozen=True)
class Scenario2PlannersStudy(
    TrainedStudy[Scenario2PlannersConfig, Calibration, Scenario2PlannerRuns]
):
    """The two planners on scenario 2's test episodes (see the module docstring); data,
    predictor and calibration are the base's (:class:`Scenario2Study`)."""

    config: Scenario2PlannersConfig = Scenario2PlannersConfig()
    name = "scenario2_planners"

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def scenario(self) -> Scenario2Study:
        return Scenario2Study(self.config.base)

    def data(self, ctx: Context) -> Data:
        return self.scenario.data(ctx)

    def predictor_spec(self) -> PredictorSpec:
        return self.scenario.predictor_spec()

    def calibrate(self, predictor: Predictor, data: Data) -> Calibration:
        return self.scenario.calibrate(predictor, data)

    def episodes(self, prep: Prepared, ctx: Context) -> Scenario2PlannerRuns:
        from cpjax.episodes import Predictions
        from cpjax.episodes.metrics import summarize

        cfg, test = self.config.base, prep.data.test
        _, mission = mission_table(cfg, prep.calibration.table)
        with ctx.lap("predictions"):
            preds = Predictions.of(prep.predictor, test, cfg.mission_steps, cfg.H)
        runs: dict[str, Any] = {}
        rows: dict[str, dict[str, Any]] = {}
        metrics: dict[str, Any] = {}
        for name, mpc in planner_pair(cfg.mpc).items():
            start = time.perf_counter()
            with ctx.lap(name):
                r = run_closed_loop(cfg, mpc, prep.predictor, mission, test, preds, ctx)
            m = summarize(r, mission)
            runs[name], metrics[name] = r, m
            rows[name] = {
                "wall_s": time.perf_counter() - start,
                "cost_mean": float(r.cost.mean()),
                "qps_per_episode": float(r.iterations.sum(axis=1).mean()),
                "violations": m.violations.count,
                "slack_episodes": m.episodes_with_slack.count,
                "fallback_episodes": m.episodes_with_fallback.count,
                "goal_reached": m.goal_reached.count,
                "episodes": m.episodes,
            }
            ctx.log("%s: %s", name, m.verdict_line)
        ratio = runs["fast"].cost / runs["converged"].cost
        rows["fast"]["cost_ratio_to_converged"] = {
            "median": float(np.median(ratio)),
            "mean": float(ratio.mean()),
            "p90": float(np.quantile(ratio, 0.9)),
            "max": float(ratio.max()),
            "above_1.01": int((ratio > 1.01).sum()),
        }
        return Scenario2PlannerRuns(metrics, rows)

    def figures(self, prep: Prepared, runs: Scenario2PlannerRuns, ctx: Context) -> None:
        """None: the table and the cells are the study's results."""

    def report(self, prep: Prepared, runs: Scenario2PlannerRuns, wall_s: float) -> Report:
        from cpjax.io import dumps_strict
        from cpjax.provenance import provenance
        from cpjax.results import schema

        cfg, t = self.config.base, prep.calibration.table
        legacy = {  # the layout experiments/scenario2_planners.py wrote
            "rows": runs.rows,
            "provenance": provenance(
                {"scenario2": cfg.to_dict(), "planners": list(runs.rows)}, cfg.seed, wall_s
            ),
        }
        cells = [
            schema.Cell(
                {"controller": "closed", "planner": "sqp", "iterations": name, "policy": t.method},
                f"closed loop, {PLANNERS[name]}",
                m,
            )
            for name, m in runs.metrics.items()
        ]
        ratio = runs.rows["fast"]["cost_ratio_to_converged"]
        doc = schema.document(
            "scenario2_planners",
            cells,
            title=TITLE,
            regions=[
                schema.table_region_map(
                    t.to_dict(),
                    schema.table_caption(t),
                )
            ],
            summary=[
                f"predictor: {prep.predictor_info['name']}",
                f"fast / converged cost per episode: median {ratio['median']:.4f}, mean "
                f"{ratio['mean']:.4f}, {ratio['above_1.01']} episodes above 1.01",
            ],
            predictor=prep.predictor_info,
            table=t.to_dict(),
            rows=runs.rows,
        )
        texts = {
            "table.md": table_md(self.config, runs, wall_s),
            "scenario2_planners.json": dumps_strict(legacy, indent=2) + "\n",
        }
        return Report(doc, texts)


def table_md(cfg: Scenario2PlannersConfig, runs: Scenario2PlannerRuns, wall_s: float) -> str:
    """The study's table.md: one row per planner, then the cost ratio."""
    b = cfg.base
    lines = [
        f"# {TITLE}",
        "",
        f"LSTM predictor; δ = {b.delta}, calibration T = {b.T_cal}, H = {b.H}, "
        f"{b.split[2]} test episodes of {b.mission_steps} steps; the same episodes, "
        f"predictions and mission table for both planners, safety {b.mpc.safety}; solver "
        f"{b.solver}.",
        "",
        "| planner | mean cost J | QPs per episode | violations | slack episodes "
        "| fallback episodes | goal reached | wall (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in runs.rows.items():
        lines.append(
            f"| {name}: {PLANNERS[name]} | {r['cost_mean']:.1f} | {r['qps_per_episode']:.1f} | "
            f"{r['violations']}/{r['episodes']} | {r['slack_episodes']} | "
            f"{r['fallback_episodes']} | {r['goal_reached']}/{r['episodes']} | "
            f"{r['wall_s']:.0f} |"
        )
    q = runs.rows["fast"]["cost_ratio_to_converged"]
    lines += [
        "",
        f"Per-episode cost ratio fast / converged: median {q['median']:.4f}, mean "
        f"{q['mean']:.4f}, p90 {q['p90']:.4f}, max {q['max']:.4f}; {q['above_1.01']} "
        "episodes above 1.01.",
        "",
        f"Written by `cpjax reproduce scenario2-planners` in {wall_s:.0f} s.",
        "",
    ]
    return "\n".join(lines)
