"""The geometry of keeping a moving disc off a moving robot over a whole interval.

Over an interval [k−1, k] between samples the robot and a prediction move linearly
(the chords :func:`cpjax.episodes.safety.continuous_margin` measures): their difference is
D(s) = D_0 + s Δ and the radius r(s) = (1−s) r_{k−1} + s r_k, s ∈ [0, 1]. If the actual
agent is inside its region at both ends (‖y − Ŷ‖ ≤ C), it is within (1−s) C_{k−1} + s C_k
of Ŷ(s) in between (the norm is convex), so a plan with ‖D(s)‖ ≥ ε + L·((1−s) C_{k−1} +
s C_k) for all s keeps ε from it over the whole interval: the sample-time theorems'
coverage event then gives continuous-time safety. The first interval starts at the
current step: Ŷ_0 is the agent's observed position and r_0 = ε (C_{t|t} = 0).

The margin f(s) = ‖D(s)‖ − r(s) is convex in s; :func:`swept_closest` gives its
minimiser in closed form, and the exact violation of an interval is max(0, −f(s*)).

The SQP keeps an interval with two linear rows that share the normal n* = D(s*)/‖D(s*)‖
of the nominal's closest point: n*ᵀD_{k−1} ≥ r_{k−1} and n*ᵀD_k ≥ r_k
(:mod:`cpjax.planning.qp.layout`). n*ᵀD(s) − r(s) is linear in s, so the two rows keep
the whole chord outside (an inner approximation, as the sample-time tangent rows are);
at the nominal they are exact (n*ᵀD(s) − r(s) equals f(s*) along the interval when s*
is interior, and grows away from an end s* ∈ {0, 1}). Their two slacks are priced
ρ·s* and ρ·(1 − s*): the model's violation at the nominal is then the interval's, and
its rate along p_k (p_{k−1}) is s* (1 − s*) times, as Danskin's theorem gives for
min_s f. The same separating-direction form, with the direction a variable, is the
exact smooth NLP of the Ipopt reference (:mod:`cpjax.planning.reference_ipopt`).
"""

from __future__ import annotations

import numpy as np


def swept_closest(
    D0: np.ndarray, D1: np.ndarray, r0: np.ndarray, r1: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The minimiser of f(s) = ‖D0 + s (D1 − D0)‖ − ((1 − s) r0 + s r1) over s ∈ [0, 1].

    Args:
      D0, D1: f[..., 2] differences at the interval's ends; r0, r1: f[...] radii.
    Returns:
      (s* f64[...], f(s*) f64[...], D(s*) f64[..., 2]).

    f is convex; where ‖Δ‖ > |w| (w = r1 − r0) its stationary point solves
    (b + s a) / ‖D(s)‖ = w with a = ‖Δ‖², b = D0·Δ, c = ‖D0‖²:
    s = (−b + w √((ac − b²)/(a − w²))) / a, clipped to [0, 1]; elsewhere f is monotone
    (decreasing for w > 0: s* = 1; increasing for w < 0: s* = 0; constant: s* = 1).
    """
    D0 = np.asarray(D0, np.float64)
    D1 = np.asarray(D1, np.float64)
    r0 = np.asarray(r0, np.float64)
    r1 = np.asarray(r1, np.float64)
    Dl = D1 - D0
    a = np.sum(Dl * Dl, axis=-1)
    b = np.sum(D0 * Dl, axis=-1)
    c = np.sum(D0 * D0, axis=-1)
    w = r1 - r0
    gap = a - w * w
    inner = gap > 1e-15
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(np.maximum(a * c - b * b, 0.0) / np.where(inner, gap, 1.0))
        s_in = (-b + w * root) / np.where(inner, a, 1.0)
    s = np.where(inner, s_in, np.where(w < 0, 0.0, 1.0))
    s = np.clip(np.nan_to_num(s, nan=1.0), 0.0, 1.0)
    Ds = D0 + s[..., None] * Dl
    f = np.sqrt(np.sum(Ds * Ds, axis=-1)) - (r0 + s * w)
    return s, f, Ds


def interval_ends(
    p_prev: np.ndarray,
    p: np.ndarray,
    Y: np.ndarray,
    radius: np.ndarray,
    eps: float,
    Y0: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The two ends of every interval of a plan, per agent (leading axes are a batch).

    Args:
      p_prev: f[..., n_r, 2] the robot at the interval's start (p_0 .. p_{n_r−1});
        p: f[..., n_r, 2] at its end (p_1 .. p_{n_r}).
      Y: f[..., n_r, N, 2] predictions Ŷ_1..Ŷ_{n_r}; radius: f[..., n_r] r_1..r_{n_r}.
      eps: ε, the radius at k = 0 (the agents' observed positions).
      Y0: f[..., N, 2] the agents' observed positions at the current step (NaN where
        unknown), or None (all unknown).
    Returns:
      (D0, D1 f64[..., n_r, N, 2], r0, r1 f64[..., n_r, N], known bool[..., n_r, N]):
      where the start of interval 1 is unknown (no Y0), ``known`` is False and the
      interval is judged at its end alone (s* = 1).
    """
    Y = np.asarray(Y, np.float64)
    radius = np.asarray(radius, np.float64)
    lead = Y.shape[:-3]
    n_r, N = Y.shape[-3], Y.shape[-2]
    if Y0 is None:
        Y0 = np.full(lead + (N, 2), np.nan)
    Y0 = np.asarray(Y0, np.float64)
    known0 = np.all(np.isfinite(Y0), axis=-1)  # [..., N]
    Yp = np.concatenate(
        [np.where(known0[..., None], Y0, 0.0)[..., None, :, :], Y[..., :-1, :, :]], axis=-3
    )
    rp = np.concatenate([np.full(lead + (1,), float(eps)), radius[..., :-1]], axis=-1)
    D0 = np.asarray(p_prev, np.float64)[..., :, None, :] - Yp
    D1 = np.asarray(p, np.float64)[..., :, None, :] - Y
    r0 = np.broadcast_to(rp[..., None], lead + (n_r, N))
    r1 = np.broadcast_to(radius[..., None], lead + (n_r, N))
    known = np.ones(lead + (n_r, N), bool)
    known[..., 0, :] = known0
    return D0, D1, r0, r1, known


def swept_terms(
    p_prev: np.ndarray,
    p: np.ndarray,
    Y: np.ndarray,
    radius: np.ndarray,
    eps: float,
    Y0: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s* f64[..., n_r, N], f(s*) f64[..., n_r, N], D(s*) f64[..., n_r, N, 2]) of every
    interval and agent (the arguments of :func:`interval_ends`); an interval whose start
    is unknown is judged at its end (s* = 1, f = ‖D1‖ − r1)."""
    return closest_of_ends(*interval_ends(p_prev, p, Y, radius, eps, Y0))


def closest_of_ends(
    D0: np.ndarray, D1: np.ndarray, r0: np.ndarray, r1: np.ndarray, known: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`swept_terms` from :func:`interval_ends`' output (callers that need the ends
    too compute them once)."""
    s, f, Ds = swept_closest(D0, D1, r0, r1)
    end = np.sqrt(np.sum(D1 * D1, axis=-1)) - r1
    s = np.where(known, s, 1.0)
    f = np.where(known, f, end)
    Ds = np.where(known[..., None], Ds, D1)
    return s, f, Ds
