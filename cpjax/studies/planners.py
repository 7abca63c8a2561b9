"""The planner comparison: every planner on scenario 1's test episodes, the same table,
predictions and ε, in the closed and the open loop.

Per (planner, mode): violations (continuous margin) with their 95 % interval, the
verdict, the mean cost J, the goal rate, the episodes that applied region slack, that
could not say (slack unknown) or that ran a fallback, and episodes per second (the
run's wall time, the planner's solves included). Paired against the first planner
(the SQP by default) on the same episodes, exact two-sided sign tests: on violations
(the episodes only one of the two violated in, McNemar's), on cost (the episodes where
each is the cheaper) and on reaching the goal. Data, predictor and calibration are
scenario 1's (:class:`~cpjax.studies.scenario1.Scenario1Study`).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from cpjax.studies.base import Context, Report
from cpjax.studies.config import PlannerConfig, PlannersConfig, Scenario1Config
from cpjax.studies.scenario1 import Scenario1Prepared, Scenario1TableBase, run_controller

if TYPE_CHECKING:  # the episodes are imported inside the hooks (a cheap import)
    from cpjax.episodes.metrics import Metrics


@dataclasses.dataclass(frozen=True)
class PlannerRuns:
    """Per "planner/mode": its metrics (with episodes_per_s) and the paired tests."""

    metrics: dict[str, Metrics]
    paired: dict[str, dict[str, Any]]


@dataclasses.dataclass(frozen=True)
class PlannersStudy(Scenario1TableBase[PlannersConfig, PlannerRuns]):
    """Every planner of the config on scenario 1's episodes (see the module docstring)."""

    config: PlannersConfig = PlannersConfig()
    name = "planners"

    @property
    def scenario(self) -> Scenario1Config:
        return self.config.scenario

    def episodes(self, prep: Scenario1Prepared, ctx: Context) -> PlannerRuns:
        from cpjax.episodes import Predictions
        from cpjax.episodes.metrics import paired_tests, summarize
        from cpjax.report.record import record_cell

        cfg, table, test = self.scenario, prep.calibration.table, prep.data.test
        with ctx.lap("predictions"):
            preds = Predictions.of(prep.predictor, test, cfg.T, cfg.T)
        metrics, paired_rows, results = {}, {}, {}
        for mode in self.config.modes:
            for name in self.config.planners:
                key = f"{name}/{mode}"
                run = dataclasses.replace(cfg, planner=PlannerConfig(name))
                with ctx.lap(f"{name}_{mode}"):
                    r = run_controller(
                        run, mode, cfg.mpc, prep.predictor, table, test, preds,
                        progress=ctx.progress, executor=ctx.executor,
                    )  # fmt: skip
                m = dataclasses.replace(
                    summarize(r, table),
                    planner=name,
                    episodes_per_s=r.B / r.wall_s,
                    episodes_slack_unknown=int(r.slack_unknown().any(axis=1).sum()),
                )
                metrics[key], results[key] = m, r
                record_cell(ctx.out, {"planner": name, "mode": mode}, r, table, None)
                ref = f"{self.config.planners[0]}/{mode}"
                if key != ref:
                    paired_rows[key] = paired_tests(results[ref], r)
                ctx.log("%s: %s", key, m.verdict_line)
        return PlannerRuns(metrics, paired_rows)

    def figures(self, prep: Scenario1Prepared, runs: PlannerRuns, ctx: Context) -> None:
        pass  # the per-episode records (record_cell) are the report's figures

    def report(self, prep: Scenario1Prepared, runs: PlannerRuns, wall_s: float) -> Report:
        from cpjax.report.record import cell_slug
        from cpjax.results import schema

        t = prep.calibration.table
        cells = []
        for key, m in runs.metrics.items():
            name, mode = key.split("/")
            label = {"planner": name, "mode": mode}  # the record's (episodes())
            cells.append(
                schema.Cell(
                    {**label, "policy": t.method}, f"{name}, {mode} loop", m, cell_slug(label)
                )
            )
        doc = schema.document(
            "planners",
            cells,
            regions=[
                schema.table_region_map(
                    t.to_dict(),
                    schema.table_caption(t),
                )
            ],
            summary=[
                f"predictor: {prep.predictor_info['name']}",
                "planners: " + ", ".join(self.config.planners),
            ],
            predictor=prep.predictor_info,
            table=t.to_dict(),
            paired=runs.paired,
        )
        return Report(doc, {"table.md": table_md(self.config, runs, prep.predictor_info, wall_s)})


def table_md(cfg: PlannersConfig, runs: PlannerRuns, pinfo: dict, wall_s: float) -> str:
    """The comparison's markdown: one row per planner and mode, then the paired tests."""
    from cpjax.episodes.metrics import fmt_rate

    s = cfg.scenario
    ref = cfg.planners[0]
    lines = [
        "# Planners on scenario 1",
        "",
        f"Predictor {pinfo['name']}; δ = {s.delta}, T = {s.T}, {s.split[2]} test episodes, "
        f"ε = {s.mpc.eps:g} m; the same episodes, predictions and table for every "
        f"planner; wall time {wall_s:.0f} s.",
        "",
        "| planner | loop | violations (95 % CI) | verdict | cost J | goal | slack episodes "
        "| slack unknown | fallback episodes | episodes/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, m in runs.metrics.items():
        name, mode = key.split("/")
        goal = m.goal_reached
        lines.append(
            f"| {name} | {mode} | {fmt_rate(m.violations)} | {m.verdict.text} | "
            f"{m.cost.all.mean:.1f} | {goal.count}/{goal.n} | "
            f"{m.episodes_with_slack.count} | {m.episodes_slack_unknown} | "
            f"{m.episodes_with_fallback.count} | {m.episodes_per_s:.1f} |"
        )
    lines += [
        "",
        f"Paired against {ref} on the same episodes (exact two-sided sign tests; ties out):",
        "",
        "| planner | loop | violations only it / only "
        f"{ref} (p) | cheaper / dearer (p) | mean cost ratio | goal only it / only {ref} (p) |",
        "|---|---|---|---|---|---|",
    ]
    for key, p in runs.paired.items():
        name, mode = key.split("/")
        v, c, g = p["violations"], p["cost"], p["goal"]
        lines.append(
            f"| {name} | {mode} | {v['only_planner']} / {v['only_reference']} "
            f"({v['p_value']:.2g}) | {c['cheaper']} / {c['dearer']} ({c['p_value']:.2g}) | "
            f"{'—' if c['mean_ratio'] is None else format(c['mean_ratio'], '.4f')} | "
            f"{g['only_planner']} / {g['only_reference']} "
            f"({g['p_value']:.2g}) |"
        )
    lines += [
        "",
        "Slack unknown: episodes whose planner could not say whether its applied plan used "
        "region slack (the verdict is then at best CERTIFIED). The CBF filter keeps its "
        "regions at the sample times only (premise continuous_time). Episodes/s: the run's "
        "wall time, the planner's setup included (Ipopt builds its NLPs in each worker "
        f"process; {s.processes} processes).",
        "",
    ]
    return "\n".join(lines)
