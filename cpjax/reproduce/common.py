"""What the reproductions share: cache keys, output folders, and stage timings."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import time
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def cache_key(obj: Any) -> str:
    """A short stable hash of a JSON-serialisable description (cache file names)."""
    return hashlib.sha1(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:10]


def data_digest(traj) -> str:
    """A short hash of a Trajectories' arrays (cache keys of models trained on them)."""
    import numpy as np

    h = hashlib.sha1()
    for a in (traj.pos, traj.valid):
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    h.update(repr((float(traj.dt), int(traj.t0))).encode())
    return h.hexdigest()[:12]


def folders(out, cache_dir) -> tuple[Path, Path]:
    """The results and cache folders, created."""
    out, cache_dir = Path(out), Path(cache_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache_dir.mkdir(parents=True, exist_ok=True)
    return out, cache_dir


class Laps:
    """Wall time of each named stage of a run, printed as it ends when ``progress``.

    with laps("data"):
        ...
    laps.timings  # {"data": 1.23, ...}
    """

    def __init__(self, tag: str, progress: bool):
        self.tag, self.progress = tag, progress
        self.timings: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        start = time.perf_counter()
        yield
        self.timings[name] = round(time.perf_counter() - start, 2)
        if self.progress:
            log.info("[%s] %s: %.1f s", self.tag, name, self.timings[name])
