"""Adaptive conformal inference (Gibbs & Candès 2021), per horizon step with its lag.

For each horizon κ a miscoverage level α^κ_t is tracked online. At time t the κ-step
region is the (1 − α^κ_t) empirical quantile of the κ-step scores revealed so far (the
most recent ``window`` of them, plus an optional warm-up set); the κ-step prediction made
at t is scored only at t + κ, so the update that uses it happens κ steps later
(Dixit et al., L4DC 2023):

    α^κ_{t+1} = α^κ_t + γ (δ − err^κ_{t−κ+1}),   err = 1{score > region}.

Gibbs & Candès' bound gives a long-run miscoverage within (max(α_1, 1−α_1) + γ)/(γ n) of
δ for any sequence, without exchangeability, which is what makes ACI useful under
distribution shift. Levels α ≤ 0 give an infinite region, α ≥ 1 an empty one.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from cpjax.conformal.quantile import Number, check_delta, check_scores, quantile_index


@dataclasses.dataclass(frozen=True, eq=False)
class ACIResult:
    """Per step t and horizon κ: ``C`` f64[n, H] the regions used, ``alpha`` f64[n, H] the
    levels, ``err`` bool[n, H] miscovered (only where ``scored``), ``scored`` bool[n, H]
    (t + κ inside the sequence), and the running miscoverage f64[n, H] (NaN before the
    first scored step)."""

    C: np.ndarray
    alpha: np.ndarray
    err: np.ndarray
    scored: np.ndarray
    running_miscoverage: np.ndarray
    delta: float
    gamma: float

    def miscoverage(self) -> np.ndarray:
        """f64[H]: the long-run miscoverage of each horizon."""
        with np.errstate(invalid="ignore"):
            return self.err.sum(0) / self.scored.sum(0)


def _quantile_region(past: np.ndarray, alpha: float) -> float:
    """The (1 − α) conformal region of the ``past`` scores: the p-th smallest with
    p = ⌈(n+1)(1−α)⌉ (:func:`~cpjax.conformal.quantile.quantile_index`), +∞ when p > n."""
    return _region_of_sorted(np.sort(np.asarray(past, np.float64)), alpha)


class ACIState(NamedTuple):
    """ACI's state, for any leading batch shape ``B...`` (optax style: a pytree of arrays
    that a runner carries and updates in one vectorised step).

    alpha: f64[B..., H] the current levels α^κ. history: f64[B..., H, W] the last W
    revealed scores per horizon (a ring buffer; W = the window). count: i64[B..., H]
    how many scores were revealed so far (the warm-up included).
    """

    alpha: np.ndarray
    history: np.ndarray
    count: np.ndarray  # type: ignore[assignment]  # shadows tuple.count by design (unused)


def aci_init(
    delta: Number,
    H: int,
    window: int,
    warmup: np.ndarray | None = None,
    batch_shape: tuple[int, ...] = (),
) -> ACIState:
    """The state before any score is revealed: α = δ for every horizon, the history
    holding the last ``window`` rows of ``warmup`` f[K, H] (e.g. calibration scores)."""
    d = float(check_delta(delta))
    if int(window) != window or window < 1:
        raise ValueError(f"window must be a positive integer; got {window}.")
    W = int(window)
    alpha = np.full((*batch_shape, H), d)
    history = np.zeros((*batch_shape, H, W))
    count = np.zeros((*batch_shape, H), np.int64)
    if warmup is not None:
        w = check_scores(np.asarray(warmup, np.float64), "ACI warm-up scores")
        if w.ndim != 2 or w.shape[1] != H:
            raise ValueError(f"warmup must be f[K, {H}]; got shape {w.shape}.")
        K = w.shape[0]
        for j in range(max(0, K - W), K):  # the last W rows, in order
            history[..., :, j % W] = w[j]
        count[...] = K
    return ACIState(alpha, history, count)


def aci_regions(state: ACIState) -> np.ndarray:
    """f64[B..., H]: the (1 − α) conformal region of each history (+∞ with no history
    or α ≤ 0, 0 with α ≥ 1): the p-th smallest, p = ⌈(n+1)(1−α)⌉ (``quantile_index``).

    One vectorised pass over the batch: the rank p of every level at once
    (:func:`_ranks`, exact: the same p as ``quantile_index``) and a partial sort of every
    history from the smallest rank asked for."""
    W = state.history.shape[-1]
    n = np.minimum(state.count, W)
    if (n == W).all():  # full windows (e.g. a warm-up at least a window long)
        values = state.history
    else:
        values = np.where(np.arange(W) < n[..., None], state.history, np.inf)
    alpha = np.asarray(state.alpha, np.float64)
    inside = (alpha > 0) & (alpha < 1) & (n > 0)
    p = _ranks(np.where(inside, n, 1), np.where(inside, alpha, 0.5))
    k = np.clip(p - 1, 0, W - 1)  # 0-based rank in the sorted history
    # only ranks >= the smallest asked for matter: partition there, sort the tail only
    # (small α asks for the top few of each window); the tail's order statistics are
    # those of the full sort
    lo = int(k[inside].min()) if inside.any() else W - 1
    tail = np.sort(np.partition(values, lo, axis=-1)[..., lo:], axis=-1)
    pick = np.take_along_axis(tail, np.maximum(k - lo, 0)[..., None], axis=-1)[..., 0]
    out = np.where(p > n, np.inf, pick)
    out = np.where(alpha >= 1, 0.0, out)
    return np.where((alpha <= 0) | (n == 0), np.inf, out)


#: |(n+1)(1−α) − nearest integer| below which :func:`_ranks` asks ``quantile_index``
#: (the float product is then too close to an integer for its ceiling to be trusted)
_NEAR_INTEGER = 1e-6


def _ranks(n: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """i64[...]: ``quantile_index(n, α)`` elementwise for n ≥ 1, 0 < α < 1.

    The float (n+1)(1−α) is within a few 1e-16 · (n+1) of the exact value (α read as its
    decimal repr, as ``quantile_index`` does), so for any window below ~1e9 its ceiling is
    exact unless it lies within :data:`_NEAR_INTEGER` of an integer; those few elements
    go to ``quantile_index``."""
    n, alpha = np.broadcast_arrays(np.asarray(n), np.asarray(alpha, np.float64))
    v = (n + 1.0) * (1.0 - alpha)
    p = np.ceil(v).astype(np.int64).reshape(-1)
    flat_n, flat_a = n.reshape(-1), alpha.reshape(-1)
    for i in np.flatnonzero(np.abs(v - np.rint(v)) < _NEAR_INTEGER):
        p[i] = quantile_index(int(flat_n[i]), float(flat_a[i]))
    return p.reshape(v.shape)


def aci_update(
    state: ACIState,
    scores: np.ndarray,
    revealed: np.ndarray,
    regions: np.ndarray,
    delta: Number,
    gamma: float,
) -> ACIState:
    """One step: where ``revealed`` (bool[B..., H]), the score f[B..., H] of a prediction
    becomes known; it was miscovered if it exceeds the region f[B..., H] used for that
    prediction; α^κ += γ (δ − err) and the score joins the history."""
    d = float(check_delta(delta))
    rev = np.asarray(revealed, bool)
    R = np.where(rev, np.asarray(scores, np.float64), 0.0)
    miss = rev & (R > np.asarray(regions, np.float64))
    alpha = np.where(rev, state.alpha + gamma * (d - miss), state.alpha)
    W = state.history.shape[-1]
    slot = np.asarray(state.count % W)
    history = np.array(state.history, np.float64)  # a new state: the old one is kept
    where = np.nonzero(rev)  # the histories that get a score, each in its slot
    history[where + (slot[where],)] = R[where]
    return ACIState(alpha, history, state.count + rev)


def _region_of_sorted(past: np.ndarray, alpha: float) -> float:
    """:func:`_quantile_region` of an already sorted history."""
    if alpha <= 0 or past.size == 0:
        return np.inf
    if alpha >= 1:
        return 0.0
    k = quantile_index(past.size, alpha)
    return np.inf if k > past.size else float(past[k - 1])


def aci(
    scores: np.ndarray,
    delta: Number,
    gamma: float = 0.005,
    window: int | None = 500,
    warmup: np.ndarray | None = None,
) -> ACIResult:
    """Run ACI over a sequence.

    Args:
      scores: f[n, H]; scores[t, κ-1] = the score of the κ-step prediction made at time t
        (e.g. R_{t+κ|t}), revealed at time t + κ. Entries with t + κ ≥ n are never
        revealed inside the sequence and are ignored.
      delta: target miscoverage δ. gamma: step size γ > 0.
      window: how many of the most recent revealed scores form the quantile (None: all).
      warmup: optional f[K, H] scores revealed before t = 0 (e.g. a calibration set).
    """
    R = np.asarray(scores, np.float64)
    if R.ndim != 2:
        raise ValueError(f"scores must be f[n, H]; got shape {R.shape}.")
    n, H = R.shape
    t = np.arange(n, dtype=np.float64)
    reveal = t[:, None] + np.arange(1, H + 1)[None, :]
    return aci_stream(R, t, reveal, delta, gamma, window, warmup)


def aci_stream(
    scores: np.ndarray,
    query: np.ndarray,
    reveal: np.ndarray,
    delta: Number,
    gamma: float = 0.005,
    window: int | None = 500,
    warmup: np.ndarray | None = None,
) -> ACIResult:
    """ACI over a stream of items with explicit times (e.g. overlapping data windows).

    Item i asks for its H regions at time ``query[i]`` (nondecreasing); its score for
    horizon κ becomes known at ``reveal[i, κ-1]`` (> query[i]) and only then updates
    α^κ and joins the quantile's history. Reveals after the last query are never seen.
    With ``query = t`` and ``reveal = t + κ`` this is :func:`aci`.
    """
    d = float(check_delta(delta))
    if not np.isfinite(gamma) or gamma <= 0:
        raise ValueError(f"gamma must be a finite number > 0; got {gamma}.")
    R = np.asarray(scores, np.float64)
    if R.ndim != 2:
        raise ValueError(f"scores must be f[n, H]; got shape {R.shape}.")
    check_scores(R, "ACI scores")
    if warmup is not None:
        warmup = check_scores(np.asarray(warmup, np.float64), "ACI warm-up scores")
        if warmup.ndim != 2 or warmup.shape[1] != R.shape[1]:
            raise ValueError(f"warmup must be f[K, {R.shape[1]}]; got shape {warmup.shape}.")
    if window is not None and (int(window) != window or window < 1):
        raise ValueError(f"window must be a positive integer or None; got {window}.")
    q = np.asarray(query, np.float64)
    rv = np.asarray(reveal, np.float64)
    n, H = R.shape
    if q.shape != (n,) or rv.shape != (n, H):
        raise ValueError(f"query must be f[{n}] and reveal f[{n}, {H}].")
    if np.any(np.diff(q) < 0) or np.any(rv <= q[:, None]):
        raise ValueError("query must be nondecreasing and every reveal after its query.")
    # a window of None keeps every score: a ring buffer as long as the whole stream
    W = int(window) if window is not None else n + (0 if warmup is None else len(warmup))
    state = aci_init(d, H, max(W, 1), warmup)
    C = np.zeros((n, H))
    A = np.zeros((n, H))
    err = np.zeros((n, H), bool)
    scored = np.zeros((n, H), bool)
    ev_i, ev_k = np.unravel_index(np.argsort(rv, axis=None, kind="stable"), rv.shape)
    ev_t = rv[ev_i, ev_k]
    e = 0
    for i in range(n):
        while e < len(ev_t) and ev_t[e] <= q[i]:
            j, k = ev_i[e], ev_k[e]
            err[j, k], scored[j, k] = R[j, k] > C[j, k], True
            mask = np.arange(H) == k  # one event at a time, in reveal order
            state = aci_update(state, R[j], mask, C[j], d, gamma)
            e += 1
        A[i] = state.alpha
        C[i] = aci_regions(state)
    with np.errstate(invalid="ignore"):
        running = np.cumsum(err, 0) / np.cumsum(scored, 0)
    return ACIResult(C, A, err, scored, running, d, gamma)
