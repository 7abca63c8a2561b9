"""A user's planner, defined here, through scenario 1's study and its report: the study's
tables, verdicts and report judge it as they judge the SQP (``run_episodes`` has no
planner-specific code)."""

import dataclasses

import numpy as np

from cpjax.episodes.planners import PlanReport
from cpjax.results.schema import read_file
from cpjax.studies import PlannerConfig, Scenario1Config, Scenario1Study


class GoToGoal:
    """A user's planner: steer at the goal, at the speed that arrives as the mission
    ends; it does not say whether it kept the regions (no slack in its report)."""

    name = "go_to_goal"
    safety = None

    def __init__(self, cfg):
        self.cfg = cfg

    def init(self, B, x0, goal, T, spec):
        return 0  # the state: how many steps it planned

    def plan(self, state, step):
        to = step.goal - step.x[:, :2]
        heading = np.arctan2(to[:, 1], to[:, 0]) - step.x[:, 2]
        phi = np.clip(np.arctan2(np.sin(heading), np.cos(heading)), -0.5, 0.5)
        v_ref = np.linalg.norm(to, axis=1) / (step.M * self.cfg.dt)
        a = np.clip((v_ref - step.x[:, 3]) / self.cfg.dt, -self.cfg.a_max, self.cfg.a_max)
        return np.stack([phi, a], axis=1), state + 1, PlanReport.make(step.B)


def test_a_planner_of_this_file_runs_through_the_scenario1_study_and_its_report(tmp_path):
    name = f"{__name__}:GoToGoal"
    cfg = dataclasses.replace(
        Scenario1Config.quick(),
        recordings=175,
        split=(1, 170, 4),
        predictor="cv",
        T=8,
        processes=1,
        paper_eps0=False,
        planner=PlannerConfig(name),
    )
    out = tmp_path / "out"
    Scenario1Study(cfg).run(out, tmp_path / "cache", progress=False)
    from cpjax.report.html import write_report

    page = write_report(out)
    doc = read_file(out / "metrics.json")
    m = {c.keys["controller"]: c.metrics for c in doc.cells}
    for mode in ("open", "closed"):
        v = m[mode].verdict
        assert m[mode].episodes == 4 and doc.cell(controller=mode).keys["planner"] == name
        # it cannot say whether it used slack, nor what it keeps between samples
        assert v.premises["slack_known"] == 4
        assert v.premises["continuous_time"] == 4
        assert v.value != "HELD"
        assert m[mode].cost.all.mean > 0
    assert f"Planner: `{name}`" in (out / "table.md").read_text()
    html = page.read_text()
    assert "slack" in html and m["closed"].verdict.text in html
    from cpjax import configfile

    assert configfile.load(Scenario1Config, out / "config.toml").planner.name == name


def test_the_planner_is_chosen_by_name_on_the_command_line_and_in_a_config_file(tmp_path):
    import pytest

    from cpjax import cli, configfile

    f = tmp_path / "c.toml"
    f.write_text('[planner]\nname = "sampling"\n')
    assert configfile.load(Scenario1Config, f).planner == PlannerConfig("sampling")
    f.write_text('[planner]\nname = "rrt"\n')
    with pytest.raises(configfile.ConfigError, match="one of sqp, ipopt, sampling, cbf"):
        configfile.load(Scenario1Config, f)
    args = cli.build_parser().parse_args(["sweep", "--quick", "--planner", "cbf"])
    assert cli._planner(args) == PlannerConfig("cbf")
    built = PlannerConfig(f"{__name__}:GoToGoal").build(Scenario1Config().mpc)
    assert isinstance(built, GoToGoal) and built.cfg == Scenario1Config().mpc
    assert PlannerConfig().build(Scenario1Config().mpc) == Scenario1Config().mpc  # the SQP


def test_the_planner_comparison_pairs_every_planner_with_the_first(tmp_path):
    import pytest

    pytest.importorskip("casadi")
    from cpjax.studies import PlannersConfig, PlannersStudy

    base = dataclasses.replace(
        Scenario1Config.quick(), recordings=175, split=(1, 170, 4), predictor="cv", T=8,
        processes=1,
    )  # fmt: skip
    cfg = PlannersConfig(base=base, planners=("sqp", "sampling", "cbf", f"{__name__}:GoToGoal"),
                         modes=("closed",), test_episodes=4)  # fmt: skip
    out = tmp_path / "out"
    PlannersStudy(cfg).run(out, tmp_path / "cache", progress=False)
    doc = read_file(out / "metrics.json")
    m = {f"{c.keys['planner']}/{c.keys['mode']}": c.metrics for c in doc.cells}
    p = doc.fields["paired"]
    assert list(m) == [f"{name}/closed" for name in cfg.planners]
    assert list(p) == [f"{name}/closed" for name in cfg.planners[1:]]
    mine = m[f"{__name__}:GoToGoal/closed"]
    assert mine.episodes_slack_unknown == 4 and mine.verdict.value != "HELD"
    assert m["sqp/closed"].episodes_slack_unknown == 0
    for key, row in p.items():
        v = row["violations"]
        # the paired counts are the per-episode difference of the two runs' violations
        assert v["only_planner"] - v["only_reference"] == (
            m[key].violations.count - m["sqp/closed"].violations.count
        )
        assert 0 <= v["p_value"] <= 1 and row["cost"]["cheaper"] + row["cost"]["dearer"] <= 4
    table = (out / "table.md").read_text()
    for name in cfg.planners:
        assert f"| {name} | closed |" in table
