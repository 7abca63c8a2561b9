"""Scenario-2 data: pedestrians at a four-way intersection (a stand-in for the paper's
CARLA scene), simulated with cpjax's ORCA.

Geometry (metres, origin at the centre of the intersection): two roads cross along the
axes, each ``road_half_width`` to either side of its centre line; sidewalks run along
both sides of every road arm, ``sidewalk_width`` wide, out to ``extent``; a crosswalk
spans each arm, ``crosswalk_width`` wide, starting ``crosswalk_offset`` beyond the
intersection box. The walkable areas are the 8 sidewalk strips and the 4 crosswalks.

Pedestrians (``num_agents``, the paper's 4): start and goal drawn uniformly on a
walkable area chosen uniformly among the 12 (goal at least ``min_trip`` from the start,
starts at least ``min_separation`` apart), each with a preferred speed drawn uniformly
in ``speed_range`` (m/s). They walk straight at their goals (they may cut across the
road, as CARLA's walkers do when given a straight route) and avoid each other with ORCA
(radius 0.3 m); one within ``goal_range`` of its goal stops there. Simulated at
``rate`` Hz (the paper's 20) for ``duration`` s; the first ``history`` s before the
car's 30 s mission are kept as observed history. The car is not simulated here: it is
the MPC's bicycle in the reproduction, and pedestrians do not react to it (as in the
paper's recordings).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.data.trajectories import Trajectories
from cpjax.sim.orca import OrcaParams, orca_step
from cpjax.validate import check_int, check_real, check_seed


@dataclasses.dataclass(frozen=True)
class IntersectionConfig:
    num_agents: int = 4
    road_half_width: float = 6.0
    sidewalk_width: float = 3.0
    crosswalk_width: float = 3.0
    crosswalk_offset: float = 0.5
    extent: float = 20.0
    speed_range: tuple[float, float] = (0.8, 1.6)
    min_trip: float = 8.0
    min_separation: float = 1.0
    goal_range: float = 0.3
    rate: float = 20.0
    duration: float = 35.0
    history: float = 5.0
    orca: OrcaParams = OrcaParams(max_speed=2.0)

    def __post_init__(self):
        n = "IntersectionConfig."
        check_int(n + "num_agents", self.num_agents, 1)
        for f in ("road_half_width", "sidewalk_width", "crosswalk_width", "extent", "rate"):
            check_real(n + f, getattr(self, f), 0.0, lo_open=True)
        for f in ("crosswalk_offset", "min_trip", "min_separation", "goal_range"):
            check_real(n + f, getattr(self, f), 0.0)
        if len(self.speed_range) != 2:
            raise ValueError(f"{n}speed_range must be (low, high); got {self.speed_range!r}.")
        lo = check_real(n + "speed_range[0]", self.speed_range[0], 0.0, lo_open=True)
        check_real(n + "speed_range[1]", self.speed_range[1], lo)
        check_real(n + "duration", self.duration, 0.0, lo_open=True)
        check_real(n + "history", self.history, 0.0, self.duration, hi_open=True)
        if self.extent <= self.road_half_width + self.sidewalk_width:
            raise ValueError(
                f"{n}extent ({self.extent:g}) must exceed road_half_width + sidewalk_width "
                f"({self.road_half_width + self.sidewalk_width:g})."
            )

    @property
    def dt(self) -> float:
        return 1.0 / self.rate

    @property
    def num_steps(self) -> int:
        return int(round(self.duration * self.rate)) + 1

    def _walkable(self) -> list[tuple[str, list[float]]]:
        """(kind, rectangle) of every walkable area, in the order scenes sample them."""
        w, s, L = self.road_half_width, self.sidewalk_width, self.extent
        c0, c1 = w + self.crosswalk_offset, w + self.crosswalk_offset + self.crosswalk_width
        rects = []
        for sgn in (-1, 1):
            side = sorted([sgn * w, sgn * (w + s)])
            # sidewalks along the north-south road (both arms), then the east-west road
            rects.append(("sidewalk", side + [w, L]))
            rects.append(("sidewalk", side + [-L, -w]))
            rects.append(("sidewalk", [w, L] + side))
            rects.append(("sidewalk", [-L, -w] + side))
            # crosswalks across the north/south arms and the east/west arms
            rects.append(("crosswalk", [-w, w] + sorted([sgn * c0, sgn * c1])))
            rects.append(("crosswalk", sorted([sgn * c0, sgn * c1]) + [-w, w]))
        return rects

    def areas(self) -> np.ndarray:
        """The walkable rectangles f64[12, 4] as (x_min, x_max, y_min, y_max)."""
        return np.array([r for _, r in self._walkable()], np.float64)

    def layout(self, reach: float | None = None) -> dict[str, np.ndarray]:
        """The scene's geometry for drawing, rectangles f64[n, 4] as (x_min, x_max, y_min,
        y_max): "road" (the two roads crossing along the axes, out to ``reach``, default
        ``extent``), "sidewalk" (8) and "crosswalk" (4), the walkable areas of
        :meth:`areas`."""
        w = self.road_half_width
        L = self.extent if reach is None else float(reach)
        out = {"road": np.array([[-w, w, -L, L], [-L, L, -w, w]], np.float64)}
        for kind in ("sidewalk", "crosswalk"):
            out[kind] = np.array([r for k, r in self._walkable() if k == kind], np.float64)
        return out

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["orca"] = dataclasses.asdict(self.orca)
        return d


def _sample_point(rng, areas):
    a = areas[rng.integers(len(areas))]
    return np.array([rng.uniform(a[0], a[1]), rng.uniform(a[2], a[3])])


def sample_scene(
    rng: np.random.Generator, cfg: IntersectionConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Starts f64[N, 2], goals f64[N, 2] and preferred speeds f64[N] of one scene."""
    areas = cfg.areas()
    starts: list[np.ndarray] = []
    goals: list[np.ndarray] = []
    while len(starts) < cfg.num_agents:
        p = _sample_point(rng, areas)
        if any(np.linalg.norm(p - q) < cfg.min_separation for q in starts):
            continue
        for _ in range(100):
            g = _sample_point(rng, areas)
            if np.linalg.norm(g - p) >= cfg.min_trip:
                break
        else:
            continue
        starts.append(p)
        goals.append(g)
    speeds = rng.uniform(*cfg.speed_range, cfg.num_agents)
    return np.array(starts), np.array(goals), speeds


