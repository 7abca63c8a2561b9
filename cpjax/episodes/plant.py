"""The true plant of an episode: the nonlinear robot model (the bicycle or the unicycle
the planner's config names), stepped for the whole batch in one
jitted call. Its own compiled function (not the SQP's model cache), so the episode layer
never reaches into the planner's internals."""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from cpjax.compile import Cache, CountedJit
from cpjax.planning.config import MPCConfig
from cpjax.planning.dynamics import model_of


class Plant:
    """rollout(x0 f64[B, 4], u f64[B, M, 2]) -> states f64[B, M+1, 4] (x0 first), in
    float32 inside XLA like the planner's model. ``compiles`` counts compiled shapes;
    ``on_trace`` is called on each trace (a :class:`~cpjax.compile.Cache` counting them)."""

    def __init__(self, cfg: MPCConfig, on_trace: Callable[[], None] | None = None):
        self._fn = CountedJit(jax.vmap(model_of(cfg).rollout), on_trace)

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        f32 = np.float32
        return np.asarray(self._fn(np.asarray(x0, f32), np.asarray(u, f32)), np.float64)

    @property
    def compiles(self) -> int:
        return self._fn.compiles


class PlantCache:
    """One :class:`Plant` per (model, Δ, l), so repeated runs reuse the compiled rollout; on a
    named :class:`~cpjax.compile.Cache` of at most ``maxsize`` plants."""

    def __init__(self, name: str = "episodes.plant.plants", maxsize: int = 16):
        self.cache: Cache[Plant] = Cache(name, maxsize, kind="jit")

    def get(self, cfg: MPCConfig) -> Plant:
        key = (cfg.dt, cfg.length) if cfg.model == "bicycle" else (cfg.model, cfg.dt)
        return self.cache.get(key, lambda: Plant(cfg, self.cache.count_trace))

    @property
    def compiles(self) -> int:
        return sum(p.compiles for p in self.cache.values())

    def clear(self) -> None:
        self.cache.clear()


#: the plants the runner uses unless given others
PLANTS = PlantCache()
