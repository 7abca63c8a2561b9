"""Jitted functions that count their compilations (one per distinct input signature), so
caches can report a public ``compiles`` figure and tests can assert no recompilation."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import numpy as np


def _dtype(a: Any) -> str:
    dt = getattr(a, "dtype", None)
    return np.dtype(dt).str if dt is not None else type(a).__name__


class CountedJit:
    """``jax.jit(fn)`` that records the (shape, dtype) signature of every call (over the
    leaves of its pytree arguments).

    XLA compiles once per signature of array arguments; ``compiles`` is the number of
    distinct signatures seen, so it counts the programs this function compiled.
    """

    def __init__(self, fn: Callable[..., Any]):
        self._fn = jax.jit(fn)
        self.signatures: set[tuple] = set()

    def __call__(self, *args: Any) -> Any:
        leaves = jax.tree_util.tree_leaves(args)
        self.signatures.add(tuple((np.shape(a), _dtype(a)) for a in leaves))
        return self._fn(*args)

    @property
    def compiles(self) -> int:
        return len(self.signatures)
