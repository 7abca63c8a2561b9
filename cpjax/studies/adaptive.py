"""The adaptive study: region policies inside the closed loop, under exchangeable, shifted
and reactive test pedestrians, on the same episodes.

Calibration is scenario 1's (:mod:`.scenario1`: 2000 ORCA recordings, δ = 0.05, T = 20,
the studies' planner). The rows are region policies of the closed loop
(:mod:`cpjax.episodes.policies`):

* ``bonferroni`` — Theorem 1's table (the paper's regions);
* ``joint_lp`` — a joint table over all cells, its LP normaliser fitted on half of the
  calibration recordings and its quantile on the other half (:mod:`cpjax.conformal.joint`);
* ``aci`` — ACP-MPC (Dixit et al., L4DC 2023): per-episode, per-horizon adaptive
  conformal inference warmed up with the calibration scores, targeting the Bonferroni
  table's per-region level δ/T, its radii capped at the table's largest;
* ``constant`` — the peers' simple baseline: one radius for every κ and t, the
  Bonferroni table's mean planned radius.

The columns are test conditions, each with fresh scenes from the scenario-1 simulator
(the shift study's levels, :func:`cpjax.studies.scenes.level_data`): exchangeable,
pedestrian speed ×1.25 and ×1.5, and reactive (the exchangeable scenes, the pedestrians
avoiding the robot, the predictor called each step: :mod:`cpjax.sim.reactive`). Each
(condition, planner) cell is appended to ``cells.jsonl`` as it finishes and a rerun with
the same config skips it; ``metrics.json``, ``table.md`` and ``adaptive.png`` are
written from all cells at the end.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.results.schema import POLICY_LABELS, upgrade
from cpjax.studies.base import Context, Report, ScoredCalibration
from cpjax.studies.cache import cache_key
from cpjax.studies.config import AdaptiveCondition, AdaptiveConfig, Scenario1Config
from cpjax.studies.scenario1 import (
    Scenario1Prepared,
    Scenario1TableBase,
    run_controller,
    scene_run_fields,
)

#: the region policies' labels (one map, the schema's: :data:`cpjax.results.schema.POLICY_LABELS`)
LABELS = POLICY_LABELS


def cell_id(cfg: AdaptiveConfig, cond: AdaptiveCondition, policy: str, run: dict) -> str:
    """A cell's key: the config (under its fields' historical names,
    :meth:`AdaptiveConfig.id_dict`), the condition, the region policy and the run fields
    (digests of the predictor's parameters, the calibration and test recordings, the
    planner, the package version: :func:`cpjax.studies.cells.run_fields`), so a
    retrained predictor or regenerated data never resumes from stale rows."""
    return cache_key([cfg.id_dict(), dataclasses.asdict(cond), policy, run])


@dataclasses.dataclass(frozen=True)
class AdaptiveCells:
    """Every (condition, planner) cell's row in the config's order, how many this run
    computed, and the policies' descriptions."""

    cells: list[dict[str, Any]]
    computed: int
    policies: dict[str, Any]
    paired: list[dict[str, Any]] = dataclasses.field(default_factory=list)


def paired_violations(cfg: AdaptiveConfig, out: Path) -> list[dict[str, Any]]:
    """Each planner against the Bonferroni row on the same scenes (per-episode records):
    the episodes only one of the two violated in, and the exact two-sided sign test
    (McNemar's) on them; where the 95 % intervals of two rates overlap, this paired test
    is what says whether they differ."""
    from scipy.stats import binomtest

    from cpjax.report.record import label_json, read_records

    if "bonferroni" not in cfg.policies:
        return []
    records = read_records(out)
    rows = []
    for c in cfg.conditions:
        ref = records.get(label_json({"condition": c.name, "planner": "bonferroni"}))
        for p in cfg.policies:
            other = records.get(label_json({"condition": c.name, "planner": p}))
            if p == "bonferroni" or ref is None or other is None:
                continue
            a, b = np.asarray(other["violated"], bool), np.asarray(ref["violated"], bool)
            only_p, only_ref = int((a & ~b).sum()), int((~a & b).sum())
            n = only_p + only_ref
            pval = binomtest(only_p, n, 0.5).pvalue if n else 1.0
            rows.append(
                {
                    "condition": c.name,
                    "policy": p,
                    "only_policy": only_p,
                    "only_bonferroni": only_ref,
                    "p_value": float(pval),
                }
            )
    return rows


