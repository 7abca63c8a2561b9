"""Dense crowds: scenario 1's closed loop among 3, 6 and 12 ORCA pedestrians, with the
constant-velocity predictor calibrated on 600 recordings of the same density (δ = 0.05,
T = 20), the studies' planner (continuous-time safety, the slack rescue) and its
sample-time ablation, 100 test episodes a density. What breaks when the crowd grows:
violations (between samples and at them), slack episodes and whether Ipopt (hard
regions) finds a slack-free plan for them, fallbacks, coverage of Theorem 3's event.
Writes results/bench/dense_crowds.json (recordings cached in cache/).

    python experiments/dense_crowds.py [--episodes 100] [--densities 3,6,12]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    import cpjax
    from cpjax.episodes import Predictions, run_episodes
    from cpjax.episodes.metrics import summarize
    from cpjax.episodes.slack_check import slack_split
    from cpjax.provenance import provenance, write_json
    from cpjax.sim.circle_crossing import CircleCrossingConfig, generate_circle_crossing
    from cpjax.studies.cache import StudyCache, cache_key
    from cpjax.studies.config import Scenario1Config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--densities", default="3,6,12")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    s1 = Scenario1Config()
    cache = StudyCache(ROOT / "cache")
    x0, goal = np.array(s1.x0), np.array(s1.goal)
    rows = []
    for n in [int(v) for v in args.densities.split(",")]:
        sim = dataclasses.replace(CircleCrossingConfig(T=s1.T), num_agents=n)
        num = 600 + args.episodes
        name = f"orca_dense_{num}_7_{cache_key(sim.to_dict())}"
        traj = cache.trajectories(
            name, lambda sim=sim, num=num: generate_circle_crossing(num, 7, sim)[0]
        )
        cal, test = traj.split([600, args.episodes], seed=7)
        predictor = cpjax.ConstantVelocity()
        table = cpjax.calibrate(predictor, cal, delta=s1.delta, T=s1.T)
        preds = Predictions.of(predictor, test, s1.T, s1.T)
        for planner, mpc in (
            ("continuous", s1.mpc),
            ("samples", dataclasses.replace(s1.mpc, safety="samples")),
        ):
            t = time.perf_counter()
            r = run_episodes(
                mpc,
                None,
                table,
                test,
                x0,
                goal,
                mode="closed",
                predictions=preds,
                solver=s1.solver,
                processes=s1.processes,
            )
            m = summarize(r, table)
            row = {
                "pedestrians": n,
                "planner": planner,
                "episodes": m.episodes,
                "violations": m.violations.count,
                "violations_at_samples": m.violations_at_samples.count,
                "slack_episodes": m.episodes_with_slack.count,
                "slack_check": slack_split(mpc, r, test, preds, goal, limit=30),
                "fallback_episodes": m.episodes_with_fallback.count,
                "coverage_event": m.coverage_event.count,
                "coverage_guaranteed": m.coverage_event.guaranteed,
                "goal_reached": m.goal_reached.count,
                "cost_mean": m.cost.all.mean,
                "verdict": m.verdict.text,
                "wall_s": time.perf_counter() - t,
            }
            rows.append(row)
            print({k: v for k, v in row.items() if k != "slack_check"}, flush=True)
    doc = {
        "rows": rows,
        "provenance": provenance(
            {"episodes": args.episodes, "densities": args.densities, "calibration": 600},
            7,
            time.perf_counter() - start,
        ),
    }
    write_json(ROOT / "results" / "bench" / "dense_crowds.json", doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
