"""The shift study: scenario-1 regions under test data that are *not* exchangeable with
calibration, the first study where the guarantee should break.

Calibration is the standard scenario-1 split (:mod:`.scenario1`: ORCA circle crossing,
2000 calibration recordings, δ = 0.05, T = 20, Bonferroni regions). Each shift level
draws fresh test scenes from the same simulator with one thing changed: the
pedestrians' preferred and maximum speed (×1.0, the exchangeable control, ×1.25, ×1.5) or
the number of pedestrians. Every level runs

* the open loop (Theorem 2) and the closed loop (Algorithm 1, Theorem 3), each with its
  verdict, and, to measure what keeps the violations down,
* the closed loop with the planner's ε = 0 (judged at the same ε = 0.5 m): what the
  safety distance in the constraint buys;
* the closed loop with no conformal regions (C = 0, only ε): what the regions buy;
* the closed loop's violation rate split by whether an episode used region slack, and
  the open loop beside the closed loop: what replanning buys.

Each finished (level, controller) cell is appended to ``cells.jsonl`` as it completes
and a rerun with the same configuration skips it; ``metrics.json``, ``table.md`` and
``shift.png`` are written from all cells at the end.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.results.schema import PLANNER_CELL, controller_label, upgrade
from cpjax.studies.base import Context, Report
from cpjax.studies.cache import cache_key
from cpjax.studies.config import LEVELS, PlannerConfig, Scenario1Config, ShiftConfig, ShiftLevel
from cpjax.studies.scenario1 import (
    Scenario1Prepared,
    Scenario1TableBase,
    run_controller,
    scene_run_fields,
)
from cpjax.studies.scenes import level_data
from cpjax.types import MODES, Mode

__all__ = ["CONTROLLERS", "LEVELS", "ShiftConfig", "ShiftLevel", "ShiftStudy", "level_data"]

# level_data lives in studies.scenes (shared with the adaptive study); re-exported here
# for the shift study's users

CONTROLLERS = (
    "open",
    "closed",
    "closed_samples",
    "closed_planner_eps0",
    "closed_no_regions",
)


def _cell_id(cfg: ShiftConfig, level: ShiftLevel, controller: str, run: dict) -> str:
    """A cell's key: the config (its list of extra planners left out, so adding one
    keeps the other cells), the level, the controller and the run fields of its scenes
    (:func:`~cpjax.studies.scenario1.scene_run_fields`: predictor parameters, data,
    planner, version), so a retrained predictor never resumes stale rows."""
    d = cfg.to_dict()
    d.pop("planners", None)
    return cache_key([d, dataclasses.asdict(level), controller, run])


#: the cell name of an extra planner's closed loop


def planner_of(controller: str) -> str | None:
    """The extra planner a cell runs (None for the base planner's cells)."""
    return controller[len(PLANNER_CELL) :] if controller.startswith(PLANNER_CELL) else None


def label_of(controller: str) -> str:
    """A cell's row label (:func:`cpjax.results.schema.controller_label`)."""
    return controller_label(controller)


def _outcomes(out: Path, label: dict):
    """A recorded cell's per-episode outcomes (violated, goal reached, cost) for the
    paired tests, read from its episodes file."""
    from types import SimpleNamespace

    from cpjax.io import read_npz
    from cpjax.report.record import RECORDS_DIR, cell_slug

    z = read_npz(Path(out) / RECORDS_DIR / f"{cell_slug(label)}.npz")
    v = np.asarray(z["violated"], bool)
    return SimpleNamespace(
        B=len(v),
        violated=v,
        goal_reached=np.asarray(z["goal_reached"], bool),
        cost=np.asarray(z["cost"], np.float64),
    )


@dataclasses.dataclass(frozen=True)
class ShiftCells:
    """Every (level, controller) cell's row, in the config's order, and how many this run
    computed (the others were read back from ``cells.jsonl``)."""

    cells: list[dict[str, Any]]
    computed: int


@dataclasses.dataclass(frozen=True)
class ShiftStudy(Scenario1TableBase[ShiftConfig, ShiftCells]):
    """The shift study: scenario 1's calibration (its ``base``), each level's own test
    scenes, the controllers of :data:`CONTROLLERS` per level, resumable by cell."""

    config: ShiftConfig = ShiftConfig()
    name = "shift"

    @property
    def scenario(self) -> Scenario1Config:
        return self.config.base

    def controllers(self) -> tuple[str, ...]:
        base = CONTROLLERS if self.config.ablations else CONTROLLERS[:3]
        return base + tuple(PLANNER_CELL + p for p in self.config.planners)

    def episodes(self, prep: Scenario1Prepared, ctx: Context) -> ShiftCells:
        from cpjax.episodes import Predictions
        from cpjax.episodes.metrics import summarize
        from cpjax.episodes.slack_check import slack_split
        from cpjax.io import append_jsonl, read_jsonl
        from cpjax.plots import figures as figs
        from cpjax.report.record import record_cell

        cfg, b, table = self.config, self.config.base, prep.calibration.table
        jsonl = ctx.out / "cells.jsonl"
        done = {row["id"]: row for row in read_jsonl(jsonl)}
        runs = {
            "open": ("open", b.mpc, table),
            "closed": ("closed", b.mpc, table),
            # the ablation: the paper's sample-time planner on the same scenes
            "closed_samples": ("closed", dataclasses.replace(b.mpc, safety="samples"), table),
            "closed_planner_eps0": ("closed", dataclasses.replace(b.mpc, eps=0.0), table),
            "closed_no_regions": (
                "closed",
                b.mpc,
                # no conformal regions: no theorem covers them (event_level is None)
                dataclasses.replace(
                    table, C=np.where(table.defined, 0.0, np.nan), method="ablation-C0"
                ),
            ),
        }
        for p in cfg.planners:
            runs[PLANNER_CELL + p] = ("closed", b.mpc, table)
        names = self.controllers()
        computed, ids = 0, {}
        for level in cfg.levels:
            with ctx.lap(f"{level.name}: data"):
                test, sim = level_data(cfg, level, ctx.cache, ctx.progress)
            run = scene_run_fields(b, prep, test)
            for c in names:
                ids[level.name, c] = _cell_id(cfg, level, c, run)
            todo = [c for c in names if ids[level.name, c] not in done]
            if not todo:
                continue
            with ctx.lap(f"{level.name}: predictions"):
                preds = Predictions.of(prep.predictor, test, b.T, b.T)
            for c in todo:
                mode, mpc, tab = runs[c]
                planner = planner_of(c)
                bc = (
                    b if planner is None else dataclasses.replace(b, planner=PlannerConfig(planner))
                )
                with ctx.lap(f"{level.name}: {c}"):
                    r = run_controller(
                        bc, mode, mpc, prep.predictor, tab, test, preds, executor=ctx.executor
                    )
                    # every controller is judged at the study's safety distance
                    judged = r.judged_at(b.mpc.eps)
                    m = summarize(judged, tab)
                    if planner is None:  # (Ipopt's check of the SQP's slack steps)
                        sc = slack_split(mpc, judged, test, preds, b.goal)
                        m = dataclasses.replace(m, slack_check=sc)
                    else:
                        m = dataclasses.replace(m, planner=planner, episodes_per_s=r.B / r.wall_s)
                    scene = figs.Scene(test, preds, tab, b.goal, b.mpc.r_goal)
                    label = {"level": level.name, "controller": c}
                    record_cell(ctx.out, label, judged, tab, scene, worst=2, gif=False)
                row = {
                    "id": ids[level.name, c],
                    "level": level.name,
                    "speed": level.speed,
                    "num_agents": sim.num_agents,
                    "controller": c,
                    "planner_eps": mpc.eps,
                    "metrics": m.to_json(),
                    "run": run,
                }
                append_jsonl(jsonl, row)
                done[row["id"]] = row
                computed += 1
                ctx.log("%s / %s: %s", level.name, c, m.verdict_line)
        cells = [done[ids[lv.name, c]] for lv in cfg.levels for c in names]
        from cpjax.episodes.metrics import paired_tests

        for row in cells:  # the extra planners paired against the base planner's loop
            if planner_of(row["controller"]) is not None:
                ref = _outcomes(ctx.out, {"level": row["level"], "controller": "closed"})
                mine = _outcomes(ctx.out, {"level": row["level"], "controller": row["controller"]})
                row["paired_with_closed"] = paired_tests(ref, mine)
        return ShiftCells(cells, computed)

    def figures(self, prep: Scenario1Prepared, cells: ShiftCells, ctx: Context) -> None:
        from cpjax.plots.studies import shift_panels

        cfg = self.config
        levels = [lv.name for lv in cfg.levels]
        shift_panels(
            levels, CONTROLLERS, label_of, cfg.base.delta, cfg.base.mpc.eps, cells.cells,
            ctx.out / "shift.png",
        )  # fmt: skip

    def report(self, prep: Scenario1Prepared, cells: ShiftCells, wall_s: float) -> Report:
        cfg, pinfo = self.config, prep.predictor_info
        doc = {
            "study": "shift",
            "predictor": pinfo,
            "table": prep.calibration.table.to_dict(),
            "levels": [dataclasses.asdict(lv) for lv in cfg.levels],
            "controllers": list(self.controllers()),
            "cells": cells.cells,
            "cells_computed_this_run": cells.computed,
        }
        # the rows (as cells.jsonl keeps them) become the schema's cells with the one
        # conversion older files go through, so both read the same
        doc = upgrade(doc, "the shift study's cells")
        text = markdown(cfg, cells.cells, pinfo, wall_s, cells.computed)
        return Report(doc, {"table.md": text})


def markdown(
    cfg: ShiftConfig,
    cells: list[dict[str, Any]],
    pinfo: dict[str, Any],
    wall: float,
    computed: int | None = None,
) -> str:
    from cpjax.episodes.metrics import Metrics, fmt_rate, guarantee_text, legend_md, reason_line

    b = cfg.base
    lines = [
        "# Shift study: scenario-1 regions on shifted test pedestrians",
        "",
        f"Calibrated on the standard scenario-1 data ({b.split[1]} recordings, predictor "
        f"{pinfo['name']}, δ = {b.delta}, T = {b.T}, Bonferroni regions); each level draws "
        f"{cfg.test_episodes} fresh test scenes (seed {cfg.test_seed}) from the same ORCA "
        "simulator with one change. Every controller is judged at the safety distance "
        f"ε = {b.mpc.eps:g} m with the continuous margin. Coverage event: Theorem 2's (all "
        "C_{τ|0}) for the open loop, Theorem 3's (all one-step C_{t+1|t}) for the closed "
        f"loop. Cost: the paper's J = Σ v² over all episodes (the headline) and over the "
        "goal-reaching ones. Min distance: the closest centre-to-centre approach over all "
        "episodes (continuous). Certify: violation-free episodes needed to certify "
        f"“rate ≤ δ” at 95 % against this cell's. Episode wall time summed over the cells "
        f"{sum(Metrics.from_json(r['metrics']).wall_s or 0.0 for r in cells):.0f} s; this run "
        f"{wall:.0f} s"
        + ("" if computed is None else f" ({computed} of {len(cells)} cells computed in it)")
        + ".",
        "",
        "| level | controller | violations (95 % CI) | at samples | coverage event (95 % CI) | "
        "slack ep. | fallback ep. | goal | cost J all | cost J goal | min distance (m) | "
        "certify: need / have | verdict |",
        "|" + "---|" * 13,
    ]
    for row in cells:
        m = Metrics.from_json(row["metrics"])
        ev = m.coverage_event
        dmin = m.min_margin.continuous
        dist = "—" if dmin is None else f"{dmin + m.eps:.2f}"
        cost = m.cost.all.mean
        cost_g = m.cost.goal_reached.mean
        cert = m.certification
        lines.append(
            f"| {row['level']} | {label_of(row['controller'])} | {fmt_rate(m.violations)} | "
            f"{m.violations_at_samples.count} | {fmt_rate(ev)} "
            f"({guarantee_text(ev.guaranteed)}) | {m.episodes_with_slack.count} | "
            f"{m.episodes_with_fallback.count} | {m.goal_reached.count}/"
            f"{m.episodes} | {'—' if cost is None else f'{cost:.1f}'} | "
            f"{'—' if cost_g is None else f'{cost_g:.1f}'} | {dist} | "
            f"{cert['violation_free_needed']} / {cert['violation_free_episodes']} | "
            f"{m.verdict.text} |"
        )
    lines += [
        "",
        "The two ablation rows (planner ε = 0, no regions) are not planners under test: "
        "they measure what the safety distance in the constraint and the conformal regions "
        "buy, and are VIOLATED by design.",
        "",
        "Where the guarantee broke (open and closed loop):",
        "",
    ]
    for row in cells:
        if row["controller"] not in MODES:
            continue
        m = Metrics.from_json(row["metrics"])
        ev = m.coverage_event
        why = []
        if ev.guaranteed is not None and ev.ci95[1] < ev.guaranteed:
            why.append(
                f"coverage interval [{ev.ci95[0]:.3f}, {ev.ci95[1]:.3f}] wholly below "
                f"its guarantee {ev.guaranteed:.2f}"
            )
        if m.violations.ci95[0] > b.delta:
            why.append(f"violation rate {fmt_rate(m.violations)} above δ = {b.delta}")
        if why:
            name = label_of(row["controller"])
            lines.append(f"- {row['level']}, {name}: " + "; ".join(why) + ".")
    lines += [
        "",
        "What keeps the violations down (closed loop): violations among the episodes that "
        "applied a plan with region slack and among the others.",
        "",
        "| level | with slack: violations / episodes | without slack |",
        "|---|---|---|",
    ]
    for row in cells:
        if row["controller"] != Mode.CLOSED:
            continue
        s = Metrics.from_json(row["metrics"]).violations_by_slack
        lines.append(
            f"| {row['level']} | {s.with_slack.violations}/{s.with_slack.episodes} | "
            f"{s.without_slack.violations}/{s.without_slack.episodes} |"
        )
    extra = [row for row in cells if "paired_with_closed" in row]
    if extra:
        lines += [
            "",
            f"Planners against the base planner ({b.planner.name}) on the same scenes, the "
            "closed loop (exact two-sided sign tests; ties out):",
            "",
            f"| level | planner | violations only it / only {b.planner.name} (p) | "
            "cheaper / dearer (p) | mean cost ratio | goal only it / only the base (p) | "
            "episodes/s |",
            "|---|---|---|---|---|---|---|",
        ]
        for row in extra:
            pr = row["paired_with_closed"]
            v, c, g = pr["violations"], pr["cost"], pr["goal"]
            ratio = "—" if c["mean_ratio"] is None else f"{c['mean_ratio']:.4f}"
            mp = Metrics.from_json(row["metrics"])
            lines.append(
                f"| {row['level']} | {mp.planner} | {v['only_planner']} / "
                f"{v['only_reference']} ({v['p_value']:.2g}) | {c['cheaper']} / {c['dearer']} "
                f"({c['p_value']:.2g}) | {ratio} | {g['only_planner']} / "
                f"{g['only_reference']} ({g['p_value']:.2g}) | "
                f"{mp.episodes_per_s:.1f} |"
            )
    lines += ["", legend_md(), "", "Verdict reasons:", ""]
    for row in cells:
        m = Metrics.from_json(row["metrics"])
        lines.append(reason_line(f"{row['level']}, {label_of(row['controller'])}", m))
    return "\n".join(lines) + "\n"
