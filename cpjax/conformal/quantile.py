"""The finite-sample conformal quantile (Lemma 1) and its index, in exact arithmetic.

One source of truth: :func:`quantile_index` computes ``p = ⌈(K+1)(1−δ̄)⌉`` with
``fractions.Fraction``; everything else calls it.

A float δ is read as the decimal it prints as (``Fraction(repr(δ))``), not as its binary
value: ``0.3`` is 3/10 although the double nearest 0.3 is slightly below it. Reading the
binary value would make ``(K+1)(1−δ)`` land just above an integer and round p up by one
(K = 9, δ = 0.3 would give p = 8 instead of 7). Pass a ``Fraction`` to be explicit.
"""

from __future__ import annotations

import math
from fractions import Fraction
from numbers import Rational

import jax
import numpy as np

Number = float | int | Fraction


def as_fraction(x: Number, name: str = "delta") -> Fraction:
    """``x`` as an exact fraction; floats are read as their shortest decimal repr."""
    if isinstance(x, bool):
        raise ValueError(f"{name} must be a number in (0, 1); got {x!r}.")
    if isinstance(x, Rational):
        return Fraction(x.numerator, x.denominator)
    if isinstance(x, (float, np.floating)):
        if not math.isfinite(float(x)):
            raise ValueError(f"{name} must be a number in (0, 1); got {x!r}.")
        return Fraction(repr(float(x)))
    raise ValueError(f"{name} must be a number in (0, 1); got {x!r} of type {type(x).__name__}.")


def check_delta(delta: Number, name: str = "delta") -> Fraction:
    """Validate a failure probability δ ∈ (0, 1) and return it as a Fraction."""
    d = as_fraction(delta, name)
    if not 0 < d < 1:
        raise ValueError(
            f"{name} must lie strictly between 0 and 1 (a failure probability); got "
            f"{float(d):g}. For 95 % confidence use {name}=0.05."
        )
    return d


def bonferroni_delta(delta: Number, T: int) -> Fraction:
    """δ̄ = δ / T of Theorem 1, exactly."""
    if int(T) != T or T < 1:
        raise ValueError(f"the mission length T must be a positive integer; got T={T}.")
    return check_delta(delta) / int(T)


def quantile_index(K: int, delta_bar: Number) -> int:
    """``p = ⌈(K+1)(1−δ̄)⌉``, the 1-based rank of the calibration score that is C.

    ``p > K`` means the region is infinite (the (K+1)-th value is +∞).
    """
    if int(K) != K or K < 1:
        raise ValueError(f"the calibration set size K must be a positive integer; got {K}.")
    d = check_delta(delta_bar, "delta_bar")
    v = (int(K) + 1) * (1 - d)
    return v.numerator // v.denominator + (v.numerator % v.denominator != 0)


def min_calibration_size(delta: Number, T: int = 1) -> int:
    """The smallest K for which ``quantile_index(K, δ/T) <= K`` (finite regions).

    ``⌈(K+1)(1−δ̄)⌉ <= K`` ⟺ ``(K+1)δ̄ >= 1`` ⟺ ``K >= 1/δ̄ − 1``.
    """
    d = bonferroni_delta(delta, T)
    inv = 1 / d
    return max(1, math.ceil(inv) - 1)


class InsufficientCalibrationData(ValueError):
    """Raised when p > K and the caller asked for an error instead of C = +∞."""


def conformal_quantile(
    scores: np.ndarray | jax.Array,
    delta_bar: Number,
    *,
    on_infinite: str = "inf",
    axis: int = 0,
) -> np.ndarray:
    """C = the p-th smallest of the K scores along ``axis``, for every other cell.

    Args:
      scores: f[K, ...] finite calibration scores (``axis`` indexes recordings, 0 by
        default).
      delta_bar: the per-cell failure probability δ̄ ∈ (0, 1).
      on_infinite: ``"inf"`` (default) returns +∞ when p > K, as Lemma 1 prescribes;
        ``"raise"`` raises :class:`InsufficientCalibrationData` instead.
    Returns:
      f[...] the regions C (float64 when +∞, else the scores' dtype).
    """
    if on_infinite not in ("inf", "raise"):
        raise ValueError(f"on_infinite must be 'inf' or 'raise'; got {on_infinite!r}.")
    if not hasattr(scores, "shape"):
        scores = np.asarray(scores)
    if scores.ndim < 1 or scores.shape[axis] == 0:
        raise ValueError(f"scores must have shape [K, ...] with K >= 1; got {scores.shape}.")
    K = scores.shape[axis]
    p = quantile_index(K, delta_bar)
    if p > K:
        if on_infinite == "raise":
            raise InsufficientCalibrationData(
                f"K={K} calibration samples are too few for delta_bar={float(delta_bar):.6g}: "
                f"p=⌈(K+1)(1−δ̄)⌉={p} > K, so the region is infinite. Use at least "
                f"K={math.ceil(1 / as_fraction(delta_bar)) - 1} samples, or a larger δ."
            )
        rest = list(scores.shape)
        del rest[axis]
        return np.full(rest, np.inf)
    return order_statistic(scores, p, axis)


def order_statistic(scores: np.ndarray | jax.Array, p: int, axis: int = 0) -> np.ndarray:
    """The p-th smallest (1-based) along ``axis`` (the recordings axis).

    On CPU ``np.partition`` is ~50x faster than XLA's sort or top_k for this shape, so
    the selection runs on the host there, on contiguous rows (pass ``axis=-1`` for a
    cells-major array to avoid a transpose), split over two threads when large (numpy
    releases the GIL while partitioning). On an accelerator it stays in XLA.
    """
    K = scores.shape[axis]
    if not 1 <= p <= K:
        raise ValueError(f"rank p={p} outside 1..K={K}")
    if isinstance(scores, jax.Array) and scores.devices().pop().platform != "cpu":
        import jax.numpy as jnp

        return np.asarray(jnp.take(jnp.sort(scores, axis=axis), p - 1, axis=axis))
    s = np.moveaxis(np.asarray(scores), axis, -1)
    rows = np.ascontiguousarray(s.reshape(-1, K))  # cells x K; no copy when cells-major
    if rows.size >= 400_000 and rows.shape[0] >= 2:
        half = rows.shape[0] // 2
        parts = list(_pool().map(_select, [rows[:half], rows[half:]], [p - 1, p - 1]))
        out = np.concatenate(parts)
    else:
        out = _select(rows, p - 1)
    return out.reshape(s.shape[:-1])


def _select(rows: np.ndarray, k: int) -> np.ndarray:
    return np.partition(rows, k, axis=1)[:, k]


_POOL = None


def _pool():
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor

        _POOL = ThreadPoolExecutor(max_workers=2, thread_name_prefix="cpjax-select")
    return _POOL
