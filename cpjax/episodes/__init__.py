"""Episodes: the lock-step batch runner, its plant, the per-episode controllers, the
Ipopt reference closed loop, the safety margins and verdict, the metrics, and δ × H
sweeps. Consumes :mod:`cpjax.planning` (never the reverse)."""

from cpjax.episodes.controllers import EpisodeResult, closed_loop, open_loop
from cpjax.episodes.reference import IpoptSolvers, ipopt_closed_loop
from cpjax.episodes.runner import BatchResult, Predictions, braking, run_episodes

__all__ = [
    "BatchResult",
    "EpisodeResult",
    "IpoptSolvers",
    "Predictions",
    "braking",
    "closed_loop",
    "ipopt_closed_loop",
    "open_loop",
    "run_episodes",
]
