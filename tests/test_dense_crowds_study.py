"""Dense crowds (issue #29, was experiments/dense_crowds.py) at a tiny size: its outputs
in the schema, each density's table against the conformal quantile by hand, the
ablation's row against the sample-time planner run by hand, its bad configs refused by
name and the command line's options."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cpjax import configfile
from cpjax.cli import build_parser, main
from cpjax.io import read_json
from cpjax.results.schema import read_file
from cpjax.studies import DenseCrowdsConfig, DenseCrowdsStudy

TINY = DenseCrowdsConfig(
    densities=(2, 4), episodes=3, calibration=40, delta=0.3, T=6, processes=1, slack_check_limit=1
)


@pytest.fixture(scope="module")
def dense(tmp_path_factory):
    root = tmp_path_factory.mktemp("dense")
    doc = DenseCrowdsStudy(TINY).run(root / "out", root / "cache", progress=False)
    return doc, root / "out", root / "cache"


def _recordings(cache, n):
    from cpjax.sim.circle_crossing import CircleCrossingConfig
    from cpjax.studies.cache import StudyCache, cache_key

    sim = dataclasses.replace(CircleCrossingConfig(T=TINY.T), num_agents=n)
    num = TINY.calibration + TINY.episodes
    name = f"orca_dense_{num}_{TINY.seed}_{cache_key(sim.to_dict())}"
    assert (cache / f"{name}.npz").exists()  # the script's cache file name
    traj = StudyCache(cache).trajectories(name, lambda: pytest.fail("not cached"))
    assert traj.num_agents == n
    return traj.split([TINY.calibration, TINY.episodes], seed=TINY.seed)


def test_dense_crowds_writes_its_outputs_in_the_schema(dense):
    doc, out, _ = dense
    for f in ("dense_crowds.json", "table.md", "metrics.json", "config.toml"):
        assert (out / f).stat().st_size > 0, f
    d = read_file(out / "metrics.json")
    assert d.study == "dense_crowds" and len(d.cells) == 4 and len(d.regions) == 2
    keys = [(c.keys["pedestrians"], c.keys["safety"]) for c in d.cells]
    assert keys == [(2, "continuous"), (2, "samples"), (4, "continuous"), (4, "samples")]
    assert all(c.metrics.episodes == TINY.episodes for c in d.cells)
    assert configfile.load(DenseCrowdsConfig, out / "config.toml") == TINY
    legacy = read_json(out / "dense_crowds.json")
    assert legacy["rows"] == doc["rows"]
    assert legacy["provenance"]["config"] == {"episodes": 3, "densities": "2,4", "calibration": 40}
    for row, cell in zip(doc["rows"], d.cells, strict=True):
        assert row["violations"] == cell.metrics.violations.count
        assert row["cost_mean"] == cell.metrics.cost.all.mean
    assert "| 4 | samples |" in (out / "table.md").read_text()


def test_each_density_is_calibrated_on_its_own_recordings_by_hand(dense):
    doc, _, cache = dense
    for n in TINY.densities:
        cal, _ = _recordings(cache, n)
        p = cal.pos.astype(np.float64)
        t0 = cal.t0
        # constant velocity's τ-step error at t = 0, max over the pedestrians
        v = p[:, t0] - p[:, t0 - 1]
        tau = np.arange(1, TINY.T + 1)[None, :, None, None]
        guess = p[:, t0][:, None] + tau * v[:, None]
        R = np.linalg.norm(p[:, t0 + 1 : t0 + 1 + TINY.T] - guess, axis=-1).max(-1)  # [K, T]
        k = math.ceil((len(R) + 1) * (1 - TINY.delta / TINY.T))
        C_t0 = np.sort(R, 0)[k - 1]
        np.testing.assert_allclose(doc["tables"][str(n)]["C"][0], C_t0, rtol=1e-5)


def test_the_ablation_row_is_the_sample_time_planner_by_hand(dense):
    from cpjax.conformal import calibrate
    from cpjax.episodes import Predictions, run_episodes
    from cpjax.predictors import ConstantVelocity

    doc, _, cache = dense
    n = TINY.densities[-1]
    cal, test = _recordings(cache, n)
    cv = ConstantVelocity()
    table = calibrate(cv, cal, delta=TINY.delta, T=TINY.T)
    preds = Predictions.of(cv, test, TINY.T, TINY.T)
    mpc = dataclasses.replace(TINY.mpc, safety="samples")
    r = run_episodes(
        mpc, None, table, test, np.array(TINY.x0), np.array(TINY.goal), mode="closed",
        predictions=preds, solver=TINY.solver, processes=1,
    )  # fmt: skip
    row = next(r for r in doc["rows"] if r["pedestrians"] == n and r["planner"] == "samples")
    assert row["cost_mean"] == pytest.approx(float(r.cost.mean()), rel=1e-12)
    assert row["violations"] == int(r.violated.sum())


def test_dense_crowds_config_refuses_bad_values_by_name():
    with pytest.raises(ValueError, match=r"DenseCrowdsConfig.densities\[...\].*got 0"):
        DenseCrowdsConfig(densities=(3, 0))
    with pytest.raises(ValueError, match=r"DenseCrowdsConfig.densities names one twice"):
        DenseCrowdsConfig(densities=(3, 3))
    with pytest.raises(ValueError, match=r"DenseCrowdsConfig.densities is empty"):
        DenseCrowdsConfig(densities=())
    with pytest.raises(ValueError, match=r"DenseCrowdsConfig.episodes.*got 0"):
        DenseCrowdsConfig(episodes=0)
    with pytest.raises(ValueError, match=r"DenseCrowdsConfig.delta.*got 1.5"):
        DenseCrowdsConfig(delta=1.5)


def test_the_command_line_runs_the_study_and_refuses_other_options(tmp_path, capsys):
    args = build_parser().parse_args(["reproduce", "dense-crowds", "--test-episodes", "10"])
    assert (args.scenario, args.test_episodes) == ("dense-crowds", 10)
    out = ["--out", str(tmp_path / "o")]
    for argv, flag in (
        (["--predictor", "cv"], "--predictor"),
        (["--planner", "cbf"], "--planner"),
        (["--episodes", "3"], "--episodes"),
        (["--data", "x"], "--data"),
    ):
        assert main(["reproduce", "dense-crowds", *argv, *out]) == 2, argv
        assert f"{flag} is not an option of the dense-crowds study" in capsys.readouterr().err
