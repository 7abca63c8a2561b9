"""Prediction sweeps: Ŷ_{t0+t+κ | t0+t} of every recording for every mission step t < T
and horizon step κ ≤ H, with the score of every cell, in one jitted call.

One kernel serves both users. The calibration sweep of :mod:`cpjax.conformal` keeps only
the scores (:func:`score_sweep`: cells-major, R or R²); the episodes keep the predictions
too (:func:`prediction_sweep`), plan on them and score their coverage with them. The
predictor's ``sweep_batch`` makes the predictions (the encode-once path of the recurrent
predictors) and :func:`cpjax.predictors.metrics.episode_scores` scores them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.compile import CountedJit
from cpjax.data.trajectories import Trajectories
from cpjax.predictors.base import Predictor
from cpjax.predictors.metrics import check_score, episode_scores


def check_horizons(traj: Trajectories, T: int, H: int) -> None:
    """Refuse a T or H that is not a positive integer, or a T the recordings are too short
    for, naming the value and the fix."""
    for name, v in (("T", T), ("H", H)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive integer; got {name}={v}.")
    if T > traj.mission_steps:
        raise ValueError(
            f"T={T} mission steps need recordings of at least t0+T+1 = {traj.t0 + T + 1} "
            f"steps; these have S={traj.num_steps} (t0={traj.t0}). Lower T or generate "
            "longer recordings."
        )


def _kernel(
    predictor: Predictor, t0: int, T: int, H: int, score: str, squared: bool, limit, keep: bool
) -> CountedJit:
    """The jitted all-(t, κ) sweep of a batch: scores f32[T, H, K] (cells-major, so the
    host-side selection reads contiguous rows), and with ``keep`` the predictions
    f32[T, H, N, 2, K] and the scores batch-first f32[K, T, H] instead."""

    def build():
        def batch(params, pos, valid):  # batch-last in: pos [S, N, 2, K], valid [S, N, K]
            pred = predictor.sweep_batch(params, pos, valid, t0, T, H, limit)
            R = episode_scores(pred, pos, valid, t0, score, squared)
            return (pred, jnp.moveaxis(R, -1, 0)) if keep else R

        return batch  # jitted (and its compiles counted) by predictor.jitted

    return predictor.jitted(("sweep", t0, T, H, score, squared, limit, keep), build)


def _padded(traj: Trajectories, T: int, H: int):
    """Batch-last arrays padded with invalid zeros so every (t, κ) slice exists, the
    bool[T, H] of cells inside the recordings, and the ``limit`` hint."""
    t0 = traj.t0
    t = np.arange(T)[:, None]
    kappa = np.arange(1, H + 1)[None, :]
    defined = t0 + t + kappa <= traj.num_steps - 1
    pos, valid = traj.batch_last_arrays()  # [S, N, 2, K], [S, N, K]
    if not defined.all():
        pad = t0 + T + H - traj.num_steps
        pos = jnp.pad(pos, ((0, pad), (0, 0), (0, 0), (0, 0)))
        valid = jnp.pad(valid, ((0, pad), (0, 0), (0, 0)))
    limit = None if defined.all() else traj.num_steps
    return pos, valid, defined, limit


def _sweep(predictor, traj, T, H, score, squared, keep):
    check_score(score)
    check_horizons(traj, T, H)
    pos, valid, defined, limit = _padded(traj, T, H)
    fn = _kernel(predictor, traj.t0, T, H, score, squared, limit, keep)
    return fn(predictor.params, pos, valid), defined


def score_sweep(
    predictor: Predictor,
    traj: Trajectories,
    T: int,
    H: int,
    score: str = "max",
    squared: bool = False,
) -> tuple[jax.Array, np.ndarray]:
    """Scores of every recording for t < T and κ <= H, cells-major.

    Returns ``(R f32[T, H, K], defined bool[T, H])``: R[t, κ-1, k] = R^{(k)}_{t+κ|t}
    (R² when ``squared``); undefined cells (τ past the end of the recordings) hold 0.
    """
    return _sweep(predictor, traj, T, H, score, squared, keep=False)


def prediction_sweep(
    predictor: Predictor, traj: Trajectories, T: int, H: int, score: str = "max"
) -> tuple[jax.Array, jax.Array, np.ndarray]:
    """Predictions and scores of every recording for t < T, κ <= H, in one jitted call.

    Returns ``(pred f32[T, H, N, 2, K], scores f32[K, T, H], defined bool[T, H])`` with
    pred[t, κ-1, :, :, k] = Ŷ_{t0+t+κ | t0+t} of recording k (finite but meaningless
    where ``defined`` is False).
    """
    (pred, scores), defined = _sweep(predictor, traj, T, H, score, False, keep=True)
    return pred, scores, defined
