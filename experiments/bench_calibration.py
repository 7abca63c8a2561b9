"""Benchmark: the jitted calibration sweep against a per-(t, κ) numpy loop.

K = 2000 calibration recordings, T = 20, H = 20, N = 3 agents, constant-velocity
predictor. Both paths get the same inputs; the script checks they give the same table,
then times them. Writes results/bench/calibration.json.

    python experiments/bench_calibration.py [--repeats 20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from cpjax.bench import time_interleaved
from cpjax.conformal import calibrate, quantile_index
from cpjax.predictors import ConstantVelocity
from cpjax.provenance import provenance, write_json
from cpjax.sim import WalkerConfig, random_walkers

ROOT = Path(__file__).resolve().parents[1]


def loop_table(pos: np.ndarray, t0: int, T: int, H: int, delta: float) -> np.ndarray:
    """The baseline: one numpy pass per (t, κ) cell, vectorised over recordings only."""
    K = pos.shape[0]
    p = quantile_index(K, delta / T)
    C = np.empty((T, H))
    for t in range(T):
        a = t0 + t
        for kappa in range(1, H + 1):
            pred = pos[:, a] + kappa * (pos[:, a] - pos[:, a - 1])  # [K, N, 2]
            err = pos[:, a + kappa] - pred
            R = np.sqrt((err**2).sum(-1)).max(-1)  # [K]
            C[t, kappa - 1] = np.sort(R)[p - 1]
    return C


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--K", type=int, default=2000)
    ap.add_argument("--T", type=int, default=20)
    ap.add_argument("--H", type=int, default=20)
    ap.add_argument("--N", type=int, default=3)
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "results/bench/calibration.json"))
    args = ap.parse_args(argv)
    start = time.perf_counter()

    t0 = 20
    cfg = WalkerConfig(num_agents=args.N, num_steps=t0 + args.T + args.H + 1, t0=t0)
    cal = random_walkers(args.K, args.seed, cfg)
    cv = ConstantVelocity()

    def sweep():
        return calibrate(cv, cal, args.delta, args.T, args.H)

    c0 = time.perf_counter()
    table = sweep()
    compile_s = time.perf_counter() - c0
    ref = loop_table(np.asarray(cal.pos, np.float32), t0, args.T, args.H, args.delta)
    max_abs = float(np.abs(table.C - ref).max())
    equal = bool(np.allclose(table.C, ref, rtol=1e-5, atol=1e-6))

    fresh = cal.subset(slice(None))  # same data, no cached device copy
    x0 = time.perf_counter()
    fresh.batch_last_arrays()
    transfer_s = time.perf_counter() - x0

    timed = time_interleaved(
        {
            "sweep": sweep,
            "loop": lambda: loop_table(cal.pos, t0, args.T, args.H, args.delta),
        },
        args.repeats,
    )
    jit, loop = timed["sweep"], timed["loop"]
    ratio = loop["median_s"] / jit["median_s"]
    out = {
        "benchmark": "calibration sweep vs per-(t, kappa) numpy loop",
        "sizes": {"K": args.K, "T": args.T, "H": args.H, "N": args.N},
        "predictor": cv.config(),
        "same_table": equal,
        "max_abs_diff": max_abs,
        "first_call_s": compile_s,
        "first_call_note": "compile + run + one host-to-device transfer of the data",
        "transfer_s": transfer_s,
        "transfer_note": "batch-last copy of the recordings to the device, once per container",
        "sweep": jit,
        "loop": loop,
        "speedup_median": ratio,
        "target_speedup": 20.0,
        "jax_backend": jax.default_backend(),
        "provenance": provenance(vars(args), args.seed, time.perf_counter() - start),
    }
    write_json(args.out, out)
    print(
        f"same table: {equal} (max |Δ| {max_abs:.2e}); first call {compile_s * 1e3:.0f} ms; "
        f"sweep {jit['median_s'] * 1e3:.2f} ms, loop {loop['median_s'] * 1e3:.1f} ms, "
        f"speedup {ratio:.1f}x -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