def _simulate_fn(cfg: IntersectionConfig):
    params = dataclasses.replace(cfg.orca, time_step=cfg.dt)
    radius = jnp.full(cfg.num_agents, params.radius)
    present = jnp.ones(cfg.num_agents, bool)

    def one(start, goal, speed):
        def body(carry, _):
            pos, vel = carry
            d = goal - pos
            dist = jnp.linalg.norm(d, axis=-1, keepdims=True)
            arrived = dist < cfg.goal_range
            v = jnp.minimum(speed[:, None], dist / cfg.dt)  # do not overshoot the goal
            pref = jnp.where(arrived, 0.0, d / jnp.maximum(dist, 1e-9) * v)
            pos, vel = orca_step(pos, vel, pref, present, radius, params)
            return (pos, vel), pos

        init = (start, jnp.zeros_like(start))
        _, traj = jax.lax.scan(body, init, None, length=cfg.num_steps - 1)
        return jnp.concatenate([start[None], traj], 0)

    return jax.jit(jax.vmap(one))


def generate_intersection(
    num: int, seed: int, cfg: IntersectionConfig = IntersectionConfig(), batch: int = 256
) -> tuple[Trajectories, dict]:
    """``num`` scenes at ``cfg.rate`` Hz: Trajectories pos f32[num, S, N, 2] with
    S = duration·rate + 1 (t0 = history·rate, the car's mission start), and a report
    (goal reached per agent, minimum pairwise distance per scene)."""
    check_int("num (recordings)", num, 1)
    check_seed("seed", seed)
    check_int("batch", batch, 1)
    rng = np.random.default_rng(seed)
    scenes = [sample_scene(rng, cfg) for _ in range(num)]
    starts = np.stack([s[0] for s in scenes]).astype(np.float32)
    goals = np.stack([s[1] for s in scenes]).astype(np.float32)
    speeds = np.stack([s[2] for s in scenes]).astype(np.float32)
    fn = _simulate_fn(cfg)
    out = []
    for i in range(0, num, batch):
        sl = slice(i, min(num, i + batch))
        n = sl.stop - sl.start
        pad = batch - n  # a fixed batch shape compiles once
        args = [
            np.concatenate([a[sl], np.repeat(a[sl][:1], pad, 0)]) for a in (starts, goals, speeds)
        ]
        out.append(np.asarray(fn(*map(jnp.asarray, args)))[:n])
    pos = np.concatenate(out)
    final_d = np.linalg.norm(pos[:, -1] - goals, axis=-1)
    diff = pos[:, :, :, None, :] - pos[:, :, None, :, :]
    d = np.linalg.norm(diff, axis=-1)
    N = cfg.num_agents
    d[:, :, np.arange(N), np.arange(N)] = np.inf
    report = {
        "num": num,
        "seed": seed,
        "goal_reached": final_d < cfg.goal_range + 1e-3,
        "min_dist": d.min(axis=(1, 2, 3)),
        "starts": starts,
        "goals": goals,
        "speeds": speeds,
    }
    t0 = int(round(cfg.history * cfg.rate))
    meta = {"generator": "intersection", "config": cfg.to_dict(), "seed": seed}
    return Trajectories(pos.astype(np.float32), None, cfg.dt, t0, meta), report
