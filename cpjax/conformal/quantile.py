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
import warnings
from fractions import Fraction
from numbers import Rational

import jax
import numpy as np

from cpjax.compile import ThreadPool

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
    """Raised when p > K (an infinite region) and the caller did not ask to continue."""


class InfiniteRegionsWarning(UserWarning):
    """Emitted with ``on_infinite="warn"`` when some regions are infinite (p > K)."""


ON_INFINITE = ("raise", "warn")


def check_on_infinite(on_infinite: str) -> str:
    if on_infinite not in ON_INFINITE:
        raise ValueError(
            f"on_infinite must be 'raise' (the default: too little calibration data is an "
            f"error) or 'warn' (continue with C = +inf, loudly); got {on_infinite!r}."
        )
    return on_infinite


def check_scores(
    scores: np.ndarray | jax.Array, what: str = "scores", mask: np.ndarray | None = None
) -> np.ndarray:
    """Refuse NaN, ±inf and negative scores (they are distances), naming the first one.

    ``mask`` (bool, broadcastable to ``scores``) limits the check to the entries that
    exist; the others may hold anything. Returns the host array.
    """
    host = np.asarray(scores)
    if host.dtype.kind not in "iuf":
        raise ValueError(
            f"{what} must be an array of real numbers (distances); got dtype {host.dtype}"
            + (f", e.g. {host.flat[0]!r}" if host.size else "")
            + ". Convert them with np.asarray(scores, float) after checking the source."
        )
    checked = host if mask is None else np.where(mask, host, 0.0)
    if checked.size == 0:
        return host
    # NaN propagates through min and max; +inf shows in the max, negatives in the min.
    if not (checked.min() >= 0 and checked.max() < np.inf):
        bad = tuple(np.argwhere(~np.isfinite(checked) | (checked < 0))[0])
        idx = ", ".join(map(str, bad))
        raise ValueError(
            f"{what} must be finite and non-negative (they are distances); {what}[{idx}] = "
            f"{checked[bad]}. Check the predictions and the data for NaN; mark cells a "
            "recording does not reach with a mask instead of NaN."
        )
    return host


def infinite_message(K: int, delta_bar: Number, context: str = "") -> str:
    need = math.ceil(1 / as_fraction(delta_bar)) - 1
    return (
        f"K={K} calibration recordings are too few for δ̄={float(delta_bar):.6g}{context}: "
        f"p=⌈(K+1)(1−δ̄)⌉={quantile_index(K, delta_bar)} > K, so the region is infinite "
        f"(vacuous). Use at least K={need} recordings (min_calibration_size), a larger δ, "
        "or pass on_infinite='warn' to continue with infinite regions."
    )


