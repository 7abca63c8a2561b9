"""Benchmark: one 1000-episode closed-loop sweep cell on 1 and 2 Dask workers.

Scenario-1 episodes (ORCA recordings, seed 0; 1000 of the 2000 train recordings serve as
test episodes, the calibration split gives the table), the constant-velocity predictor,
δ = 0.05, T = H = 20, ε = 0.5 m, the studies' planner (``SOFT_REGION_PLANNER``), PIQP.
The cell runs through :func:`cpjax.studies.cells.run_sweep` as (cell × chunk) tasks,
each finished chunk saved and logged by the driver. Measured in one run:

* ``cold_start``: a fresh local cluster's start-up, and its first chunk on a cold worker
  (compiles every JAX program) with an empty persistent compilation cache and again on a
  fresh cluster whose workers read the filled cache; compile time = first chunk minus
  the same chunk on the warm worker;
* ``in_process``: the cell in the driver process, no executor (the same chunks), timed
  before any cluster exists (a Dask client's threads would share the driver's GIL);
* ``workers_1`` / ``workers_2``: the cell on warm clusters of 1 and 2 workers (each
  pinned to cores / workers cores), timed in turn; the speed-up is workers_1 /
  workers_2 wall time. Each configuration runs ``--repeats`` times, the best kept;
* ``driver_overhead_per_chunk_s``: on 1 worker, the driver's wall time minus the chunks'
  run times measured inside the worker, per chunk (scatter, scheduling, transfers), and
  the driver's own save + log of a chunk timed alone;
* ``ipopt_closed_loop``: the Ipopt planner's closed loop (``planners.IpoptPlanner``,
  serial, its solvers built before the timing) on the first ``--ipopt`` episodes of the
  same cell: the baseline a user would pick instead, per core.

Writes results/bench/scaling.json.

    python experiments/bench_scaling.py [--episodes 1000] [--chunk 125] [--ipopt 200]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cpjax.conformal.table import calibration_scores, table_from_scores
from cpjax.episodes import Predictions, run_episodes
from cpjax.episodes.executors import (
    WorkerSettings,
    chunks,
    configure_worker,
    dask_executor,
)
from cpjax.episodes.metrics import Metrics
from cpjax.episodes.planners.ipopt import IpoptPlanner
from cpjax.episodes.runner import ChunkSpec, SharedEpisodes, iter_chunks
from cpjax.episodes.sweep import SweepFiles, load_cell
from cpjax.io import append_jsonl
from cpjax.predictors import ConstantVelocity
from cpjax.provenance import provenance, write_json
from cpjax.studies.cache import StudyCache
from cpjax.studies.cells import run_sweep
from cpjax.studies.config import SOFT_REGION_PLANNER

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "cache"

DELTA, T = 0.05, 20
X0, GOAL = np.array([-5.0, 0.0, 0.0, 0.0]), np.array([5.0, 0.0])
CFG = dataclasses.replace(SOFT_REGION_PLANNER, max_iter=80, max_iter_warm=8)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--chunk", type=int, default=125)
    ap.add_argument("--ipopt", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "results/bench/scaling.json"))
    args = ap.parse_args(argv)
    start = time.perf_counter()
    data, _ = StudyCache(CACHE).orca(4500, 0)
    pool, cal, _ = data.split([2000, 2000, 500], seed=0)
    test = pool.subset(np.arange(args.episodes))
    predictor = ConstantVelocity()
    tmp = Path(tempfile.mkdtemp(prefix="cpjax-bench-scaling-"))
    cores = len(os.sched_getaffinity(0))

    def cell(name, executor=None, chunk=args.chunk, episodes=test):
        out = tmp / name / "cell.jsonl"
        t = time.perf_counter()
        row = run_sweep(
            CFG,
            predictor,
            cal,
            episodes,
            X0,
            GOAL,
            T=T,
            deltas=[DELTA],
            horizons=[T],
            out=out,
            solver="piqp",
            workers=1,
            executor=executor,
            chunk=chunk,
            progress=False,
        )[0]
        wall = time.perf_counter() - t
        return row, wall, out

    def describe(row, wall):
        m = Metrics.from_json(row["metrics"])
        return {
            "wall_s": wall,
            "episodes_per_s": m.episodes / wall,
            "violations": m.violations.count,
            "episodes_with_fallback": m.episodes_with_fallback.count,
            "mean_cost": m.cost.all.mean,
        }

    doc: dict = {
        "setup": {
            "episodes": args.episodes,
            "chunk": args.chunk,
            "chunks": -(-args.episodes // args.chunk),
            "delta": DELTA,
            "T": T,
            "H": T,
            "planner": "SOFT_REGION_PLANNER (MPCConfig.realtime, eps 0.5, slack rho 1e4)",
            "solver": "piqp",
            "predictor": "constant_velocity",
            "machine_cores": cores,
        }
    }
    small = test.subset(np.arange(8))
    # the driver compiles its own sweeps (calibration, predictions) and the in-process
    # planner first, so that the cold-start numbers below are the workers' alone
    cell("driver_warmup", None, chunk=8, episodes=small)
    print("cold start and compile ...", flush=True)
    cache_dir = tmp / "jax-cache"
    cold = {}
    for label in ("empty_cache", "filled_cache"):
        settings = WorkerSettings(threads=cores, compile_cache=str(cache_dir))
        t = time.perf_counter()
        with dask_executor(workers=1, settings=settings) as ex:
            started = time.perf_counter() - t
            info = ex.submit(configure_worker, settings).result()
            _, first, _ = cell(f"cold_{label}", ex, chunk=8, episodes=small)
            _, warm, _ = cell(f"warm_{label}", ex, chunk=8, episodes=small)
        files = sum(1 for _ in cache_dir.rglob("*") if _.is_file())
        cold[label] = {
            "cluster_start_s": started,
            "first_chunk_s": first,
            "same_chunk_warm_s": warm,
            "compile_s": first - warm,
            "cache_files_after": files,
            "worker_cores": list(info.cores),
        }
        print(label, cold[label], flush=True)
    doc["cold_start"] = {
        **cold,
        "compile_saved_by_cache_s": cold["empty_cache"]["compile_s"]
        - cold["filled_cache"]["compile_s"],
        "note": "8-episode chunk on one fresh worker (the driver warmed up first); "
        "compile = first chunk - the same chunk again on the now warm worker",
    }

    # the cell itself (predictions of the shared sweep are made in the driver: timed too)
    t = time.perf_counter()
    Predictions.of(predictor, test, T, T)
    doc["driver_prediction_sweep_s"] = time.perf_counter() - t
    cell("warmup_in_process", None, episodes=test.subset(np.arange(args.chunk)))
    walls: dict = {"in_process": [], 1: [], 2: []}
    loads: dict = {"in_process": [], 1: [], 2: []}  # 1-min load average before each
    results = {}

    def timed(key, ex, rep):
        print(f"{key} (repeat {rep}) ...", flush=True)
        load = os.getloadavg()[0]
        row, wall, out = cell(f"{key}_{rep}", ex)
        walls[key].append(wall)
        loads[key].append(load)
        if wall == min(walls[key]):
            results[key] = (row, wall, out)

    # in the driver first, before any Dask client's threads share its GIL; this
    # machine's timings vary by ±30 %, so each is repeated and the best wall time kept
    for rep in range(args.repeats):
        timed("in_process", None, rep)
    stack = contextlib.ExitStack()
    clusters, infos = {}, {}
    for n in (1, 2):
        settings = WorkerSettings.default(n)
        settings = dataclasses.replace(settings, compile_cache=str(cache_dir))
        ex = stack.enter_context(dask_executor(workers=n, settings=settings))
        infos[n] = [
            f.result() for f in [ex.submit(configure_worker, settings) for _ in range(4 * n)]
        ]
        cell(f"warmup_{n}", ex, chunk=args.chunk, episodes=test.subset(np.arange(args.chunk * n)))
        clusters[n] = ex
    with stack:
        for rep in range(args.repeats):  # the two clusters in turn
            for n in (1, 2):
                timed(n, clusters[n], rep)
        # what the executor adds per chunk: the chunks' own run times (measured in the
        # worker) against the driver's wall time, one worker, one chunk at a time
        scores, defined = calibration_scores(predictor, cal, T, T)
        table = table_from_scores(np.sort(np.asarray(scores), axis=0), DELTA, T, defined=defined)
        shared = SharedEpisodes.of(
            test,
            np.broadcast_to(X0, (test.num_recordings, 4)),
            np.broadcast_to(GOAL, (test.num_recordings, 2)),
            Predictions.of(predictor, test, T, T),
        )
        spec = ChunkSpec(CFG, table, "closed", T, 1, "piqp")
        tasks = [(spec, r) for r in chunks(test.num_recordings, args.chunk, None)]
        t = time.perf_counter()
        inside = sum(r.wall_s for _, r in iter_chunks(clusters[1], shared, tasks))
        outside = time.perf_counter() - t
    row0, wall0, out0 = results["in_process"]
    doc["in_process"] = {
        **describe(row0, wall0),
        "wall_s_all": walls["in_process"],
        "loadavg_before": loads["in_process"],
    }
    for n in (1, 2):
        row, wall, _ = results[n]
        cores_by_pid = {i.pid: list(i.cores) for i in infos[n]}
        doc[f"workers_{n}"] = {
            **describe(row, wall),
            "wall_s_all": walls[n],
            "loadavg_before": loads[n],
            "worker_cores": sorted(cores_by_pid.values()),
        }
        print(doc[f"workers_{n}"], flush=True)
    w1, w2 = results[1][1], results[2][1]
    doc["speedup_2_vs_1_workers"] = w1 / w2
    doc["speedup_goal"] = 1.8
    doc["speedup_2_workers_vs_in_process"] = wall0 / w2
    # the same episodes, whichever executor ran them
    a = load_cell(SweepFiles(out0).cell(row0["cell_id"]))[0]
    for n in (1, 2):
        b = load_cell(SweepFiles(results[n][2]).cell(results[n][0]["cell_id"]))[0]
        doc[f"workers_{n}"]["max_abs_x_difference_vs_in_process"] = float(np.abs(a.x - b.x).max())
        doc[f"workers_{n}"]["same_statuses_as_in_process"] = bool((a.status == b.status).all())
    n_chunks = len(tasks)
    part = a.take(np.arange(args.chunk))
    t = time.perf_counter()
    part.save_npz(tmp / "one_chunk.npz")
    append_jsonl(tmp / "one_chunk.jsonl", {"cell_id": "x", "start": 0, "stop": args.chunk})
    doc["driver_overhead_per_chunk_s"] = {
        "executor": (outside - inside) / n_chunks,
        "save_and_log": time.perf_counter() - t,
        "chunk_run_s_mean": inside / n_chunks,
        "in_process_wall_per_chunk_s": wall0 / n_chunks,
        "note": "executor: (driver wall - the chunks' run times in the worker) / chunks, one "
        "worker (scatter, scheduling, transfer of results); save_and_log: the driver "
        "writing one chunk's npz and its log line",
    }

    print("ipopt ...", flush=True)
    sub = test.subset(np.arange(args.ipopt))
    preds = Predictions.of(predictor, sub, T, T)
    ipopt_planner = IpoptPlanner(CFG)
    ipopt_planner.solvers.build(T, T, sub.num_agents)  # built outside the timing
    t = time.perf_counter()
    ip = run_episodes(ipopt_planner, None, table, sub, X0, GOAL, predictions=preds)
    ip_wall = time.perf_counter() - t
    doc["ipopt_closed_loop"] = {
        "episodes": args.ipopt,
        "processes": 1,
        "wall_s": ip_wall,
        "episodes_per_s": args.ipopt / ip_wall,
        "violations": int(ip.violated.sum()),
        "note": "serial, CasADi nlpsol built before the timing (bench_episodes measures "
        "2 processes at about twice this)",
    }
    ip_rate = doc["ipopt_closed_loop"]["episodes_per_s"]
    doc["speedup_1_worker_vs_ipopt_serial"] = doc["workers_1"]["episodes_per_s"] / ip_rate
    doc["speedup_2_workers_vs_ipopt_serial"] = doc["workers_2"]["episodes_per_s"] / ip_rate
    print(doc["ipopt_closed_loop"], flush=True)
    doc["provenance"] = provenance(vars(args), 0, time.perf_counter() - start)
    write_json(args.out, doc)
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"speed-up 2 vs 1 workers: {w1 / w2:.2f} (goal 1.8); wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
