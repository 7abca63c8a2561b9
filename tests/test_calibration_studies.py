"""The studies that plan no robot (issue #29): the regions study, the coverage study and
the ORCA data report, each at a tiny size through the command line's code, with their
outputs checked against the conformal layers called by hand, and their bad configs
refused by name."""

from __future__ import annotations

import re

import numpy as np
import pytest

from cpjax import configfile
from cpjax.cli import build_parser, main
from cpjax.io import read_json
from cpjax.results.schema import read_file
from cpjax.studies import CoverageConfig, CoverageStudy, RegionsConfig, RegionsStudy

TINY_REGIONS = RegionsConfig(
    recordings=130,
    split=(5, 100, 25),
    delta=0.2,
    T=4,
    joint_fit=50,
    reps=2,
    shift_episodes=20,
    aci_window=10,
)


@pytest.fixture(scope="module")
def regions(tmp_path_factory):
    root = tmp_path_factory.mktemp("regions")
    out, cache = root / "out", root / "cache"
    doc = RegionsStudy(TINY_REGIONS).run(out, cache, progress=False)
    return doc, out, cache


def test_regions_study_writes_its_outputs_in_the_schema(regions):
    doc, out, _ = regions
    for f in ("regions.json", "table.md", "metrics.json", "config.toml",
              "radius_vs_horizon.png", "aci.png"):  # fmt: skip
        assert (out / f).stat().st_size > 0, f
    d = read_file(out / "metrics.json")
    assert d.study == "regions" and d.cells == () and len(d.regions) == 3 and d.summary
    assert configfile.load(RegionsConfig, out / "config.toml") == TINY_REGIONS
    legacy = read_json(out / "regions.json")
    assert legacy["experiment"] == "regions" and legacy["ethucy_shift"] is None
    for key in ("methods", "shift"):
        assert legacy[key] == doc[key]
    assert legacy["summary"] == doc["rows"]
    for name in ("joint_simple", "joint_lp"):
        assert len(doc["methods"][name]["joint_t0"]) == TINY_REGIONS.reps
    assert set(doc["timings_s"]) >= {"data", "calibration", "joint_regions", "shift", "figures"}


def test_regions_study_numbers_are_the_conformal_layers_by_hand(regions):
    """Bonferroni's radii and its test coverage, recomputed from the same recordings."""
    from cpjax.conformal import calibration_scores, table_from_scores
    from cpjax.predictors import ConstantVelocity
    from cpjax.sim.circle_crossing import CircleCrossingConfig
    from cpjax.studies import StudyCache

    doc, _, cache = regions
    cfg = TINY_REGIONS
    traj, _ = StudyCache(cache).orca(cfg.recordings, cfg.seed, CircleCrossingConfig(T=cfg.T))
    _, cal, test = traj.split(list(cfg.split), seed=cfg.seed)
    cv = ConstantVelocity()
    R_cal, defined = calibration_scores(cv, cal, cfg.T, cfg.T)
    table = table_from_scores(np.asarray(R_cal, np.float64), cfg.delta, cfg.T, defined=defined)
    bonf = doc["methods"]["bonferroni"]
    np.testing.assert_array_equal(bonf["C_t0"], table.C[0])
    R_test = np.asarray(calibration_scores(cv, test, cfg.T, cfg.T)[0], np.float64)
    inside = [
        all(R_test[k, 0, j] <= table.C[0, j] for j in range(cfg.T)) for k in range(len(R_test))
    ]
    assert bonf["joint_t0"] == [sum(inside) / len(inside)]
    # the joint regions trade the union bound for one quantile: smaller at t = 0
    rows = doc["rows"]
    assert rows["joint_lp"]["mean_radius_t0_m"] < rows["bonferroni"]["mean_radius_t0_m"]
    assert 0 <= doc["shift"]["fixed_bonferroni_joint_miscoverage_t0"] <= 1


def test_the_report_page_of_a_study_without_cells(regions):
    from cpjax.report.html import render
    from cpjax.report.study import load

    _, out, _ = regions
    page = render(load(out))
    assert "No episode cells" in page and "Verdict per cell" not in page
    figs = re.findall(r'<img src="([^"]*\.png)"', page)  # linked from out/report.html
    assert len(figs) >= 2 and all((out / f).is_file() for f in figs)  # the two figures
    assert page.count("<svg") >= 3  # the three region maps
    assert render(load(out), embed=True).count('<img src="data:image/png') == len(figs)


def test_regions_config_refuses_bad_values_by_name():
    with pytest.raises(ValueError, match=r"RegionsConfig.joint_fit.*got 2000"):
        RegionsConfig(joint_fit=2000)
    with pytest.raises(ValueError, match=r"shift_seed must differ.*got 0"):
        RegionsConfig(shift_seed=0)
    with pytest.raises(ValueError, match=r"needs 4600 recordings; recordings=4500"):
        RegionsConfig(split=(2100, 2000, 500))
    with pytest.raises(ValueError, match=r"RegionsConfig.delta.*got 1.5"):
        RegionsConfig(delta=1.5)
    with pytest.raises(ValueError, match=r"RegionsConfig.shift_speed.*got 0"):
        RegionsConfig(shift_speed=0)
    with pytest.raises(ValueError, match=r"CoverageConfig.cal \+ test = 2600"):
        CoverageConfig(cal=2100)
    with pytest.raises(ValueError, match=r"CoverageConfig.reps.*got 1"):
        CoverageConfig(reps=1)