def masked_quantile(
    scores: np.ndarray | jax.Array, delta_bar: Number, mask: np.ndarray, axis: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell conformal quantiles when recordings reach different cells.

    ``mask`` (bool, the shape of ``scores``) marks the scores that exist. Each cell uses
    its own K_c = the number of recordings that reach it and p_c = quantile_index(K_c,
    δ̄); C = +∞ where p_c > K_c, NaN where K_c = 0. Returns ``(C, K_c)``.

    Validity needs the missingness to be independent of the score (e.g. a pedestrian
    leaving the scene for reasons unrelated to how well it was predicted); then the
    recordings reaching a cell are still exchangeable with a test recording reaching it.
    """
    R = np.moveaxis(np.asarray(scores, np.float64), axis, 0)
    m = np.moveaxis(np.asarray(mask, bool), axis, 0)
    if m.shape != R.shape:
        raise ValueError(f"mask must have the scores' shape {R.shape}; got {m.shape}.")
    Kc = m.sum(axis=0)
    srt = np.sort(np.where(m, R, np.inf), axis=0)
    p = np.zeros(Kc.shape, np.int64)
    for k in np.unique(Kc[Kc > 0]):
        p[Kc == k] = quantile_index(int(k), delta_bar)
    take = np.clip(p - 1, 0, R.shape[0] - 1)
    C = np.take_along_axis(srt, take[None], axis=0)[0]
    C = np.where(p > Kc, np.inf, C)
    return np.where(Kc == 0, np.nan, C), Kc


def conformal_quantile(
    scores: np.ndarray | jax.Array,
    delta_bar: Number,
    *,
    on_infinite: str = "raise",
    axis: int = 0,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """C = the p-th smallest of the K scores along ``axis``, for every other cell.

    Args:
      scores: f[K, ...] finite, non-negative calibration scores (``axis`` indexes
        recordings, 0 by default). NaN, inf or negative scores raise ``ValueError``.
      delta_bar: the per-cell failure probability δ̄ ∈ (0, 1).
      on_infinite: ``"raise"`` (default) raises :class:`InsufficientCalibrationData`
        when p > K (Lemma 1's region is then +∞, a vacuous guarantee; the message gives
        the K needed); ``"warn"`` returns +∞ there with an
        :class:`InfiniteRegionsWarning`.
      mask: optional bool of the scores' shape: the scores that exist (cells a
        recording does not reach are False); each cell then has its own K (see
        :func:`masked_quantile` for the caveat).
    Returns:
      f[...] the regions C (float64 when +∞ or masked, else the scores' dtype).
    """
    check_on_infinite(on_infinite)
    if not hasattr(scores, "shape"):
        scores = np.asarray(scores)
    if scores.ndim < 1 or scores.shape[axis] == 0:
        raise ValueError(f"scores must have shape [K, ...] with K >= 1; got {scores.shape}.")
    check_scores(scores, "scores", mask)
    K = scores.shape[axis]
    if mask is not None:
        C, Kc = masked_quantile(scores, delta_bar, mask, axis)
        inf = np.isinf(C)
        if inf.any():
            k = int(Kc[inf].max())
            msg = f"{int(inf.sum())} of {C.size} cells are infinite: " + infinite_message(
                k, delta_bar, " (the most recordings any infinite cell has)"
            )
            if on_infinite == "raise":
                raise InsufficientCalibrationData(msg)
            warnings.warn(msg, InfiniteRegionsWarning, stacklevel=2)
        return C
    p = quantile_index(K, delta_bar)
    if p > K:
        if on_infinite == "raise":
            raise InsufficientCalibrationData(infinite_message(K, delta_bar))
        warnings.warn(infinite_message(K, delta_bar), InfiniteRegionsWarning, stacklevel=2)
        rest = list(scores.shape)
        del rest[axis]
        return np.full(rest, np.inf)
    return _order_statistic(scores, p, axis)


def order_statistic(scores: np.ndarray | jax.Array, p: int, axis: int = 0) -> np.ndarray:
    """The p-th smallest (1-based) along ``axis``; NaN or inf scores raise ``ValueError``
    (NaN sorts last and would shift the rank), as do negative ones (scores are
    distances). See :func:`_order_statistic` for how it is computed."""
    if not isinstance(scores, jax.Array) or scores.devices().pop().platform == "cpu":
        check_scores(scores, "scores")
    return _order_statistic(scores, p, axis)


def _order_statistic(scores: np.ndarray | jax.Array, p: int, axis: int = 0) -> np.ndarray:
    """The p-th smallest (1-based) along ``axis`` (the recordings axis), unchecked.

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
        parts = list(SELECT_POOL.map(_select, [rows[:half], rows[half:]], [p - 1, p - 1]))
        out = np.concatenate(parts)
    else:
        out = _select(rows, p - 1)
    return out.reshape(s.shape[:-1])


def _select(rows: np.ndarray, k: int) -> np.ndarray:
    return np.partition(rows, k, axis=1)[:, k]


#: the two threads a large selection is split over (numpy's partition releases the GIL),
#: started on first use; ``cpjax.compile.clear_all()`` and the exit shut them down
SELECT_POOL = ThreadPool("conformal.quantile.select", workers=2)