@dataclasses.dataclass(frozen=True)
class AdaptiveStudy(Scenario1TableBase[AdaptiveConfig, AdaptiveCells]):
    """Region policies × test conditions on scenario 1's calibration (its ``base``)."""

    config: AdaptiveConfig = AdaptiveConfig()
    name = "adaptive"

    @property
    def scenario(self) -> Scenario1Config:
        return self.config.base

    def policies(self, calibration: ScoredCalibration) -> dict[str, Any]:
        """The policy of every planner of the config (None: the Bonferroni table)."""
        from cpjax.conformal.joint import joint_table
        from cpjax.episodes.policies import AdaptiveACI, ConstantInflation, FixedTable

        cfg, table = self.config, calibration.table
        finite = table.C[np.isfinite(table.C)]
        out: dict[str, Any] = {}
        for p in cfg.policies:
            if p in ("bonferroni", "bonferroni_samples"):
                out[p] = None
            elif p == "joint_lp":
                R = np.asarray(calibration.scores, np.float64)
                half = R.shape[0] // 2
                j = joint_table(R[:half], R[half:], table.delta, "all", "lp", table.defined)
                out[p] = FixedTable(j.table)
            elif p == "aci":
                out[p] = AdaptiveACI.matching(
                    table,
                    calibration.scores,
                    gamma=cfg.gamma,
                    max_radius=float(cfg.aci_max_radius * finite.max()),
                )
            else:
                out[p] = ConstantInflation.matching(table)
        return out

    def episodes(self, prep: Scenario1Prepared, ctx: Context) -> AdaptiveCells:
        from cpjax.episodes import Predictions
        from cpjax.episodes.metrics import summarize
        from cpjax.episodes.slack_check import slack_split
        from cpjax.io import append_jsonl, read_jsonl
        from cpjax.report.record import record_cell
        from cpjax.sim.reactive import ReactiveConfig
        from cpjax.studies.scenes import level_data

        cfg, b, table = self.config, self.config.base, prep.calibration.table
        jsonl = ctx.out / "cells.jsonl"
        done = {row["id"]: row for row in read_jsonl(jsonl)}
        policies = self.policies(prep.calibration)
        described = {
            p: ({"name": "fixed", "table": "bonferroni"} if pol is None else pol.describe())
            for p, pol in policies.items()
        }
        computed, ids = 0, {}
        for cond in cfg.conditions:
            with ctx.lap(f"{cond.name}: data"):
                test, sim = level_data(cfg.shift(), cond.level(), ctx.cache, ctx.progress)
            run = scene_run_fields(b, prep, test)
            for p in cfg.policies:
                ids[cond.name, p] = cell_id(cfg, cond, p, run)
            todo = [p for p in cfg.policies if ids[cond.name, p] not in done]
            if not todo:
                continue
            with ctx.lap(f"{cond.name}: predictions"):
                preds = None if cond.reactive else Predictions.of(prep.predictor, test, b.T, b.T)
            for p in todo:
                policy = policies[p]
                with ctx.lap(f"{cond.name}: {p}"):
                    # reactive agents are predicted step by step, in one process
                    run_cfg = dataclasses.replace(b, processes=1) if cond.reactive else b
                    mpc = b.mpc
                    if p.endswith("_samples"):  # the ablation: the paper's sample-time planner
                        mpc = dataclasses.replace(b.mpc, safety="samples")
                    r = run_controller(
                        run_cfg,
                        "closed",
                        mpc,
                        prep.predictor,
                        table,
                        test,
                        preds,
                        policy=policy,
                        reactive=ReactiveConfig(sim=sim) if cond.reactive else None,
                        executor=None if cond.reactive else ctx.executor,
                        progress=ctx.progress,
                    )
                    used_table = policy.table if p == "joint_lp" else table
                    m = summarize(r, used_table)
                    if preds is None:  # reactive agents: their recordings and predictions
                        # are the run's own
                        sc = {"checked": False, "why": "reactive agents"}
                    else:
                        sc = slack_split(mpc, r, test, preds, b.goal)
                    m = dataclasses.replace(m, slack_check=sc)
                    record_cell(ctx.out, {"condition": cond.name, "planner": p}, r, used_table)
                row = {
                    "id": ids[cond.name, p],
                    "condition": cond.name,
                    "speed": cond.speed,
                    "reactive": cond.reactive,
                    "planner": p,
                    "policy": described[p],
                    "metrics": m.to_json(),
                    "run": run,
                }
                append_jsonl(jsonl, row)
                done[row["id"]] = row
                computed += 1
                ctx.log("%s / %s: %s", cond.name, p, m.verdict_line)
        cells = [done[ids[c.name, p]] for c in cfg.conditions for p in cfg.policies]
        return AdaptiveCells(cells, computed, described, paired_violations(cfg, ctx.out))

    def figures(self, prep: Scenario1Prepared, cells: AdaptiveCells, ctx: Context) -> None:
        from cpjax.plots.studies import adaptive_bars

        cfg = self.config
        conditions = [c.name for c in cfg.conditions]
        adaptive_bars(
            conditions, cfg.policies, LABELS, cfg.base.delta, cfg.base.T, cells.cells,
            ctx.out / "adaptive.png",
        )  # fmt: skip

    def report(self, prep: Scenario1Prepared, cells: AdaptiveCells, wall_s: float) -> Report:
        cfg = self.config
        doc = {
            "study": "adaptive",
            "predictor": prep.predictor_info,
            "table": prep.calibration.table.to_dict(),
            "conditions": [dataclasses.asdict(c) for c in cfg.conditions],
            # the study's document before the schema named the region policies
            # "planners"; upgrade() below reads them from there
            "planners": list(cfg.policies),
            "labels": {p: LABELS[p] for p in cfg.policies},
            "policies": cells.policies,
            "cells": cells.cells,
            "cells_computed_this_run": cells.computed,
            "paired_violations_vs_bonferroni": cells.paired,
        }
        # the rows (as cells.jsonl keeps them, "planner" naming the region policy there)
        # become the schema's cells, keyed by "policy" and "planner", with the one
        # conversion older files go through
        doc = upgrade(doc, "the adaptive study's cells")
        text = markdown(cfg, cells.cells, prep.predictor_info, wall_s, cells.computed, cells.paired)
        return Report(doc, {"table.md": text})


