"""Pedestrians that react to the robot: scenario 1's ORCA with the robot as one more agent.

The recorded scenario-1 pedestrians (:mod:`cpjax.sim.circle_crossing`) never see the
robot: the paper's Assumption 1. Here they do. A reactive episode starts from the same
scene as a recorded test episode — the same starts and goals, the same history, re-run
with the generator's own :func:`~cpjax.sim.circle_crossing.advance` up to mission step 0
(which restores ORCA's internal velocities, not stored in a recording) — and from then on
each sample period (``substeps`` ORCA steps, as the recordings were made) steps the
pedestrians with :func:`~cpjax.sim.orca.orca_step` over N + 1 agents: the N pedestrians
and the robot, a disc of radius ``robot_radius`` (:data:`cpjax.bodies.ROBOT_RADIUS`) at
the robot's position with the robot's velocity. The robot does not follow ORCA: its
position moves linearly from x_t to x_{t+1} over the period (the plant's chord, as the
continuous margin assumes) with the chord's velocity, and ORCA's answer for it is
discarded. The pedestrians take the robot for an ordinary ORCA agent (reciprocal: each
takes half of the avoidance), as in CrowdNav's ORCA humans; the robot's planner does not
reciprocate, so they may get closer than ORCA between two pedestrians would allow.

With the robot out of range (``visible=False``, or farther than ORCA's neighbour
distance) the stepping reproduces the recordings to float tolerance: the same simulator,
only compiled for N + 1 agents and run without the generator's blocks of LANES scenes,
whose last-bit differences ORCA amplifies in a few scenes (scenario 1's 500 test
episodes: within 1e-4 m in 87 % of them, 1 mm in 96 %, 2.3 cm in the worst;
tests/test_reactive.py, docs/adaptive.md).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from cpjax.bodies import ROBOT_RADIUS
from cpjax.compile import jit_cached
from cpjax.data.trajectories import Trajectories
from cpjax.sim.circle_crossing import (
    CircleCrossingConfig,
    advance,
    init_state,
    preferred_velocity,
)
from cpjax.sim.orca import OrcaParams, orca_step
from cpjax.validate import check_real


@dataclasses.dataclass(frozen=True)
class ReactiveConfig:
    """Agents that react to the robot.

    Attributes:
      sim: the circle-crossing simulator that made the recordings; None: read it from
        the recordings' metadata (:func:`sim_config_of`).
      robot_radius: the robot's disc as the pedestrians see it (m).
      visible: False: the pedestrians ignore the robot (the same stepping, the robot
        absent: reproduces the recordings to float tolerance; a control).
    """

    sim: CircleCrossingConfig | None = None
    robot_radius: float = ROBOT_RADIUS
    visible: bool = True

    def __post_init__(self):
        check_real("ReactiveConfig.robot_radius", self.robot_radius, 0.0)
        if self.sim is not None and not isinstance(self.sim, CircleCrossingConfig):
            raise ValueError(
                f"ReactiveConfig.sim must be a CircleCrossingConfig or None; got "
                f"{type(self.sim).__name__}."
            )

    def to_dict(self) -> dict:
        return {
            "sim": None if self.sim is None else self.sim.to_dict(),
            "robot_radius": self.robot_radius,
            "visible": self.visible,
        }


def sim_config_of(traj: Trajectories) -> CircleCrossingConfig:
    """The :class:`CircleCrossingConfig` recorded in ``traj.meta`` by
    :func:`~cpjax.sim.circle_crossing.generate_circle_crossing`."""
    meta = dict(traj.meta)
    cfg = meta.get("config")
    if meta.get("generator") != "circle_crossing_orca" or not isinstance(cfg, dict):
        raise ValueError(
            "reactive agents need circle-crossing ORCA recordings (meta['generator'] == "
            f"'circle_crossing_orca'); these come from {meta.get('generator')!r}. Pass "
            "ReactiveConfig(sim=...) for recordings without that metadata."
        )
    fields = {f.name for f in dataclasses.fields(CircleCrossingConfig)}
    kw = {k: v for k, v in cfg.items() if k in fields and k != "orca"}
    return CircleCrossingConfig(**kw, orca=OrcaParams(**cfg["orca"]))


def scene_goals(traj: Trajectories, sim: CircleCrossingConfig) -> np.ndarray:
    """f32[B, N, 2]: each recording's goals. The circle-crossing goal is the antipode of
    the start (sample 0) when ``goal_jitter`` is 0; a jittered goal is not recoverable
    from a recording."""
    if sim.goal_jitter != 0:
        raise ValueError(
            f"the goals of recordings made with goal_jitter={sim.goal_jitter} are not "
            "stored; reactive agents need goal_jitter = 0 (the goal is the start's antipode)."
        )
    return -np.asarray(traj.pos[:, 0], np.float32)


@dataclasses.dataclass(frozen=True)
class Scenes:
    """B scenes' pedestrians at mission step 0: pos, vel, goal f32[B, N, 2] (ORCA's
    state; vel is its last velocity, not the recordings' finite difference)."""

    pos: np.ndarray
    vel: np.ndarray
    goal: np.ndarray


