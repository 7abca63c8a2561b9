"""Nonconformity scores R_{τ|t} for one episode (vmapped over recordings by the caller)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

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
