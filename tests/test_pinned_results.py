"""Results the code has committed are reproduced: the first instances of the MPC
benchmark (results/bench/mpc.json) give the same SQP costs, status and iterations."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    sys.path.insert(0, str(ROOT / "experiments"))
    try:
        path = ROOT / "experiments" / "bench_mpc.py"
        spec = importlib.util.spec_from_file_location("bench_mpc", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.pop(0)
    return mod


@pytest.mark.parametrize("backend", ["osqp", "piqp"])
def test_committed_mpc_benchmark_costs_are_reproduced(backend):
    from cpjax.planning import MPCConfig, OSQPBackend, PIQPBackend, solve_mpc

    bench = _bench()
    doc = json.loads((ROOT / "results/bench/mpc.json").read_text())
    cfg = MPCConfig(safety="samples")  # the committed benchmark: the sample-time planner
    rng = np.random.default_rng(doc["provenance"]["seed"])
    T = 20
    present = np.ones((T, 3), bool)
    pre = "sqp" if backend == "osqp" else "piqp"
    be = OSQPBackend() if backend == "osqp" else PIQPBackend()
    # the benchmark's sequence on one backend (its workspaces carry state between solves):
    # a warm-up, then per instance a cold solve and a warm re-solve
    x0, goal, Y, C = bench.instance(np.random.default_rng(999), T, cfg)
    solve_mpc(cfg, x0, Y, present, C, goal, backend=be)
    for i in range(3):
        x0, goal, Y, C = bench.instance(rng, T, cfg)
        s = solve_mpc(cfg, x0, Y, present, C, goal, backend=be)
        w = solve_mpc(cfg, x0, Y, present, C, goal, u_init=s.u, backend=be, warm=s.qp)
        row = doc["rows"][i]
        assert s.status.value == row[f"{pre}_status"], i
        assert s.iterations == row[f"{pre}_iterations"], i
        assert w.iterations == row[f"{pre}_warm_iterations"], i
        assert s.cost == pytest.approx(row[f"{pre}_cost"], rel=1e-9, abs=1e-9), i
