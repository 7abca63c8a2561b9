import math
from fractions import Fraction

import numpy as np
import pytest

from cpjax.conformal import (
    InfiniteRegionsWarning,
    InsufficientCalibrationData,
    bonferroni_delta,
    conformal_quantile,
    min_calibration_size,
    quantile_index,
)


def naive_p(K, delta_bar: Fraction):
    # independent: smallest integer p with p >= (K+1)(1-δ̄), by search
    target = (K + 1) * (1 - delta_bar)
    p = 0
    while p < target:
        p += 1
    return p


@pytest.mark.parametrize("K", [1, 9, 19, 99, 1999, 2000])
@pytest.mark.parametrize("delta", ["0.05", "0.1", "0.3", "0.2", "1/3", "0.0025"])
def test_quantile_index_matches_search(K, delta):
    d = Fraction(delta)
    assert quantile_index(K, d) == naive_p(K, d)
    assert quantile_index(K, float(d) if "/" not in delta else d) == naive_p(K, d)


def test_exact_integer_edge_is_not_rounded_up():
    # (K+1)(1-δ̄) is exactly an integer: p must equal it, not it + 1.
    assert quantile_index(9, 0.3) == 7  # 10 * 0.7
    assert quantile_index(19, 0.05) == 19  # 20 * 0.95
    assert quantile_index(1999, 0.0025) == 1995  # 2000 * 0.9975
    # float arithmetic (and the double's exact binary value) would get this one wrong:
    assert quantile_index(99, 0.57) == 43  # 100 * 0.43
    assert math.ceil(100 * (1 - 0.57)) == 44
    assert quantile_index(99, Fraction(0.57)) == 44  # the double nearest 0.57 lies just below it


def test_tiny_delta_bar_and_p_equal_K_and_p_above_K():
    assert quantile_index(10**6, Fraction(1, 10**9)) == 10**6 + 1  # > K
    assert quantile_index(19, 0.05) == 19  # p = K
    assert quantile_index(18, 0.05) == 19  # p > K
    s = np.arange(1.0, 20.0)[:, None]  # K = 19
    assert conformal_quantile(s, 0.05)[0] == 19.0  # the largest score
    with pytest.warns(InfiniteRegionsWarning, match="K=18"):
        assert np.isinf(conformal_quantile(s[:-1], 0.05, on_infinite="warn")[0])
    with pytest.raises(InsufficientCalibrationData, match="K=18.*at least K=19"):
        conformal_quantile(s[:-1], 0.05)  # the default


@pytest.mark.parametrize("delta,T", [(0.05, 1), (0.05, 20), (0.05, 30), (0.1, 7), (0.01, 3)])
def test_min_calibration_size_is_smallest(delta, T):
    K = min_calibration_size(delta, T)
    dbar = bonferroni_delta(delta, T)
    assert quantile_index(K, dbar) <= K
    if K > 1:
        assert quantile_index(K - 1, dbar) > K - 1


def test_known_min_sizes():
    assert min_calibration_size(0.05, 20) == 399
    assert min_calibration_size(0.05, 30) == 599
    assert min_calibration_size(0.05) == 19


@pytest.mark.parametrize("bad", [0, 1, 1.5, -0.1, float("nan"), "0.1", True])
def test_bad_delta_raises(bad):
    with pytest.raises(ValueError, match="delta"):
        bonferroni_delta(bad, 20)


@pytest.mark.parametrize("T", [0, -3, 2.5])
def test_bad_T_raises(T):
    with pytest.raises(ValueError, match="T="):
        bonferroni_delta(0.05, T)


def test_quantile_is_pth_smallest(rng):
    s = np.abs(rng.normal(size=(501, 4, 3)))
    p = quantile_index(501, 0.1)
    C = conformal_quantile(s, 0.1)
    np.testing.assert_array_equal(C, np.sort(s, axis=0)[p - 1])
