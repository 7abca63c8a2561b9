"""What counts as a plan that used region slack: a slack above ``SLACK_TOL`` (1 mm, not
0.1 m) in a solve whose plan was applied (a failed solve's plan never is, so its slack
is no slack episode however large). Checked on built results, no planner run."""

import numpy as np

from cpjax.conformal import table_from_scores
from cpjax.episodes import BatchResult
from cpjax.episodes.metrics import summarize, verdict_of, violations_by_slack
from cpjax.types import STATUS_DTYPE, Status

T = 4
B = 3


def _table():
    return table_from_scores(np.full((50, T, T), 0.3), 0.5, T)


def _status():
    return np.full((B, T), Status.SOLVED.value, STATUS_DTYPE)


def _result(slack, status=None, fallback=None) -> BatchResult:
    """B closed-loop episodes that all reach the goal 1 m clear of every agent, with the
    given per-solve slack f64[B, T], statuses and fallback steps."""
    x = np.zeros((B, T + 1, 4))
    x[:, :, 0] = np.linspace(-3.0, 3.0, T + 1)
    return BatchResult(
        mode="closed",
        x=x,
        u=np.zeros((B, T, 2)),
        status=_status() if status is None else status,
        iterations=np.full((B, T), 3),
        qp_iterations=np.full((B, T), 30),
        slack=np.asarray(slack, np.float64),
        solve_time_s=np.full((B, T), 1e-3),
        fallback=np.zeros((B, T), bool) if fallback is None else fallback,
        margin=np.full((B, T), 1.0),
        margin_cont=np.full((B, T), 1.0),
        cost=np.ones(B),
        goal_reached=np.ones(B, bool),
        scores=np.full((B, T, T), 0.1, np.float32),
        covered=np.ones((B, T, T), bool),
        wall_s=0.0,
        eps=0.5,
        H=T,
    )


def test_a_centimetre_of_slack_counts_and_a_tenth_of_a_millimetre_does_not():
    """1 cm of region slack (above 1 mm, below 0.1 m) in one solve of episode 0 makes
    it a slack episode; 0.1 mm in episode 1 stays below the tolerance."""
    slack = np.zeros((B, T))
    slack[0, 2] = 0.01
    slack[1, 1] = 1e-4
    r = _result(slack)
    np.testing.assert_array_equal(r.slack_solves()[:, 2], [True, False, False])
    assert r.slack_solves().sum() == 1
    table = _table()
    m = summarize(r, table)
    assert m.slack_steps.count == 1 and m.episodes_with_slack.count == 1
    assert violations_by_slack(r)["with_slack"] == {"violations": 0, "episodes": 1}
    v = m.verdict
    assert v.premises["no_slack"] == 1
    assert v.value != "HELD"  # the theorems assume no slack
    # the same episodes without that centimetre hold every premise
    slack[0, 2] = 0.0
    clean = summarize(_result(slack), table)
    assert clean.episodes_with_slack.count == 0
    assert clean.verdict.premises["no_slack"] == 0


def test_a_failed_solve_with_slack_is_a_fallback_not_a_slack_episode():
    """Episode 0's solve at t = 2 failed (INFEASIBLE: its plan, needing 0.5 m of slack,
    was never applied; a fallback ran): a fallback episode and no slack episode.
    Episode 1 applied a plan with 0.2 m of slack: a slack episode and no fallback."""
    slack = np.zeros((B, T))
    slack[0, 2] = 0.5
    slack[1, 3] = 0.2
    status = _status()
    status[0, 2] = Status.INFEASIBLE.value
    fallback = np.zeros((B, T), bool)
    fallback[0, 2] = True
    r = _result(slack, status, fallback)
    np.testing.assert_array_equal(r.slack_solves().any(axis=1), [False, True, False])
    m = summarize(r, _table())
    assert m.infeasible_steps.count == 1 and m.episodes_with_fallback.count == 1
    assert m.slack_steps.count == 1 and m.episodes_with_slack.count == 1
    assert violations_by_slack(r)["with_slack"]["episodes"] == 1
    broken = verdict_of(r, _table()).to_dict()["premises_broken_episodes"]
    assert broken["no_fallback"] == 1 and broken["no_slack"] == 1
    # with only the failed solve's slack, no episode used slack at all
    slack[1, 3] = 0.0
    only = summarize(_result(slack, status, fallback), _table())
    assert only.slack_steps.count == 0 and only.episodes_with_slack.count == 0
    assert only.verdict.premises["no_slack"] == 0
    assert only.verdict.premises["no_fallback"] == 1
