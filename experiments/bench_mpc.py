"""Reference check and benchmark: SQP-OSQP against CasADi + Ipopt on the same MPC.

Random scenario-1-like instances: the robot starts at rest near (-5, 0) and must reach a
goal near (5, 0) in T = 20 steps of 1/8 s (terminal polygon, r = 0.25), around 3 agents
walking straight lines near its path, with region radii growing 0.3 -> 0.68 m over the
horizon (H = T = 20). Each instance is solved cold by both solvers from the same initial
guess, then warm (re-solved from each solver's own solution, Ipopt with its multipliers).
Writes results/bench/mpc.json: agreement (cost ratio, constraint violation) and per-solve
times (median, p95), in one run. Needs CasADi: pip install -e ".[bench]".

    python experiments/bench_mpc.py [--instances 50]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from cpjax.planning import MPCConfig, OSQPBackend, Status, solve_mpc
from cpjax.planning.backends import PIQPBackend
from cpjax.planning.dynamics import Bicycle
from cpjax.planning.feasibility import violations
from cpjax.planning.reference_ipopt import IpoptMPC
from cpjax.planning.sqp import initial_inputs
from cpjax.provenance import provenance, write_json

ROOT = Path(__file__).resolve().parents[1]


def instance(rng, T, cfg):
    x0 = np.array([-5 + rng.uniform(-0.5, 0.5), rng.uniform(-1, 1), rng.uniform(-0.2, 0.2), 0.0])
    goal = np.array([5 + rng.uniform(-0.5, 0.5), rng.uniform(-1, 1)])
    p = np.stack([rng.uniform(-2.5, 2.5, 3), rng.uniform(-2, 2, 3)], -1)
    ang = rng.uniform(0, 2 * np.pi, 3)
    v = rng.uniform(0, 1, 3)[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    k = np.arange(1, T + 1)[:, None, None]
    Y = p[None] + k * cfg.dt * v[None]  # [T, 3, 2]
    C = 0.3 + 0.02 * np.arange(T)
    return x0, goal, Y, C


def stats(t):
    t = np.asarray(t)
    return {"median_s": float(np.median(t)), "p95_s": float(np.percentile(t, 95)), "n": len(t)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "results/bench/mpc.json"))
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    T = 20
    cfg = MPCConfig(safety="samples")  # the sample-time planner the committed results used
    bike = Bicycle(cfg.dt, cfg.length)
    backend = OSQPBackend()
    piqp = PIQPBackend()
    ipopt = IpoptMPC(cfg, T, T, 3)
    present = np.ones((T, 3), bool)
    rng = np.random.default_rng(args.seed)
    # warm-up (compilation of the jitted pieces, CasADi's first call)
    x0, goal, Y, C = instance(np.random.default_rng(999), T, cfg)
    solve_mpc(cfg, x0, Y, present, C, goal, backend=backend)
    solve_mpc(cfg, x0, Y, present, C, goal, backend=piqp)
    rows = []
    for i in range(args.instances):
        x0, goal, Y, C = instance(rng, T, cfg)
        u0 = initial_inputs(cfg, x0, goal, T)
        xg = np.asarray(bike.rollout(jnp.asarray(x0), jnp.asarray(u0)), np.float64)
        s = solve_mpc(cfg, x0, Y, present, C, goal, backend=backend)
        r = ipopt.solve(x0, Y, present, C, goal, u0, xg)
        lam = ipopt.last_multipliers if r.success else None
        # warm: re-solve from the solution, with its QP's primal-dual point and trust radius
        sw = solve_mpc(cfg, x0, Y, present, C, goal, u_init=s.u, backend=backend, warm=s.qp)
        p = solve_mpc(cfg, x0, Y, present, C, goal, backend=piqp)
        pw = solve_mpc(cfg, x0, Y, present, C, goal, u_init=p.u, backend=piqp, warm=p.qp)
        rw = ipopt.solve(x0, Y, present, C, goal, r.u, r.x, lam) if r.success else None
        # nonlinear check of Ipopt's inputs, rolled out through the same model
        xi = np.asarray(bike.rollout(jnp.asarray(x0), jnp.asarray(r.u)), np.float64)
        reg_i, gv_i = violations(cfg, xi, Y, present, cfg.eps + C, goal)
        rows.append(
            {
                "sqp_status": s.status.value,
                "sqp_cost": s.cost,
                "sqp_iterations": s.iterations,
                "sqp_violation": max(s.slack, 0.0),
                "sqp_time_s": s.time_s,
                "sqp_warm_time_s": sw.time_s,
                "sqp_warm_iterations": sw.iterations,
                "piqp_status": p.status.value,
                "piqp_cost": p.cost,
                "piqp_iterations": p.iterations,
                "piqp_violation": max(p.slack, 0.0),
                "piqp_time_s": p.time_s,
                "piqp_warm_time_s": pw.time_s,
                "piqp_warm_iterations": pw.iterations,
                "ipopt_success": r.success,
                "ipopt_status": r.status,
                "ipopt_cost": r.cost,
                "ipopt_iterations": r.iterations,
                "ipopt_time_s": r.time_s,
                "ipopt_violation": float(max(reg_i.max(initial=0), gv_i)),
                "ipopt_warm_time_s": rw.time_s if rw else None,
            }
        )
        print(
            f"{i:3d} sqp {s.status.value:9s} J={s.cost:8.2f} it={s.iterations:2d} "
            f"{s.time_s * 1e3:6.1f} ms | ipopt {r.status[:16]:16s} J={r.cost:8.2f} "
            f"{r.time_s * 1e3:6.1f} ms",
            flush=True,
        )

    def agreement(pre):
        both = [
            r for r in rows if r["ipopt_success"] and r[f"{pre}_status"] in ("solved", "max_iter")
        ]
        ratio = np.array([r[f"{pre}_cost"] / r["ipopt_cost"] for r in both])
        viol = np.array([r[f"{pre}_violation"] for r in both])
        return {
            "compared": len(both),
            "cost_ratio_median": float(np.median(ratio)) if len(ratio) else None,
            "cost_ratio_max": float(ratio.max()) if len(ratio) else None,
            "within_1pct_or_lower": int(np.sum(ratio <= 1.01)),
            "max_violation_m": float(viol.max()) if len(viol) else None,
            "violation_le_1e-3": int(np.sum(viol <= 1e-3)),
        }

    out = {
        "benchmark": "SQP (OSQP and PIQP) vs CasADi+Ipopt, same MPC, 3 agents, H = T = 20",
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
        "instances": args.instances,
        "sqp_status_counts": {
            k: sum(r["sqp_status"] == k for r in rows) for k in [s.value for s in Status]
        },
        "ipopt_success": int(sum(r["ipopt_success"] for r in rows)),
        "agreement": agreement("sqp"),
        "agreement_piqp": agreement("piqp"),
        "piqp_status_counts": {
            k: sum(r["piqp_status"] == k for r in rows) for k in [s.value for s in Status]
        },
        "time_per_solve": {
            "sqp_cold": stats([r["sqp_time_s"] for r in rows]),
            "sqp_warm": stats([r["sqp_warm_time_s"] for r in rows]),
            "sqp_piqp_cold": stats([r["piqp_time_s"] for r in rows]),
            "sqp_piqp_warm": stats([r["piqp_warm_time_s"] for r in rows]),
            "ipopt_cold": stats([r["ipopt_time_s"] for r in rows]),
            "ipopt_warm": stats([r["ipopt_warm_time_s"] for r in rows if r["ipopt_warm_time_s"]]),
        },
        "rows": rows,
        "provenance": provenance(vars(args), args.seed, time.perf_counter() - t_start),
    }
    tp = out["time_per_solve"]
    out["speedup_vs_warm_ipopt"] = tp["ipopt_warm"]["median_s"] / tp["sqp_warm"]["median_s"]
    out["speedup_vs_warm_ipopt_piqp"] = (
        tp["ipopt_warm"]["median_s"] / tp["sqp_piqp_warm"]["median_s"]
    )
    write_json(args.out, out)
    print(
        {k: out[k] for k in ("sqp_status_counts", "ipopt_success", "agreement", "agreement_piqp")}
    )
    print(
        {k: round(v["median_s"] * 1e3, 2) for k, v in tp.items()},
        "ms median;",
        f"speedup vs warm Ipopt {out['speedup_vs_warm_ipopt']:.2f}x (OSQP), "
        f"{out['speedup_vs_warm_ipopt_piqp']:.2f}x (PIQP)",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
