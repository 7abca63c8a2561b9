"""Where a planner's time goes: an explicit accumulator the benchmarks switch on.

:data:`STEP_TIMES` collects wall seconds per part of a solve while recording (``with
STEP_TIMES.recording(): ...``) and nothing otherwise: the rollouts and their judging
(``judge``), the linearisation and curvature (``linearise``), the QP assembly
(``assemble``), the condensing and expansion of the condensed QPs (``condense``), the QP
solver's own calls (``qp_solver``), the sparse fallback of the condensed backend
(``qp_fallback``) and its batched elastic interior point (``qp_elastic``).
``experiments/bench_episodes.py`` reports them per episode-step beside the run's wall
time, whose remainder is the Python around them (``glue``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

PARTS = ("judge", "linearise", "assemble", "condense", "qp_solver", "qp_fallback", "qp_elastic")


class StepTimes:
    """Seconds per part (:data:`PARTS`), accumulated only while :meth:`recording`."""

    def __init__(self) -> None:
        self.enabled = False
        self.seconds: dict[str, float] = dict.fromkeys(PARTS, 0.0)

    def add(self, part: str, seconds: float) -> None:
        if self.enabled:
            self.seconds[part] += seconds

    @contextlib.contextmanager
    def recording(self) -> Iterator[dict[str, float]]:
        """Zero the counters and record until the block ends; yields the counters."""
        self.seconds = dict.fromkeys(PARTS, 0.0)
        self.enabled = True
        try:
            yield self.seconds
        finally:
            self.enabled = False

    def clear(self) -> None:
        self.seconds = dict.fromkeys(PARTS, 0.0)


#: the accumulator the planner's drivers and backends report to
STEP_TIMES = StepTimes()


def now() -> float:
    return time.perf_counter()
