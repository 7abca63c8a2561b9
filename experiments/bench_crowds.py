"""Benchmark: the crowds study's runs at scale (issue #28's 15-minute target) against the
warm-started CasADi + Ipopt closed loop, in one run on the same runs.

The work is the study's (``cpjax reproduce crowds``, its default config): random runs
across each scene's walkable area (:func:`cpjax.data.crowds.random_tasks`, the study's
seeds), the cached Trajectron++ forecasts, the leave-one-scene-out Bonferroni table and
the other four region policies, 85 mission steps, the SQP on the condensed backend with
the peers' 12-step receding horizon and the reach screen. Measured in the same run:

* ``sqp``: the study's own cell code (:meth:`CrowdsStudy.run_cell`) on ``--runs`` runs
  of each scene, every policy, ``--processes`` processes, for each ``--chunks`` size
  (runs per lock-step batch; the study's default is 100, split over the processes).
  Each size is warmed up first on other runs (compiles, worker start), and the compile
  share is reported apart. ``--solvers`` names the QP backends to time this way, each
  on the same runs (default the study's, "condensed"; "condensed_ipm" answers the QPs
  that need region slack in one batched interior point instead of PIQP one by one).
  With ``--processes 1`` each scene's time is split into the planner's parts
  (:data:`~cpjax.planning.timing.STEP_TIMES`). The seconds per run and policy, times the
  issue's 5 policies × 2000 runs × 3 scenes, give the projected wall time of the target.
* ``ipopt``: :class:`~cpjax.episodes.planners.ipopt.IpoptPlanner` with the same
  12-step receding horizon (each solve warm-started from the shifted plan and
  multipliers) on the first ``--ipopt`` runs of each scene, Bonferroni, in
  ``--processes`` processes, beside the SQP on exactly those runs in the same
  processes; the speed-up is the ratio of their wall times. Ipopt plans among every
  agent column (it has no reach screen), the way a user would run it.

Calibration is read from the study cache when present (it is timed apart). Writes
results/bench/crowds.json.

    python experiments/bench_crowds.py --data PATH/trajectronpp_forecasts
        [--runs 200] [--chunks 100,400] [--ipopt 4] [--processes 2]
        [--solvers condensed,condensed_ipm]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from cpjax.provenance import provenance, write_json
from cpjax.studies.base import Context, Laps
from cpjax.studies.cache import StudyCache
from cpjax.studies.config import CrowdsConfig
from cpjax.studies.crowds import CrowdsStudy
from cpjax.types import Status

ROOT = Path(__file__).resolve().parents[1]
#: the issue's work: 5 policies × 2000 runs × 3 scenes
TARGET_RUNS = 5 * 2000 * 3
TARGET_S = 15 * 60


def _same_runs(study, scene, data, cal, make_planner, n, processes):
    """The planner ``make_planner(mpc)`` (Bonferroni) on the first ``n`` at-scale runs
    of ``scene``, with the study's own robot config, episodes and predictions: the
    BatchResult and its wall time."""
    from cpjax.episodes.runner import run_episodes
    from cpjax.episodes.unicycle import pose_state

    tasks, mpc = study.cell_setup("scale", scene, data)
    ep = study.batch(scene, tasks[:n], data)
    preds = study.predictions(scene, ep, data)
    start = time.perf_counter()
    r = run_episodes(
        make_planner(mpc), None, cal.tables[scene], ep.agents, pose_state(ep.start), ep.goal,
        mode="closed", predictions=preds, solver=study.config.solver, processes=processes,
        policy=study._policy("bonferroni", scene, cal), chunk=max(1, -(-n // processes)),
    )  # fmt: skip
    return r, time.perf_counter() - start


def _summary(r) -> dict:
    """A run's outcomes, to read beside its time: usable plans (solved, the iteration
    cap met, an accepted real-time iteration), fallbacks, steps on region slack."""
    from cpjax.episodes.planners.base import SLACK_TOL

    usable = np.isin(r.status, [Status.SOLVED.value, Status.MAX_ITER.value, Status.RTI.value])
    return {
        "runs": int(r.x.shape[0]),
        "usable_fraction": float(np.mean(usable)),
        "fallback_fraction": float(np.mean(r.fallback)),
        "slack_step_fraction": float(np.mean(r.slack > SLACK_TOL)),
        "mean_cost": float(np.mean(r.cost)),
        "goal_reached": int(np.sum(r.goal_reached)),
    }


def _time_chunk(cfg, c, runs, scenes, data, cal, ctx, npol) -> dict:
    """The study's cells of ``cfg`` on ``runs`` runs per scene, warmed up first on
    other runs: wall seconds per scene and per run and policy, with the projection."""
    from cpjax.planning.timing import STEP_TIMES

    warm = CrowdsStudy(dataclasses.replace(cfg, episodes=min(c, runs), seed=99))
    t = time.perf_counter()
    for s in scenes:  # compiles every shape a scene's runs need, starts the workers
        warm.run_cell("scale", s, data, cal, ctx)
    warm_s = time.perf_counter() - t
    per = {}
    for s in scenes:
        t = time.perf_counter()
        with STEP_TIMES.recording() as parts:  # this process's share (processes = 1)
            out = CrowdsStudy(cfg).run_cell("scale", s, data, cal, ctx)
        per[s] = {"wall_s": time.perf_counter() - t, **_summary(out["bonferroni"][0])}
        if cfg.processes == 1:
            per[s]["parts_s"] = dict(parts)
        print(f"{cfg.solver} chunk {c} {s}: {per[s]['wall_s']:.1f} s", flush=True)
    total = sum(v["wall_s"] for v in per.values())
    rate = total / (runs * npol * len(scenes))
    print(
        f"{cfg.solver} chunk {c}: {rate:.4f} s per run and policy, "
        f"{rate * TARGET_RUNS / 60:.1f} min projected for {TARGET_RUNS} runs (target 15)",
        flush=True,
    )
    return {
        "solver": cfg.solver,
        "warmup_s": warm_s,
        "scenes": per,
        "wall_s": total,
        "s_per_run_policy": rate,
        "projected_target_s": rate * TARGET_RUNS,
        "projected_over_target": rate * TARGET_RUNS / TARGET_S,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="the trajectronpp_forecasts folder")
    ap.add_argument("--runs", type=int, default=200, help="runs per scene (each policy)")
    ap.add_argument("--chunks", default="100,400", help="runs per lock-step batch")
    ap.add_argument("--ipopt", type=int, default=4, help="runs per scene of the Ipopt loop")
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--scenes", default="eth,hotel,zara1")
    ap.add_argument("--solvers", default="condensed", help="QP backends, comma-separated")
    ap.add_argument("--cache", default=str(ROOT / "cache"))
    ap.add_argument("--out", default=str(ROOT / "results/bench/crowds.json"))
    args = ap.parse_args(argv)
    from cpjax.planning.backends import SOLVERS

    bad = [s for s in args.solvers.split(",") if s not in SOLVERS]
    if bad:
        ap.error(f"--solvers: {bad} are not QP backends; choose from {SOLVERS}")
    chunks = [int(c) for c in args.chunks.split(",")]
    scenes = tuple(args.scenes.split(","))
    P = args.processes
    wall0 = time.perf_counter()
    base = CrowdsConfig(forecasts=args.data, episodes=args.runs, processes=P)
    ctx = Context(Path("/nonexistent"), StudyCache(args.cache), Laps("bench", False), False)
    study = CrowdsStudy(base)
    data = study.data(ctx)
    t = time.perf_counter()
    cal = study.calibrate(None, data)
    cal_s = time.perf_counter() - t
    print(f"calibration {cal_s:.1f} s (read from the cache when kept)", flush=True)
    config = {**vars(args), "study": base.to_dict()}
    doc: dict = {"config": config, "calibration_s": cal_s}
    npol = len(base.policies)

    rows = {}
    for solver in args.solvers.split(","):
        for c in chunks:
            cfg = dataclasses.replace(base, chunk=c, solver=solver)
            key = str(c) if solver == base.solver else f"{solver}/{c}"
            rows[key] = _time_chunk(cfg, c, args.runs, scenes, data, cal, ctx, npol)
    doc["sqp"] = rows

    if args.ipopt > 0:
        from cpjax.episodes.planners.ipopt import IpoptPlanner

        def ipopt(mpc):
            return IpoptPlanner(mpc, horizon=base.plan_steps)

        same = {}
        for s in scenes:
            _same_runs(study, s, data, cal, ipopt, P, P)  # warm: builds, workers
            _same_runs(study, s, data, cal, study.planner, P, P)
            ri, wi = _same_runs(study, s, data, cal, ipopt, args.ipopt, P)
            rs, ws = _same_runs(study, s, data, cal, study.planner, args.ipopt, P)
            same[s] = {
                "ipopt": {"wall_s": wi, **_summary(ri)},
                "sqp": {"wall_s": ws, **_summary(rs)},
                "speedup": wi / ws,
                "cost_ratio_sqp_over_ipopt": float(np.median(rs.cost / ri.cost)),
            }
            print(f"ipopt {s}: {wi:.1f} s, sqp {ws:.1f} s, the same {args.ipopt} runs", flush=True)
        wi = sum(v["ipopt"]["wall_s"] for v in same.values())
        ws = sum(v["sqp"]["wall_s"] for v in same.values())
        doc["ipopt_closed_loop"] = {
            "scenes": same,
            "ipopt_s_per_run": wi / (args.ipopt * len(scenes)),
            "sqp_s_per_run": ws / (args.ipopt * len(scenes)),
            "speedup": wi / ws,
            "ipopt_projected_target_s": wi / (args.ipopt * len(scenes)) * TARGET_RUNS,
        }
        print(f"Ipopt loop {wi:.1f} s against the SQP's {ws:.1f} s: {wi / ws:.1f}x", flush=True)
    doc["wall_s"] = time.perf_counter() - wall0
    doc["provenance"] = provenance(config, base.seed, doc["wall_s"])
    write_json(Path(args.out), doc)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
