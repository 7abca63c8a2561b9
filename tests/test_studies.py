"""The studies on tiny configurations: every output is written and the table agrees with
the metrics; the skeleton runs any config plus hooks; the cache trains once."""

import dataclasses
import json
from typing import Any

import pytest

from cpjax.episodes.safety import Verdict
from cpjax.predictors import TrainConfig
from cpjax.results.schema import document, read, read_file
from cpjax.studies import (
    Calibration,
    Data,
    PredictorSpec,
    Report,
    Scenario1Config,
    Scenario1Study,
    Scenario2Config,
    Scenario2Study,
    ShiftConfig,
    ShiftLevel,
    ShiftStudy,
    StudyCache,
    TrainedStudy,
)
from cpjax.studies.cache import cache_key

VERDICTS = {v.value for v in Verdict}


def test_scenario1_pipeline_writes_consistent_outputs(tmp_path):
    cfg = dataclasses.replace(
        Scenario1Config(),
        recordings=175,
        split=(1, 170, 4),
        predictor="cv",
        T=8,
        delta=0.05,
        processes=1,
    )
    doc = Scenario1Study(cfg).run(tmp_path / "out", tmp_path / "cache", progress=False)
    out = tmp_path / "out"
    for f in ("table.md", "metrics.json", "fig2_scores.png", "fig3_snapshots.png", "episode.gif"):
        assert (out / f).stat().st_size > 0, f
    on_disk = read_file(out / "metrics.json")
    assert on_disk.study == "scenario1" and on_disk.cells == read(doc).cells
    m = {c.keys["controller"]: c.metrics for c in on_disk.cells}
    assert on_disk.cell(controller="closed").label == "closed loop"
    assert m["open"].episodes == m["closed"].episodes == 4
    table = (out / "table.md").read_text()
    # the paper's cost comparison runs at ε = 0; the headline safety at ε > 0
    assert f"{m['closed_eps0'].cost.all.mean:.1f}" in table
    assert m["closed_eps0"].eps == 0 and m["closed"].eps == cfg.mpc.eps > 0
    assert m["closed_eps0"].verdict.text in ("NOT_ESTABLISHED", "VIOLATED")
    assert "not measurable at ε = 0" in table
    c0 = m["closed"].coverage.joint_t0
    assert f"{c0.covered}/{c0.total}" in table
    for mode in ("open", "closed"):
        v = m[mode].verdict
        assert v.text in VERDICTS
        assert f"**{mode.capitalize()} loop: {v.text}**" in table
    assert "Verdicts: **HELD**" in table and "**CERTIFIED**" in table  # the legend
    assert doc["provenance"]["seed"] == 0 and "versions" in doc["provenance"]
    # the effective config, written beside the results, reruns the study (--config)
    from cpjax import configfile

    assert configfile.load(Scenario1Config, out / "config.toml") == cfg


def test_scenario2_pipeline_on_imported_recordings(tmp_path, scenario2_records):
    path, cache = scenario2_records  # conftest.py: shared with the planners study's tests
    cfg = dataclasses.replace(
        Scenario2Config(),
        recordings_path=str(path),
        split=(2, 105, 3),
        epochs=1,
        T_cal=5,
        H=3,
        mission_steps=6,
        processes=1,
    )
    Scenario2Study(cfg).run(tmp_path / "out", cache, progress=False)
    m = read_file(tmp_path / "out" / "metrics.json").cell(controller="closed").metrics
    assert m.episodes == 3
    pooled = m.one_step_pooled
    assert pooled["all_steps"]["total"] == 3 * 6
    assert 0.0 <= pooled["all_steps"]["rate"] <= 1.0
    assert (tmp_path / "out" / "fig5_snapshots.png").stat().st_size > 0


