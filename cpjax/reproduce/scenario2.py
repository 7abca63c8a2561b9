"""The paper's scenario 2 on cpjax's intersection stand-in for CARLA (or on the user's
own recordings): 4 pedestrians, a car driving through the intersection.

* Data: intersection scenes at 20 Hz (5 s history + 30 s), resampled to the MPC's 2 Hz
  through the recorded-trajectory importer, or a user's CSV/npz recordings
  (``recordings=PATH``: see :mod:`cpjax.data.recorded`), split 1000/1500/100.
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
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from cpjax import configfile
from cpjax.io import atomic_write_text
from cpjax.planning.config import MPCConfig
from cpjax.reproduce.common import Laps, cache_key, data_digest, folders

log = logging.getLogger(__name__)

PAPER = {
    "violations": "1/100",
    "one_step_coverage": 0.99985,
    "one_step_bound": 1 - 0.05 / 30,
    "data": "2600 CARLA recordings, 1000/1500/100",
}


@dataclasses.dataclass(frozen=True)
class Scenario2Config:
    recordings: int = 2600
    split: tuple[int, int, int] = (1000, 1500, 100)
    recordings_path: str | None = None
    epochs: int = 20
    delta: float = 0.05
    T_cal: int = 30
    H: int = 10
    mission_steps: int = 60
    dt: float = 0.5
    x0: tuple[float, float, float, float] = (3.0, -30.0, float(np.pi / 2), 4.0)
    goal: tuple[float, float] = (3.0, 40.0)
    mpc: MPCConfig = MPCConfig(
        dt=0.5,
        eps=1.0,
        phi_max=0.5,
        a_max=3.0,
        v_max=10.0,
        box=(-45.0, 45.0, -45.0, 45.0),
        goal_mode="cost",
        w_goal=5.0,
        r_goal=2.0,
        slack=True,
        rho=1e4,
        max_iter=80,
        max_iter_warm=8,
    )
    solver: str = "piqp"
    processes: int = 2
    seed: int = 0
    figure_episode: int = 0

    def __post_init__(self):
        from cpjax.validate import (
            check_choice,
            check_int,
            check_probability,
            check_real,
            check_seed,
        )

        n = "Scenario2Config."
        check_int(n + "recordings", self.recordings, 1)
        if len(self.split) != 3:
            raise ValueError(f"{n}split must be (train, cal, test) counts; got {self.split!r}.")
        for name, c in zip(("train", "cal", "test"), self.split, strict=True):
            check_int(f"{n}split[{name}]", c, 1)
        if self.recordings_path is None and sum(self.split) > self.recordings:
            raise ValueError(
                f"{n}split {tuple(self.split)} needs {sum(self.split)} recordings; "
                f"recordings={self.recordings}."
            )
        check_int(n + "epochs", self.epochs, 1)
        check_probability(n + "delta", self.delta)
        check_int(n + "T_cal", self.T_cal, 1)
        check_int(n + "H", self.H, 1)
        check_int(n + "mission_steps", self.mission_steps, 1)
        check_real(n + "dt", self.dt, 0.0, lo_open=True)
        for name, v, size in (("x0", self.x0, 4), ("goal", self.goal, 2)):
            if len(v) != size:
                raise ValueError(f"{n}{name} must have {size} numbers; got {v!r}.")
            for i, x in enumerate(v):
                check_real(f"{n}{name}[{i}]", x)
        check_choice(n + "solver", self.solver, ("piqp", "osqp"))
        check_int(n + "processes", self.processes, 1)
        check_seed(n + "seed", self.seed)
        check_int(n + "figure_episode", self.figure_episode, 0, self.split[2] - 1)

    @classmethod
    def quick(cls) -> Scenario2Config:
        """< 5 minutes: 840 scenes split 200/600/40 (K = 600 ≥ 599, the smallest K with
        finite regions at δ/30 = 0.00167), the LSTM trained 4 epochs."""
        return cls(recordings=840, split=(200, 600, 40), epochs=4)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["mpc"] = dataclasses.asdict(self.mpc)
        return d


def load_data(cfg: Scenario2Config, cache_dir: Path, progress: bool = True):
    """Recordings at the MPC rate (simulated and cached, or the user's file), split."""
    from cpjax.data import Trajectories
    from cpjax.data.recorded import read_records, records_from_trajectories, to_trajectories
    from cpjax.sim.intersection import IntersectionConfig, generate_intersection

    if cfg.recordings_path:
        rec = read_records(cfg.recordings_path)
        traj = to_trajectories(rec, cfg.dt, t0=int(round(5.0 / cfg.dt)), source=cfg.recordings_path)
    else:
        sim = IntersectionConfig()
        path = (
            cache_dir / f"intersection_{cfg.recordings}_{cfg.seed}_{cache_key(sim.to_dict())}.npz"
        )
        if path.exists():
            traj = Trajectories.load(path)
        else:
            if progress:
                log.info("[scenario2] simulating %d intersection scenes", cfg.recordings)
            raw, _ = generate_intersection(cfg.recordings, cfg.seed, sim)
            # through the importer, as recorded data would come: 20 Hz -> 2 Hz
            traj = to_trajectories(
                records_from_trajectories(raw),
                cfg.dt,
                t_start=0.0,
                t0=int(round(sim.history / cfg.dt)),
                source="intersection simulator",
            )
            traj.save(path)
    need = traj.t0 + cfg.mission_steps + 1
    if traj.num_steps < need:
        raise ValueError(
            f"recordings have {traj.num_steps} steps at Δ = {cfg.dt}; the mission needs "
            f"t0 + {cfg.mission_steps} + 1 = {need}."
        )
    if sum(cfg.split) > len(traj):
        raise ValueError(f"split {cfg.split} needs {sum(cfg.split)} recordings; have {len(traj)}.")
    return traj.split(list(cfg.split), seed=cfg.seed)


def load_predictor(cfg: Scenario2Config, train_set, cache_dir: Path, progress: bool = True):
    from cpjax.predictors import checkpoint as ckpt
    from cpjax.predictors.train import TrainConfig, train

    tcfg = TrainConfig(epochs=cfg.epochs, seed=cfg.seed, rollout_horizon=cfg.H)
    src = cfg.recordings_path or cfg.recordings
    # keyed by the training data's content too: regenerated data retrain the model
    key = cache_key([src, list(cfg.split), cfg.seed, tcfg.to_dict(), data_digest(train_set)])
    d = cache_dir / "models" / f"scenario2_lstm_{key}"
    if (d / "predictor.json").exists():
        pred = ckpt.load(d, num_agents=train_set.num_agents)
        return pred, {"name": "lstm", "train_log": pred.checkpoint_meta["extra"]["train_log"]}
    pred, log = train(train_set, "lstm", config=tcfg, progress=progress)
    ckpt.save(pred, d, {"train_log": log.to_dict(), "train_config": tcfg.to_dict()})
    return pred, {"name": "lstm", "train_log": log.to_dict()}


def run(cfg: Scenario2Config, out, cache_dir="cache", progress: bool = True) -> dict[str, Any]:
    from cpjax.conformal import calibrate
    from cpjax.episodes import Predictions, run_episodes
    from cpjax.episodes.metrics import summarize, table_rows
    from cpjax.provenance import provenance, write_json
    from cpjax.reproduce import figures as figs

    start = time.perf_counter()
    out, cache_dir = folders(out, cache_dir)
    laps = Laps("scenario2", progress)
    with laps("data"):
        train_set, cal, test = load_data(cfg, cache_dir, progress)
    with laps("predictor"):
        predictor, pinfo = load_predictor(cfg, train_set, cache_dir, progress)
    with laps("calibration_and_predictions"):
        table = calibrate(predictor, cal, cfg.delta, cfg.T_cal, cfg.H)
        kappa = table.min_over_t()
        # the mission table: the κ-step region min_t C[t, κ] at every one of the 60 steps
        # (δ̄ stays δ/T_cal, the level the regions were calibrated at)
        mission = dataclasses.replace(
            kappa, C=np.tile(kappa.C[0], (cfg.mission_steps, 1)), T=cfg.mission_steps
        )
        preds = Predictions.of(predictor, test, cfg.mission_steps, cfg.H)
    with laps("closed_loop"):
        r = run_episodes(
            cfg.mpc,
            predictor,
            mission,
            test,
            np.array(cfg.x0),
            np.array(cfg.goal),
            mode="closed",
            H=cfg.H,
            workers=1,
            processes=cfg.processes,
            predictions=preds,
            solver=cfg.solver,
            progress=progress,
        )
    m = summarize(r, mission)

    # one-step coverage pooled over (episode, t) cells: the paper's 99.985 %
    def pooled_rate(inside):
        return {
            "covered": int(inside.sum()),
            "total": int(inside.size),
            "rate": float(inside.mean()),
        }

    ok = preds.defined[:, 0]
    first = ok & (np.arange(len(ok)) < cfg.T_cal)
    pooled = {
        "all_steps": pooled_rate(r.covered[:, ok, 0]),
        "first_T_cal_steps": pooled_rate(r.covered[:, first, 0]),
        # the same cells under Theorem 1's own table (C[t, 1] per t, t < T_cal)
        "theorem1_table_first_T_cal_steps": pooled_rate(
            r.scores[:, : cfg.T_cal, 0] <= table.C[:, 0][None]
        ),
        "bound": 1 - table.delta_bar,
    }
    m["one_step_pooled"] = pooled
    if progress:
        log.info("[scenario2] %s", m["verdict_line"])
    with laps("figures"):
        box = (-25, 25, -35, 45)
        figs.snapshots(
            cfg.mission_steps,
            cfg.goal,
            cfg.mpc.r_goal,
            test,
            preds,
            mission,
            {"closed": r},
            cfg.figure_episode,
            out / "fig5_snapshots.png",
            times=(4, 8, 36),
            box=box,
            modes=("closed",),
        )
    wall = time.perf_counter() - start
    doc = {
        "scenario": "scenario2",
        "paper": PAPER,
        "predictor": pinfo,
        "table": table.to_dict(),
        "kappa_regions": kappa.C[0].tolist(),
        "metrics": m,
        "timings_s": laps.timings,
        "provenance": provenance(cfg.to_dict(), cfg.seed, wall),
    }
    write_json(out / "metrics.json", doc)
    atomic_write_text(out / "config.toml", configfile.dumps(cfg))  # --config reruns it
    atomic_write_text(out / "table.md", _table_md(cfg, m, table_rows({"closed": m}), wall))
    return doc


def _table_md(cfg, m, rows, wall) -> str:
    from cpjax.episodes.metrics import verdict_md

    p = m["one_step_pooled"]
    v = m["violations"]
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
            f"| closed-loop runs with a violation | {PAPER['violations']} | {v['count']}/{v['n']} "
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
            *verdict_md("Closed loop", m),
            "",
            "The scenes are cpjax's intersection simulator (ORCA pedestrians walking straight "
            "between random points on sidewalks and crosswalks at 0.8-1.6 m/s), not CARLA; "
            "the car's start, goal, ε and cost weights are ours (the paper gives none). "
            "Regions beyond the calibration's T = 30 reuse min_t C[t, κ], as the paper does "
            "for its 60-step mission; the guarantee is stated for T = 30.",
            "",
        ]
    )
