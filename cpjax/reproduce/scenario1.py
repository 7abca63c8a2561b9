"""The paper's scenario 1, end to end: ORCA data, a trained predictor, conformal regions
at δ = 0.05 over T = 20, and open- and closed-loop MPC on every test episode.

The robot (the kinematic bicycle, Δ = 1/8 s) starts at rest at (−5, 0) heading +x and
must end within 0.25 m of (5, 0) after T = 20 steps, crossing the circle-crossing scene
(radius 4 m, 3 pedestrians) while keeping ‖p_τ − Ŷ_{τ|t,j}‖ ≥ ε + C_{τ|t}. The paper
does not print the robot's start and goal; these give a J of the paper's size.

The safety distance is ε = 0.5 m (:data:`cpjax.episodes.safety.SAFETY_DISTANCE`: ORCA's
pedestrian radius 0.3 m plus the robot's 0.2 m, the paper's own example c = ‖x − y‖ − 0.5),
used by the planner and by the violation metric alike. The paper's figure uses ε = 0,
where c is a distance and can never be negative; that run is repeated (``paper_eps0``)
only to compare J with the paper, and its violation column reads "not measurable at
ε = 0". Data and checkpoints are cached under ``cache_dir`` and rebuilt when missing;
results go to ``out``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from cpjax import configfile
from cpjax.bodies import SAFETY_DISTANCE
from cpjax.io import atomic_write_text
from cpjax.planning.config import MPCConfig
from cpjax.reproduce.common import Laps, cache_key, data_digest, folders

log = logging.getLogger(__name__)

PAPER = {
    "coverage_t0": "498/500",
    "cost_open_loop": 414.0,
    "cost_closed_loop": 367.1,
    "delta": 0.05,
    "data": "4500 ORCA recordings (TrajNet++), 2000/2000/500",
    "solver": "CasADi + Ipopt",
}


@dataclasses.dataclass(frozen=True)
class Scenario1Config:
    """Settings of the reproduction (defaults: the paper's full run).

    Attributes:
      recordings, split: ORCA recordings and the train/cal/test split sizes.
      predictor: "social_lstm", "lstm" or "cv" (constant velocity, no training).
      epochs: training epochs (early stopping on a validation part of the train split).
      delta, T: failure probability and mission length (δ̄ = δ/T per region).
      x0, goal: robot start state (x, y, θ, v) and goal position.
      mpc: the planner, with ε = SAFETY_DISTANCE (0.5 m). Slack on the regions with a
        large penalty keeps the closed loop recursively feasible (a re-prediction can
        put p_{t+1}, which u_t cannot move, inside a region); solves that use slack are
        counted in the metrics. Cold solves (the open loop, the closed loop's first
        step) get up to 80 SQP iterations (from rest they need ~50 to converge; at 30
        two thirds stopped early, 5 % costlier), warm re-solves 8.
      solver: QP backend ("piqp" or "osqp"). workers: QP threads (they overlap OSQP
        solves; PIQP holds the GIL). processes: worker processes the batch is split over.
      seed: data, split and training seed. figure_episode: the test episode drawn in
        Fig. 3 and the GIF.
      paper_eps0: also run both controllers at the paper's ε = 0, for the cost
        comparison with the paper only (violations cannot be measured there).
    """

    recordings: int = 4500
    split: tuple[int, int, int] = (2000, 2000, 500)
    predictor: str = "social_lstm"
    epochs: int = 30
    delta: float = 0.05
    T: int = 20
    x0: tuple[float, float, float, float] = (-5.0, 0.0, 0.0, 0.0)
    goal: tuple[float, float] = (5.0, 0.0)
    mpc: MPCConfig = MPCConfig(
        eps=SAFETY_DISTANCE, slack=True, rho=1e4, max_iter=80, max_iter_warm=8
    )
    solver: str = "piqp"
    workers: int = 1
    processes: int = 2
    seed: int = 0
    figure_episode: int = 0
    paper_eps0: bool = True

    @classmethod
    def quick(cls) -> Scenario1Config:
        """A reduced run (< 5 minutes on 2 CPU cores): 1200 recordings split 400/600/200,
        a plain LSTM trained for 6 epochs. K = 600 calibration recordings still give
        finite regions (p = ⌈601 · 0.9975⌉ = 600 ≤ K)."""
        return cls(recordings=1200, split=(400, 600, 200), predictor="lstm", epochs=6)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["mpc"] = dataclasses.asdict(self.mpc)
        return d

    @classmethod
    def make(cls, quick: bool = False, test_episodes: int | None = None) -> Scenario1Config:
        """The full or quick run, optionally with another number of test episodes (more
        recordings are simulated when the split needs them)."""
        cfg = cls.quick() if quick else cls()
        return cls.with_test_episodes(cfg, test_episodes) if test_episodes else cfg

    @staticmethod
    def with_test_episodes(cfg: Scenario1Config, test_episodes: int) -> Scenario1Config:
        """``cfg`` with another number of test episodes (more recordings are simulated
        when the split needs them)."""
        s = cfg.split
        return dataclasses.replace(
            cfg,
            split=(s[0], s[1], test_episodes),
            recordings=max(cfg.recordings, s[0] + s[1] + test_episodes),
        )


def load_data(cfg: Scenario1Config, cache_dir: Path, progress: bool = True):
    """The ORCA recordings (cached) and their train/cal/test split."""
    from cpjax.data import Trajectories
    from cpjax.sim.circle_crossing import CircleCrossingConfig, generate_circle_crossing

    sim = CircleCrossingConfig(T=cfg.T)
    path = cache_dir / f"orca_{cfg.recordings}_{cfg.seed}_{cache_key(sim.to_dict())}.npz"
    if path.exists():
        traj = Trajectories.load(path)
    else:
        traj, _ = generate_circle_crossing(cfg.recordings, cfg.seed, sim, progress=progress)
        traj.save(path)
    return traj.split(list(cfg.split), seed=cfg.seed)


def load_predictor(cfg: Scenario1Config, train_set, cache_dir: Path, progress: bool = True):
    """The predictor: constant velocity, or an LSTM trained on the train split (the
    checkpoint is cached by data, model, epochs and seed). Returns (predictor, info)."""
    from cpjax.predictors import ConstantVelocity
    from cpjax.predictors import checkpoint as ckpt
    from cpjax.predictors.train import TrainConfig, train

    if cfg.predictor == "cv":
        return ConstantVelocity(), {"name": "constant_velocity"}
    if cfg.predictor not in ("lstm", "social_lstm"):
        raise ValueError(f"predictor must be cv, lstm or social_lstm; got {cfg.predictor!r}.")
    tcfg = TrainConfig(epochs=cfg.epochs, seed=cfg.seed)
    # keyed by the training data's content too: regenerated data retrain the model
    key = cache_key(
        [
            cfg.recordings,
            list(cfg.split),
            cfg.seed,
            cfg.predictor,
            tcfg.to_dict(),
            data_digest(train_set),
        ]
    )
    d = cache_dir / "models" / f"scenario1_{cfg.predictor}_{key}"
    if (d / "predictor.json").exists():
        pred = ckpt.load(d)
        log = pred.checkpoint_meta["extra"]["train_log"]
        return pred, {"name": cfg.predictor, "train_log": log, "cached_checkpoint": True}
    pred, log = train(train_set, cfg.predictor, config=tcfg, progress=progress)
    ckpt.save(pred, d, {"train_log": log.to_dict(), "train_config": tcfg.to_dict()})
    return pred, {"name": cfg.predictor, "train_log": log.to_dict(), "cached_checkpoint": False}


def run(
    cfg: Scenario1Config,
    out: str | Path,
    cache_dir: str | Path = "cache",
    progress: bool = True,
    figures: bool = True,
) -> dict[str, Any]:
    """Run the reproduction; write metrics.json, table.md and the figures to ``out``."""
    from cpjax.conformal import calibration_scores, min_calibration_size, table_from_scores
    from cpjax.episodes import Predictions, run_episodes
    from cpjax.episodes.metrics import summarize, table_rows
    from cpjax.provenance import provenance, write_json

    start = time.perf_counter()
    out, cache_dir = folders(out, cache_dir)
    laps = Laps("scenario1", progress)
    with laps("data"):
        train_set, cal, test = load_data(cfg, cache_dir, progress)
    with laps("predictor"):
        predictor, pinfo = load_predictor(cfg, train_set, cache_dir, progress)
    with laps("calibration_and_predictions"):
        # one sweep of the calibration set: the table, and the scores Fig. 2 shows
        cal_scores, defined = calibration_scores(predictor, cal, cfg.T, cfg.T)
        cal_scores = np.asarray(cal_scores)
        table = table_from_scores(cal_scores, cfg.delta, cfg.T, defined=defined)
        preds = Predictions.of(predictor, test, cfg.T, cfg.T)
    x0, goal = np.array(cfg.x0), np.array(cfg.goal)
    results, metrics = {}, {}
    runs = [(mode, mode, cfg.mpc) for mode in ("open", "closed")]
    if cfg.paper_eps0:  # the paper's ε = 0, for its cost comparison only
        eps0 = dataclasses.replace(cfg.mpc, eps=0.0)
        runs += [(f"{m}_eps0", m, eps0) for m in ("open", "closed")]
    for key, mode, mpc in runs:
        with laps(f"{key}_loop"):
            r = run_episodes(
                mpc,
                predictor,
                table,
                test,
                x0,
                goal,
                mode=mode,
                workers=cfg.workers,
                processes=cfg.processes,
                predictions=preds,
                solver=cfg.solver,
                progress=progress,
            )
        results[key], metrics[key] = r, summarize(r, table)
        if progress:
            log.info("[scenario1] %s loop: %s", key, metrics[key]["verdict_line"])
    if figures:
        from cpjax.reproduce import figures as figs

        with laps("figures"):
            # Fig. 2's lines: C for several T (only those the calibration set can make
            # finite: K ≥ min_calibration_size(δ, T))
            K = cal_scores.shape[0]
            C_by_T = {
                T_: table_from_scores(cal_scores, cfg.delta, T_, defined=defined).C.tolist()
                for T_ in (1, 5, 10, 20)
                if K >= min_calibration_size(cfg.delta, T_)
            }
            # the paper's Fig. 2 cells (t = 10, τ = 15, 18); short missions: their middle
            ft, taus = (10, (15, 18)) if cfg.T >= 18 else (cfg.T // 2, (cfg.T // 2 + 1, cfg.T))
            figs.score_histograms(cal_scores, C_by_T, out / "fig2_scores.png", ft, taus, cfg.mpc.dt)
            e = cfg.figure_episode
            g = (cfg.T, cfg.goal, cfg.mpc.r_goal)
            shown = {m: results[m] for m in ("open", "closed")}
            figs.snapshots(*g, test, preds, table, shown, e, out / "fig3_snapshots.png")
            figs.animation(*g, test, preds, table, results["closed"], e, out / "episode.gif")
    wall = time.perf_counter() - start
    doc = {
        "scenario": "scenario1",
        "paper": PAPER,
        "predictor": pinfo,
        "table": table.to_dict(),
        "metrics": metrics,
        "timings_s": laps.timings,
        "provenance": provenance(cfg.to_dict(), cfg.seed, wall),
    }
    write_json(out / "metrics.json", doc)
    atomic_write_text(out / "config.toml", configfile.dumps(cfg))  # --config reruns it
    atomic_write_text(out / "table.md", _table_md(cfg, metrics, pinfo, table_rows(metrics), wall))
    return doc


def _table_md(cfg, m, pinfo, rows, wall) -> str:
    from cpjax.episodes.metrics import fmt_rate, guarantee_text, verdict_md

    o, c = m["open"], m["closed"]
    cov = c["coverage"]["joint_t0"]
    one = c["coverage"]["one_step"]
    eps = cfg.mpc.eps
    paper_cost = {k: m.get(f"{k}_eps0", m[k])["cost"]["all"]["mean"] for k in ("open", "closed")}
    cost_note = "ε = 0, as the paper" if cfg.paper_eps0 else f"ε = {eps:g}"
    lines = [
        "# Scenario 1: ours beside the paper",
        "",
        f"Predictor: {pinfo['name']}; δ = {cfg.delta}, T = {cfg.T}, "
        f"{cfg.split[0]}/{cfg.split[1]}/{cfg.split[2]} recordings (train/cal/test), "
        f"QP solver {cfg.solver}; safety distance ε = {eps:g} m (pedestrian 0.3 m + robot "
        f"0.2 m); wall time {wall:.0f} s.",
        "",
        "| quantity | paper | cpjax |",
        "|---|---|---|",
        f"| test recordings inside all C_τ\\|0 | {PAPER['coverage_t0']} | "
        f"{cov['covered']}/{cov['total']} ({guarantee_text(cov['guaranteed'])}) |",
        f"| test recordings inside all one-step C_t+1\\|t (Theorem 3's event) | — | "
        f"{one['covered']}/{one['total']} [{one['ci95'][0]:.3f}, {one['ci95'][1]:.3f}] "
        f"({guarantee_text(one['guaranteed'])}) |",
        f"| mean cost J, open loop ({cost_note}) | {PAPER['cost_open_loop']} | "
        f"{paper_cost['open']:.1f} |",
        f"| mean cost J, closed loop ({cost_note}) | {PAPER['cost_closed_loop']} | "
        f"{paper_cost['closed']:.1f} |",
        f"| runs with a violation at ε = {eps:g}, open loop (95 % CI) | — | "
        f"{fmt_rate(o['violations'])} (bound δ = {cfg.delta}) |",
        f"| runs with a violation at ε = {eps:g}, closed loop (95 % CI) | — | "
        f"{fmt_rate(c['violations'])} (bound δ = {cfg.delta}) |",
        f"| verdict, open / closed loop | — | {o['verdict']['value']} / {c['verdict']['value']} |",
        "",
        "Violations count the continuous margin (the robot and the pedestrians moving "
        "linearly between samples); “at samples” counts τ = 1..T only. Costs are the "
        "paper's J = Σ v² averaged over all episodes (the headline); the mean over the "
        "episodes that reached the goal is beside it. At ε = 0 the margin is a distance, "
        "so violations are not measurable there.",
        "",
        *rows,
        "",
        *verdict_md("Open loop", o),
        "",
        *verdict_md("Closed loop", c),
        "",
        "Why the numbers differ from the paper's: the recordings are ours (cpjax's ORCA "
        "port of TrajNet++'s circle crossing; the authors' scenes are not public), the "
        "robot's start and goal are not given in the paper (ours: (−5, 0) at rest to "
        "(5, 0), 10 m in 2.5 s), the solver is SQP on sparse QPs instead of Ipopt, and the "
        "planner carries an L1 slack (penalty 1e4) on the regions for recursive "
        "feasibility; the episodes that applied a plan with slack are counted above and "
        "keep the verdict from HELD, since the theorems assume none.",
        "",
    ]
    return "\n".join(lines)