def test_a_bad_regions_config_file_is_refused_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("reps = 0\n")
    assert main(["reproduce", "regions", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "RegionsConfig.reps" in err and "got 0" in err


def test_the_command_line_runs_the_calibration_studies_and_refuses_other_options(tmp_path, capsys):
    p = build_parser()
    args = p.parse_args(["reproduce", "regions", "--quick", "--data", "ETH"])
    assert (args.scenario, args.quick, args.data) == ("regions", True, "ETH")
    assert p.parse_args(["reproduce", "coverage"]).scenario == "coverage"
    assert p.parse_args(["data", "orca", "--out", "d.npz", "--stats", "D"]).stats == "D"
    for argv, flag in (
        (["reproduce", "regions", "--planner", "cbf"], "--planner"),
        (["reproduce", "regions", "--test-episodes", "3"], "--test-episodes"),
        (["reproduce", "coverage", "--predictor", "lstm"], "--predictor"),
        (["reproduce", "coverage", "--data", "x"], "--data"),
    ):
        assert main([*argv, "--out", str(tmp_path / "o")]) == 2, argv
        assert f"{flag} is not an option of the {argv[1]} study" in capsys.readouterr().err


def test_coverage_study_is_the_conformal_layers_per_split(tmp_path):
    from cpjax.conformal import calibrate, evaluate_coverage
    from cpjax.predictors import ConstantVelocity
    from cpjax.sim.circle_crossing import CircleCrossingConfig
    from cpjax.studies import StudyCache

    cfg = CoverageConfig(recordings=120, cal=100, test=20, reps=3, delta=0.2, T=4)
    out = tmp_path / "out"
    doc = CoverageStudy(cfg).run(out, tmp_path / "cache", progress=False)
    for f in ("coverage.json", "table.md", "metrics.json", "config.toml"):
        assert (out / f).stat().st_size > 0, f
    d = read_file(out / "metrics.json")
    assert d.study == "coverage" and d.cells == () and len(d.regions[0]["C"]) == cfg.reps
    assert configfile.load(CoverageConfig, out / "config.toml") == cfg
    assert read_json(out / "coverage.json")["splits"] == doc["splits"]
    traj, _ = StudyCache(tmp_path / "cache").orca(
        cfg.recordings, cfg.seed, CircleCrossingConfig(T=cfg.T)
    )
    cv, rates = ConstantVelocity(), []
    for rep in range(cfg.reps):
        cal, test = traj.split([cfg.cal, cfg.test], seed=cfg.seed + rep)
        table = calibrate(cv, cal, cfg.delta, cfg.T)
        assert doc["splits"][rep]["C_t0"] == table.C[0].tolist()
        rates.append(evaluate_coverage(cv, table, test).joint_t0.rate)
    claim = doc["claims"]["joint_t0"]
    assert claim["mean"] == pytest.approx(np.mean(rates), abs=1e-12)
    assert claim["sem"] == pytest.approx(np.std(rates, ddof=1) / np.sqrt(cfg.reps), abs=1e-12)
    assert claim["holds"] == (claim["mean"] + 2 * claim["sem"] >= 1 - cfg.delta)
    assert "| all τ-step regions at t = 0 (eq. thm1_1) |" in (out / "table.md").read_text()


def test_orca_stats_are_the_recordings_by_hand(tmp_path):
    from cpjax.data import Trajectories

    out, stats = tmp_path / "d.npz", tmp_path / "stats"
    argv = ["data", "orca", "--num", "6", "--T", "4", "--t0", "3", "--quiet"]
    assert main([*argv, "--out", str(out), "--stats", str(stats)]) == 0
    s = read_json(stats / "orca_stats.json")
    assert (stats / "orca_scenes.png").stat().st_size > 0
    traj = Trajectories.load(out)
    assert s["num_recordings"] == 6 and s["samples"] == 3 + 4 + 1
    speeds = [
        float(np.hypot(*(traj.pos[k, i + 1, j] - traj.pos[k, i, j]))) / traj.dt
        for k in range(6)
        for i in range(traj.num_steps - 1)
        for j in range(traj.num_agents)
    ]
    assert s["speed_m_per_s"]["max"] == pytest.approx(max(speeds), rel=1e-6)
    assert s["speed_m_per_s"]["percentiles"]["p50"] == pytest.approx(np.median(speeds), rel=1e-5)
    closest = min(
        float(np.hypot(*(traj.pos[k, i, a] - traj.pos[k, i, b])))
        for k in range(6)
        for i in range(traj.num_steps)
        for a in range(traj.num_agents)
        for b in range(a + 1, traj.num_agents)
    )
    assert s["min_pair_distance_in_recording_m"]["min"] == pytest.approx(closest, rel=1e-6)
    assert s["rejected_fraction"] == s["generation"]["rejected_fraction"]


def test_the_quick_configs_calibrate_finite_regions():
    from cpjax.conformal import min_calibration_size

    for cfg in (RegionsConfig.quick(), CoverageConfig.quick()):
        K = cfg.split[1] if isinstance(cfg, RegionsConfig) else cfg.cal
        assert K >= min_calibration_size(cfg.delta, cfg.T)
    q = RegionsConfig.quick()
    assert q.split[1] - q.joint_fit >= min_calibration_size(q.delta, 1)


@pytest.mark.parametrize(
    "name, legacy", [("regions", "regions.json"), ("coverage", "coverage.json")]
)
def test_committed_results_of_the_calibration_studies_read_in_the_schema(name, legacy):
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "results" / name
    d = read_file(folder / "metrics.json")
    assert d.study == name and d.cells == () and d.regions and d.summary
    old = read_json(folder / legacy)  # the scripts' layout, the same numbers
    fields = {"regions": ("methods", "shift", "ethucy_shift"), "coverage": ("splits",)}[name]
    for key in fields:
        assert old[key] == d.fields[key], key
    assert (folder / "config.toml").exists() and (folder / "table.md").exists()
