"""Interval estimates for the rates cpjax reports, and the paired tests the studies run."""

from __future__ import annotations

from scipy.stats import beta


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact two-sided binomial interval for k successes in n trials.

    Returns (0, 1) for n = 0 (nothing observed).
    """
    if n < 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n; got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    a = 1 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def sign_test(wins: int, losses: int) -> float:
    """The exact two-sided sign test's p-value of ``wins`` against ``losses`` (ties left
    out): P(a Binomial(n, 1/2) is at least as far from n/2 as ``wins``), n = wins + losses;
    1 with no untied pair. The studies' paired comparisons (planners, policies) use it."""
    from scipy.stats import binomtest

    n = wins + losses
    return float(binomtest(wins, n, 0.5).pvalue) if n else 1.0