@jit_cached("sim.reactive.history_fn", maxsize=8)
def _history_fn(sim: CircleCrossingConfig, t0: int):
    def one(start, goal):
        st = jax.lax.fori_loop(0, t0, lambda _, c: advance(c, sim), init_state(start, goal, sim))
        return st["pos"], st["vel"], st["buf"][: t0 + 1]

    return jax.vmap(one)


def scenes_at_start(traj: Trajectories, sim: CircleCrossingConfig) -> tuple[Scenes, np.ndarray]:
    """The recordings' scenes re-simulated from rest up to mission step 0 (``t0``
    samples, the generator's own :func:`advance`). Returns the scenes and the history
    f32[B, t0+1, N, 2] they walked (equal to the recordings' to float tolerance)."""
    if not traj.valid.all():
        raise ValueError("reactive circle-crossing scenes need every agent present throughout.")
    goal = scene_goals(traj, sim)
    start = np.asarray(traj.pos[:, 0], np.float32)
    pos, vel, hist = _history_fn(sim, int(traj.t0))(jnp.asarray(start), jnp.asarray(goal))
    return Scenes(np.asarray(pos), np.asarray(vel), goal), np.asarray(hist)


def step_period(
    pos: jax.Array,
    vel: jax.Array,
    goal: jax.Array,
    robot0: jax.Array,
    robot1: jax.Array,
    sim: CircleCrossingConfig,
    robot_radius: ArrayLike,
    visible: ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """One sample period of one scene's pedestrians with the robot among them.

    Args:
      pos, vel, goal: f32[N, 2] the pedestrians' ORCA state and goals.
      robot0, robot1: f32[2] the robot's position at the period's start and end.
      sim: the simulator (its ORCA parameters, substeps and preferred velocity).
      robot_radius: f32[]. visible: bool[] (False: the robot is absent for ORCA).
    Returns:
      (pos, vel) f32[N, 2] after ``sim.substeps`` ORCA steps.
    """
    params = sim.orca_params
    N = pos.shape[0]
    n = sim.substeps
    radius = jnp.concatenate(
        [jnp.full(N, params.radius, jnp.float32), jnp.reshape(robot_radius, (1,))]
    )
    present = jnp.concatenate([jnp.ones(N, bool), jnp.reshape(visible, (1,))])
    v_robot = (robot1 - robot0) / sim.sample_dt

    def substep(s, carry):
        p, v = carry
        r = robot0 + (s / n) * (robot1 - robot0)
        pref = preferred_velocity(p, goal, sim)
        p_all = jnp.concatenate([p, r[None]])
        v_all = jnp.concatenate([v, v_robot[None]])
        pref_all = jnp.concatenate([pref, v_robot[None]])
        p_all, v_all = orca_step(p_all, v_all, pref_all, present, radius, params)
        return p_all[:N], v_all[:N]

    return jax.lax.fori_loop(0, n, substep, (pos, vel))


@jit_cached("sim.reactive.period_fn", maxsize=8)
def _period_fn(sim: CircleCrossingConfig):
    return jax.vmap(
        lambda p, v, g, r0, r1, rr, vis: step_period(p, v, g, r0, r1, sim, rr, vis),
        in_axes=(0, 0, 0, 0, 0, None, None),
    )


def step_scenes(
    scenes: Scenes,
    robot0: np.ndarray,
    robot1: np.ndarray,
    sim: CircleCrossingConfig,
    robot_radius: float = ROBOT_RADIUS,
    visible: bool = True,
) -> Scenes:
    """All B scenes one sample period on (one jitted, vmapped call); robot0, robot1
    f[B, 2] the robots' positions at the period's start and end."""
    pos, vel = _period_fn(sim)(
        jnp.asarray(scenes.pos),
        jnp.asarray(scenes.vel),
        jnp.asarray(scenes.goal),
        jnp.asarray(robot0, jnp.float32),
        jnp.asarray(robot1, jnp.float32),
        jnp.float32(robot_radius),
        jnp.asarray(bool(visible)),
    )
    return Scenes(np.asarray(pos), np.asarray(vel), scenes.goal)
