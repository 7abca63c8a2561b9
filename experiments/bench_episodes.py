"""Benchmark: closed- and open-loop episodes per second of the batch planner against the
planner it replaces and the CasADi + Ipopt closed loop, in one run on the same episodes.

Scenario-1 episodes (ORCA recordings, seed 0; the 2000 train recordings serve as test
episodes so that B = 2000 exists; the calibration split gives the table), the
constant-velocity predictor, δ = 0.05, T = H = 20, ε = 0.5 m, region slack priced at
ρ = 1e4, continuous-time safety. Measured in the same run:

* ``batch`` (issue #26): ``MPCConfig.realtime`` on the condensed backend, so the SQP of
  every episode runs batched on arrays (planning/sqp/batch.py) and each round's QPs are
  condensed in one pass and solved by DAQP (the sparse PIQP where a QP needs slack);
* ``current``: the same planner as issue #16 left it: one SQP generator per episode in
  lock-step, the sparse QPs solved one by one by PIQP;
* each for B = 100, 500, 2000 in 1 and 2 processes, and its serial loop (the runner with
  B = 1, one episode after another);
* ``converged``: the SQP with ``rti=False`` (every step's SQP run to convergence) on the
  sparse reference path, the reference for the cost of the real-time iterations;
* ``ipopt_closed_loop``: the Ipopt planner (``planners.IpoptPlanner``), CasADi + Ipopt on
  the same NLP (soft regions with L1 slack, the continuous-time constraint in its exact
  separating-direction form), warm-started from the shifted plan, serial and in 2
  processes (the runner's kept pool), on the first ``--ipopt`` episodes;
* the per-step time split of each path (B = max size, one process): the rollouts and
  their judging, linearisation and curvature, QP assembly, condensing, the QP solver's
  own calls, the sparse fallback, and the Python around them (cpjax.planning.timing);
* the open loop of both paths;
* the sample-time problem (``safety="samples"``, the paper's planner, the problem the
  earlier benchmarks timed), batch path against the Ipopt closed loop on it, so the
  speed-up over Ipopt can be read on both problems.

Per-episode cost agreement is the ratio of each episode's paper cost J = Σ v² to the
reference's on the same episode. Warm-ups compile the JAX calls and start the worker
processes first; compile time is reported separately. Writes results/bench/episodes.json.

    python experiments/bench_episodes.py [--sizes 100,500,2000] [--ipopt 60]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from cpjax.conformal import calibrate
from cpjax.episodes import Predictions, closed_loop, run_episodes
from cpjax.episodes.metrics import summarize
from cpjax.episodes.planners.ipopt import IpoptPlanner
from cpjax.planning import MPCConfig
from cpjax.planning.sqp.model import MODELS
from cpjax.planning.timing import STEP_TIMES
from cpjax.predictors import ConstantVelocity
from cpjax.provenance import provenance, write_json
from cpjax.studies.cache import StudyCache

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "cache"

DELTA, T = 0.05, 20
X0, GOAL = np.array([-5.0, 0.0, 0.0, 0.0]), np.array([5.0, 0.0])
SHARED = dict(eps=0.5, slack=True, rho=1e4, max_iter=80, max_iter_warm=8)
FAST = MPCConfig.realtime(**SHARED)
CONVERGED = dataclasses.replace(FAST, rti=False)
#: the two paths of the fast planner: (name, QP solver)
PATHS = (("batch", "condensed"), ("current", "piqp"))


def ratio_stats(a: np.ndarray, ref: np.ndarray) -> dict:
    """Per-episode cost ratios a / ref: median, mean, max, and the share above 1.01."""
    r = np.asarray(a) / np.asarray(ref)
    return {
        "episodes": int(r.size),
        "median": float(np.median(r)),
        "mean": float(np.mean(r)),
        "max": float(np.max(r)),
        "min": float(np.min(r)),
        "share_above_1.01": float(np.mean(r > 1.01)),
    }


def describe(r, table, wall: float) -> dict:
    """Speed, work and outcome of one run of B episodes."""
    m = summarize(r, table)
    solves = r.status.size
    failed = int(r.failed_solves.sum())
    return {
        "B": r.B,
        "wall_s": wall,
        "episodes_per_s": r.B / wall,
        "qps_per_episode": float(r.iterations.sum(axis=1).mean()),
        "first_step_qps": float(r.iterations[:, 0].mean()),
        "warm_step_qps": float(r.iterations[:, 1:].mean()) if r.iterations.shape[1] > 1 else None,
        "statuses": dict(
            zip(*(a.tolist() for a in np.unique(r.status, return_counts=True)), strict=True)
        ),
        "failed_solves": failed,
        "failed_per_1000_solves": 1000.0 * failed / solves,
        "episodes_with_fallback": int(r.failed.sum()),
        "violations": m.violations.to_json(),
        "violations_at_samples": m.violations_at_samples.to_json(),
        "goal_reached": int(r.goal_reached.sum()),
        "mean_cost": float(r.cost.mean()),
    }


def step_split(parts: dict, wall: float, episode_steps: int) -> dict:
    """Milliseconds per episode-step of each timed part, the rest of the wall time (the
    Python around them, ``glue``), and the time outside the QP solver."""
    ms = {k: 1e3 * v / episode_steps for k, v in parts.items()}
    total = 1e3 * wall / episode_steps
    ms["glue"] = total - sum(ms.values())
    ms["total"] = total
    ms["outside_qp_solver"] = total - sum(
        ms.get(k, 0.0) for k in ("qp_solver", "qp_fallback", "qp_elastic")
    )
    return ms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,500,2000")
    ap.add_argument("--serial", type=int, default=40)
    ap.add_argument("--ipopt", type=int, default=60, help="episodes of the serial Ipopt loop")
    ap.add_argument("--reference", type=int, default=500, help="episodes of the converged loop")
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "results/bench/episodes.json"))
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    P = args.processes
    start = time.perf_counter()
    data, _ = StudyCache(CACHE).orca(4500, 0)
    pool, cal, _ = data.split([2000, 2000, 500], seed=0)
    predictor = ConstantVelocity()
    table = calibrate(predictor, cal, DELTA, T)
    B_max = max(sizes + [args.reference, P * args.ipopt, 100])
    episodes = pool.subset(np.arange(B_max))
    t = time.perf_counter()
    preds = Predictions.of(predictor, episodes, T, T)
    predict_s = time.perf_counter() - t

    def run(cfg, B, processes=1, mode="closed", solver="condensed"):
        idx = np.arange(B)
        t = time.perf_counter()
        r = run_episodes(
            cfg,
            predictor,
            table,
            episodes.subset(idx),
            X0,
            GOAL,
            mode=mode,
            solver=solver,
            workers=1,
            processes=processes,
            predictions=preds.take(idx),
        )
        return r, time.perf_counter() - t

    samples = dataclasses.replace(FAST, safety="samples")
    ipopt_planners = {}
    for c in (FAST, samples):  # the NLPs built outside the timing
        ipopt_planners[c.safety] = IpoptPlanner(c)
        ipopt_planners[c.safety].solvers.build(T, T, episodes.num_agents)

    def ipopt(B, processes=1, cfg=FAST):
        idx = np.arange(B)
        t = time.perf_counter()
        r = run_episodes(
            ipopt_planners[cfg.safety],
            None,
            table,
            episodes.subset(idx),
            X0,
            GOAL,
            predictions=preds.take(idx),
            processes=processes,
        )
        return r, time.perf_counter() - t

    def log(name, d):
        print(
            f"{name}: B={d['B']} {d['episodes_per_s']:.1f} episodes/s, "
            f"{d['qps_per_episode']:.1f} QPs/episode, {d['failed_solves']} failed solves",
            flush=True,
        )

    # compile: a cold first batch in this process, then warm-ups of every size and path
    # in every process count (the worker processes compile their own), so the timed runs
    # below run compiled code
    t = time.perf_counter()
    run(FAST, 100)
    compile_run_s = time.perf_counter() - t
    compiles_after_first = MODELS.compiles
    t = time.perf_counter()
    run(FAST, 100)
    warm_run_s = time.perf_counter() - t
    first_pass = {}
    for name, solver in PATHS:
        for B in sizes:
            for p in sorted({1, P}):
                first_pass[f"{name}_B{B}_{p}p"] = run(FAST, B, p, solver=solver)[1]
    ipopt(4)
    # a pool of Ipopt workers is started inside each call: its start (spawn, imports, the
    # NLPs built) is measured on a tiny run and taken off the timed run's wall time
    ipopt_start_s = ipopt(P, P)[1]
    doc: dict = {
        "benchmark": "scenario-1 episodes: batch planner vs current planner vs CasADi + Ipopt",
        "predictor": "constant_velocity",
        "paths": {name: solver for name, solver in PATHS},
        "prediction_sweep_s": predict_s,
        "compile": {
            "first_B100_run_s": compile_run_s,
            "second_B100_run_s": warm_run_s,
            "compile_s": compile_run_s - warm_run_s,
            "xla_programs": compiles_after_first,
            "first_pass_wall_s": first_pass,
        },
    }
    rows: dict[str, list] = {}
    runs = {}
    for name, solver in PATHS:
        rows[name] = []
        for B in sizes:
            for p in sorted({1, P}):
                r, wall = run(FAST, B, p, solver=solver)
                d = {"processes": p, **describe(r, table, wall)}
                rows[name].append(d)
                runs[(name, B, p)] = r
                log(f"{name}, {p} process(es)", d)
    doc["closed_loop"] = rows
    # the per-step time split, B = max size, one process (the timers are this process's)
    Bs = max(sizes)
    doc["step_split_ms"] = {}
    for name, solver in PATHS:
        with STEP_TIMES.recording() as parts:
            r, wall = run(FAST, Bs, 1, solver=solver)
            split = step_split(dict(parts), wall, r.B * T)
        doc["step_split_ms"][name] = {"B": Bs, "processes": 1, **split}
        print(f"split {name}: " + ", ".join(f"{k} {v:.3f}" for k, v in split.items()), flush=True)

    # the serial loop (the runner with B = 1, one episode after another), per path
    def one(b, solver):
        pos, valid = episodes.pos[b], episodes.valid[b]
        closed_loop(FAST, predictor, table, pos, valid, episodes.t0, X0, GOAL, solver=solver)

    doc["serial"] = {}
    for name, solver in PATHS:
        for b in range(3):  # B = 1 shapes compiled
            one(b, solver)
        serial_s = []
        for b in range(args.serial):
            t = time.perf_counter()
            one(b, solver)
            serial_s.append(time.perf_counter() - t)
        rate = 1.0 / float(np.mean(serial_s))
        doc["serial"][name] = {"episodes": args.serial, "episodes_per_s": rate}
        print(f"serial {name}: {rate:.2f} episodes/s", flush=True)
    # the converged reference on the first episodes (the sparse reference path)
    R = args.reference
    conv, wall = run(CONVERGED, R, P, solver="piqp")
    doc["converged"] = {"processes": P, "solver": "piqp", **describe(conv, table, wall)}
    log("converged", doc["converged"])
    # the Ipopt closed loop, serial and in P processes
    ip1, wall1 = ipopt(args.ipopt)
    ipP, wallP = ipopt(P * args.ipopt, P)
    ipP_row = describe(ipP, table, max(wallP - ipopt_start_s, 1e-9))
    ipP_row["wall_with_worker_start_s"] = wallP
    ipP_row["worker_start_s"] = ipopt_start_s
    doc["ipopt_closed_loop"] = {
        "serial": describe(ip1, table, wall1),
        f"{P}_processes": ipP_row,
        "rates": "episodes_per_s of the process run excludes the pool's start (worker_start_s)",
        "formulation": "CasADi Opti + Ipopt: the same NLP (bicycle equalities, soft regions "
        "with L1 slack at rho, each interval kept by its exact separating-direction form, "
        "goal polygon, bounds), warm-started from the shifted plan",
    }
    log("ipopt serial", doc["ipopt_closed_loop"]["serial"])
    log(f"ipopt {P} processes", doc["ipopt_closed_loop"][f"{P}_processes"])
    ipopt_rate = {1: doc["ipopt_closed_loop"]["serial"]["episodes_per_s"]}
    ipopt_rate[P] = doc["ipopt_closed_loop"][f"{P}_processes"]["episodes_per_s"]
    doc["speedup_vs_ipopt"] = {
        f"{name}_B{d['B']}_{d['processes']}p": d["episodes_per_s"] / ipopt_rate[d["processes"]]
        for name in rows
        for d in rows[name]
    }
    rate = {(n, d["B"], d["processes"]): d["episodes_per_s"] for n in rows for d in rows[n]}
    doc["speedup"] = {
        "batch_vs_current": {
            f"B{B}_{p}p": rate[("batch", B, p)] / rate[("current", B, p)]
            for B in sizes
            for p in sorted({1, P})
        },
        "batch_vs_its_serial_loop": {
            f"B{B}_1p": rate[("batch", B, 1)] / doc["serial"]["batch"]["episodes_per_s"]
            for B in sizes
        },
    }
    nI = P * args.ipopt
    big = runs[("batch", max(sizes), P)]
    fast_R, fast_I = big.take(np.arange(R)), big.take(np.arange(nI))
    cur_R = runs[("current", max(sizes), P)].take(np.arange(R))
    ok = ipP.goal_reached & ~ipP.failed & fast_I.goal_reached
    doc["cost_agreement"] = {
        "batch_vs_converged": ratio_stats(fast_R.cost, conv.cost),
        "current_vs_converged": ratio_stats(cur_R.cost, conv.cost),
        "batch_vs_current": ratio_stats(fast_R.cost, cur_R.cost),
        "batch_vs_ipopt": ratio_stats(fast_I.cost[ok], ipP.cost[ok]),
        "ipopt_episodes_compared": int(ok.sum()),
    }
    # the open loop: one solve per episode from the shared cold start, both paths
    Bo = max(sizes)
    doc["open_loop"] = {}
    for name, solver in PATHS:
        o, wall = run(FAST, Bo, P, mode="open", solver=solver)
        doc["open_loop"][name] = {"processes": P, **describe(o, table, wall)}
        log(f"open {name}", doc["open_loop"][name])
    # the sample-time problem: the batch path and Ipopt on the paper's planner
    run(samples, Bo, P)  # its shapes compiled in every process
    sb, wall = run(samples, Bo, P)
    si1, w1 = ipopt(args.ipopt, 1, samples)
    siP, wP = ipopt(P * args.ipopt, P, samples)
    siP_row = describe(siP, table, max(wP - ipopt_start_s, 1e-9))
    rows_s = {
        "batch": {"processes": P, **describe(sb, table, wall)},
        "ipopt_serial": describe(si1, table, w1),
        f"ipopt_{P}_processes": siP_row,
    }
    rows_s["batch_vs_ipopt_same_processes"] = (
        rows_s["batch"]["episodes_per_s"] / siP_row["episodes_per_s"]
    )
    doc["samples_problem"] = rows_s
    log("samples batch", rows_s["batch"])
    log("samples ipopt serial", rows_s["ipopt_serial"])
    log(f"samples ipopt {P} processes", siP_row)
    doc["provenance"] = provenance(
        {
            "sizes": sizes,
            "serial": args.serial,
            "ipopt": args.ipopt,
            "reference": R,
            "processes": P,
            "fast": dataclasses.asdict(FAST),
            "paths": dict(PATHS),
            "delta": DELTA,
            "T": T,
        },
        0,
        time.perf_counter() - start,
    )
    write_json(args.out, doc)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
