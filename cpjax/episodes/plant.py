"""The true plant of an episode: the nonlinear bicycle, stepped for the whole batch in one
jitted call. Its own compiled function (not the SQP's model cache), so the episode layer
never reaches into the planner's internals."""

from __future__ import annotations

import jax
import numpy as np

from cpjax.compile import CountedJit
from cpjax.planning.config import MPCConfig
from cpjax.planning.dynamics import Bicycle


class Plant:
    """rollout(x0 f64[B, 4], u f64[B, M, 2]) -> states f64[B, M+1, 4] (x0 first), in
    float32 inside XLA like the planner's model. ``compiles`` counts compiled shapes."""

    def __init__(self, cfg: MPCConfig):
        self._fn = CountedJit(jax.vmap(Bicycle(cfg.dt, cfg.length).rollout))

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        f32 = np.float32
        return np.asarray(self._fn(np.asarray(x0, f32), np.asarray(u, f32)), np.float64)

    @property
    def compiles(self) -> int:
        return self._fn.compiles


class PlantCache:
    """One :class:`Plant` per (Δ, l), so repeated runs reuse the compiled rollout."""

    def __init__(self):
        self._plants: dict[tuple[float, float], Plant] = {}

    def get(self, cfg: MPCConfig) -> Plant:
        key = (cfg.dt, cfg.length)
        if key not in self._plants:
            self._plants[key] = Plant(cfg)
        return self._plants[key]

    @property
    def compiles(self) -> int:
        return sum(p.compiles for p in self._plants.values())

    def clear(self) -> None:
        self._plants.clear()


#: the plants the runner uses unless given others
PLANTS = PlantCache()
