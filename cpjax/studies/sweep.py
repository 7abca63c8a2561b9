"""The δ × H sweep on scenario 1 (data and predictor as in :mod:`.scenario1`): every
(δ, H) cell of the closed loop and every δ of the open loop (H = T), appended to
``scenario1_delta_H.jsonl`` as it finishes; a rerun resumes (:mod:`cpjax.studies.cells`
builds the cells and their tables, :mod:`cpjax.episodes.sweep` runs them).
The markdown table and the plot are written from all cells at the end."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from cpjax.predictors.base import Predictor
from cpjax.studies.base import Context, Data, Prepared, Report
from cpjax.studies.config import Scenario1Config, SweepConfig
from cpjax.studies.scenario1 import Scenario1Base
from cpjax.types import Mode

JSONL = "scenario1_delta_H.jsonl"
#: the sweep's table (markdown)
NOTES = "scenario1_delta_H.md"
#: the cells of the sample-time planner (SweepConfig.ablation_horizons)
ABLATION_JSONL = "scenario1_delta_H_samples.jsonl"


@dataclasses.dataclass(frozen=True)
class SweepCells:
    """The sweep's rows (one per cell, as they read back from the JSONL file) and how
    many of them a previous run left in the file."""

    rows: list[dict[str, Any]]
    resumed: int
    ablation: list[dict[str, Any]] = dataclasses.field(default_factory=list)


@dataclasses.dataclass(frozen=True)
class SweepStudy(Scenario1Base[SweepConfig, None, SweepCells]):
    """The δ × H sweep: scenario 1's data and predictor; each cell calibrates its own δ
    (one sorted score sweep shared by all, :func:`~cpjax.studies.cells.delta_tables`)."""

    config: SweepConfig = SweepConfig()
    name = "sweep"
    # the schema's document of every cell (cpjax.results.schema); the rows stay in the
    # JSON lines, where a rerun resumes from
    metrics_file = "metrics.json"

    @property
    def scenario(self) -> Scenario1Config:
        return self.config.scenario

    def calibrate(self, predictor: Predictor, data: Data) -> None:
        """None: :func:`~cpjax.studies.cells.run_sweep` makes every δ's table from one
        score sweep, and only for the cells it still has to run."""
        return None

    def episodes(self, prep: Prepared[Data, Predictor, None], ctx: Context) -> SweepCells:
        from cpjax.episodes.sweep import read_cells
        from cpjax.plots import figures as figs
        from cpjax.report.record import record_cell, record_ref
        from cpjax.studies.cells import run_sweep

        cfg = self.scenario
        jsonl = ctx.out / JSONL
        resumed = len(read_cells(jsonl))  # cells a previous run left in the file (not redone)

        def sweep(mpc, horizons, out, **kw):
            return run_sweep(
                cfg.planner.build(mpc),
                prep.predictor,
                prep.data.cal,
                prep.data.test,
                np.array(cfg.x0),
                np.array(cfg.goal),
                T=cfg.T,
                deltas=self.config.deltas,
                horizons=horizons,
                modes=(Mode.CLOSED.value, Mode.OPEN.value),
                out=out,
                solver=cfg.solver,
                workers=cfg.workers,
                processes=cfg.processes,
                executor=ctx.executor,
                progress=ctx.progress,
                **kw,
            )

        rows = sweep(
            cfg.mpc,
            self.config.horizons,
            jsonl,
            extra={"predictor": prep.predictor_info["name"]},
            # the row holds the record's digest ({"record": {"file", "digest"}})
            on_cell=lambda c, r, t, p: {
                "record": record_ref(
                    ctx.out,
                    record_cell(
                        ctx.out,
                        {"mode": c.mode.value, "delta": c.delta, "H": c.H},
                        r,
                        t,
                        figs.Scene(prep.data.test, p, t, cfg.goal, cfg.mpc.r_goal),
                        worst=2,
                        gif=False,
                    ),
                )
            },
        )
        ablation = []
        ab_h = tuple(h for h in self.config.ablation_horizons if h in self.config.horizons)
        if ab_h and cfg.mpc.safety != "samples":  # the paper's sample-time planner
            ablation = sweep(
                dataclasses.replace(cfg.mpc, safety="samples"),
                ab_h,
                ctx.out / ABLATION_JSONL,
                extra={"predictor": prep.predictor_info["name"], "planner": "samples"},
            )
        return SweepCells(rows, resumed, ablation)

    def figures(
        self, prep: Prepared[Data, Predictor, None], cells: SweepCells, ctx: Context
    ) -> None:
        from cpjax.plots.studies import sweep_panels

        sweep_panels(cells.rows, ctx.out / "scenario1_delta_H.png")

    def report(
        self, prep: Prepared[Data, Predictor, None], cells: SweepCells, wall_s: float
    ) -> Report:
        from cpjax.results import schema

        doc = schema.sweep_document(
            cells.rows,
            {
                "notes_file": NOTES,
                "predictor": prep.predictor_info,
                # a resumed run's wall time covers only the cells it computed
                "cells_resumed_from_file": cells.resumed,
            },
            cells.ablation,
            planner=self.scenario.planner.name,
        )
        text = markdown(cells.rows, self.scenario, cells.ablation)
        return Report(doc, {NOTES: text})


def markdown(
    rows: list[dict[str, Any]], cfg: Scenario1Config, ablation: Sequence[dict[str, Any]] = ()
) -> str:
    from cpjax.episodes.metrics import Metrics, fmt_rate, guarantee_text, legend_md, reason_line
    from cpjax.episodes.safety import episodes_to_certify

    eps = cfg.mpc.eps
    lines = [
        "# Scenario 1: δ × H sweep",
        "",
        f"{cfg.split[2]} test episodes per cell, {cfg.split[1]} calibration recordings, "
        "predictor " + rows[0].get("predictor", "?") + f", safety distance ε = {eps:g} m. "
        "Violations: episodes where the robot came within ε of a pedestrian at some instant "
        "(continuous margin, linear motion between samples; 95 % Clopper–Pearson interval; "
        "bound δ); “at samples”: at τ = 1..T only. One-step: the event Theorem 3 (closed "
        "loop) rests on, every C_{t+1|t} holding; t = 0: every C_{τ|0}, τ ≤ H, holding "
        "(Theorem 2's event for the open loop; with H < T it covers τ ≤ H only, guaranteed "
        "1 − H·δ/T). Slack / fallback: episodes that applied a plan using region slack / "
        "ran a fallback step. Cost: the paper's J = Σ v² over all episodes (the headline) "
        "and over those that reached the goal. Certify: violation-free episodes needed to "
        "certify “rate ≤ δ” at 95 % (n ≥ ln 0.05 / ln(1 − δ)) against this cell's.",
        "",
        "| mode | δ | H | violations (95 % CI) | at samples | one-step coverage | "
        "t = 0 coverage | slack ep. | fallback ep. | goal | cost J all | cost J goal | "
        "certify: need / have | verdict |",
        "|" + "---|" * 14,
    ]
    for r in rows:
        m = Metrics.from_json(r["metrics"])
        c0, c1 = m.coverage.joint_t0, m.coverage.one_step
        cert = m.certification
        ca, cg = m.cost.all.mean, m.cost.goal_reached.mean
        lines.append(
            f"| {r['mode']} | {r['delta']} | {r['H']} | {fmt_rate(m.violations)} | "
            f"{m.violations_at_samples.count} | {c1.covered}/{c1.total} "
            f"({guarantee_text(c1.guaranteed)}) | {c0.covered}/{c0.total} "
            f"({guarantee_text(c0.guaranteed)}) | {m.episodes_with_slack.count} | "
            f"{m.episodes_with_fallback.count} | {m.goal_reached.count}/"
            f"{m.episodes} | {'—' if ca is None else f'{ca:.1f}'} | "
            f"{'—' if cg is None else f'{cg:.1f}'} | {episodes_to_certify(r['delta'])} / "
            f"{cert['violation_free_episodes']} | {m.verdict.text} |"
        )
    lines += ["", legend_md(), "", "Verdict reasons per cell:", ""]
    for r in rows:
        m = Metrics.from_json(r["metrics"])
        lines.append(reason_line(f"{r['mode']}, δ = {r['delta']}, H = {r['H']}", m))
    if ablation:
        lines += ["", *_ablation_md(rows, ablation)]
    return "\n".join(lines) + "\n"


def _ablation_md(rows, ablation) -> list[str]:
    """The continuous-time planner beside the paper's sample-time planner, cell by cell
    (the same episodes, tables and ε)."""
    from cpjax.episodes.metrics import Metrics, fmt_rate

    main = {(r["mode"], r["delta"], r["H"]): Metrics.from_json(r["metrics"]) for r in rows}
    out = [
        "## Ablation: the paper's sample-time planner",
        "",
        'The same cells planned with `MPCConfig.safety = "samples"` (regions kept at the '
        "sample times only) against this sweep's planner (kept over each whole interval "
        "between samples). Between samples: violations by the continuous margin minus "
        f"those at the samples. Cells: `{ABLATION_JSONL}`.",
        "",
        "| mode | δ | H | violations, continuous planner | between samples | "
        "violations, sample-time planner | between samples | slack ep. (cont. / samples) | "
        "cost J (cont. / samples) | verdict (cont. / samples) |",
        "|" + "---|" * 10,
    ]
    for a in ablation:
        m_s = Metrics.from_json(a["metrics"])
        m = main.get((a["mode"], a["delta"], a["H"]))
        if m is None:
            continue

        def between(x):
            return x.violations.count - x.violations_at_samples.count

        out.append(
            f"| {a['mode']} | {a['delta']} | {a['H']} | {fmt_rate(m.violations)} | "
            f"{between(m)} | {fmt_rate(m_s.violations)} | {between(m_s)} | "
            f"{m.episodes_with_slack.count} / {m_s.episodes_with_slack.count} | "
            f"{m.cost.all.mean:.1f} / {m_s.cost.all.mean:.1f} | "
            f"{m.verdict.text} / {m_s.verdict.text} |"
        )
    return out