def test_too_few_recordings_is_a_clear_error(tmp_path):
    cfg = dataclasses.replace(Scenario2Config(), recordings_path=str(tmp_path / "x.csv"))
    with pytest.raises(FileNotFoundError):
        Scenario2Study(cfg).run(tmp_path / "out", tmp_path / "cache", progress=False)
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_shift_study_writes_every_cell_with_a_verdict_and_resumes(tmp_path):
    base = dataclasses.replace(
        Scenario1Config(),
        recordings=175,
        split=(1, 170, 4),
        predictor="cv",
        T=8,
        processes=1,
    )
    levels = (ShiftLevel("x1", 1.0), ShiftLevel("x1.5", 1.5))
    cfg = ShiftConfig(base=base, levels=levels, test_episodes=3)
    out = tmp_path / "shift"
    doc = ShiftStudy(cfg).run(out, tmp_path / "cache", progress=False)
    n = len(doc["controllers"])  # open, closed, the sample-time ablation and two more
    assert n == 5 and "closed_samples" in doc["controllers"]
    assert len(doc["cells"]) == 2 * n and doc["cells_computed_this_run"] == 2 * n
    for f in ("table.md", "metrics.json", "shift.png", "cells.jsonl"):
        assert (out / f).stat().st_size > 0, f
    for cell in read_file(out / "metrics.json").cells:
        m = cell.metrics
        assert m.eps == base.mpc.eps > 0
        assert m.verdict.text in VERDICTS
        assert cell.keys["planner"] == "sqp"  # the planner and the region policy, apart
        assert cell.keys["policy"] == ("none" if "no_regions" in cell.keys["controller"]
                                       else "bonferroni")  # fmt: skip
        if cell.keys["controller"] == "closed_planner_eps0":
            assert m.planner_eps == 0 and m.verdict.text != "HELD"
    table = (out / "table.md").read_text()
    assert "closed loop, no regions" in table and "x1.5" in table
    from cpjax import configfile

    assert configfile.load(ShiftConfig, out / "config.toml") == cfg
    again = ShiftStudy(cfg).run(out, tmp_path / "cache", progress=False)
    assert again["cells_computed_this_run"] == 0 and again["cells"] == doc["cells"]
    # another planner added (issue #27): only its cells run, paired against the SQP's
    more = dataclasses.replace(cfg, planners=("sampling",))
    both = ShiftStudy(more).run(out, tmp_path / "cache", progress=False)
    assert both["cells_computed_this_run"] == 2 and len(both["cells"]) == 2 * (n + 1)
    cells = read(both).cells
    added = [c for c in cells if c.keys["controller"] == "closed_by_sampling"]
    assert len(added) == 2 and all(c.metrics.planner == "sampling" for c in added)
    assert all(c.keys["planner"] == "sampling" for c in added)
    closed = {c.keys["level"]: c for c in cells if c.keys["controller"] == "closed"}
    for c in added:
        pr, ref = c.extra["paired_with_closed"], closed[c.keys["level"]]
        # the paired counts agree with the two cells' own violation and goal counts
        v, g = pr["violations"], pr["goal"]
        diff_v = c.metrics.violations.count - ref.metrics.violations.count
        diff_g = c.metrics.goal_reached.count - ref.metrics.goal_reached.count
        assert v["only_planner"] - v["only_reference"] == diff_v
        assert g["only_planner"] - g["only_reference"] == diff_g
        assert pr["cost"]["cheaper"] + pr["cost"]["dearer"] <= 3
        assert 0.0 <= v["p_value"] <= 1.0
    table = (out / "table.md").read_text()
    assert "closed loop, planner sampling" in table and "Planners against the base" in table
    # the resumed run still lists the records of the cells it read back: the report of
    # all cells loads (it refuses a record its metrics do not list)
    from cpjax.report.html import write_report

    records = json.loads((out / "metrics.json").read_text())["records"]
    assert len(records) == len(both["cells"])
    assert write_report(out).stat().st_size > 0
    with pytest.raises(ValueError, match="differ from the base planner"):
        dataclasses.replace(cfg, planners=("sqp",))
    with pytest.raises(ValueError, match="planner name must be one of"):
        dataclasses.replace(cfg, planners=("nope",))


# -- the skeleton and the cache ---------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _CoverageConfig:
    """A study of one's own: random walkers, constant velocity, coverage on the test set."""

    recordings: int = 150
    split: tuple[int, int, int] = (10, 120, 20)
    delta: float = 0.2
    T: int = 4
    seed: int = 3

    def to_dict(self):
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class _CoverageStudy(TrainedStudy[_CoverageConfig, Calibration, Any]):
    config: _CoverageConfig = _CoverageConfig()
    name = "coverage"

    @property
    def seed(self):
        return self.config.seed

    def data(self, ctx):
        from cpjax.sim.synthetic import WalkerConfig, random_walkers

        c = self.config
        walkers = WalkerConfig(num_steps=c.T + 6, t0=5)
        traj = ctx.cache.trajectories(
            f"walkers_{c.recordings}_{c.seed}",
            lambda: random_walkers(c.recordings, c.seed, walkers),
        )
        return Data(*traj.split(list(c.split), seed=c.seed))

    def predictor_spec(self):
        return PredictorSpec("cv", TrainConfig(), tag="coverage_cv")

    def calibrate(self, predictor, data):
        from cpjax.conformal import calibrate

        return Calibration(calibrate(predictor, data.cal, self.config.delta, self.config.T))

    def episodes(self, prep, ctx):
        from cpjax.conformal import evaluate_coverage

        with ctx.lap("coverage"):
            return evaluate_coverage(prep.predictor, prep.calibration.table, prep.data.test)

    def figures(self, prep, results, ctx):
        (ctx.out / "fig.txt").write_text("drawn")

    def report(self, prep, results, wall_s):
        # every study writes the one schema (cpjax.results.schema); this one has no cells
        doc = document("coverage", [], predictor=prep.predictor_info, coverage=results.to_dict())
        return Report(doc, {"table.md": f"{results.summary()}\n"})


