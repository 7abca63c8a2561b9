"""Did a slack episode have a slack-free plan? The reference Ipopt, in hard-constraint
mode, on every step whose applied plan used region slack.

A plan that uses region slack breaks Theorem 3's premise (every step feasible). That is
either the planner's weakness (a plan keeping every region existed and the SQP did not
find it) or the recordings' doing (the pedestrians walked into the robot: no plan keeps
out). :func:`check_slack` tells the two apart: for every episode whose applied plan used
slack (``BatchResult.slack_solves``), it rebuilds each such step's problem (the state the
robot was in, the predictions, the radii it planned with, the agents' observed
positions) and solves it with :class:`~cpjax.planning.reference_ipopt.IpoptMPC` with hard
regions (``slack=False``: ‖p − Ŷ‖ ≥ ε + L·C, over the whole interval under continuous
safety) from several starts: the straight cold guess, the detours of
``MPCConfig.cold_restarts`` and braking. An episode *had a slack-free plan* when some
start at some slack step ends SOLVED with a violation ≤ ``SLACK_TOL``; otherwise Ipopt
found none (infeasible, or failed, from every start: a local method's evidence, not a
proof). Needs CasADi (the test and bench extras).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from cpjax.data.trajectories import Trajectories
from cpjax.episodes.interactive import observed_at
from cpjax.episodes.plant import PLANTS
from cpjax.episodes.result import SLACK_TOL, BatchResult, Predictions
from cpjax.planning.config import MPCConfig
from cpjax.planning.sqp.core import rescue_guesses
from cpjax.types import Mode, Status


@dataclasses.dataclass(frozen=True)
class SlackCheck:
    """The split of a run's slack episodes.

    Attributes:
      episodes: the episodes whose applied plan used slack (sorted).
      slack_free: those where Ipopt found a slack-free plan at some slack step (the
        planner's weakness).
      no_plan: those where it found none at any slack step.
      steps: how many (episode, step) problems were solved; starts: Ipopt starts each.
    """

    episodes: tuple[int, ...]
    slack_free: tuple[int, ...]
    no_plan: tuple[int, ...]
    steps: int
    starts: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "slack_episodes": len(self.episodes),
            "with_slack_free_plan": len(self.slack_free),
            "without_plan": len(self.no_plan),
            "episodes": list(self.episodes),
            "slack_free_episodes": list(self.slack_free),
            "no_plan_episodes": list(self.no_plan),
            "steps_checked": self.steps,
            "ipopt_starts_per_step": self.starts,
            "method": "reference Ipopt, hard regions, from the straight guess, the cold "
            "restarts' detours and braking, at every step whose applied plan used slack",
        }

    def line(self) -> str:
        return (
            f"{len(self.episodes)} slack episodes: {len(self.slack_free)} had a slack-free "
            f"plan (Ipopt, hard regions), {len(self.no_plan)} had none Ipopt could find"
        )


def check_slack(
    cfg: MPCConfig,
    result: BatchResult,
    episodes: Trajectories,
    predictions: Predictions,
    goal: ArrayLike,
    *,
    tol: float = SLACK_TOL,
    limit: int | None = None,
) -> SlackCheck:
    """Split ``result``'s slack episodes by whether a slack-free plan existed.

    Args:
      cfg: the planner the run used (its ε, L, bounds, safety mode, cold restarts).
      result: the run (open or closed loop, radii in ``C_used``).
      episodes: the recordings the agents followed (for reactive agents, the ones they
        produced); predictions: the predictions the planner used.
      goal: f[2] or f[B, 2].
      tol: the slack tolerance (m) of "used slack" and of "slack-free".
      limit: check at most this many slack episodes (the first ones); None: all.
    """
    from cpjax.planning.reference_ipopt import IpoptMPC

    hard = dataclasses.replace(cfg, slack=False)
    B, T = result.x.shape[0], result.x.shape[1] - 1
    goal = np.broadcast_to(np.asarray(goal, np.float64), (B, 2))
    used = result.slack_solves(tol)  # [B, n]
    eps_ids = [int(b) for b in np.nonzero(used.any(axis=1))[0]]
    if limit is not None:
        eps_ids = eps_ids[:limit]
    H = result.H or result.scores.shape[2]
    valid = np.asarray(episodes.valid)
    t0 = episodes.t0
    N = episodes.num_agents
    plant = PLANTS.get(cfg)
    mpcs: dict[tuple[int, int], Any] = {}
    free: list[int] = []
    none: list[int] = []
    steps, n_starts = 0, 0
    C_used = result.C_used
    for b in eps_ids:
        if C_used is None:
            raise ValueError("check_slack needs the radii the run planned with (C_used).")
        found = False
        for j in np.nonzero(used[b])[0]:
            t = 0 if result.mode == Mode.OPEN else int(j)
            M = T - t
            n_r = M if result.mode == Mode.OPEN else min(H, M)
            key = (M, n_r)
            if key not in mpcs:
                mpcs[key] = IpoptMPC(hard, M, n_r, N, max_iter=300)
            x = np.asarray(result.x[b, t], np.float64)
            Y = np.asarray(predictions.pred[t, :n_r, :, :, b], np.float64)
            present = np.broadcast_to(valid[b, t0 + t], (n_r, N))
            C = np.asarray(C_used[b, t, :n_r], np.float64)
            Y0 = observed_at(episodes.pos, valid, t0 + t)[b]
            starts = rescue_guesses(cfg, x, goal[b], M)
            n_starts = len(starts)
            steps += 1
            for u in starts:
                xs = plant.rollout(x[None], u[None])[0]
                r = mpcs[key].solve(x, Y, present, C, goal[b], u, xs, None, Y0)
                if r.outcome is Status.SOLVED and r.slack <= tol:
                    found = True
                    break
            if found:
                break
        (free if found else none).append(b)
    return SlackCheck(tuple(eps_ids), tuple(free), tuple(none), steps, n_starts)


def slack_split(
    cfg: MPCConfig,
    result: BatchResult,
    episodes: Trajectories,
    predictions: Predictions,
    goal: ArrayLike,
    limit: int | None = 100,
) -> dict[str, Any]:
    """:func:`check_slack`'s split as a metrics.json block, checking at most ``limit``
    slack episodes (``checked`` says how many); without CasADi the block says so."""
    n = int(result.slack_solves().any(axis=1).sum())
    if n == 0:
        return {"checked": True, "slack_episodes": 0, "with_slack_free_plan": 0, "without_plan": 0}
    try:
        import casadi  # noqa: F401
    except ImportError:
        return {"checked": False, "slack_episodes": n, "why": "CasADi is not installed"}
    c = check_slack(cfg, result, episodes, predictions, goal, limit=limit)
    return {
        "checked": True,
        **c.to_dict(),
        "checked_episodes": len(c.episodes),
        "slack_episodes": n,
    }


class _Count(Protocol):
    @property
    def count(self) -> int: ...


class _SlackCounts(Protocol):
    """What :func:`slack_text` reads of a :class:`~cpjax.episodes.metrics.Metrics` (a
    structural type: this module is imported by that one)."""

    @property
    def episodes_with_slack(self) -> _Count: ...

    @property
    def slack_check(self) -> Mapping[str, Any] | None: ...


def slack_text(m: _SlackCounts) -> str:
    """The slack-episode count of a :class:`~cpjax.episodes.metrics.Metrics` with its
    split, for a table cell."""
    n = m.episodes_with_slack.count
    sc = m.slack_check
    if not n or not sc:
        return str(n)
    if not sc.get("checked"):
        return f"{n} (not checked: {sc.get('why', '')})"
    part = "" if sc["checked_episodes"] == n else f" of {sc['checked_episodes']} checked"
    return f"{n} ({sc['with_slack_free_plan']} with a slack-free plan{part})"
