"""A simple seeded stand-in for pedestrian data: walkers with a drifting heading.

Each agent starts uniformly in a square, walks at a speed drawn once per agent, and its
heading performs a Gaussian random walk, optionally on top of a constant turn rate drawn
once per agent (``turn_rate`` > 0: walkers on circles, whose own past tells their
future where constant velocity drifts off). It has no interaction; it exists so that the
conformal core, its tests and its benchmark have realistic-looking data of any size
without the ORCA simulator.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.data.trajectories import Trajectories
from cpjax.validate import check_int, check_real, check_seed


@dataclasses.dataclass(frozen=True)
class WalkerConfig:
    num_agents: int = 3
    num_steps: int = 41  # t0 + T + 1 for t0 = 20, T = 20
    t0: int = 20
    dt: float = 0.125
    arena: float = 8.0  # start positions in [-arena/2, arena/2]^2 (m)
    speed_range: tuple[float, float] = (0.8, 1.6)  # m/s
    heading_noise: float = 0.6  # rad / sqrt(s)
    turn_rate: float = 0.0  # constant turn rate per agent ~ U(-turn_rate, turn_rate) rad/s

    def __post_init__(self):
        n = "WalkerConfig."
        check_int(n + "num_agents", self.num_agents, 1)
        check_int(n + "num_steps", self.num_steps, 2)
        check_int(n + "t0", self.t0, 0, self.num_steps - 1)
        check_real(n + "dt", self.dt, 0.0, lo_open=True)
        check_real(n + "arena", self.arena, 0.0)
        if len(self.speed_range) != 2:
            raise ValueError(f"{n}speed_range must be (low, high); got {self.speed_range!r}.")
        lo = check_real(n + "speed_range[0]", self.speed_range[0], 0.0)
        check_real(n + "speed_range[1]", self.speed_range[1], lo)
        check_real(n + "heading_noise", self.heading_noise, 0.0)
        check_real(n + "turn_rate", self.turn_rate, 0.0)


def random_walkers(num: int, seed: int, config: WalkerConfig = WalkerConfig()) -> Trajectories:
    """``num`` recordings f32[num, S, N, 2] from ``numpy.random.default_rng(seed)``."""
    c = config
    check_int("num (recordings)", num, 1)
    check_seed("seed", seed)
    rng = np.random.default_rng(seed)
    N, S = c.num_agents, c.num_steps
    start = rng.uniform(-c.arena / 2, c.arena / 2, size=(num, N, 2))
    speed = rng.uniform(*c.speed_range, size=(num, N))
    h0 = rng.uniform(-np.pi, np.pi, size=(num, N))
    dh = rng.normal(0.0, c.heading_noise * np.sqrt(c.dt), size=(num, S - 1, N))
    heading = h0[:, None] + np.concatenate([np.zeros((num, 1, N)), np.cumsum(dh, 1)], 1)
    if c.turn_rate > 0:  # drawn last, so the other draws do not depend on it
        w = rng.uniform(-c.turn_rate, c.turn_rate, size=(num, N))
        heading = heading + w[:, None] * c.dt * np.arange(S)[None, :, None]
    step = (speed[:, None] * c.dt)[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
    pos = start[:, None] + np.concatenate([np.zeros((num, 1, N, 2)), np.cumsum(step, 1)[:, :-1]], 1)
    return Trajectories(
        pos.astype(np.float32),
        dt=c.dt,
        t0=c.t0,
        meta={"generator": "random_walkers", "seed": seed, "config": dataclasses.asdict(c)},
    )
