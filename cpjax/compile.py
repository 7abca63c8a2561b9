"""The library's caches and pools, as named, bounded objects that count their work.

Every memoised builder, every cache of jitted functions and every kept thread pool in
cpjax is one of these (issue #29: no ``functools.lru_cache``, no module-level dict of
jitted functions, no module-level pool; ``tests/test_caches.py`` checks the source):

- :class:`Cache`: a bounded LRU from hashable keys (a builder's static arguments) to the
  values built for them. It counts ``hits``, ``misses`` (= builds) and ``evictions``;
  :meth:`Cache.clear` empties it (the counters keep counting: a rebuild after a clear is
  one more miss). A *jit* cache also counts ``traces``: the functions it jits through
  :meth:`Cache.jit` add one each time JAX traces them, i.e. once per XLA program built
  for a new input signature (a repeat call of a seen signature does not trace). That is
  the count measured; it equals the XLA compiles except where JAX's own caches serve a
  program traced anew (then traces overcount) or jit is disabled (then every call counts).
- :func:`cached` and :func:`jit_cached`: decorators that put a builder on a named
  :class:`Cache` (what ``functools.lru_cache`` did, plus the name, the counters and the
  registry); ``f.cache`` is its :class:`Cache`.
- :class:`ThreadPool`: a named thread pool, started on first use and shut down by
  :meth:`ThreadPool.shutdown`, :func:`clear_all` or the interpreter's exit (a
  :class:`Cache` of one executor: ``misses`` counts the starts, ``hits`` the reuses).
- :func:`caches` lists every live cache and pool as a :class:`CacheInfo` (name, kind,
  size, maxsize, counters); :func:`clear_all` clears them all.
- :class:`CountedJit`: a ``jax.jit`` that records the input signatures it was called
  with (``compiles``), for the per-object caches whose tests assert no recompilation.

The caches are thread-safe: a lock is held around each lookup and build, so the SQP
drivers' QP threads can share them (a build runs once per key; builders do not call
back into their own cache's other keys while building, and an :class:`~threading.RLock`
lets them if they must).
"""

from __future__ import annotations

import atexit
import dataclasses
import functools
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Generic, Literal, ParamSpec, TypeVar

import jax
import numpy as np

P = ParamSpec("P")
R = TypeVar("R")
V = TypeVar("V")

Kind = Literal["value", "jit", "pool"]


def _dtype(a: Any) -> str:
    dt = getattr(a, "dtype", None)
    return np.dtype(dt).str if dt is not None else type(a).__name__


class CountedJit:
    """``jax.jit(fn)`` that records the (shape, dtype) signature of every call (over the
    leaves of its pytree arguments).

    XLA compiles once per signature of array arguments; ``compiles`` is the number of
    distinct signatures seen, so it counts the programs this function compiled.
    ``on_trace``, if given, is called each time JAX traces ``fn`` (a :class:`Cache`'s
    :meth:`~Cache.count_trace`, so the cache holding this function counts its traces).
    """

    def __init__(self, fn: Callable[..., Any], on_trace: Callable[[], None] | None = None):
        self._fn = jax.jit(fn if on_trace is None else _counting(fn, on_trace))
        self.signatures: set[tuple] = set()

    def __call__(self, *args: Any) -> Any:
        leaves = jax.tree_util.tree_leaves(args)
        self.signatures.add(tuple((np.shape(a), _dtype(a)) for a in leaves))
        return self._fn(*args)

    @property
    def compiles(self) -> int:
        return len(self.signatures)


def _counting(fn: Callable[..., Any], on_trace: Callable[[], None]) -> Callable[..., Any]:
    """``fn`` calling ``on_trace()`` first: under ``jax.jit`` the Python body runs only
    when JAX traces it, so the calls count the traces (the traced program is fn's)."""

    @functools.wraps(fn)
    def traced(*args: Any, **kwargs: Any) -> Any:
        on_trace()
        return fn(*args, **kwargs)

    return traced


