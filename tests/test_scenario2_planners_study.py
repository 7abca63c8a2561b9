"""Scenario 2's planners (issue #29, was experiments/scenario2_planners.py) at a tiny size
on imported intersection recordings: its outputs in the schema, its rows against the
two planners run by hand on the same episodes, the planners it builds, and the command
line's options."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cpjax import configfile
from cpjax.cli import build_parser, main
from cpjax.io import read_json
from cpjax.results.schema import read_file
from cpjax.studies import Scenario2Config, Scenario2PlannersConfig, Scenario2PlannersStudy


@pytest.fixture(scope="module")
def tiny(scenario2_records) -> Scenario2PlannersConfig:
    path, _ = scenario2_records  # the recordings (conftest.py)
    base = dataclasses.replace(
        Scenario2Config(),
        recordings_path=str(path),
        split=(2, 105, 3),
        epochs=1,
        T_cal=5,
        H=3,
        mission_steps=6,
        processes=1,
    )
    return Scenario2PlannersConfig(base=base)


@pytest.fixture(scope="module")
def study(tiny, scenario2_records, tmp_path_factory):
    out, cache = tmp_path_factory.mktemp("run") / "out", scenario2_records[1]  # shared cache
    doc = Scenario2PlannersStudy(tiny).run(out, cache, progress=False)
    return doc, out, cache


def test_the_two_planners_differ_only_in_the_real_time_iterations():
    from cpjax.studies.scenario2_planners import planner_pair

    mpc = Scenario2Config().mpc
    p = planner_pair(mpc)
    assert list(p) == ["converged", "fast"]
    assert (p["converged"].rti, p["converged"].shared_cold_start) == (False, False)
    assert (p["fast"].rti, p["fast"].shared_cold_start) == (True, True)
    back = {"rti": mpc.rti, "shared_cold_start": mpc.shared_cold_start}
    assert dataclasses.replace(p["converged"], **back) == mpc  # nothing else changed


def test_the_study_writes_its_outputs_in_the_schema(study, tiny):
    doc, out, _ = study
    for f in ("scenario2_planners.json", "table.md", "metrics.json", "config.toml"):
        assert (out / f).stat().st_size > 0, f
    d = read_file(out / "metrics.json")
    assert d.study == "scenario2_planners" and len(d.cells) == 2
    assert [c.keys["iterations"] for c in d.cells] == ["converged", "fast"]
    assert all(c.keys["planner"] == "sqp" and c.metrics.episodes == 3 for c in d.cells)
    assert configfile.load(Scenario2PlannersConfig, out / "config.toml") == tiny
    legacy = read_json(out / "scenario2_planners.json")
    assert legacy["rows"] == doc["rows"] and list(legacy["rows"]) == ["converged", "fast"]
    assert legacy["provenance"]["config"]["planners"] == ["converged", "fast"]
    assert set(doc["timings_s"]) >= {"data", "predictor", "calibration", "converged", "fast"}
    assert "| converged: SQP solved to convergence from rest |" in (out / "table.md").read_text()


def test_the_rows_are_the_two_planners_run_by_hand(study, tiny):
    """The same episodes, predictions and mission table, each planner run directly."""
    from cpjax.episodes import Predictions, run_episodes
    from cpjax.studies import Scenario2Study
    from cpjax.studies.base import Context, Laps
    from cpjax.studies.cache import StudyCache
    from cpjax.studies.scenario2 import mission_table

    doc, out, cache = study
    cfg = tiny.base
    s2 = Scenario2Study(cfg)
    ctx = Context(out, StudyCache(cache), Laps("t", False), False)
    data = s2.data(ctx)
    pred, info = s2.predictor(data, ctx)
    assert info["cached_checkpoint"] is True  # the study's checkpoint, read back
    _, mission = mission_table(cfg, s2.calibrate(pred, data).table)
    preds = Predictions.of(pred, data.test, cfg.mission_steps, cfg.H)
    converged = dataclasses.replace(cfg.mpc, rti=False, shared_cold_start=False)
    costs = {}
    for name, mpc in (("converged", converged), ("fast", dataclasses.replace(
            converged, rti=True, shared_cold_start=True))):  # fmt: skip
        r = run_episodes(
            mpc, pred, mission, data.test, np.array(cfg.x0), np.array(cfg.goal),
            mode="closed", H=cfg.H, workers=1, processes=1, predictions=preds,
            solver=cfg.solver,
        )  # fmt: skip
        row = doc["rows"][name]
        assert row["cost_mean"] == pytest.approx(float(r.cost.mean()), rel=1e-12)
        assert row["qps_per_episode"] == float(r.iterations.sum(axis=1).mean())
        assert row["goal_reached"] == int(r.goal_reached.sum())
        costs[name] = r.cost
    ratio = costs["fast"] / costs["converged"]
    q = doc["rows"]["fast"]["cost_ratio_to_converged"]
    assert q["median"] == pytest.approx(float(np.median(ratio)), rel=1e-12)
    assert q["max"] == pytest.approx(float(ratio.max()), rel=1e-12)
    assert q["above_1.01"] == int((ratio > 1.01).sum())


def test_the_report_reads_the_folder(study):
    from cpjax.report.html import render
    from cpjax.report.study import load

    _, out, _ = study
    page = render(load(out))
    assert "SQP solved to convergence from rest" in page and "Verdict per cell" in page


def test_the_command_line_runs_the_study_and_refuses_other_options(tmp_path, capsys):
    args = build_parser().parse_args(["reproduce", "scenario2-planners", "--quick"])
    assert (args.scenario, args.quick) == ("scenario2-planners", True)
    out = ["--out", str(tmp_path / "o")]
    for argv, flag in (
        (["--predictor", "cv"], "--predictor"),
        (["--planner", "cbf"], "--planner"),
        (["--test-episodes", "3"], "--test-episodes"),
        (["--data", "x"], "--data"),
    ):
        assert main(["reproduce", "scenario2-planners", *argv, *out]) == 2, argv
        assert f"{flag} is not an option of the scenario2-planners study" in (
            capsys.readouterr().err
        )