def test_a_config_plus_hooks_runs_through_the_skeleton(tmp_path):
    """Any config plus hooks is a study: the skeleton times every stage, writes the
    metrics with timings and provenance, the config and the texts, and the rerun from
    the cache gives the same document."""
    from cpjax.conformal import calibrate, evaluate_coverage
    from cpjax.predictors import ConstantVelocity
    from cpjax.sim.synthetic import WalkerConfig, random_walkers

    cfg = _CoverageConfig()
    out = tmp_path / "out"
    doc = _CoverageStudy(cfg).run(out, tmp_path / "cache", progress=False)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["coverage"] == doc["coverage"]
    assert set(doc["timings_s"]) == {"data", "predictor", "calibration", "coverage", "figures"}
    assert doc["provenance"]["config"] == cfg.to_dict() and doc["provenance"]["seed"] == cfg.seed
    assert doc["predictor"] == {"name": "constant_velocity"}
    assert (out / "table.md").read_text().strip() and (out / "fig.txt").read_text() == "drawn"
    assert (tmp_path / "cache" / f"walkers_{cfg.recordings}_{cfg.seed}.npz").exists()
    # the same numbers as the layers called by hand
    traj = random_walkers(cfg.recordings, cfg.seed, WalkerConfig(num_steps=cfg.T + 6, t0=5))
    _, cal, test = traj.split(list(cfg.split), seed=cfg.seed)
    table = calibrate(ConstantVelocity(), cal, cfg.delta, cfg.T)
    assert doc["coverage"] == evaluate_coverage(ConstantVelocity(), table, test).to_dict()
    again = _CoverageStudy(cfg).run(out, tmp_path / "cache", progress=False)
    assert again["coverage"] == doc["coverage"]


def test_the_study_locks_its_results_folder(tmp_path):
    from cpjax.io import OutputLock, OutputLocked

    with OutputLock(tmp_path / "out"), pytest.raises(OutputLocked):
        _CoverageStudy().run(tmp_path / "out", tmp_path / "cache", progress=False)


def test_the_cache_trains_a_predictor_once_and_keys_it_by_its_data(tmp_path):
    import numpy as np

    from cpjax.predictors import prediction_sweep
    from cpjax.sim.synthetic import WalkerConfig, random_walkers

    walkers = WalkerConfig(num_steps=16, t0=5)
    train_a = random_walkers(12, 0, walkers)
    train_b = random_walkers(12, 1, walkers)
    cache = StudyCache(tmp_path / "cache")
    spec = PredictorSpec("lstm", TrainConfig(epochs=1, rollout_horizon=4), "t_lstm", ("a",))
    first, info = cache.predictor(spec, train_a, progress=False)
    assert info["cached_checkpoint"] is False and info["name"] == "lstm"
    again, info2 = cache.predictor(spec, train_a, progress=False)
    assert info2["cached_checkpoint"] is True and info2["train_log"] == info["train_log"]
    pa = prediction_sweep(first, train_a, 4, 4)[0]
    pb = prediction_sweep(again, train_a, 4, 4)[0]
    np.testing.assert_array_equal(np.asarray(pa), np.asarray(pb))
    # other training data, or another identity, name another checkpoint
    assert cache.checkpoint_dir(spec, train_b) != cache.checkpoint_dir(spec, train_a)
    other = dataclasses.replace(spec, identity=("b",))
    assert cache.checkpoint_dir(other, train_a) != cache.checkpoint_dir(spec, train_a)
    # another architecture too; the default one keeps the key it had before the field
    small = dataclasses.replace(spec, architecture={"hidden": 8})
    assert cache.checkpoint_dir(small, train_a) != cache.checkpoint_dir(spec, train_a)
    key = cache_key(["a", spec.train.to_dict(), train_a.digest()])
    assert cache.checkpoint_dir(spec, train_a).name == f"t_lstm_{key}"
    with pytest.raises(ValueError, match="cv, lstm or social_lstm"):
        cache.predictor(dataclasses.replace(spec, model="gru"), train_a)


