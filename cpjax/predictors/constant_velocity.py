"""Constant-velocity predictor: the no-training baseline."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from cpjax.predictors.base import Predictor


def _extrapolate(last: jax.Array, vel: jax.Array, horizon: int) -> jax.Array:
    """last, vel: f32[M, N, 2, *B] -> f32[M, H, N, 2, *B] with Ŷ_{t+κ} = Y_t + κ v."""
    shape = (1, horizon) + (1,) * (last.ndim - 1)
    kappa = jnp.arange(1, horizon + 1, dtype=last.dtype).reshape(shape)
    return last[:, None] + kappa * vel[:, None]


def _cv_sweep(pos: jax.Array, valid: jax.Array, t0: int, T: int, horizon: int) -> jax.Array:
    """pos f32[S, N, 2, *B], valid bool[S, N, *B] -> f32[T, H, N, 2, *B] for t0 >= 1.

    Written for one episode; trailing batch axes ``*B`` broadcast, so the same code runs
    on a batch-last array without vmap. Static slices, not a gather over t, so XLA fuses
    it with the score kernel.
    """
    last, prev = pos[t0 : t0 + T], pos[t0 - 1 : t0 - 1 + T]
    ok = valid[t0 : t0 + T] & valid[t0 - 1 : t0 - 1 + T]
    vel = jnp.where(ok[:, :, None], last - prev, 0.0)
    return _extrapolate(last, vel, horizon)


class ConstantVelocity(Predictor):
    """Ŷ_{t+κ|t} = Y_t + κ (Y_t − Y_{t−1}).

    The velocity is the last finite difference; an agent not present at both t−1 and t
    (or at t = 0, with no past) gets velocity zero: it is predicted to stand still.
    No parameters.
    """

    name = "constant_velocity"

    def predict(
        self, params: Any, pos: jax.Array, valid: jax.Array, t: jax.Array, horizon: int
    ) -> jax.Array:
        t = jnp.asarray(t)
        prev_t = jnp.maximum(t - 1, 0)
        last, prev = pos[t], pos[prev_t]
        ok = valid[t] & valid[prev_t] & (t >= 1)
        vel = jnp.where(ok[:, None], last - prev, 0.0)
        return _extrapolate(last[None], vel[None], horizon)[0]

    def sweep(
        self, params: Any, pos: jax.Array, valid: jax.Array, t0: int, T: int, horizon: int
    ) -> jax.Array:
        if t0 < 1:
            return super().sweep(params, pos, valid, t0, T, horizon)
        return _cv_sweep(pos, valid, t0, T, horizon)

    def sweep_batch(
        self,
        params: Any,
        pos: jax.Array,
        valid: jax.Array,
        t0: int,
        T: int,
        horizon: int,
        limit: int | None = None,
    ) -> jax.Array:
        if t0 < 1:
            return super().sweep_batch(params, pos, valid, t0, T, horizon, limit)
        return _cv_sweep(pos, valid, t0, T, horizon)
