"""Benchmark: closed-loop episodes per second, lock-step batches against the serial loop.

Scenario-1 episodes (ORCA recordings, seed 0; the 2000 train recordings serve as test
episodes so that B = 2000 exists; the calibration split gives the table), the
scenario-1 planner (δ = 0.05, T = H = 20, slack 1e4, PIQP). Measured in one run:

* serial: the per-episode controller (``cpjax.episodes.closed_loop``, which is the runner with
  B = 1), one episode after another, on ``--serial`` episodes;
* batch: ``run_episodes`` for B = 100, 500, 2000 in one process and in two worker
  processes.

A warm-up batch compiles the JAX calls and starts the worker processes first; a batch
with a new size may still compile new padded shapes, which the ``compile_probe_s`` row
measures (a second run of B = 100). Writes results/bench/episodes.json.

    python experiments/bench_episodes.py [--sizes 100,500,2000] [--serial 40]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import ROOT, cached_orca  # noqa: E402

from cpjax.conformal import calibrate  # noqa: E402
from cpjax.episodes import (  # noqa: E402
    Predictions,
    closed_loop,  # noqa: E402
    run_episodes,
)
from cpjax.predictors import ConstantVelocity  # noqa: E402
from cpjax.provenance import provenance, write_json  # noqa: E402
from cpjax.reproduce.scenario1 import Scenario1Config  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,500,2000")
    ap.add_argument("--serial", type=int, default=40)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "results/bench/episodes.json"))
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    start = time.perf_counter()
    sc = Scenario1Config()
    cfg, solver = sc.mpc, sc.solver
    data, _ = cached_orca(4500, 0)
    pool, cal, _ = data.split([2000, 2000, 500], seed=0)
    predictor = ConstantVelocity()
    table = calibrate(predictor, cal, sc.delta, sc.T)
    x0, goal = np.array(sc.x0), np.array(sc.goal)
    B_max = max(sizes)
    episodes = pool.subset(np.arange(B_max))
    t = time.perf_counter()
    preds = Predictions.of(predictor, episodes, sc.T, sc.T)
    predict_s = time.perf_counter() - t

    def batch(B, processes):
        idx = np.arange(B)
        t = time.perf_counter()
        r = run_episodes(
            cfg,
            predictor,
            table,
            episodes.subset(idx),
            x0,
            goal,
            mode="closed",
            solver=solver,
            workers=1,
            processes=processes,
            predictions=preds.take(idx),
        )
        return time.perf_counter() - t, r

    # warm-up: compile, start the workers
    batch(16, 1)
    batch(16 * args.processes, args.processes)
    probe = [batch(100, 1)[0], batch(100, 1)[0]]
    # serial loop over single episodes
    serial_s = []
    for b in range(args.serial):
        t = time.perf_counter()
        closed_loop(
            cfg, predictor, table, episodes.pos[b], episodes.valid[b], episodes.t0, x0, goal
        )
        serial_s.append(time.perf_counter() - t)
    serial_rate = 1.0 / float(np.mean(serial_s))
    rows = []
    for B in sizes:
        for P in sorted({1, args.processes}):
            wall, r = batch(B, P)
            rows.append(
                {
                    "B": B,
                    "processes": P,
                    "wall_s": wall,
                    "episodes_per_s": B / wall,
                    "speedup_vs_serial": (B / wall) / serial_rate,
                    "mean_sqp_iterations": float(r.iterations.mean()),
                    "failed_solves": int(np.isin(r.status, ["infeasible", "solver_error"]).sum()),
                }
            )
            print(
                f"B={B} processes={P}: {wall:.1f} s, {B / wall:.1f} episodes/s "
                f"({rows[-1]['speedup_vs_serial']:.2f}x serial)",
                flush=True,
            )
    doc = {
        "benchmark": "closed-loop scenario-1 episodes: lock-step batch vs serial loop",
        "predictor": "constant_velocity",
        "solver": solver,
        "prediction_sweep_s": predict_s,
        "compile_probe_s": {"first_B100_after_warmup": probe[0], "second_B100": probe[1]},
        "serial": {
            "episodes": args.serial,
            "mean_s": float(np.mean(serial_s)),
            "episodes_per_s": serial_rate,
        },
        "batch": rows,
        "provenance": provenance(
            {
                "sizes": sizes,
                "serial": args.serial,
                "processes": args.processes,
                "mpc": sc.to_dict()["mpc"],
                "delta": sc.delta,
                "T": sc.T,
            },
            0,
            time.perf_counter() - start,
        ),
    }
    write_json(args.out, doc)
    print(f"serial: {serial_rate:.2f} episodes/s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
