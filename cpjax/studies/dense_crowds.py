"""Dense crowds: scenario 1's closed loop among more pedestrians
(:class:`~cpjax.studies.config.DenseCrowdsConfig`).

Per density (3, 6 and 12 ORCA pedestrians by default): ``calibration + episodes``
circle-crossing recordings of that density (simulated once, kept in the study cache),
the constant-velocity predictor calibrated on ``calibration`` of them (δ, T), and
scenario 1's closed loop on the other ``episodes`` with the studies' planner
(continuous-time safety, the slack rescue) and its sample-time ablation. What breaks
when the crowd grows: violations (between samples and at them), slack episodes and
whether Ipopt (hard regions) finds a slack-free plan for them, fallbacks, coverage of
Theorem 3's event.

``metrics.json`` has one cell per (density, planner) with its
:class:`~cpjax.episodes.metrics.Metrics` and one region map per density;
``dense_crowds.json`` keeps the layout ``experiments/dense_crowds.py`` wrote to
results/bench/.

    cpjax reproduce dense-crowds [--quick] [--test-episodes N] [--solver S]
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.conformal import RegionTable
from cpjax.data import Trajectories
from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig
from cpjax.studies.base import Calibration, Context, Prepared, Report, Study
from cpjax.studies.cache import PredictorSpec
from cpjax.studies.config import DenseCrowdsConfig

if TYPE_CHECKING:
    from cpjax.sim.circle_crossing import CircleCrossingConfig

__all__ = ["DenseCalibration", "DenseCrowdsStudy", "DenseData", "DenseRuns", "PLANNERS"]

TITLE = "Dense crowds: scenario 1 among more pedestrians"
#: the planners of every density: the studies' planner and its sample-time ablation
PLANNERS = {
    "continuous": "continuous-time safety (the studies' planner)",
    "samples": "sample-time safety (the paper's, the ablation)",
}


@dataclasses.dataclass(frozen=True)
class DenseData:
    """Per density (pedestrians per scene): its (calibration, test) recordings, each
    ``pos f32[K, S, n, 2]``."""

    recordings: dict[int, tuple[Trajectories, Trajectories]]


@dataclasses.dataclass(frozen=True)
class DenseCalibration(Calibration):
    """Per density: Theorem 1's table (``tables``); ``table`` is the first density's."""

    tables: dict[int, RegionTable] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class DenseRuns:
    """Per (density, planner): its metrics (``metrics``) and its row of
    ``dense_crowds.json`` (``rows``, in run order)."""

    metrics: dict[tuple[int, str], Any]  # (pedestrians, planner) → Metrics
    rows: list[dict[str, Any]]


def _simulate(num: int, seed: int, sim: CircleCrossingConfig) -> Trajectories:
    """``num`` circle-crossing recordings of ``sim`` drawn with ``seed``."""
    from cpjax.sim.circle_crossing import generate_circle_crossing

    return generate_circle_crossing(num, seed, sim)[0]


@dataclasses.dataclass(frozen=True)
class DenseCrowdsStudy(Study[DenseCrowdsConfig, DenseData, Predictor, DenseCalibration, DenseRuns]):
    """Scenario 1's closed loop per crowd density (see the module docstring)."""

    config: DenseCrowdsConfig = DenseCrowdsConfig()
    name = "dense_crowds"

    @property
    def seed(self) -> int:
        return self.config.seed

    def data(self, ctx: Context) -> DenseData:
        """Per density, the circle-crossing recordings (the cache's
        ``orca_dense_<num>_<seed>_<config hash>.npz``), split into calibration and test."""
        from cpjax.sim.circle_crossing import CircleCrossingConfig
        from cpjax.studies.cache import cache_key

        cfg = self.config
        num = cfg.calibration + cfg.episodes
        out = {}
        for n in cfg.densities:
            sim = dataclasses.replace(CircleCrossingConfig(T=cfg.T), num_agents=n)
            name = f"orca_dense_{num}_{cfg.seed}_{cache_key(sim.to_dict())}"
            traj = ctx.cache.trajectories(name, functools.partial(_simulate, num, cfg.seed, sim))
            cal, test = traj.split([cfg.calibration, cfg.episodes], seed=cfg.seed)
            out[n] = (cal, test)
        return DenseData(out)

    def predictor_spec(self) -> PredictorSpec:
        """Constant velocity (nothing to train)."""
        return PredictorSpec("cv", TrainConfig(), "dense_crowds_cv")

    def predictor(self, data: DenseData, ctx: Context) -> tuple[Predictor, dict[str, Any]]:
        from cpjax.predictors.loading import load_predictor

        return load_predictor("cv"), {"name": "constant_velocity"}

    def calibrate(self, predictor: Predictor, data: DenseData) -> DenseCalibration:
        """Per density, Theorem 1's table from its calibration recordings (δ, T)."""
        from cpjax.conformal import calibrate

        cfg = self.config
        tables = {
            n: calibrate(predictor, cal, delta=cfg.delta, T=cfg.T)
            for n, (cal, _) in data.recordings.items()
        }
        return DenseCalibration(tables[cfg.densities[0]], tables=tables)

    def episodes(self, prep: Prepared, ctx: Context) -> DenseRuns:
        from cpjax.episodes import Predictions, run_episodes
        from cpjax.episodes.metrics import summarize
        from cpjax.episodes.slack_check import slack_split

        cfg = self.config
        x0, goal = np.array(cfg.x0), np.array(cfg.goal)
        planners = {
            "continuous": cfg.mpc,
            "samples": dataclasses.replace(cfg.mpc, safety="samples"),
        }
        metrics, rows = {}, []
        for n, (_, test) in prep.data.recordings.items():
            table = prep.calibration.tables[n]
            preds = Predictions.of(prep.predictor, test, cfg.T, cfg.T)
            for planner, mpc in planners.items():
                start = time.perf_counter()
                with ctx.lap(f"{n}_{planner}"):
                    r = run_episodes(
                        mpc, None, table, test, x0, goal, mode="closed", predictions=preds,
                        solver=cfg.solver, processes=cfg.processes, executor=ctx.executor,
                        progress=ctx.progress,
                    )  # fmt: skip
                m = summarize(r, table)
                check = slack_split(mpc, r, test, preds, goal, limit=cfg.slack_check_limit)
                metrics[(n, planner)] = m
                rows.append(
                    {
                        "pedestrians": n,
                        "planner": planner,
                        "episodes": m.episodes,
                        "violations": m.violations.count,
                        "violations_at_samples": m.violations_at_samples.count,
                        "slack_episodes": m.episodes_with_slack.count,
                        "slack_check": check,
                        "fallback_episodes": m.episodes_with_fallback.count,
                        "coverage_event": m.coverage_event.count,
                        "coverage_guaranteed": m.coverage_event.guaranteed,
                        "goal_reached": m.goal_reached.count,
                        "cost_mean": m.cost.all.mean,
                        "verdict": m.verdict.text,
                        "wall_s": time.perf_counter() - start,
                    }
                )
                ctx.log("%d pedestrians, %s: %s", n, planner, m.verdict_line)
        return DenseRuns(metrics, rows)

    def figures(self, prep: Prepared, runs: DenseRuns, ctx: Context) -> None:
        """None: the table and the cells are the study's results."""

    def report(self, prep: Prepared, runs: DenseRuns, wall_s: float) -> Report:
        from cpjax.io import dumps_strict
        from cpjax.provenance import provenance
        from cpjax.results import schema

        cfg, tables = self.config, prep.calibration.tables
        legacy = {  # the layout experiments/dense_crowds.py wrote
            "rows": runs.rows,
            "provenance": provenance(
                {
                    "episodes": cfg.episodes,
                    "densities": ",".join(map(str, cfg.densities)),
                    "calibration": cfg.calibration,
                },
                cfg.seed,
                wall_s,
            ),
        }
        cells = [
            schema.Cell(
                {
                    "pedestrians": n,
                    "controller": "closed",
                    "planner": "sqp",
                    "safety": planner,
                    "policy": tables[n].method,
                },
                f"{n} pedestrians, {PLANNERS[planner]}",
                m,
            )
            for (n, planner), m in runs.metrics.items()
        ]
        regions = [
            schema.table_region_map(
                t.to_dict(),
                f"{n} pedestrians: {schema.table_caption(t)}",
            )
            for n, t in tables.items()
        ]
        doc = schema.document(
            "dense_crowds",
            cells,
            title=TITLE,
            regions=regions,
            summary=[
                f"predictor: {prep.predictor_info['name']}, calibrated per density on "
                f"{cfg.calibration} recordings",
                f"{cfg.episodes} test episodes per density: "
                + ", ".join(map(str, cfg.densities))
                + " pedestrians",
            ],
            predictor=prep.predictor_info,
            tables={str(n): t.to_dict() for n, t in tables.items()},
            rows=runs.rows,
        )
        texts = {
            "table.md": table_md(cfg, runs, wall_s),
            "dense_crowds.json": dumps_strict(legacy, indent=2) + "\n",
        }
        return Report(doc, texts)


