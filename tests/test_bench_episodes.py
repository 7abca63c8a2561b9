"""The cost-agreement and outcome figures of experiments/bench_episodes.py: each must
move when the episodes it summarises do."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

bench = pytest.importorskip("bench_episodes")


def test_cost_ratios_follow_the_episodes():
    ref = np.array([100.0, 200.0, 300.0, 400.0])
    same = bench.ratio_stats(ref, ref)
    assert same == {
        "episodes": 4,
        "median": 1.0,
        "mean": 1.0,
        "max": 1.0,
        "min": 1.0,
        "share_above_1.01": 0.0,
    }
    dear = ref.copy()
    dear[2] *= 1.5  # one episode 50 % dearer: max, mean and the share above 1.01 show it
    r = bench.ratio_stats(dear, ref)
    assert r["max"] == pytest.approx(1.5) and r["share_above_1.01"] == 0.25
    assert r["mean"] == pytest.approx(1.125) and r["median"] == pytest.approx(1.0)
    cheap = bench.ratio_stats(ref * 0.9, ref)
    assert cheap["max"] == pytest.approx(0.9) and cheap["share_above_1.01"] == 0.0


def test_run_description_counts_failures_qps_and_violations():
    import dataclasses

    from cpjax.conformal import table_from_scores
    from cpjax.data import Trajectories
    from cpjax.episodes import run_episodes
    from cpjax.planning import MPCConfig
    from cpjax.predictors import ConstantVelocity

    T = 6
    pos = np.zeros((2, 2 + T + 1, 1, 2), np.float32)
    pos[..., 1] = 6.0  # an agent far off the path
    ep = Trajectories(pos, dt=0.25, t0=2)
    table = table_from_scores(np.full((50, T, T), 0.1), 0.5, T)
    cfg = MPCConfig(dt=0.25, eps=0.3, slack=True, rho=1e4, max_iter=15)
    r = run_episodes(cfg, ConstantVelocity(), table, ep, [-3.0, 0, 0, 0], [3.0, 0.0])
    d = bench.describe(r, table, wall=2.0)
    assert d["episodes_per_s"] == 1.0 and d["failed_solves"] == 0
    assert d["qps_per_episode"] == pytest.approx(r.iterations.sum(axis=1).mean())
    assert d["violations"]["count"] == 0
    status = r.status.copy()
    status[0, 3] = "infeasible"  # one failed solve of 12
    margin = r.margin_cont.copy()
    margin[1, 2] = -0.1  # one episode violates
    bad = bench.describe(dataclasses.replace(r, status=status, margin_cont=margin), table, 2.0)
    assert bad["failed_solves"] == 1
    assert bad["failed_per_1000_solves"] == pytest.approx(1000 / status.size)
    assert bad["violations"]["count"] == 1