def test_adaptive_study_writes_every_cell_judged_by_the_radii_it_used(tmp_path):
    from scaling_case import tiny_scenario1

    from cpjax.studies import AdaptiveConfig, AdaptiveStudy
    from cpjax.studies.config import POLICIES

    base = tiny_scenario1()
    cfg = AdaptiveConfig(base=base, test_episodes=3)
    out = tmp_path / "adaptive"
    doc = AdaptiveStudy(cfg).run(out, tmp_path / "cache", progress=False)
    n = len(POLICIES)  # four region policies and the sample-time planner's ablation
    assert n == 5 and "bonferroni_samples" in POLICIES
    assert len(doc["cells"]) == 4 * n and doc["cells_computed_this_run"] == 4 * n
    for f in ("table.md", "metrics.json", "adaptive.png", "cells.jsonl", "config.toml"):
        assert (out / f).stat().st_size > 0, f
    # the cells name the region policy and the planner apart (issue #29)
    cells = read(doc).cells
    assert all(c.keys["planner"] == "sqp" for c in cells)
    by = {(c.keys["condition"], c.keys["policy"]): c.metrics for c in cells}
    for (_cond, policy), m in by.items():
        assert m.episodes == 3 and m.mode == "closed"
        fixed = {"bonferroni": "fixed", "joint_lp": "fixed", "bonferroni_samples": "fixed"}
        assert m.policy == fixed.get(policy, policy)
        if policy in ("aci", "constant"):  # no theorem covers these radii
            assert m.verdict.text != "HELD"
            assert m.verdict.premises["guarantee_defined"] == 3
        # the table's own per-cell level: δ/T for Bonferroni (and the policies built on
        # it), δ for a joint table (its quantile covers all cells at once)
        level = base.delta if policy == "joint_lp" else base.delta / base.T
        assert m.miscoverage_used.target == pytest.approx(level)
    # the constant policy plans with one radius everywhere: the Bonferroni table's mean
    c = by[("exchangeable", "constant")].regions_planned
    assert c.mean == pytest.approx(c.max)
    # the reactive column moved the agents: its episodes differ from the replayed ones
    assert by[("reactive", "bonferroni")] != by[("exchangeable", "bonferroni")]
    table = (out / "table.md").read_text()
    assert "ACI (ACP-MPC)" in table and "reactive" in table
    from cpjax import configfile
    from cpjax.report.study import load

    assert configfile.load(AdaptiveConfig, out / "config.toml") == cfg
    study = load(out)
    assert study.kind == "adaptive" and len(study.cells) == 4 * n
    assert all(c.records is not None for c in study.cells)
    assert set(POLICIES) == {c.label["policy"] for c in study.cells}
    # each policy paired with the Bonferroni row on the same scenes, from the records
    paired = doc["paired_violations_vs_bonferroni"]
    assert len(paired) == 4 * (n - 1)
    recs = {(c.label["condition"], c.label["policy"]): c.records for c in study.cells}
    for q in paired:
        a = recs[q["condition"], q["policy"]]["violated"]
        b = recs[q["condition"], "bonferroni"]["violated"]
        assert (q["only_policy"], q["only_bonferroni"]) == ((a & ~b).sum(), (~a & b).sum())
        assert 0 <= q["p_value"] <= 1
    again = AdaptiveStudy(cfg).run(out, tmp_path / "cache", progress=False)
    assert again["cells_computed_this_run"] == 0 and again["cells"] == doc["cells"]


def test_the_adaptive_policies_keep_their_committed_cell_ids_and_config_file(tmp_path):
    """AdaptiveConfig.policies was called planners: the committed config.toml (which says
    planners) loads into it, and every committed cell's id is still its id (the id
    hashes the config under the historical name), so results/adaptive resumes."""
    from pathlib import Path

    from cpjax import configfile
    from cpjax.io import read_jsonl
    from cpjax.studies import AdaptiveConfig
    from cpjax.studies.adaptive import cell_id

    root = Path(__file__).resolve().parents[1] / "results" / "adaptive"
    assert "planners = [" in (root / "config.toml").read_text()
    cfg = configfile.load(AdaptiveConfig, root / "config.toml")
    rows = read_jsonl(root / "cells.jsonl")
    assert cfg.policies == tuple(dict.fromkeys(r["planner"] for r in rows))
    conditions = {c.name: c for c in cfg.conditions}
    for r in rows:
        assert cell_id(cfg, conditions[r["condition"]], r["planner"], r["run"]) == r["id"]
    # the historical names, in to_dict's order, only where a field was renamed
    back = {v: k for k, v in AdaptiveConfig.RENAMED.items()}
    assert list(cfg.id_dict()) == [back.get(k, k) for k in cfg.to_dict()]
    assert list(cfg.id_dict().values()) == list(cfg.to_dict().values())
    # a config written now says policies and reads back; both names at once are refused
    text = configfile.dumps(cfg)
    assert "policies = [" in text and "planners" not in text.split("[base]")[0]
    (tmp_path / "now.toml").write_text(text)
    assert configfile.load(AdaptiveConfig, tmp_path / "now.toml") == cfg
    (tmp_path / "both.toml").write_text('planners = ["aci"]\npolicies = ["aci"]\n')
    with pytest.raises(configfile.ConfigError, match="planners is the older name of policies"):
        configfile.load(AdaptiveConfig, tmp_path / "both.toml")
