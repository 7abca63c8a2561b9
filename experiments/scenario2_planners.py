"""Scenario 2 on the fast planner: the converged SQP (every step solved from rest, the
study's planner until issue #25) against ``MPCConfig.realtime``'s real-time iterations
and shared cold start, both with continuous-time safety, on the same 100 test episodes,
predictions and mission table. Per-episode cost ratios (the paper's J = Σ v²), QPs per
episode, slack, violations and goal rates; writes results/bench/scenario2_planners.json.

    python experiments/scenario2_planners.py
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    from cpjax.episodes import Predictions, run_episodes
    from cpjax.episodes.metrics import summarize
    from cpjax.provenance import provenance, write_json
    from cpjax.studies import Scenario2Study
    from cpjax.studies.base import Context, Laps
    from cpjax.studies.cache import StudyCache
    from cpjax.studies.config import Scenario2Config
    from cpjax.studies.scenario2 import mission_table

    start = time.perf_counter()
    cfg = Scenario2Config()
    study = Scenario2Study(cfg)
    ctx = Context(ROOT / "results" / "bench", StudyCache(ROOT / "cache"), Laps("s2", False), False)
    data = study.data(ctx)
    predictor, _ = study.predictor(data, ctx)
    _, mission = mission_table(cfg, study.calibrate(predictor, data).table)
    preds = Predictions.of(predictor, data.test, cfg.mission_steps, cfg.H)
    converged = dataclasses.replace(cfg.mpc, rti=False, shared_cold_start=False)
    planners = {
        "converged": converged,
        "fast": dataclasses.replace(converged, rti=True, shared_cold_start=True),
    }
    runs, rows = {}, {}
    for name, mpc in planners.items():
        t = time.perf_counter()
        r = run_episodes(
            mpc,
            predictor,
            mission,
            data.test,
            np.array(cfg.x0),
            np.array(cfg.goal),
            mode="closed",
            H=cfg.H,
            workers=1,
            processes=cfg.processes,
            predictions=preds,
            solver=cfg.solver,
        )
        m = summarize(r, mission)
        runs[name] = r
        rows[name] = {
            "wall_s": time.perf_counter() - t,
            "cost_mean": float(r.cost.mean()),
            "qps_per_episode": float(r.iterations.sum(axis=1).mean()),
            "violations": m.violations.count,
            "slack_episodes": m.episodes_with_slack.count,
            "fallback_episodes": m.episodes_with_fallback.count,
            "goal_reached": m.goal_reached.count,
            "episodes": m.episodes,
        }
        print(name, rows[name], flush=True)
    ratio = runs["fast"].cost / runs["converged"].cost
    rows["fast"]["cost_ratio_to_converged"] = {
        "median": float(np.median(ratio)),
        "mean": float(ratio.mean()),
        "p90": float(np.quantile(ratio, 0.9)),
        "max": float(ratio.max()),
        "above_1.01": int((ratio > 1.01).sum()),
    }
    print("fast / converged:", rows["fast"]["cost_ratio_to_converged"])
    doc = {
        "rows": rows,
        "provenance": provenance(
            {"scenario2": cfg.to_dict(), "planners": list(planners)},
            cfg.seed,
            time.perf_counter() - start,
        ),
    }
    write_json(ROOT / "results" / "bench" / "scenario2_planners.json", doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