@dataclasses.dataclass(frozen=True)
class CacheInfo:
    """A snapshot of one cache or pool (see the module docstring for the counters).

    ``traces`` is None for a cache that jits nothing (kind "value" or "pool")."""

    name: str
    kind: Kind
    size: int
    maxsize: int
    hits: int
    misses: int
    evictions: int
    traces: int | None


_REGISTRY: list[weakref.ref[Cache]] = []
_REGISTRY_LOCK = threading.Lock()


class Cache(Generic[V]):
    """A named LRU of at most ``maxsize`` values, built on a miss by the ``build`` given to
    :meth:`get` (see the module docstring).

    Args:
      name: how :func:`caches` lists it (the module and the builder, by convention).
      maxsize: the most entries kept; the least recently used one is dropped beyond it.
      kind: "value" (memoised values), "jit" (values holding functions jitted through
        :meth:`jit`, whose traces it counts) or "pool" (see :class:`ThreadPool`).
      on_evict: called with each value dropped (evicted or cleared), outside the lock.
      register: list it in :func:`caches` (while it lives) and clear it in :func:`clear_all`.
    """

    def __init__(
        self,
        name: str,
        maxsize: int,
        *,
        kind: Kind = "value",
        on_evict: Callable[[V], None] | None = None,
        register: bool = True,
    ):
        if not isinstance(name, str) or not name:
            raise ValueError(f"a cache needs a non-empty name; got {name!r}.")
        if isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 1:
            raise ValueError(
                f"cache {name!r}: maxsize must be an int >= 1 (caches are bounded); "
                f"got {maxsize!r}."
            )
        if kind not in ("value", "jit", "pool"):
            raise ValueError(f"cache {name!r}: kind must be value, jit or pool; got {kind!r}.")
        self.name, self.maxsize, self.kind = name, maxsize, kind
        self._on_evict = on_evict
        self._lock = threading.RLock()
        self._entries: OrderedDict[Hashable, V] = OrderedDict()
        self.hits = self.misses = self.evictions = self._traces = 0
        if register:
            with _REGISTRY_LOCK:
                _REGISTRY.append(weakref.ref(self))

    def get(self, key: Hashable, build: Callable[[], V]) -> V:
        """The value kept for ``key``, built by ``build()`` (and kept) on a miss."""
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                self.hits += 1
                return self._entries[key]
            value = build()
            self.misses += 1
            self._entries[key] = value
            dropped = []
            while len(self._entries) > self.maxsize:
                dropped.append(self._entries.popitem(last=False)[1])
                self.evictions += 1
        self._dropped(dropped)
        return value

    def jit(self, fn: Callable[..., Any], **jit_kwargs: Any) -> Any:
        """``jax.jit(fn, **jit_kwargs)`` whose traces this cache counts (``traces``)."""
        return jax.jit(_counting(fn, self.count_trace), **jit_kwargs)

    def count_trace(self) -> None:
        """Count one trace of a function this cache holds (called while JAX traces it)."""
        with self._lock:
            self._traces += 1

    @property
    def traces(self) -> int | None:
        """JAX traces of the functions this cache jitted (None: not a jit cache)."""
        return self._traces if self.kind == "jit" else None

    def clear(self) -> None:
        """Drop every entry (``on_evict`` is called on each); the counters keep counting."""
        with self._lock:
            dropped = list(self._entries.values())
            self._entries.clear()
        self._dropped(dropped)

    def _dropped(self, values: list[V]) -> None:
        if self._on_evict is not None:
            for v in values:
                self._on_evict(v)

    def values(self) -> list[V]:
        """The values kept now, least recently used first."""
        with self._lock:
            return list(self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def info(self) -> CacheInfo:
        """A snapshot of the name, size, bound and counters."""
        with self._lock:
            return CacheInfo(
                self.name,
                self.kind,
                len(self._entries),
                self.maxsize,
                self.hits,
                self.misses,
                self.evictions,
                self.traces,
            )

    def __repr__(self) -> str:
        return f"Cache({self.info()})"


_KWARGS = object()  # separates positional from keyword arguments in a key


class Cached(Generic[P, R]):
    """A builder memoised on a :class:`Cache` (``self.cache``); made by :func:`cached` and
    :func:`jit_cached`. Called like the builder; its arguments are the key, so they must
    be hashable (as for ``functools.lru_cache``)."""

    def __init__(self, fn: Callable[P, Any], cache: Cache, wrap: Callable[[Any], R]):
        self._fn, self.cache, self._wrap = fn, cache, wrap
        functools.update_wrapper(self, fn)

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R:
        key = args if not kwargs else (*args, _KWARGS, *sorted(kwargs.items()))
        return self.cache.get(key, lambda: self._wrap(self._fn(*args, **kwargs)))

    def __reduce__(self) -> str:  # pickled by name, as a function is
        return self.__qualname__  # type: ignore[attr-defined]


def cached(name: str, maxsize: int) -> Callable[[Callable[P, R]], Cached[P, R]]:
    """Memoise a pure builder on a :class:`Cache` of kind "value" named ``name``."""

    def deco(fn: Callable[P, R]) -> Cached[P, R]:
        return Cached(fn, Cache(name, maxsize), lambda v: v)

    return deco


def jit_cached(name: str, maxsize: int) -> Callable[[Callable[P, Any]], Cached[P, Any]]:
    """Memoise a builder of functions to jit: the builder returns a function, or a tuple
    of functions, and the cache (kind "jit", named ``name``) keeps their ``jax.jit``,
    counting their traces."""

    def deco(fn: Callable[P, Any]) -> Cached[P, Any]:
        cache: Cache = Cache(name, maxsize, kind="jit")

        def wrap(built: Any) -> Any:
            if isinstance(built, tuple):
                return tuple(cache.jit(f) for f in built)
            return cache.jit(built)

        return Cached(fn, cache, wrap)

    return deco


class ThreadPool:
    """A named pool of ``workers`` threads, started on first use (:meth:`executor`) and
    shut down by :meth:`shutdown`, :func:`clear_all` or at exit; the next use starts it
    again. Listed by :func:`caches` as kind "pool" (size 1 while started)."""

    def __init__(self, name: str, workers: int):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"pool {name!r}: workers must be an int >= 1; got {workers!r}.")
        self.name, self.workers = name, workers
        self.cache: Cache[ThreadPoolExecutor] = Cache(
            name, 1, kind="pool", on_evict=lambda ex: ex.shutdown(wait=True)
        )

    def executor(self) -> ThreadPoolExecutor:
        """The running executor (started here if it is not)."""
        return self.cache.get(
            (),
            lambda: ThreadPoolExecutor(
                max_workers=self.workers, thread_name_prefix=f"cpjax-{self.name}"
            ),
        )

    def map(self, fn: Callable[..., R], *iterables: Iterable[Any]) -> Iterator[R]:
        """``executor().map(fn, *iterables)``."""
        return self.executor().map(fn, *iterables)

    def shutdown(self) -> None:
        """Stop the threads (after their queued work); the next use starts new ones."""
        self.cache.clear()


def _live() -> list[Cache]:
    with _REGISTRY_LOCK:
        _REGISTRY[:] = [r for r in _REGISTRY if r() is not None]
        return [c for c in (r() for r in _REGISTRY) if c is not None]


def caches() -> list[CacheInfo]:
    """Every registered cache and pool alive now, in the order they were made."""
    return [c.info() for c in _live()]


def clear_all() -> None:
    """Clear every registered cache and shut down every pool (the counters remain)."""
    for c in _live():
        c.clear()


def _shutdown_pools() -> None:
    for c in _live():
        if c.kind == "pool":
            c.clear()


atexit.register(_shutdown_pools)
