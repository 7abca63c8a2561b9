"""The typed metrics and the one metrics.json schema (issue #29): ``Metrics`` round-trips
exactly, a document of another schema or of no study is refused by name, the migration
of the older per-study formats keeps every number, and the report reads every committed
results folder through the schema."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cpjax.episodes.metrics import Metrics, Rate, summarize
from cpjax.episodes.safety import SafetyVerdict, Verdict
from cpjax.io import read_json, read_jsonl
from cpjax.report.record import cell_slug
from cpjax.results import schema
from cpjax.types import Mode

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
OLD = ROOT / "tests" / "data" / "old_results"
#: every committed study folder (the sweep's included)
COMMITTED = ("scenario1", "scenario2", "shift", "adaptive", "planners", "crowds", "crowds_step",
             "crowds_unicycle", "crowds_lstm/lstm", "crowds_lstm/social_lstm",
             "sweeps")  # fmt: skip


@pytest.fixture(scope="module")
def metrics():
    """The metrics of a tiny closed loop (3 episodes among random walkers)."""
    from cpjax.conformal import calibration_scores, table_from_scores
    from cpjax.episodes import run_episodes
    from cpjax.planning.config import MPCConfig
    from cpjax.predictors import ConstantVelocity
    from cpjax.sim.synthetic import WalkerConfig, random_walkers

    T = 6
    walkers = WalkerConfig(num_agents=2, num_steps=10 + T + 1, t0=10, arena=4.0)
    cal, test = random_walkers(43, 5, walkers).split([40, 3], seed=0)
    scores, defined = calibration_scores(ConstantVelocity(), cal, T, T)
    table = table_from_scores(np.asarray(scores), 0.5, T, defined=defined)
    mpc = MPCConfig(eps=0.5, slack=True, rho=1e4, max_iter=15, max_iter_warm=5)
    r = run_episodes(
        mpc, ConstantVelocity(), table, test, np.array([-3.0, 0, 0, 0]), np.array([0.0, 0.0]),
        mode="closed", processes=1,
    )  # fmt: skip
    return summarize(r, table)


def test_metrics_are_typed_frozen_and_round_trip_exactly(metrics):
    m = metrics
    assert isinstance(m, Metrics) and m.mode is Mode.CLOSED
    assert isinstance(m.verdict, SafetyVerdict) and isinstance(m.verdict.value, Verdict)
    assert isinstance(m.violations, Rate) and m.violations.bound == m.delta
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.episodes = 4  # type: ignore[misc]
    j = m.to_json()
    assert Metrics.from_json(j) == m
    # through the strict JSON text a file holds, and back to the same object and text
    text = json.dumps(j, allow_nan=False)
    back = Metrics.from_json(json.loads(text))
    assert back == m and json.dumps(back.to_json(), allow_nan=False) == text
    assert j["mode"] == "closed" and j["verdict"]["value"] == m.verdict.text
    assert j["verdict_line"] == m.verdict_line and j["coverage_event"]["theorem"]
    # a study's block, added with dataclasses.replace, is written and read back too
    more = dataclasses.replace(m, planner="sampling", episodes_per_s=2.5)
    assert Metrics.from_json(more.to_json()) == more and "planner" not in j


def test_metrics_refuse_what_they_do_not_hold(metrics):
    j = metrics.to_json()
    with pytest.raises(ValueError, match="unknown keys"):
        Metrics.from_json({**j, "violatoins": 1})
    with pytest.raises(ValueError, match="missing key 'episodes'"):
        Metrics.from_json({k: v for k, v in j.items() if k != "episodes"})
    bad = json.loads(json.dumps(j))
    bad["verdict"]["violations"]["count"] += 1  # the rate and interval no longer match
    with pytest.raises(ValueError, match="disagree with its counts"):
        Metrics.from_json(bad)
    with pytest.raises(ValueError, match="mode must be one of"):
        Metrics.from_json({**j, "mode": "half-open"})


def test_every_committed_metrics_block_round_trips_exactly():
    n = 0
    for name in COMMITTED:
        doc = read_json(RESULTS / name / "metrics.json")
        for c in doc["cells"]:
            assert Metrics.from_json(c["metrics"]).to_json() == c["metrics"], name
            n += 1
    assert n > 100


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_results_are_in_the_schema_and_the_report_reads_them(name):
    from cpjax.report.html import render
    from cpjax.report.study import load

    doc = read_json(RESULTS / name / "metrics.json")
    assert doc["schema"] == schema.SCHEMA
    d = schema.read(doc, name)
    assert d.cells and all(c.label for c in d.cells) and d.regions and d.summary
    for c in d.cells:  # the planner and the region policy, each under its own name
        assert "planner" in c.keys and "policy" in c.keys, (name, c.keys)
    study = load(RESULTS / name)
    assert [c.name for c in study.cells] == [c.label for c in d.cells]
    page = render(study)
    for c in study.cells:
        assert c.name.replace("&", "&amp;") in page


def test_a_wrong_or_unknown_schema_is_refused_by_name(tmp_path):
    where = tmp_path / "metrics.json"
    with pytest.raises(ValueError, match=rf"{where}.*'cpjax.metrics/9'.*rerun the study"):
        schema.read({"schema": "cpjax.metrics/9", "study": "x", "cells": []}, where)
    with pytest.raises(ValueError, match=rf"{where}: not a study's metrics"):
        schema.read({"hello": 1}, where)
    with pytest.raises(ValueError, match=rf"{where}: a scenario1 metrics file of an older"):
        schema.read({"scenario": "scenario1", "metrics": {"open": {"mode": "open"}}}, where)
    with pytest.raises(ValueError, match="without its schema"):
        schema.read(read_json(OLD / "scenario1" / "metrics.json"), where, old=False)
    # the report names the file it cannot read
    from cpjax.report.study import load

    (tmp_path / "metrics.json").write_text('{"schema": "cpjax.metrics/0", "cells": []}')
    with pytest.raises(ValueError, match=r"metrics\.json: metrics schema 'cpjax.metrics/0'"):
        load(tmp_path)
    (tmp_path / "metrics.json").unlink()
    with pytest.raises(ValueError, match="holds no study results"):
        load(tmp_path)


def test_the_upgrade_keeps_every_number_of_the_older_formats():
    # scenario 1: {"metrics": {controller: metrics}}
    old = read_json(OLD / "scenario1" / "metrics.json")
    new = schema.upgrade(old, "scenario1")
    assert new["schema"] == schema.SCHEMA and new["study"] == "scenario1"
    d = schema.read(new)
    assert [c.keys["controller"] for c in d.cells] == list(old["metrics"])
    for c in d.cells:
        assert c.metrics.to_json() == old["metrics"][c.keys["controller"]]
        assert c.keys["planner"] == "sqp" and c.keys["policy"] == "bonferroni"
    assert d.fields["table"] == old["table"] and d.records == old["records"]
    # the adaptive study: its region policies were called "planners"
    old = read_json(OLD / "adaptive" / "metrics.json")
    d = schema.read(schema.upgrade(old, "adaptive"))
    assert [(c.keys["condition"], c.keys["policy"]) for c in d.cells] == [
        (c["condition"], c["planner"]) for c in old["cells"]
    ]
    for c, o in zip(d.cells, old["cells"], strict=True):
        assert c.metrics.to_json() == o["metrics"]
        assert c.keys["planner"] == "sqp"  # the records keep their older labels
        assert c.record == cell_slug({"condition": o["condition"], "planner": o["planner"]})
    (p,) = d.fields["paired_violations_vs_bonferroni"]
    (q,) = old["paired_violations_vs_bonferroni"]
    assert (p["policy"], p["only_policy"], p["p_value"]) == (
        q["planner"], q["only_planner"], q["p_value"]
    )  # fmt: skip
    assert d.fields["region_policies"] == old["planners"]
    # a sweep's folder: its JSON lines become the cells
    d = schema.read(schema.folder_document(OLD / "sweeps"))
    rows = read_jsonl(OLD / "sweeps" / "scenario1_delta_H.jsonl")
    assert [(c.keys["mode"], c.keys["delta"], c.keys["H"]) for c in d.cells] == [
        (r["mode"], r["delta"], r["H"]) for r in rows
    ]
    for c, r in zip(d.cells, rows, strict=True):
        assert c.metrics.to_json() == r["metrics"] and c.extra["C_t0"] == r["C_t0"]
    # a document in the schema comes back as it is
    doc = schema.folder_document(OLD / "scenario1")
    assert schema.upgrade(doc) == doc
    # and the report reads the older folders through the migration
    from cpjax.report.study import load

    for name, labels in (("scenario1", ["open loop", "closed loop"]),
                         ("sweeps", ["closed loop, δ = 0.01, H = 5",
                                     "closed loop, δ = 0.01, H = 10"])):  # fmt: skip
        assert [c.name for c in load(OLD / name).cells] == labels


def test_cpjax_upgrade_results_rewrites_a_folder_in_the_schema(tmp_path):
    from cpjax.cli import main

    for name in ("scenario1", "sweeps"):
        shutil.copytree(OLD / name, tmp_path / name)
    assert main(["upgrade-results", str(tmp_path / "scenario1"), str(tmp_path / "sweeps")]) == 0
    first = (tmp_path / "scenario1" / "metrics.json").read_text()
    assert json.loads(first)["schema"] == schema.SCHEMA
    assert schema.read_file(tmp_path / "sweeps" / "metrics.json").study == "sweep"
    # a second upgrade changes nothing
    assert main(["upgrade-results", str(tmp_path / "scenario1")]) == 0
    assert (tmp_path / "scenario1" / "metrics.json").read_text() == first
    assert main(["upgrade-results", str(tmp_path / "missing")]) == 2
