"""Slack only where no plan exists (#25): the slack rescue removes slack where a slack-free
plan exists, and the Ipopt check tells such episodes from those where none does."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip(
    "casadi", reason='CasADi is not installed (it comes with pip install -e ".[test]")'
)

sys.path.insert(0, str(Path(__file__).parent))
from test_safety import CFG, DT, GOAL, X0, T, _head_on, _table  # noqa: E402

from cpjax.data import Trajectories  # noqa: E402
from cpjax.episodes import run_episodes  # noqa: E402
from cpjax.episodes.metrics import summarize, table_rows  # noqa: E402
from cpjax.episodes.runner import Predictions  # noqa: E402
from cpjax.episodes.slack_check import check_slack, slack_split, slack_text  # noqa: E402
from cpjax.predictors import ConstantVelocity  # noqa: E402


def _head_on_run(rescue: bool):
    table = _table(0.05)
    ep = _head_on(12, seed=2)
    pred = Predictions.of(ConstantVelocity(), ep, table.T, table.H)
    cfg = dataclasses.replace(CFG, slack_rescue=rescue)
    r = run_episodes(cfg, None, table, ep, X0, GOAL, mode="open", predictions=pred)
    return cfg, table, ep, pred, r


def test_the_slack_rescue_removes_slack_where_a_plan_exists():
    """Head-on walkers: the soft SQP alone applies slack in several episodes, and Ipopt
    with hard regions finds a slack-free plan for every one of them (the planner's
    weakness); with the rescue (hard regions from other starts) none is left."""
    cfg, table, ep, pred, r = _head_on_run(rescue=False)
    slack = r.slack_solves().any(axis=1)
    assert slack.sum() >= 3
    c = check_slack(cfg, r, ep, pred, GOAL)
    assert c.episodes == tuple(np.nonzero(slack)[0])
    assert c.slack_free == c.episodes and c.no_plan == ()
    assert c.steps >= len(c.episodes) and c.starts == 2 + len(cfg.cold_restarts)
    m = dataclasses.replace(summarize(r, table), slack_check=slack_split(cfg, r, ep, pred, GOAL))
    n = int(slack.sum())
    assert slack_text(m) == f"{n} ({n} with a slack-free plan)"
    assert f"| {n} ({n} with a slack-free plan) |" in "\n".join(table_rows({"open": m}))
    cfg, table, ep, pred, fixed = _head_on_run(rescue=True)
    assert not fixed.slack_solves().any()
    assert not fixed.violated.any() and fixed.goal_reached.all()
    assert slack_split(cfg, fixed, ep, pred, GOAL)["slack_episodes"] == 0


def test_a_pedestrian_at_the_start_forces_slack_and_ipopt_finds_no_plan():
    """A pedestrian standing 0.3 m from the robot's start (ε = 0.5 m): no plan keeps it out
    of the first interval, the rescue cannot help, and Ipopt finds no slack-free plan."""
    table = _table(0.05)
    S = 2 + T + 1
    pos = np.zeros((2, S, 1, 2), np.float32)
    pos[:, :, 0] = (-3.0, 0.3)
    pos[1, :, 0] = (0.0, 6.0)  # episode 1: out of the way
    ep = Trajectories(pos, np.ones((2, S, 1), bool), DT, 2)
    pred = Predictions.of(ConstantVelocity(), ep, table.T, table.H)
    r = run_episodes(CFG, None, table, ep, X0, GOAL, mode="open", predictions=pred)
    assert r.slack_solves().any(axis=1).tolist() == [True, False]
    c = check_slack(CFG, r, ep, pred, GOAL)
    assert c.episodes == (0,) and c.no_plan == (0,) and c.slack_free == ()
    m = summarize(r, table)
    assert m.episodes_with_slack.count == 1
    m = dataclasses.replace(m, slack_check=slack_split(CFG, r, ep, pred, GOAL))
    assert slack_text(m) == "1 (0 with a slack-free plan)"
    m = dataclasses.replace(m, slack_check={"checked": False, "why": "CasADi is not installed"})
    assert slack_text(m) == "1 (not checked: CasADi is not installed)"
