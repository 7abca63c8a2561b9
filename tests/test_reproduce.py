"""Smoke tests of the scripted reproductions on tiny configurations: every output is
written and the table agrees with the metrics."""

import dataclasses
import json

import pytest

from cpjax.reproduce import scenario1, scenario2


def test_scenario1_pipeline_writes_consistent_outputs(tmp_path):
    cfg = dataclasses.replace(
        scenario1.Scenario1Config(),
        recordings=175,
        split=(1, 170, 4),
        predictor="cv",
        T=8,
        delta=0.05,
        processes=1,
    )
    doc = scenario1.run(cfg, tmp_path / "out", tmp_path / "cache", progress=False)
    out = tmp_path / "out"
    for f in ("table.md", "metrics.json", "fig2_scores.png", "fig3_snapshots.png", "episode.gif"):
        assert (out / f).stat().st_size > 0, f
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    assert m["open"]["episodes"] == m["closed"]["episodes"] == 4
    table = (out / "table.md").read_text()
    # the paper's cost comparison runs at ε = 0; the headline safety at ε > 0
    assert f"{m['closed_eps0']['cost']['all']['mean']:.1f}" in table
    assert m["closed_eps0"]["eps"] == 0 and m["closed"]["eps"] == cfg.mpc.eps > 0
    assert m["closed_eps0"]["verdict"]["value"] in ("NOT_ESTABLISHED", "VIOLATED")
    assert "not measurable at ε = 0" in table
    c0 = m["closed"]["coverage"]["joint_t0"]
    assert f"{c0['covered']}/{c0['total']}" in table
    for mode in ("open", "closed"):
        v = m[mode]["verdict"]
        assert v["value"] in ("HELD", "VIOLATED", "NOT_ESTABLISHED")
        assert f"**{mode.capitalize()} loop: {v['value']}**" in table
    assert doc["provenance"]["seed"] == 0 and "versions" in doc["provenance"]
    # the effective config, written beside the results, reruns the study (--config)
    from cpjax import configfile

    assert configfile.load(scenario1.Scenario1Config, out / "config.toml") == cfg


def test_scenario2_pipeline_on_imported_recordings(tmp_path):
    from cpjax.data.recorded import records_from_trajectories, write_records
    from cpjax.sim.intersection import IntersectionConfig, generate_intersection

    raw, _ = generate_intersection(
        110, seed=5, cfg=IntersectionConfig(duration=12.0, history=5.0), batch=128
    )
    path = write_records(tmp_path / "rec.npz", records_from_trajectories(raw))
    cfg = dataclasses.replace(
        scenario2.Scenario2Config(),
        recordings_path=str(path),
        split=(2, 105, 3),
        epochs=1,
        T_cal=5,
        H=3,
        mission_steps=6,
        processes=1,
    )
    scenario2.run(cfg, tmp_path / "out", tmp_path / "cache", progress=False)
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())["metrics"]
    assert m["episodes"] == 3
    pooled = m["one_step_pooled"]
    assert pooled["all_steps"]["total"] == 3 * 6
    assert 0.0 <= pooled["all_steps"]["rate"] <= 1.0
    assert (tmp_path / "out" / "fig5_snapshots.png").stat().st_size > 0


def test_too_few_recordings_is_a_clear_error(tmp_path):
    cfg = dataclasses.replace(scenario2.Scenario2Config(), recordings_path=str(tmp_path / "x.csv"))
    with pytest.raises(FileNotFoundError):
        scenario2.load_data(cfg, tmp_path)


def test_shift_study_writes_every_cell_with_a_verdict_and_resumes(tmp_path):
    from cpjax.reproduce import shift

    base = dataclasses.replace(
        scenario1.Scenario1Config(),
        recordings=175,
        split=(1, 170, 4),
        predictor="cv",
        T=8,
        processes=1,
    )
    levels = (shift.ShiftLevel("x1", 1.0), shift.ShiftLevel("x1.5", 1.5))
    cfg = shift.ShiftConfig(base=base, levels=levels, test_episodes=3)
    out = tmp_path / "shift"
    doc = shift.run(cfg, out, tmp_path / "cache", progress=False)
    assert len(doc["cells"]) == 2 * 4 and doc["cells_computed_this_run"] == 8
    for f in ("table.md", "metrics.json", "shift.png", "cells.jsonl"):
        assert (out / f).stat().st_size > 0, f
    for cell in json.loads((out / "metrics.json").read_text())["cells"]:
        m = cell["metrics"]
        assert m["eps"] == base.mpc.eps > 0
        assert m["verdict"]["value"] in ("HELD", "VIOLATED", "NOT_ESTABLISHED")
        if cell["controller"] == "closed_planner_eps0":
            assert m["planner_eps"] == 0 and m["verdict"]["value"] != "HELD"
    table = (out / "table.md").read_text()
    assert "closed loop, no regions" in table and "x1.5" in table
    from cpjax import configfile

    assert configfile.load(shift.ShiftConfig, out / "config.toml") == cfg
    again = shift.run(cfg, out, tmp_path / "cache", progress=False)
    assert again["cells_computed_this_run"] == 0 and again["cells"] == doc["cells"]
