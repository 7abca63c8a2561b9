"""The metrics of a closed loop whose radii came from a region policy: the verdict
never says HELD for radii no theorem covers, the radii and the miscoverage are those the
planner used (C_used), each checked against a plain loop."""

import dataclasses

import numpy as np
import pytest
import scaling_case as case

from cpjax.conformal import table_from_scores
from cpjax.episodes import run_episodes
from cpjax.episodes.metrics import summarize
from cpjax.episodes.policies import ConstantInflation, FixedTable
from cpjax.predictors import ConstantVelocity

T = case.T


@pytest.fixture(scope="module")
def runs():
    ep = case.episodes(6, seed=7)
    # wide regions, so the fixed table's run has every premise: HELD
    table = table_from_scores(np.full((60, T, T), 0.05), 0.5, T)
    fixed = run_episodes(case.CFG, ConstantVelocity(), table, ep, case.X0, case.GOAL)
    const = run_episodes(
        case.CFG,
        ConstantVelocity(),
        table,
        ep,
        case.X0,
        case.GOAL,
        policy=ConstantInflation.matching(table),
    )
    return table, fixed, const


def test_radii_no_theorem_covers_are_never_held(runs):
    table, fixed, const = runs
    mf, mc = summarize(fixed, table), summarize(const, table)
    assert mf.policy == "fixed" and mc.policy != "fixed"
    if mf.verdict.value == "HELD":  # the same run with the same radii...
        assert np.allclose(const.C_used[:, 0, 0], table.C[0, 0])
    # ...under a policy is not: the guarantee premise is broken, and named
    assert mc.verdict.value != "HELD"
    assert mc.verdict.premises["guarantee_defined"] == const.B
    assert "radii chosen by the constant policy" in " ".join(mc.verdict.reasons)


def test_the_radii_and_miscoverage_are_those_used_by_a_loop(runs):
    table, _, const = runs
    m = summarize(const, table)
    planned, missed, cells = [], np.zeros(T), np.zeros(T)
    for b in range(const.B):
        for t in range(T):
            for k in range(1, T + 1):
                if k <= min(const.H, T - t):
                    planned.append(const.C_used[b, t, k - 1])
                if t + k <= T:
                    cells[k - 1] += 1
                    missed[k - 1] += const.scores[b, t, k - 1] > const.C_used[b, t, k - 1]
    assert m.regions_planned.mean == pytest.approx(np.mean(planned))
    assert m.regions_planned.max == pytest.approx(np.max(planned))
    assert m.miscoverage_used.per_horizon == pytest.approx(list(missed / cells))
    assert m.miscoverage_used.one_step.count == missed[0]
    assert m.miscoverage_used.target == table.delta_bar


def test_the_miscoverage_fails_when_the_radii_shrink(runs):
    """A metric that cannot fail is a defect: radii of zero miss every scored cell."""
    table, fixed, _ = runs
    shrunk = dataclasses.replace(fixed, C_used=np.zeros_like(fixed.C_used), policy="shrunk")
    shrunk.covered = fixed.scores <= 0
    m = summarize(shrunk, table)
    assert m.miscoverage_used.one_step.rate > 0.5
    assert m.regions_planned.max == 0.0


def test_an_infinite_radius_breaks_the_finite_regions_premise(runs):
    table, _, const = runs
    C = const.C_used.copy()
    C[0, 3, 0] = np.inf
    r = dataclasses.replace(const, C_used=C)
    m = summarize(r, table)
    assert m.regions_planned.infinite == 1
    assert m.verdict.premises["regions_finite"] == r.B
    assert "1 radii the constant policy gave were infinite" in " ".join(m.verdict.reasons)
    assert FixedTable(table).name == "fixed"


def test_a_fixed_table_run_summarised_with_another_table_is_refused(runs):
    table, fixed, _ = runs
    other = table_from_scores(np.full((60, T, T), 0.2), 0.5, T)
    with pytest.raises(ValueError, match="other than the one these episodes planned with"):
        summarize(fixed, other)


def test_the_coverage_block_of_a_policy_is_that_of_its_radii_and_can_fail(runs):
    """For a policy the coverage events are those of C_used, with no theorem's level:
    radii of zero make the one-step event fail in every episode that has an agent."""
    table, fixed, const = runs
    m = summarize(const, table)
    one = m.coverage.one_step
    assert one.guaranteed is None
    assert one.covered == int(const.covered[:, :, 0].all(axis=1).sum())
    shrunk = dataclasses.replace(fixed, C_used=np.zeros_like(fixed.C_used), policy="shrunk")
    shrunk.covered = fixed.scores <= 0
    low = summarize(shrunk, table).coverage.one_step
    assert low.covered == int((fixed.scores[:, :, 0] <= 0).all(axis=1).sum()) < fixed.B
