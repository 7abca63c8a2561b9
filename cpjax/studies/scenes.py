"""Scene building the studies share (issue #29: one module they import, no study reaching
into another): scenario 1's circle-crossing scenes shifted in speed or crowd size, and
their cached test recordings.

* :func:`shifted_sim` — the circle-crossing simulator with the pedestrians' preferred and
  maximum speed scaled by ``speed`` and, optionally, another crowd size (the shift
  study's levels, the adaptive study's conditions, the regions study's shifted stream).
* :func:`level_data` — a shift level's test recordings, cached by the simulator config
  and the seed.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from cpjax.data import Trajectories
from cpjax.studies.cache import StudyCache, cache_key

if TYPE_CHECKING:
    from cpjax.sim.circle_crossing import CircleCrossingConfig
    from cpjax.studies.config import ShiftConfig, ShiftLevel


def shifted_sim(T: int, speed: float, num_agents: int | None = None) -> CircleCrossingConfig:
    """Scenario 1's simulator over T steps, its preferred and ORCA maximum speeds × speed,
    with ``num_agents`` pedestrians (None: the default crowd)."""
    from cpjax.sim.circle_crossing import CircleCrossingConfig

    base = CircleCrossingConfig(T=T)
    return dataclasses.replace(
        base,
        pref_speed=base.pref_speed * speed,
        num_agents=num_agents or base.num_agents,
        orca=dataclasses.replace(base.orca, max_speed=base.orca.max_speed * speed),
    )


def level_data(
    cfg: ShiftConfig, level: ShiftLevel, cache: StudyCache, progress: bool = False
) -> tuple[Trajectories, Any]:
    """The test recordings of one level (cached by the simulator config and seed), and
    the simulator config that made them."""
    from cpjax.sim.circle_crossing import generate_circle_crossing

    sim = shifted_sim(cfg.base.T, level.speed, level.num_agents)

    def simulate():
        return generate_circle_crossing(cfg.test_episodes, cfg.test_seed, sim, progress=progress)[0]

    name = f"orca_shift_{cfg.test_episodes}_{cfg.test_seed}_{cache_key(sim.to_dict())}"
    return cache.trajectories(name, simulate), sim
