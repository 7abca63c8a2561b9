"""The jitted batched bicycle functions the SQP asks for, in an explicit cache."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cpjax.compile import CountedJit
from cpjax.planning.config import MPCConfig
from cpjax.planning.dynamics import Bicycle


class ModelCache:
    """Jitted (rollout, model) pairs of the bicycle, one per (Δ, l).

    rollout(x0 f32[b, 4], us f32[b, M, 2]) -> xs f32[b, M+1, 4];
    model(x f32[n, 4], u f32[n, 2]) -> (A [n, 4, 4], B [n, 4, 2], c [n, 4],
    Hf [n, 4, 6, 6]): per stage, the linearisation and ∇²_{(x,u)} f_d, d = 0..3.

    ``compiles`` counts the XLA programs compiled so far (one per function and input
    shape); the drivers pad shapes to powers of two so it stays small.
    """

    def __init__(self):
        self._fns: dict[tuple[float, float], tuple] = {}

    def get(self, cfg: MPCConfig) -> tuple:
        key = (cfg.dt, cfg.length)
        if key not in self._fns:
            bike = Bicycle(cfg.dt, cfg.length)

            def stage_hessian(x, u):  # ∇²_{(x,u)} f_d, d = 0..3: f32[4, 6, 6]
                return jax.hessian(lambda xu: bike.step(xu[:4], xu[4:]))(jnp.concatenate([x, u]))

            def model(xs, us):
                A, B, c = bike.linearize(xs, us)
                return A, B, c, jax.vmap(stage_hessian)(xs, us)

            self._fns[key] = (CountedJit(jax.vmap(bike.rollout)), CountedJit(model))
        return self._fns[key]

    @property
    def compiles(self) -> int:
        return sum(f.compiles for pair in self._fns.values() for f in pair)

    def clear(self) -> None:
        self._fns.clear()


#: the cache the drivers use unless given another
MODELS = ModelCache()
