"""The jitted batched model functions (the bicycle or the unicycle, ``cfg.model``) the
SQP asks for, in an explicit cache."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.compile import Cache, CountedJit
from cpjax.planning.config import MPCConfig
from cpjax.planning.dynamics import model_of


class ModelCache:
    """Jitted (rollout, model) pairs of the robot's model, one per (model, Δ, l), on a named
    :class:`~cpjax.compile.Cache` of at most ``maxsize`` pairs (listed by
    :func:`cpjax.compile.caches`, which also counts their traces).

    rollout(x0 f32[b, 4], us f32[b, M, 2]) -> xs f32[b, M+1, 4];
    model(x f32[n, 4], u f32[n, 2]) -> (A [n, 4, 4], B [n, 4, 2], c [n, 4],
    Hf [n, 4, 6, 6]): per stage, the linearisation and ∇²_{(x,u)} f_d, d = 0..3.

    ``compiles`` counts the XLA programs compiled so far by the pairs kept (one per
    function and input shape); the drivers pad shapes to powers of two so it stays small.
    """

    def __init__(self, name: str = "planning.sqp.model.models", maxsize: int = 16):
        self.cache: Cache[tuple[CountedJit, CountedJit]] = Cache(name, maxsize, kind="jit")

    def get(self, cfg: MPCConfig) -> tuple:
        key = (cfg.dt, cfg.length) if cfg.model == "bicycle" else (cfg.model, cfg.dt)
        return self.cache.get(key, lambda: self._build(cfg))

    def _build(self, cfg: MPCConfig) -> tuple[CountedJit, CountedJit]:
        bike = model_of(cfg)

        def stage_hessian(x, u):  # ∇²_{(x,u)} f_d, d = 0..3: f32[4, 6, 6]
            return jax.hessian(lambda xu: bike.step(xu[:4], xu[4:]))(jnp.concatenate([x, u]))

        def model(xs, us):
            A, B, c = bike.linearize(xs, us)
            return A, B, c, jax.vmap(stage_hessian)(xs, us)

        count = self.cache.count_trace
        return CountedJit(jax.vmap(bike.rollout), count), CountedJit(model, count)

    @property
    def compiles(self) -> int:
        return sum(f.compiles for pair in self.cache.values() for f in pair)

    def clear(self) -> None:
        self.cache.clear()


#: the cache the drivers use unless given another
MODELS = ModelCache()


#: the shortest padded rollout: horizons up to it compile one program per batch size
MIN_ROLLOUT_STEPS = 32


def bucket(n: int) -> int:
    """Pad sizes to powers of two so the batched calls compile a few shapes only."""
    return 1 << max(0, (n - 1).bit_length())


def pad0(a: np.ndarray, n: int) -> np.ndarray:
    """Pad axis 0 to length n by repeating the first row."""
    return a if len(a) == n else np.concatenate([a, np.repeat(a[:1], n - len(a), 0)])


def rollouts(rollout: Callable[..., Any], x0: np.ndarray, us: np.ndarray) -> np.ndarray:
    """States f64[b, M+1, 4] of inputs us f64[b, M, 2] from x0 f64[b, 4] in one jitted
    call: inputs padded with zeros to at least :data:`MIN_ROLLOUT_STEPS` steps (extra steps
    do not change the earlier states), so a closed loop's shrinking horizons share one
    program per batch bucket, and the batch padded to a bucket."""
    b, M = us.shape[:2]
    up = np.zeros((b, max(MIN_ROLLOUT_STEPS, bucket(M)), 2))
    up[:, :M] = us
    nb = bucket(b)
    f32 = np.float32  # numpy straight into the jitted call: no op-by-op conversions
    xs = np.asarray(rollout(pad0(x0, nb).astype(f32), pad0(up, nb).astype(f32)), np.float64)
    return xs[:b, : M + 1]


def linearise_stages(model: Callable[..., Any], xs: np.ndarray, us: np.ndarray) -> list[np.ndarray]:
    """The model (A, B, c, Hf) f64[n, ...] of n stages xs f64[n, 4], us f64[n, 2] in one
    jitted call, padded to a bucket."""
    n = len(xs)
    nb = bucket(n)
    f32 = np.float32
    outs = model(pad0(xs, nb).astype(f32), pad0(us, nb).astype(f32))
    return [np.asarray(o, np.float64)[:n] for o in outs]
