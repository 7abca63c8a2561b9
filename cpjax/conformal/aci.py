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
    if alpha <= 0 or past.size == 0:
        return np.inf
    if alpha >= 1:
        return 0.0
    n = past.size
    k = quantile_index(n, float(alpha))
    if k > n:
        return np.inf
    return float(np.partition(past, k - 1)[k - 1])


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
    alpha = np.full(H, d)
    C = np.zeros((n, H))
    A = np.zeros((n, H))
    err = np.zeros((n, H), bool)
    scored = np.zeros((n, H), bool)
    hist = [
        list(np.asarray(warmup[:, k], np.float64)) if warmup is not None else [] for k in range(H)
    ]
    ev_i, ev_k = np.unravel_index(np.argsort(rv, axis=None, kind="stable"), rv.shape)
    ev_t = rv[ev_i, ev_k]
    e = 0
    for i in range(n):
        while e < len(ev_t) and ev_t[e] <= q[i]:
            j, k = ev_i[e], ev_k[e]
            miss = R[j, k] > C[j, k]
            err[j, k], scored[j, k] = miss, True
            alpha[k] += gamma * (d - miss)
            hist[k].append(R[j, k])
            e += 1
        for k in range(H):
            past = np.asarray(hist[k][-window:] if window is not None else hist[k])
            A[i, k] = alpha[k]
            C[i, k] = _quantile_region(past, alpha[k])
    with np.errstate(invalid="ignore"):
        running = np.cumsum(err, 0) / np.cumsum(scored, 0)
    return ACIResult(C, A, err, scored, running, d, gamma)
