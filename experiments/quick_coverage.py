"""Quick reproduction: conformal coverage of the Theorem-1 regions over repeated splits.

Generates scenario-1 recordings (ORCA circle crossing, 3 pedestrians, Δ = 1/8 s),
calibrates the C table with the constant-velocity predictor at δ = 0.05 and
T = H = 20, and checks eq. thm1_1 (all τ-step regions at t = 0) and eq. thm1_2 (all
one-step regions) on held-out test recordings, repeated over seeded calibration/test
splits of the same recordings (so the splits overlap and the s.e. is optimistic).
Writes results/quick/coverage.json and coverage.md.

    python experiments/quick_coverage.py [--reps 20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from cpjax.conformal import calibrate, evaluate_coverage, min_calibration_size
from cpjax.io import atomic_write_text
from cpjax.predictors import ConstantVelocity
from cpjax.provenance import provenance, write_json
from cpjax.sim.circle_crossing import CircleCrossingConfig
from cpjax.studies.cache import StudyCache

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "cache"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num", type=int, default=2500, help="recordings generated")
    ap.add_argument("--cal", type=int, default=2000)
    ap.add_argument("--test", type=int, default=500)
    ap.add_argument("--reps", type=int, default=20, help="repeated cal/test splits")
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--T", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "results/quick"))
    args = ap.parse_args(argv)
    start = time.perf_counter()
    out = Path(args.out)

    data, gen = StudyCache(CACHE).orca(args.num, args.seed, CircleCrossingConfig(T=args.T))
    cv = ConstantVelocity()
    rows = []
    for rep in range(args.reps):
        cal, test = data.split([args.cal, args.test], seed=args.seed + rep)
        table = calibrate(cv, cal, args.delta, args.T)
        rep_cov = evaluate_coverage(cv, table, test)
        rows.append(
            {
                "split_seed": args.seed + rep,
                "C_t0": table.C[0].tolist(),
                "coverage": rep_cov.to_dict(),
            }
        )
        print(f"split {rep:2d}: joint t=0 {rep_cov.joint_t0}; one-step {rep_cov.one_step}")

    j0 = np.array([r["coverage"]["joint_t0"]["rate"] for r in rows])
    j1 = np.array([r["coverage"]["one_step"]["rate"] for r in rows])
    mg = np.array([r["coverage"]["marginal_pooled"]["mean"] for r in rows])
    g, gbar = 1 - args.delta, 1 - args.delta / args.T

    def agg(x):
        return {"mean": float(x.mean()), "sem": float(x.std(ddof=1) / np.sqrt(len(x)))}

    summary = {
        "joint_t0": {
            **agg(j0),
            "guaranteed": g,
            "holds": bool(j0.mean() + 2 * agg(j0)["sem"] >= g),
        },
        "one_step": {
            **agg(j1),
            "guaranteed": g,
            "holds": bool(j1.mean() + 2 * agg(j1)["sem"] >= g),
        },
        "marginal": {
            **agg(mg),
            "guaranteed": gbar,
            "holds": bool(mg.mean() + 2 * agg(mg)["sem"] >= gbar),
        },
    }
    result = {
        "experiment": "quick_coverage",
        "data": {k: v for k, v in data.meta.items()},
        "predictor": cv.config(),
        "min_calibration_size": min_calibration_size(args.delta, args.T),
        "summary": summary,
        "splits": rows,
        "provenance": provenance(vars(args), args.seed, time.perf_counter() - start),
    }
    write_json(out / "coverage.json", result)
    lines = [
        "# Quick reproduction: coverage of the Theorem-1 regions",
        "",
        f"Data: {args.num} scenario-1 recordings (`{data.meta['generator']}`, seed "
        f"{args.seed}; generation rejected {gen['rejected']} of {gen['simulated']}), "
        f"{args.reps} random splits into {args.cal} calibration / {args.test} test. "
        f"Predictor: constant velocity. δ = {args.delta}, T = H = {args.T}, "
        f"δ̄ = δ/T = {args.delta / args.T:g}.",
        "",
        "| claim | mean over splits | ± s.e. | guaranteed | holds |",
        "|---|---|---|---|---|",
    ]
    names = {
        "joint_t0": "all τ-step regions at t = 0 (eq. thm1_1)",
        "one_step": "all one-step regions (eq. thm1_2)",
        "marginal": "each (t, κ) region, marginal (Lemma 1)",
    }
    for k, v in summary.items():
        lines.append(
            f"| {names[k]} | {v['mean']:.4f} | {v['sem']:.4f} | ≥ {v['guaranteed']:.4f} | "
            f"{'yes' if v['holds'] else 'NO'} |"
        )
    lines += [
        "",
        f"Wall time: {time.perf_counter() - start:.1f} s. Written by "
        "`experiments/quick_coverage.py`.",
        "",
    ]
    atomic_write_text(out / "coverage.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