def table_md(cfg: DenseCrowdsConfig, runs: DenseRuns, wall_s: float) -> str:
    """The study's table.md: one row per (density, planner)."""
    lines = [
        f"# {TITLE}",
        "",
        f"Constant velocity calibrated per density on {cfg.calibration} recordings "
        f"(δ = {cfg.delta}, T = {cfg.T}); {cfg.episodes} test episodes per density; "
        f"solver {cfg.solver}. Slack episodes: in brackets, how many of the first "
        f"{cfg.slack_check_limit} checked had a slack-free plan by the reference Ipopt "
        "with hard regions.",
        "",
        "| pedestrians | planner | violations | at samples | slack episodes "
        "| fallback episodes | coverage event | goal | mean cost J | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs.rows:
        c = r["slack_check"]
        free = c.get("with_slack_free_plan") if c.get("checked") else None
        slack = f"{r['slack_episodes']}" + ("" if free is None else f" ({free})")
        e = r["episodes"]
        lines.append(
            f"| {r['pedestrians']} | {r['planner']} | {r['violations']}/{e} | "
            f"{r['violations_at_samples']}/{e} | {slack} | {r['fallback_episodes']} | "
            f"{r['coverage_event']}/{e} (≥ {r['coverage_guaranteed']:.2f}) | "
            f"{r['goal_reached']}/{e} | {r['cost_mean']:.1f} | {r['verdict']} |"
        )
    lines += ["", f"Written by `cpjax reproduce dense-crowds` in {wall_s:.0f} s.", ""]
    return "\n".join(lines)
