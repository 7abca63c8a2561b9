"""The paper's scenario 2 on cpjax's intersection stand-in for CARLA (or on the user's
own recordings): 4 pedestrians, a car driving through the intersection.

* Data: intersection scenes at 20 Hz (5 s history + 30 s), resampled to the MPC's 2 Hz
  through the recorded-trajectory importer, or a user's CSV/npz recordings
  (``recordings_path``: see :mod:`cpjax.data.recorded`), split 1000/1500/100.
* Predictor: the LSTM trained on the train split (rollout horizon H = 10).
* Calibration: T = 30 (δ̄ = δ/30, δ = 0.05), H = 10, on the 1500; the κ-step region of
  every step is min_t C[t, κ] (the paper's choice; see RegionTable.min_over_t).
* MPC: Δ = 1/2 s, H = 10, a 30 s mission (60 steps), slack on the regions, the goal
  distance in the cost. The car starts at (3, −30) heading north at 4 m/s and is drawn to
  (3, 40) (w_goal = 5; "goal reached" counts ending within 2 m); ε = 1 m. The paper
  gives none of these; this route crosses both north-south crosswalks.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from cpjax.conformal import RegionTable, calibrate
from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig
from cpjax.studies.base import Calibration, Context, Data, Prepared, Report, TrainedStudy
from cpjax.studies.cache import PredictorSpec, cache_key
from cpjax.studies.config import Scenario2Config
from cpjax.types import Mode

if TYPE_CHECKING:  # the episodes are imported inside the hooks (a cheap import)
    from cpjax.data import Trajectories
    from cpjax.episodes.metrics import Metrics

PAPER = {
    "violations": "1/100",
    "one_step_coverage": 0.99985,
    "one_step_bound": 1 - 0.05 / 30,
    "data": "2600 CARLA recordings, 1000/1500/100",
}


def load_data(cfg: Scenario2Config, ctx: Context) -> Data:
    """Recordings at the MPC rate (simulated and cached, or the user's file), split."""
    from cpjax.data.recorded import read_records, records_from_trajectories, to_trajectories
    from cpjax.sim.intersection import IntersectionConfig, generate_intersection

    if cfg.recordings_path:
        rec = read_records(cfg.recordings_path)
        traj = to_trajectories(rec, cfg.dt, t0=int(round(5.0 / cfg.dt)), source=cfg.recordings_path)
    else:
        sim = IntersectionConfig()

        def simulate():
            ctx.log("simulating %d intersection scenes", cfg.recordings)
            raw, _ = generate_intersection(cfg.recordings, cfg.seed, sim)
            # through the importer, as recorded data would come: 20 Hz -> 2 Hz
            return to_trajectories(
                records_from_trajectories(raw),
                cfg.dt,
                t_start=0.0,
                t0=int(round(sim.history / cfg.dt)),
                source="intersection simulator",
            )

        name = f"intersection_{cfg.recordings}_{cfg.seed}_{cache_key(sim.to_dict())}"
        traj = ctx.cache.trajectories(name, simulate)
    need = traj.t0 + cfg.mission_steps + 1
    if traj.num_steps < need:
        raise ValueError(
            f"recordings have {traj.num_steps} steps at Δ = {cfg.dt}; the mission needs "
            f"t0 + {cfg.mission_steps} + 1 = {need}."
        )
    if sum(cfg.split) > len(traj):
        raise ValueError(f"split {cfg.split} needs {sum(cfg.split)} recordings; have {len(traj)}.")
    return Data(*traj.split(list(cfg.split), seed=cfg.seed))


def mission_table(cfg: Scenario2Config, table: RegionTable) -> tuple[RegionTable, RegionTable]:
    """The κ-step regions min_t C[t, κ] (``kappa``) and the mission table that uses them
    at every one of the mission's steps (δ̄ stays δ/T_cal, the level the regions were
    calibrated at)."""
    kappa = table.min_over_t()
    mission = dataclasses.replace(
        kappa, C=np.tile(kappa.C[0], (cfg.mission_steps, 1)), T=cfg.mission_steps
    )
    return kappa, mission


@dataclasses.dataclass(frozen=True)
class Scenario2Run:
    """The closed loop of scenario 2: the κ-step and mission tables, the test predictions,
    the BatchResult and its metrics (with the pooled one-step coverage)."""

    kappa: RegionTable
    mission: RegionTable
    preds: Any  # cpjax.episodes.Predictions
    result: Any  # cpjax.episodes.BatchResult
    metrics: Metrics
    ablation: Metrics | None = None  # the sample-time planner's, on the same episodes


def _pooled_rate(inside: np.ndarray) -> dict[str, Any]:
    return {"covered": int(inside.sum()), "total": int(inside.size), "rate": float(inside.mean())}


@dataclasses.dataclass(frozen=True)
class Scenario2Study(TrainedStudy[Scenario2Config, Calibration, Scenario2Run]):
    """Scenario 2: intersection scenes (or the user's), the LSTM, Theorem 1's table at
    T_cal with the κ-step regions min_t C[t, κ], the closed loop over the mission."""

    config: Scenario2Config = Scenario2Config()
    name = "scenario2"

    @property
    def seed(self) -> int:
        return self.config.seed

    def data(self, ctx: Context) -> Data:
        return load_data(self.config, ctx)

    def predictor_spec(self) -> PredictorSpec:
        cfg = self.config
        return PredictorSpec(
            model="lstm",
            train=TrainConfig(epochs=cfg.epochs, seed=cfg.seed, rollout_horizon=cfg.H),
            tag="scenario2_lstm",
            identity=(cfg.recordings_path or cfg.recordings, cfg.split, cfg.seed),
        )

    def calibrate(self, predictor: Predictor, data: Data) -> Calibration:
        cfg = self.config
        return Calibration(calibrate(predictor, data.cal, cfg.delta, cfg.T_cal, cfg.H))

    def episodes(self, prep: Prepared[Data, Predictor, Calibration], ctx: Context) -> Scenario2Run:
        from cpjax.episodes import Predictions
        from cpjax.episodes.metrics import summarize
        from cpjax.episodes.slack_check import slack_split

        cfg, table, test = self.config, prep.calibration.table, prep.data.test
        kappa, mission = mission_table(cfg, table)
        with ctx.lap("predictions"):
            preds = Predictions.of(prep.predictor, test, cfg.mission_steps, cfg.H)

        def closed_loop(mpc):
            return run_closed_loop(cfg, mpc, prep.predictor, mission, test, preds, ctx)

        with ctx.lap("closed_loop"):
            r = closed_loop(cfg.mpc)
        ablation = None
        if cfg.mpc.safety != "samples":  # the paper's sample-time planner, same episodes
            samples = dataclasses.replace(cfg.mpc, safety="samples")
            with ctx.lap("closed_loop_samples"):
                ablation = summarize(closed_loop(samples), mission)
        m = summarize(r, mission)
        with ctx.lap("slack_check"):
            m = dataclasses.replace(m, slack_check=slack_split(cfg.mpc, r, test, preds, cfg.goal))
        # one-step coverage pooled over (episode, t) cells: the paper's 99.985 %
        ok = preds.defined[:, 0]
        first = ok & (np.arange(len(ok)) < cfg.T_cal)
        pooled = {
            "all_steps": _pooled_rate(r.covered[:, ok, 0]),
            "first_T_cal_steps": _pooled_rate(r.covered[:, first, 0]),
            # the same cells under Theorem 1's own table (C[t, 1] per t, t < T_cal)
            "theorem1_table_first_T_cal_steps": _pooled_rate(
                r.scores[:, : cfg.T_cal, 0] <= table.C[:, 0][None]
            ),
            "bound": 1 - table.delta_bar,
        }
        m = dataclasses.replace(m, one_step_pooled=pooled)
        ctx.log("%s", m.verdict_line)
        return Scenario2Run(kappa, mission, preds, r, m, ablation)

    def figures(
        self, prep: Prepared[Data, Predictor, Calibration], run: Scenario2Run, ctx: Context
    ) -> None:
        """Fig. 5: snapshots of the closed loop."""
        from cpjax.plots import figures as figs

        cfg = self.config
        figs.snapshots(
            cfg.mission_steps,
            cfg.goal,
            cfg.mpc.r_goal,
            prep.data.test,
            run.preds,
            run.mission,
            {"closed": run.result},
            cfg.figure_episode,
            ctx.out / "fig5_snapshots.png",
            times=(4, 8, 36),
            box=(-25, 25, -35, 45),
            modes=(Mode.CLOSED,),
        )
        from cpjax.report.record import record_cell

        scene = figs.Scene(
            prep.data.test, run.preds, run.mission, cfg.goal, cfg.mpc.r_goal, box=(-25, 25, -35, 45)
        )
        record_cell(ctx.out, RECORD_LABEL, run.result, run.mission, scene)

    def report(
        self, prep: Prepared[Data, Predictor, Calibration], run: Scenario2Run, wall_s: float
    ) -> Report:
        from cpjax.episodes.metrics import table_rows
        from cpjax.report.record import cell_slug
        from cpjax.results import schema

        cfg, m = self.config, run.metrics
        t = prep.calibration.table
        keys = {"controller": "closed", "planner": "sqp", "policy": t.method}
        kappa = run.kappa.C[0].tolist()
        doc = schema.document(
            "scenario2",
            [schema.Cell(keys, schema.controller_label("closed"), m, cell_slug(RECORD_LABEL))],
            regions=[
                schema.table_region_map(
                    t.to_dict(),
                    schema.table_caption(t),
                ),
                schema.region_map(
                    "mission regions min_t C[t, κ] (used at every step)",
                    [kappa],
                    "",
                    "κ (steps ahead)",
                    ["min over t"],
                    "The paper's scenario-2 choice; no theorem gives these a joint level.",
                ),
            ],
            summary=[f"predictor: {prep.predictor_info['name']}"],
            paper=PAPER,
            predictor=prep.predictor_info,
            table=t.to_dict(),
            kappa_regions=kappa,
            ablation_samples=None if run.ablation is None else run.ablation.to_json(),
        )
        rows = {"closed": m}
        if run.ablation is not None:
            rows["closed_samples"] = run.ablation
        return Report(doc, {"table.md": _table_md(cfg, m, table_rows(rows), wall_s)})


#: the label of the closed loop's per-episode record (its slug is the cell's ``record``)
RECORD_LABEL = {"controller": "closed"}


def _table_md(cfg, m, rows, wall) -> str:
    from cpjax.episodes.metrics import legend_md, verdict_md

    p = m.one_step_pooled
    v = m.violations
    return "\n".join(
        [
            "# Scenario 2: ours beside the paper",
            "",
            f"LSTM predictor; δ = {cfg.delta}, calibration T = {cfg.T_cal} (δ̄ = δ/{cfg.T_cal}), "
            f"H = {cfg.H}, κ-step regions min_t C[t, κ]; {cfg.split[0]}/{cfg.split[1]}/"
            f"{cfg.split[2]} recordings; data: "
            f"{cfg.recordings_path or 'cpjax intersection simulator'}; wall time {wall:.0f} s.",
            "",
            "| quantity | paper (CARLA) | cpjax |",
            "|---|---|---|",
            f"| closed-loop runs with a violation | {PAPER['violations']} | {v.count}/{v.n} "
            f"(bound δ = {cfg.delta}) |",
            f"| one-step coverage, pooled | {PAPER['one_step_coverage']:.5f} | "
            f"{p['all_steps']['rate']:.5f} over all {cfg.mission_steps} steps, "
            f"{p['first_T_cal_steps']['rate']:.5f} over the first {cfg.T_cal} "
            f"(Theorem 1's per-t table C[t, 1]: "
            f"{p['theorem1_table_first_T_cal_steps']['rate']:.5f}) |",
            f"| the per-cell level 1 − δ/T (guaranteed for Theorem 1's per-t table over the "
            f"first T = {cfg.T_cal} steps only; the min-over-t regions have no guarantee) | "
            f"{PAPER['one_step_bound']:.5f} | {p['bound']:.5f} |",
            "",
            *rows,
            "",
            legend_md(),
            "",
            *verdict_md("Closed loop", m),
            "",
            "The scenes are cpjax's intersection simulator (ORCA pedestrians walking straight "
            "between random points on sidewalks and crosswalks at 0.8-1.6 m/s), not CARLA; "
            "the car's start, goal, ε and cost weights are ours (the paper gives none). "
            "Regions beyond the calibration's T = 30 reuse min_t C[t, κ], as the paper does "
            "for its 60-step mission; the guarantee is stated for T = 30. The planner keeps "
            "its regions over each whole interval between samples (continuous-time safety); "
            "the row `closed_samples` is the ablation with the paper's sample-time planner "
            "on the same episodes. Slack episodes: in brackets, how many had a slack-free plan "
            "by the reference Ipopt with hard regions.",
            "",
        ]
    )


def run_closed_loop(
    cfg: Scenario2Config,
    mpc: Any,
    predictor: Predictor,
    mission: RegionTable,
    test: Trajectories,
    preds: Any,
    ctx: Context,
) -> Any:
    """Scenario 2's closed loop of planner ``mpc`` on the test episodes with the mission
    table and the predictions made once (a BatchResult; the scenario-2 planners study runs
    its two planners through this too)."""
    from cpjax.episodes import run_episodes

    return run_episodes(
        mpc,
        predictor,
        mission,
        test,
        np.array(cfg.x0),
        np.array(cfg.goal),
        mode="closed",
        H=cfg.H,
        workers=1,
        processes=cfg.processes,
        executor=ctx.executor,
        predictions=preds,
        solver=cfg.solver,
        progress=ctx.progress,
    )