def markdown(
    cfg: AdaptiveConfig,
    cells: list[dict[str, Any]],
    pinfo: dict[str, Any],
    wall: float,
    computed: int,
    paired: Sequence[dict[str, Any]] = (),
) -> str:
    from cpjax.episodes.metrics import Metrics, fmt_rate, legend_md, reason_line

    b = cfg.base
    lines = [
        "# Adaptive study: region policies in the closed loop",
        "",
        f"Calibrated on scenario 1 ({b.split[1]} ORCA recordings, predictor {pinfo['name']}, "
        f"δ = {b.delta}, T = {b.T}); each condition draws {cfg.test_episodes} fresh test "
        f"scenes (seed {cfg.test_seed}). Closed loop, H = T, judged at ε = {b.mpc.eps:g} m "
        "with the continuous margin. One-step miscoverage: the share of the mission's "
        "one-step cells R_{t+1|t} above the radius the planner used (a cell-level 95 % "
        "interval: the cells of one episode are dependent, so it is optimistic), against "
        f"the study's target δ/T = {b.delta / b.T:g}; cell level: the level its table "
        "promises each cell (δ/T for Bonferroni and the policies built on it, δ for the "
        "joint table, which covers all cells at once). Radius: mean and max over the cells "
        "planned with. ACI: γ = "
        f"{cfg.gamma:g}, capped at {cfg.aci_max_radius:g} × the Bonferroni table's largest "
        "radius. Verdicts of radii that no theorem covers (ACI, constant) are at best "
        f"CERTIFIED. This run: {wall:.0f} s ({computed} of {len(cells)} cells "
        "computed in it).",
        "",
        "| condition | region policy | violations (95 % CI) | at samples | one-step miscoverage "
        "(95 % CI) | cell level | mean radius | max radius | slack ep. | fallback ep. | "
        "cost J | verdict |",
        "|" + "---|" * 12,
    ]
    for r in cells:
        m = Metrics.from_json(r["metrics"])
        mis = m.miscoverage_used.one_step
        rad = m.regions_planned
        mean = "—" if rad.mean is None else f"{rad.mean:.3f}"
        mx = "—" if rad.max is None else f"{rad.max:.3f}"
        mx += f" (+{rad.infinite} ∞)" if rad.infinite else ""
        lines.append(
            f"| {r['condition']} | {LABELS[r['planner']]} | {fmt_rate(m.violations)} | "
            f"{m.violations_at_samples.count} | {fmt_rate(mis, 4)} | "
            f"{m.miscoverage_used.target:.4f} | "
            f"{mean} | {mx} | {m.episodes_with_slack.count} | "
            f"{m.episodes_with_fallback.count} | {m.cost.all.mean:.1f} | "
            f"{m.verdict.text} |"
        )
    lines += ["", "Per-horizon long-run miscoverage (κ = 1, 5, 10, 20) against δ/T:", ""]
    for r in cells:
        per = Metrics.from_json(r["metrics"]).miscoverage_used.per_horizon
        pick = [per[k - 1] for k in (1, 5, 10, 20) if k <= len(per)]
        lines.append(
            f"- {r['condition']}, {LABELS[r['planner']]}: " + ", ".join(f"{x:.4f}" for x in pick)
        )
    if paired:
        lines += [
            "",
            "Violations paired with the Bonferroni row on the same scenes (episodes only "
            "one of the two violated in; exact two-sided sign test):",
            "",
            "| condition | region policy | only this policy | only Bonferroni | p |",
            "|---|---|---|---|---|",
        ]
        for q in paired:
            lines.append(
                f"| {q['condition']} | {LABELS[q['policy']]} | {q['only_policy']} | "
                f"{q['only_bonferroni']} | {q['p_value']:.3g} |"
            )
    lines += ["", legend_md(), "", "Verdict reasons per cell:", ""]
    for r in cells:
        m = Metrics.from_json(r["metrics"])
        lines.append(reason_line(f"{r['condition']}, {LABELS[r['planner']]}", m))
    return "\n".join(lines) + "\n"
