"""Helpers of the benchmark scripts in experiments/ (they time; they are not timed
tests): callables timed in alternation, so that each sees the same machine load."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def time_interleaved(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, dict]:
    """Time several callables in alternation, so that each sees the same machine load."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {
        k: {
            "median_s": statistics.median(v),
            "min_s": min(v),
            "max_s": max(v),
            "repeats": repeats,
        }
        for k, v in times.items()
    }
