"""The predictor protocol.

A predictor is a pure function of an episode's observed past. cpjax asks it two
questions, both for **one episode** (``jax.vmap`` adds the batch in one place, the caller):

* ``predict(params, pos, valid, t, horizon)`` -> ``f32[H, N, 2]``: at absolute step ``t``
  (a traced int), the predictions of steps ``t+1 .. t+H`` for every agent. It may read
  only ``pos[: t + 1]``; the caller hands it a recording whose later steps are present
  in memory but must not influence the result (tests check this by perturbing them).
* ``sweep(params, pos, valid, t0, T, horizon)`` -> ``f32[T, H, N, 2]``: the same for every
  absolute step ``t0 .. t0+T-1`` at once (``t0``, ``T``, ``horizon`` static). The default
  vmaps ``predict`` over t; recurrent predictors override it to encode the sequence once
  and branch a rollout from each hidden state.
* ``sweep_batch(params, pos, valid, t0, T, horizon)``: ``sweep`` for K recordings in the
  *batch-last* layout (``pos f32[S, N, 2, K]`` -> ``f32[T, H, N, 2, K]``) used by the
  calibration sweep. The default vmaps ``sweep`` over the last axis; a predictor whose
  kernel broadcasts over trailing axes (constant velocity) runs it directly, which on CPU
  is 2-4x faster because XLA vectorises the minor axis.

``params`` is a pytree (``()`` for a predictor without parameters). The class is a thin
shell holding ``params`` and its config; the maths lives in the pure functions, so a
jitted caller passes ``predictor.params`` as an argument and closes over the rest.
"""

from __future__ import annotations

import abc
import itertools
import threading
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from cpjax.compile import Cache, CountedJit

_JIT_CACHE_LOCK = threading.Lock()
_JIT_CACHE_IDS = itertools.count()  # each predictor's cache gets a name of its own


class Predictor(abc.ABC):
    """Base class of trajectory predictors (see the module docstring for the protocol)."""

    #: a short name used in result files
    name: str = "predictor"

    @property
    def params(self) -> Any:
        """The pytree of parameters passed to the pure functions."""
        return ()

    @abc.abstractmethod
    def predict(
        self, params: Any, pos: jax.Array, valid: jax.Array, t: jax.Array, horizon: int
    ) -> jax.Array:
        """Predictions for steps t+1..t+horizon of one episode.

        Args:
          params: the predictor's pytree.
          pos: f32[S, N, 2] the recording (only steps <= t may be read).
          valid: bool[S, N] presence mask.
          t: i32[] absolute index of the last observed step.
          horizon: H, static.
        Returns:
          f32[H, N, 2].
        """

    def sweep(
        self, params: Any, pos: jax.Array, valid: jax.Array, t0: int, T: int, horizon: int
    ) -> jax.Array:
        """Predictions for every absolute step t0..t0+T-1 of one episode: f32[T, H, N, 2]."""
        ts = t0 + jnp.arange(T)
        return jax.vmap(lambda t: self.predict(params, pos, valid, t, horizon))(ts)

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
        """Batch-last sweep: pos f32[S, N, 2, K], valid bool[S, N, K] -> f32[T, H, N, 2, K].

        ``limit`` (static, optional) is the length of the real recordings when ``pos`` is
        padded: predictions of steps >= limit are never scored, so a predictor may skip
        them (return anything finite). The default ignores it.
        """

        def one(p, v):
            return self.sweep(params, p, v, t0, T, horizon)

        return jax.vmap(one, in_axes=(-1, -1), out_axes=-1)(pos, valid)

    #: the most jitted functions a predictor keeps (:meth:`jitted`), least recently used
    #: dropped beyond it
    JIT_MAXSIZE = 32

    def jitted(self, key: tuple, build: Callable[[], Callable]) -> CountedJit:
        """``jax.jit`` of the function ``build()`` makes, built once per predictor and
        static ``key`` (a :class:`~cpjax.compile.CountedJit`).

        They are kept on this predictor's own :class:`~cpjax.compile.Cache` (kind "jit",
        at most :attr:`JIT_MAXSIZE`, named ``predictors.jitted.<name>#<n>``): listed by
        :func:`cpjax.compile.caches` while the predictor lives, which counts their
        traces, and emptied by :func:`cpjax.compile.clear_all`. Callers pass
        ``self.params`` as an argument, so a retrained predictor reuses the compiled
        code when the shapes agree.
        """
        cache = self.jit_cache
        return cache.get(key, lambda: CountedJit(build(), cache.count_trace))

    @property
    def jit_cache(self) -> Cache[CountedJit]:
        """This predictor's cache of jitted functions (made on first use)."""
        cache = self.__dict__.get("_jit_cache")
        if cache is None:
            with _JIT_CACHE_LOCK:  # two threads asking at once make one
                cache = self.__dict__.get("_jit_cache")
                if cache is None:
                    name = f"predictors.jitted.{self.name}#{next(_JIT_CACHE_IDS)}"
                    cache = Cache(name, self.JIT_MAXSIZE, kind="jit")
                    self.__dict__["_jit_cache"] = cache
        return cache

    @property
    def compiles(self) -> int:
        """XLA programs compiled by the jitted sweeps this predictor keeps (no-recompilation
        tests; a function evicted or cleared from :attr:`jit_cache` no longer counts)."""
        cache = self.__dict__.get("_jit_cache")
        return 0 if cache is None else sum(f.compiles for f in cache.values())

    def __getstate__(self) -> dict:
        """Pickled without its jitted functions (a copy in another process builds its own)."""
        state = dict(self.__dict__)
        state.pop("_jit_cache", None)
        return state

    def config(self) -> dict:
        """A JSON-serialisable description recorded in result files."""
        return {"name": self.name}
