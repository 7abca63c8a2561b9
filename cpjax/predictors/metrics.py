"""How far predictions are from the truth: the error of every (t, κ) cell of an episode,
and the average and final displacement errors (ADE, FDE).

The per-cell error is the one formula of the score R_{τ|t}: conformal/ calibrates on it
(:mod:`cpjax.conformal.scores` names it the nonconformity score), the prediction sweep
returns it beside the predictions, and the episodes score their coverage with it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from cpjax.data.trajectories import Trajectories
    from cpjax.predictors.base import Predictor

SCORES = ("max", "joint")


def check_score(score: str) -> str:
    if score not in SCORES:
        raise ValueError(f"unknown score {score!r}; choose one of {SCORES}.")
    return score


def episode_scores(
    pred: jax.Array,
    pos: jax.Array,
    valid: jax.Array,
    t0: int,
    score: str = "max",
    squared: bool = False,
) -> jax.Array:
    """Scores of one episode for every (t, κ).

    Written for one episode; trailing batch axes ``*B`` after the documented ones
    broadcast (the calibration sweep passes batch-last arrays with B = (K,)).

    Args:
      pred: f32[T, H, N, 2, *B], pred[t, κ-1] = Ŷ_{t0+t+κ | t0+t}.
      pos: f32[S, N, 2, *B] true positions with S >= t0 + T + H (pad if needed).
      valid: bool[S, N, *B].
      t0: absolute index of mission step 0 (static).
      score: ``"max"``: max_j ‖Y_{τ,j} − Ŷ_{τ|t,j}‖ (Remark C_max, per-agent regions);
        ``"joint"``: ‖Y_τ − Ŷ_{τ|t}‖ over the stacked agents (sqrt of the sum of squares).
      squared: return R² instead of R. The correctly rounded sqrt is monotone, so the
        p-th smallest R equals the sqrt of the p-th smallest R², bit for bit; the
        calibration sweep selects on R² and takes one sqrt per cell.
    Returns:
      f32[T, H, *B]. Agent j enters cell (t, κ) only when present at both t (observed) and τ
      (truth known); a cell with no such agent scores 0.
    """
    check_score(score)
    T, H = pred.shape[0], pred.shape[1]
    seen = valid[t0 : t0 + T]  # [T, N, *B]
    cols = []
    # A static loop over κ on static slices keeps the whole kernel one XLA fusion.
    for k in range(1, H + 1):
        d = pos[t0 + k : t0 + k + T] - pred[:, k - 1]  # [T, N, 2, *B]
        d2 = d[:, :, 0] * d[:, :, 0] + d[:, :, 1] * d[:, :, 1]  # [T, N, *B]
        d2 = jnp.where(seen & valid[t0 + k : t0 + k + T], d2, 0.0)
        cols.append(jnp.max(d2, axis=1) if score == "max" else jnp.sum(d2, axis=1))
    R2 = jnp.stack(cols, axis=1)
    return R2 if squared else jnp.sqrt(R2)


def displacement(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Euclidean displacement errors ‖Ŷ − Y‖ on the host: f[..., 2] -> f[...]."""
    return np.linalg.norm(np.asarray(pred) - np.asarray(truth), axis=-1)


def ade_fde(err: np.ndarray, ok: np.ndarray | None = None) -> tuple[float, float]:
    """The average and the final displacement error (m).

    Args:
      err: f[A, H, ...] displacement errors (:func:`displacement`) with the horizon
        κ = 1..H on axis 1; A is any leading axis (recordings, or mission steps), the
        trailing axes e.g. agents.
      ok: bool of the same shape, the errors that count (agent present when the
        prediction is made and at the predicted step); None: all of them.
    Returns:
      (ADE: the mean of the errors that count, FDE: their mean at κ = H).
    """
    err = np.asarray(err)
    if err.ndim < 2:
        raise ValueError(f"err must have the horizon on axis 1 (f[A, H, ...]); got {err.shape}.")
    if ok is None:
        return float(err.mean()), float(err[:, -1].mean())
    ok = np.asarray(ok, bool)
    if ok.shape != err.shape:
        raise ValueError(f"ok must have err's shape {err.shape}; got {ok.shape}.")
    return float(err[ok].mean()), float(err[:, -1][ok[:, -1]].mean())


def focal_ade_fde(pred: Predictor, data: Trajectories, H: int) -> tuple[float, float]:
    """ADE and FDE (m) of the focal pedestrian (agent 0, present in every window, as
    :func:`cpjax.data.ethucy.windows` cuts them) over the ``H`` samples after each
    window's t0, predicted from the window's past (``pred.predict`` at t0)."""
    a = data.t0
    # the windows' t0 is a Python int, static under jit (the protocol's stub says Array)
    f = jax.jit(jax.vmap(lambda p, v: pred.predict(pred.params, p, v, a, H)))  # type: ignore[arg-type]
    out = np.asarray(f(jnp.asarray(data.pos), jnp.asarray(data.valid)))[:, :, 0]
    return ade_fde(displacement(out, data.pos[:, a + 1 : a + 1 + H, 0]))
