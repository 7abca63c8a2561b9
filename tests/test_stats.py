"""The paired tests the studies run (cpjax.stats.sign_test, episodes.metrics.paired_tests)
against a naive binomial sum and a loop over episodes."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from cpjax.episodes.metrics import paired_tests
from cpjax.stats import sign_test


def _naive(w, l):
    """Two-sided exact sign test: the probability of an outcome no more likely than w."""
    n = w + l
    if n == 0:
        return 1.0
    pk = [math.comb(n, k) / 2**n for k in range(n + 1)]
    return min(1.0, sum(p for p in pk if p <= pk[w] * (1 + 1e-7)))


@pytest.mark.parametrize("w,l", [(0, 0), (3, 0), (0, 7), (5, 5), (12, 3), (1, 9), (40, 25)])
def test_the_sign_test_is_the_binomial_sum(w, l):
    assert sign_test(w, l) == pytest.approx(_naive(w, l), rel=1e-9)


def test_paired_tests_count_the_runs_only_one_side_violated_or_reached():
    rng = np.random.default_rng(0)
    B = 50

    def run():
        return SimpleNamespace(
            B=B, violated=rng.random(B) < 0.3, goal_reached=rng.random(B) < 0.7,
            cost=rng.uniform(1, 2, B),
        )  # fmt: skip

    ref, other = run(), run()
    out = paired_tests(ref, other)
    only_p = sum(1 for b in range(B) if other.violated[b] and not ref.violated[b])
    only_r = sum(1 for b in range(B) if ref.violated[b] and not other.violated[b])
    assert out["violations"]["only_planner"] == only_p
    assert out["violations"]["only_reference"] == only_r
    assert out["violations"]["p_value"] == pytest.approx(_naive(only_p, only_r), rel=1e-9)
    cheaper = sum(1 for b in range(B) if other.cost[b] < ref.cost[b])
    assert out["cost"]["cheaper"] == cheaper and out["cost"]["dearer"] == B - cheaper
    with pytest.raises(ValueError, match="same episodes"):
        paired_tests(ref, SimpleNamespace(B=3))
