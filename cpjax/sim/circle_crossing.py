"""Scenario-1 data: TrajNet++-style circle-crossing scenes simulated with cpjax's ORCA.

The reference is ``generate_circle_crossing`` and ``generate_orca_trajectory`` in
TrajNet++'s ``trajnetdataset/controlled_data.py`` (vita-epfl/trajnetplusplusdataset).
Each default below names its source there; where cpjax differs, the docstring says so.

A scene is simulated from rest until every agent has reached its goal (or ``max_time``
passes). The recording keeps the first ``t0 + T + 1`` samples at Δ = ``sample_dt``:
``t0`` history steps, then the mission steps 0..T. Scenes are kept only when they pass
TrajNet++'s validity filters over the *whole* simulated walk: every agent reaches its goal,
and no three consecutive samples turn by an angle ≤ 90° (``are_smoothes``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.compile import jit_cached
from cpjax.data.trajectories import Trajectories
from cpjax.sim.orca import OrcaParams, orca_step
from cpjax.validate import check_int, check_real, check_seed

#: bumped when the same config and seed give different data: 2 = scenes computed in
#: blocks of LANES (identical for every batch size; version 1 depended on it)
GENERATOR_VERSION = 2


@dataclasses.dataclass(frozen=True)
class CircleCrossingConfig:
    """Scene and simulation settings.

    Attributes (TrajNet++ source in brackets):
      num_agents: pedestrians per scene (the paper's scenario 1 has 3).
      circle_radius: start circle radius, m [``generate_circle_crossing(radius=4)``].
      start_noise: half-width of the uniform noise added to each start coordinate, m
        [``px_noise = random.uniform(0, 1) - 0.5``].
      min_separation: a new start must be this far from every earlier agent's start and
        goal, m [``min_dist = 0.8``].
      goal_jitter: std of Gaussian noise on the antipodal goal, m (a cpjax option;
        TrajNet++ uses the exact antipode, ``goals.append((-px, -py))``).
      pref_speed: the preferred velocity points at the goal with speed
        min(pref_speed, distance) [``pref_vel = velocity / speed if speed > 1 else
        velocity``], so agents slow down within 1 m of the goal.
      goal_range: an agent closer than this to its goal has reached it and gets a zero
        preferred velocity [``end_range=1.0``].
      sample_dt: Δ between recorded samples, s (the paper's 1/8; TrajNet++ records at
        0.4 s).
      substeps: ORCA steps per sample; ORCA's step is sample_dt / substeps (1/64 s by
        default, close to TrajNet++'s 1/60 s, which does not divide 1/8 s).
      t0: history samples before mission step 0. T: mission steps.
      max_time: a scene whose agents have not all reached their goals after this many
        seconds is rejected (TrajNet++ allows 6000 steps = 100 s; an 8 m crossing at
        1 m/s takes about 8 s, so cpjax stops at 40 s to bound the batched loop).
      smooth_filter: apply TrajNet++'s ``are_smoothes`` filter.
      orca: the ORCA parameters (time_step is overridden by sample_dt / substeps).
    """

    num_agents: int = 3
    circle_radius: float = 4.0
    start_noise: float = 0.5
    min_separation: float = 0.8
    goal_jitter: float = 0.0
    pref_speed: float = 1.0
    goal_range: float = 1.0
    sample_dt: float = 0.125
    substeps: int = 8
    t0: int = 20
    T: int = 20
    max_time: float = 40.0
    smooth_filter: bool = True
    orca: OrcaParams = OrcaParams()

    @property
    def num_steps(self) -> int:
        return self.t0 + self.T + 1

    @property
    def orca_params(self) -> OrcaParams:
        return dataclasses.replace(self.orca, time_step=self.sample_dt / self.substeps)

    @property
    def max_samples(self) -> int:
        return max(self.num_steps, int(np.ceil(self.max_time / self.sample_dt)))

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Every field finite and in range (called on construction)."""
        n = "CircleCrossingConfig."
        check_int(n + "num_agents", self.num_agents, 1)
        check_real(n + "circle_radius", self.circle_radius, 0.0, lo_open=True)
        check_real(n + "start_noise", self.start_noise, 0.0)
        check_real(n + "min_separation", self.min_separation, 0.0)
        check_real(n + "goal_jitter", self.goal_jitter, 0.0)
        check_real(n + "pref_speed", self.pref_speed, 0.0, lo_open=True)
        check_real(n + "goal_range", self.goal_range, 0.0)
        check_real(n + "sample_dt", self.sample_dt, 0.0, lo_open=True)
        check_int(n + "substeps", self.substeps, 1)
        check_int(n + "t0", self.t0, 0)
        check_int(n + "T", self.T, 1)
        check_real(n + "max_time", self.max_time, 0.0, lo_open=True)
        if not isinstance(self.orca, OrcaParams):
            raise ValueError(f"{n}orca must be an OrcaParams; got {type(self.orca).__name__}.")

    def to_dict(self) -> dict:
        """The fields, plus the generator version (so caches keyed on it notice when the
        same config makes different data)."""
        return {**dataclasses.asdict(self), "generator_version": GENERATOR_VERSION}


# --- scene initialisation (host, seeded numpy) -------------------------------------------


def sample_scene(
    rng: np.random.Generator, cfg: CircleCrossingConfig, max_tries: int = 10_000
) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals f64[N, 2] of one scene, by TrajNet++'s rejection sampling."""
    starts: list[np.ndarray] = []
    goals: list[np.ndarray] = []
    for _ in range(cfg.num_agents):
        for _ in range(max_tries):
            angle = rng.uniform(0.0, 1.0) * 2 * np.pi
            noise = rng.uniform(0.0, 1.0, size=2) - 0.5
            p = cfg.circle_radius * np.array([np.cos(angle), np.sin(angle)])
            p = p + 2 * cfg.start_noise * noise
            if all(
                np.linalg.norm(p - s) >= cfg.min_separation
                and np.linalg.norm(p - g) >= cfg.min_separation
                for s, g in zip(starts, goals, strict=True)
            ):
                break
        else:
            raise ValueError(
                f"could not place {cfg.num_agents} agents {cfg.min_separation} m apart on a "
                f"{cfg.circle_radius} m circle; lower num_agents or min_separation."
            )
        g = -p + (rng.normal(0.0, cfg.goal_jitter, size=2) if cfg.goal_jitter > 0 else 0.0)
        starts.append(p)
        goals.append(g)
    return np.array(starts), np.array(goals)


# --- simulation of one episode (jittable) ------------------------------------------------


def preferred_velocity(pos: jax.Array, goal: jax.Array, cfg: CircleCrossingConfig) -> jax.Array:
    """f32[N, 2]: toward the goal, speed min(pref_speed, distance); zero inside the goal
    range."""
    v = goal - pos
    d = jnp.linalg.norm(v, axis=-1, keepdims=True)
    v = v * jnp.minimum(1.0, cfg.pref_speed / jnp.where(d > 0, d, 1.0))
    return jnp.where(d < cfg.goal_range, 0.0, v)


def init_state(start: jax.Array, goal: jax.Array, cfg: CircleCrossingConfig) -> dict:
    """The simulation state of one scene at rest (a pytree of arrays).

    Args:
      start, goal: f32[N, 2].
    """
    N = start.shape[0]
    start = jnp.asarray(start, jnp.float32)
    min_dist = jnp.float32(jnp.inf)
    if N > 1:
        d0 = jnp.linalg.norm(start[:, None] - start[None], axis=-1) + jnp.eye(N) * 1e9
        min_dist = d0.min()
    return dict(
        k=jnp.int32(0),  # samples taken after sample 0
        pos=start,
        vel=jnp.zeros_like(start),
        goal=jnp.asarray(goal, jnp.float32),
        reached=jnp.zeros(N, bool),
        goal_time=jnp.full(N, jnp.inf, jnp.float32),
        min_dist=min_dist,
        t=jnp.float32(0.0),
        buf=jnp.broadcast_to(start, (cfg.num_steps, N, 2)),
        hist=jnp.broadcast_to(start, (3, N, 2)),  # the last three recorded samples
        smooth=jnp.ones(N, bool),
    )


def running(state: dict, cfg: CircleCrossingConfig) -> jax.Array:
    """bool[]: the scene needs more samples (recording not full, or agents still walking,
    and max_time not reached)."""
    k = state["k"]
    return (k < cfg.max_samples) & ((k < cfg.num_steps - 1) | ~jnp.all(state["reached"]))


def advance(state: dict, cfg: CircleCrossingConfig) -> dict:
    """One sample period (``substeps`` ORCA steps) of one scene."""
    params = cfg.orca_params
    N = state["pos"].shape[0]
    S = cfg.num_steps
    present = jnp.ones(N, bool)
    radius = jnp.full(N, params.radius, jnp.float32)
    goal = state["goal"]

    def substep(_, carry):
        pos, vel, reached, goal_time, min_dist, t = carry
        pref = preferred_velocity(pos, goal, cfg)
        pos, vel = orca_step(pos, vel, pref, present, radius, params)
        t = t + params.time_step
        at_goal = jnp.linalg.norm(pos - goal, axis=-1) < cfg.goal_range
        goal_time = jnp.where(at_goal & ~reached, t, goal_time)
        reached = reached | at_goal
        d = jnp.linalg.norm(pos[:, None] - pos[None], axis=-1) + jnp.eye(N) * 1e9
        return pos, vel, reached, goal_time, jnp.minimum(min_dist, d.min()), t

    c = state
    recorded = ~c["reached"]  # the new sample is recorded if the agent was still walking
    pos, vel, reached, goal_time, min_dist, t = jax.lax.fori_loop(
        0,
        cfg.substeps,
        substep,
        (c["pos"], c["vel"], c["reached"], c["goal_time"], c["min_dist"], c["t"]),
    )
    k = c["k"] + 1
    row = jnp.minimum(k, S - 1)
    buf = jax.lax.dynamic_update_slice(
        c["buf"], jnp.where(k < S, pos, c["buf"][row])[None], (row, 0, 0)
    )
    # TrajNet++'s are_smoothes checks the triples (j, j+1, j+2) for j < len - 3, i.e.
    # every triple of recorded samples but the last: when a new sample is recorded,
    # check the triple that ends one sample before it.
    h = c["hist"]
    ba, bc = h[0] - h[1], h[2] - h[1]
    nz = (jnp.linalg.norm(ba, axis=-1) > 0) & (jnp.linalg.norm(bc, axis=-1) > 0)
    sharp = nz & (jnp.sum(ba * bc, axis=-1) >= 0.0)  # turn angle <= 90 degrees
    smooth = c["smooth"] & ~(sharp & recorded & (k >= 3))
    hist = jnp.where(recorded[None, :, None], jnp.stack([h[1], h[2], pos]), h)
    return dict(
        k=k,
        pos=pos,
        vel=vel,
        goal=goal,
        reached=reached,
        goal_time=goal_time,
        min_dist=min_dist,
        t=t,
        buf=buf,
        hist=hist,
        smooth=smooth,
    )


def finalize(state: dict) -> dict:
    """The outputs of a finished scene: ``pos`` f32[S, N, 2] (sample 0 = start),
    ``reached`` bool[N], ``smooth`` bool[N], ``goal_time`` f32[N] (s, inf if never) and
    ``min_dist`` f32[] (smallest centre distance of any two agents over the whole walk)."""
    return {
        "pos": state["buf"],
        "reached": state["reached"],
        "smooth": state["smooth"],
        "goal_time": state["goal_time"],
        "min_dist": state["min_dist"],
    }


def simulate_episode(start: jax.Array, goal: jax.Array, cfg: CircleCrossingConfig) -> dict:
    """Simulate one scene from rest to the end (see :func:`finalize` for the outputs)."""
    out = jax.lax.while_loop(
        lambda c: running(c, cfg), lambda c: advance(c, cfg), init_state(start, goal, cfg)
    )
    return finalize(out)


# the jitted simulators, kept per config (and chunk): a study uses one or two configs, a
# test module a few; 16 keeps them all (an evicted one is rebuilt, the same program)
@jit_cached("sim.circle_crossing.episode_simulator", maxsize=16)
def episode_simulator(cfg: CircleCrossingConfig) -> Callable[..., Any]:
    """The jitted simulator of a single scene (the unbatched baseline)."""
    return lambda s, g: simulate_episode(s, g, cfg)


@jit_cached("sim.circle_crossing.batch_simulator", maxsize=16)
def batch_simulator(cfg: CircleCrossingConfig) -> Callable[..., Any]:
    """The jitted simulator of a batch of scenes f32[B, N, 2], each run to its end (the
    batch runs until its slowest scene ends)."""
    return jax.vmap(lambda s, g: simulate_episode(s, g, cfg))


#: scenes computed side by side by one compiled kernel. XLA on CPU emits different code
#: (loop partitioning, vector remainders, FMA contraction) for different vector lengths,
#: and ORCA amplifies the last-bit differences to centimetres; a batch is therefore run as
#: a sequential map over blocks of LANES scenes, so every scene meets the same kernel
#: whatever the batch size (results identical for any batch_size; tests/test_orca.py).
LANES = 64


def _lanes(fn):
    """``jax.vmap(fn)`` over the leading axis, computed in blocks of :data:`LANES`
    (``lax.map`` over blocks); the leading size must be a multiple of LANES."""

    def wrapped(*args):
        B = jax.tree.leaves(args)[0].shape[0]
        if B % LANES:
            raise ValueError(f"batch of {B} slots is not a multiple of LANES={LANES}.")
        blocks = jax.tree.map(lambda x: x.reshape((B // LANES, LANES) + x.shape[1:]), args)
        out = jax.lax.map(lambda a: jax.vmap(fn)(*a), blocks)
        return jax.tree.map(lambda x: x.reshape((B,) + x.shape[2:]), out)

    return wrapped


@jit_cached("sim.circle_crossing.slot_fns", maxsize=16)
def _slot_fns(cfg: CircleCrossingConfig, chunk: int):
    """Jitted pieces of continuous batching (all in blocks of :data:`LANES`): the first
    state of a batch of scenes; advance every running slot by ``chunk`` samples; put
    fresh scenes into chosen slots."""

    def init(starts, goals):
        return _lanes(lambda s, g: init_state(s, g, cfg))(starts, goals)

    def run_chunk(state):
        def one(st):
            def body(_, c):
                go = running(c, cfg)
                return jax.tree.map(lambda new, old: jnp.where(go, new, old), advance(c, cfg), c)

            st = jax.lax.fori_loop(0, chunk, body, st)
            return st, running(st, cfg)

        return _lanes(one)(state)

    def refill(state, mask, starts, goals):
        fresh = _lanes(lambda s, g: init_state(s, g, cfg))(starts, goals)

        def pick(f, o):
            return jnp.where(mask.reshape((-1,) + (1,) * (o.ndim - 1)), f, o)

        return jax.tree.map(pick, fresh, state)

    return init, run_chunk, refill


@dataclasses.dataclass(frozen=True, eq=False)
class GenerationReport:
    """What generation did: counts, time, and per-kept-scene statistics of the whole walk
    (``goal_time`` f32[num, N] in s, ``min_dist`` f32[num] in m, centre to centre)."""

    accepted: int
    simulated: int
    rejected_goal: int
    rejected_smooth: int
    wall_time_s: float
    goal_time: np.ndarray
    min_dist: np.ndarray

    @property
    def rejected(self) -> int:
        return self.simulated - self.accepted

    def to_dict(self) -> dict:
        return {
            "accepted": self.accepted,
            "simulated": self.simulated,
            "rejected": self.rejected,
            "rejected_goal": self.rejected_goal,
            "rejected_smooth": self.rejected_smooth,
            "rejected_fraction": self.rejected / max(self.simulated, 1),
            "wall_time_s": self.wall_time_s,
        }


def generate_circle_crossing(
    num: int,
    seed: int,
    cfg: CircleCrossingConfig = CircleCrossingConfig(),
    *,
    batch_size: int = 512,
    chunk: int = 8,
    progress: bool = False,
) -> tuple[Trajectories, GenerationReport]:
    """``num`` valid scenario-1 recordings, from ``numpy.random.default_rng(seed)``.

    Continuous batching: ``batch_size`` slots advance in lock-step, ``chunk`` samples per
    compiled call; a slot whose scene has finished is harvested and refilled with the
    next scene, so one slow (deadlocked) scene does not hold up the others. Scenes are
    drawn in order from the seeded generator and the result is the first ``num`` valid
    ones in that order, so the data do not depend on ``batch_size`` or ``chunk`` (once
    ``num`` valid scenes are in, the scenes drawn after the last of them are not waited
    for: they cannot be kept). The
    report counts the scenes up to the last one kept and why the others were rejected.
    """
    cfg.validate()
    check_int("num (recordings)", num, 1)
    check_seed("seed", seed)
    check_int("batch_size", batch_size, 1)
    check_int("chunk", chunk, 1)
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    init, run_chunk, refill = _slot_fns(cfg, chunk)  # compiled once per config and shape
    B, N = -(-batch_size // LANES) * LANES, cfg.num_agents  # whole blocks of LANES slots

    def draw(n):
        sc = [sample_scene(rng, cfg) for _ in range(n)]
        s = np.stack([a for a, _ in sc]).astype(np.float32)
        g = np.stack([b for _, b in sc]).astype(np.float32)
        return s, g

    starts, goals = draw(B)
    state = init(jnp.asarray(starts), jnp.asarray(goals))
    slot_scene = np.arange(B)  # the scene index in each slot; -1 = empty
    n_drawn, n_valid = B, 0
    done: dict[int, dict] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=num, desc="ORCA scenes", unit="rec")
    while (slot_scene >= 0).any():
        state, still = run_chunk(state)
        finished = ~np.asarray(still) & (slot_scene >= 0)
        if not finished.any():
            continue
        idx = np.flatnonzero(finished)
        outs = {k: np.asarray(v)[idx] for k, v in finalize(state).items()}
        for n, i in enumerate(idx):
            rec = {k: v[n] for k, v in outs.items()}
            smooth = bool(rec["smooth"].all()) or not cfg.smooth_filter
            rec["valid"] = bool(rec["reached"].all()) and smooth
            done[int(slot_scene[i])] = rec
            n_valid += rec["valid"]
            if bar is not None and rec["valid"]:
                bar.update(1)
        if n_valid < num:  # refill the freed slots with the next scenes
            s_new, g_new = draw(len(idx))
            fill_s = np.zeros((B, N, 2), np.float32)
            fill_g = np.zeros((B, N, 2), np.float32)
            fill_s[idx], fill_g[idx] = s_new, g_new
            mask = np.zeros(B, bool)
            mask[idx] = True
            state = refill(state, jnp.asarray(mask), jnp.asarray(fill_s), jnp.asarray(fill_g))
            slot_scene[idx] = np.arange(n_drawn, n_drawn + len(idx))
            n_drawn += len(idx)
        else:  # enough: let the scenes in flight (drawn earlier) finish, then stop
            slot_scene[idx] = -1
            # those drawn after the num-th valid scene cannot be among the first num
            # valid ones: stop waiting for them (a deadlocked one runs to max_time)
            cutoff = sorted(s for s, r in done.items() if r["valid"])[num - 1]
            slot_scene[slot_scene > cutoff] = -1
    if bar is not None:
        bar.close()

    kept: list[dict[str, Any]] = []
    n_sim, rej_goal, rej_smooth = 0, 0, 0
    for scene in sorted(done):
        if len(kept) == num:
            break
        rec = done[scene]
        n_sim += 1
        if rec["valid"]:
            kept.append(rec)
        elif not rec["reached"].all():
            rej_goal += 1
        else:
            rej_smooth += 1
    report = GenerationReport(
        len(kept),
        n_sim,
        rej_goal,
        rej_smooth,
        time.perf_counter() - t_start,
        np.stack([r["goal_time"] for r in kept]),
        np.array([r["min_dist"] for r in kept]),
    )
    meta = {
        "generator": "circle_crossing_orca",
        "seed": seed,
        "config": cfg.to_dict(),
        # run timings stay out of the data (same seed, same bytes); see GenerationReport
        "report": {k: v for k, v in report.to_dict().items() if k != "wall_time_s"},
    }
    pos = np.stack([r["pos"] for r in kept])
    return Trajectories(pos, dt=cfg.sample_dt, t0=cfg.t0, meta=meta), report
