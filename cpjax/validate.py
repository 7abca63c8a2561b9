"""Boundary checks for configuration values: one message format everywhere.

Every config dataclass calls these from ``__post_init__``; each error names the
parameter, the value and the allowed range, e.g.::

    TrainConfig.lr must be a finite number in (0, inf); got nan.

They are plain Python checks on host scalars (configs are static, never traced).
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any


def _interval(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    a = "-inf" if lo is None else f"{lo:g}"
    b = "inf" if hi is None else f"{hi:g}"
    return f"{left}{a}, {b}{right}"


def check_real(
    name: str,
    value: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """``value`` as a float; it must be a finite real number in the given interval."""
    rng = _interval(lo, hi, lo_open, hi_open)
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name} must be a finite number in {rng}; got {value!r}.")
    v = float(value)
    ok = math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    if not ok:
        raise ValueError(f"{name} must be a finite number in {rng}; got {value!r}.")
    return v


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int; it must be an integer (not a bool) in [lo, hi]."""
    rng = _interval(lo, hi, False, False).replace("-inf, ", "..., ").replace(", inf", ", ...")
    if isinstance(value, bool) or not isinstance(value, Integral):
        if isinstance(value, Real) and not isinstance(value, bool) and float(value).is_integer():
            value = int(float(value))
        else:
            raise ValueError(f"{name} must be an integer in {rng}; got {value!r}.")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{name} must be an integer in {rng}; got {v}.")
    return v


def check_seed(name: str, value: Any) -> int:
    """A random seed: a non-negative integer."""
    return check_int(name, value, 0)


def check_probability(name: str, value: Any) -> float:
    """A failure probability δ in the open interval (0, 1)."""
    return check_real(name, value, 0.0, 1.0, lo_open=True, hi_open=True)


def check_choice(name: str, value: Any, choices: tuple) -> Any:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}; got {value!r}.")
    return value
