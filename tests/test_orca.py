"""ORCA: the LP against brute force, collision-free crossings, determinism, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.sim.circle_crossing import (
    CircleCrossingConfig,
    batch_simulator,
    episode_simulator,
    generate_circle_crossing,
    simulate_episode,
)
from cpjax.sim.orca import det, neighbors, solve_velocity

GRID = 0.004


def _grid(radius):
    g = np.arange(-radius, radius + GRID, GRID)
    X, Y = np.meshgrid(g, g)
    pts = np.stack([X.ravel(), Y.ravel()], -1)
    return pts[(pts**2).sum(-1) <= radius**2]


def _random_lines(rng, M):
    ang = rng.uniform(0, 2 * np.pi, M)
    direction = np.stack([np.cos(ang), np.sin(ang)], -1)
    point = rng.uniform(-0.8, 0.8, (M, 2))
    return point.astype(np.float32), direction.astype(np.float32)


solve = jax.jit(solve_velocity)


def test_lp_feasible_matches_brute_force():
    rng = np.random.default_rng(0)
    pts = _grid(1.0)
    checked = 0
    for _ in range(60):
        M = int(rng.integers(1, 5))
        point, direction = _random_lines(rng, M)
        # permitted side: det(d, p - v) <= 0
        viol = np.stack([det(direction[i], point[i] - pts) for i in range(M)], -1)
        feasible = pts[(viol <= 0).all(-1)]
        if len(feasible) < 50:
            continue
        pref = rng.uniform(-1.5, 1.5, 2).astype(np.float32)
        v = np.asarray(solve(point, direction, np.ones(M, bool), 1.0, pref))
        ref = feasible[np.argmin(((feasible - pref) ** 2).sum(-1))]
        # v is feasible (to float tolerance) and at least as close as the best grid point
        assert (np.asarray(det(direction, point - v)) <= 1e-4).all()
        assert np.linalg.norm(v) <= 1.0 + 1e-5
        # feasible and no worse than every feasible grid point: optimal to grid accuracy
        assert np.linalg.norm(v - pref) <= np.linalg.norm(ref - pref) + 1e-5
        checked += 1
    assert checked >= 25


def test_lp_infeasible_minimises_largest_violation():
    rng = np.random.default_rng(1)
    pts = _grid(1.0)
    checked = 0
    for _ in range(200):
        M = int(rng.integers(3, 6))
        point, direction = _random_lines(rng, M)
        point = point * 3  # push lines out so that they conflict
        viol = np.stack([det(direction[i], point[i] - pts) for i in range(M)], -1)
        if (viol.max(-1) <= 0).any():
            continue  # feasible: not this test
        v = np.asarray(solve(point, direction, np.ones(M, bool), 1.0, np.zeros(2, np.float32)))
        best = viol.max(-1).min()
        got = np.asarray(det(direction, point - v)).max()
        assert got <= best + 1e-3, (got, best)
        checked += 1
        if checked >= 25:
            break
    assert checked >= 10


def test_masked_lines_are_ignored():
    rng = np.random.default_rng(2)
    point, direction = _random_lines(rng, 4)
    pref = np.array([0.3, -0.2], np.float32)
    active = np.array([True, False, True, False])
    a = solve(point, direction, active, 1.0, pref)
    b = solve(point[[0, 2]], direction[[0, 2]], np.ones(2, bool), 1.0, pref)
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_neighbors_nearest_first_within_range_and_capped():
    pos = jnp.array([[0, 0], [5, 0], [1, 0], [20, 0], [2, 0]], jnp.float32)
    present = jnp.array([True, True, True, True, False])
    idx, ok = neighbors(pos, present, 0, neighbor_dist=10.0, max_neighbors=2)
    assert idx.tolist() == [2, 1] and ok.tolist() == [True, True]
    idx, ok = neighbors(pos, present, 0, neighbor_dist=10.0, max_neighbors=10)
    assert idx[:2].tolist() == [2, 1] and ok.tolist() == [True, True, False, False]


def _two_agent(start, goal, cfg):
    return jax.device_get(
        simulate_episode(jnp.asarray(start, jnp.float32), jnp.asarray(goal, jnp.float32), cfg)
    )


def test_head_on_pass_without_collision_or_deadlock():
    cfg = CircleCrossingConfig(num_agents=2)
    start = np.array([[-4.0, 0.01], [4.0, 0.0]])  # head-on, 1 cm off the exact symmetry
    out = _two_agent(start, -start, cfg)
    r = cfg.orca.radius
    assert out["reached"].all()  # no deadlock: both arrive
    assert out["min_dist"] >= 2 * r - 1e-2
    assert (out["goal_time"] < 9.0).all()  # 7 m at <= 1 m/s plus a small detour
    # they passed: each ends on the other's side, on opposite sides of the line y = 0
    p = out["pos"]
    assert p[-1, 0, 0] > 0 > p[-1, 1, 0]


def test_exactly_symmetric_head_on_stays_collision_free():
    # The exact mirror image is ORCA's degenerate equilibrium (RVO2 behaves the same):
    # both agents slow down on the line and never collide. TrajNet++'s start noise makes
    # it a measure-zero case.
    cfg = CircleCrossingConfig(num_agents=2)
    start = np.array([[-4.0, 0.0], [4.0, 0.0]])
    out = _two_agent(start, -start, cfg)
    assert out["min_dist"] >= 2 * cfg.orca.radius - 1e-2


def test_lone_agent_walks_straight_at_preferred_speed():
    cfg = CircleCrossingConfig(num_agents=1)
    start = np.array([[-4.0, 1.0]])
    goal = np.array([[4.0, -1.0]])
    out = _two_agent(start, goal, cfg)
    p = out["pos"][:, 0]
    speed = np.linalg.norm(np.diff(p, axis=0), axis=-1) / cfg.sample_dt
    np.testing.assert_allclose(speed, cfg.pref_speed, rtol=1e-4)
    u = (goal[0] - start[0]) / np.linalg.norm(goal[0] - start[0])
    off_line = np.abs(det(jnp.asarray(u, jnp.float32), jnp.asarray(p - start[0]))).max()
    assert off_line < 1e-4
    assert out["reached"].all()
    expected = (np.linalg.norm(goal - start) - cfg.goal_range) / cfg.pref_speed
    assert abs(out["goal_time"][0] - expected) < 2 * cfg.orca_params.time_step


def test_200_random_scenes_never_overlap():
    cfg = CircleCrossingConfig(num_agents=3)
    traj, rep = generate_circle_crossing(200, seed=11, cfg=cfg, batch_size=256)
    tol = 1e-2
    assert rep.min_dist.min() >= 2 * cfg.orca.radius - tol
    d = np.linalg.norm(traj.pos[:, :, :, None] - traj.pos[:, :, None, :], axis=-1)
    d = d + np.eye(3) * 1e9
    assert d.min() >= 2 * cfg.orca.radius - tol


def test_same_seed_same_data_and_batch_size_irrelevant(tmp_path):
    # XLA on CPU compiles a 448-wide vmap differently from a 64-wide one (before the
    # LANES blocks, 155 of 600 scenes differed by up to 1.5 cm between 512 and 128)
    cfg = CircleCrossingConfig()
    a, ra = generate_circle_crossing(40, seed=3, cfg=cfg, batch_size=64)
    b, rb = generate_circle_crossing(40, seed=3, cfg=cfg, batch_size=16)
    w, _ = generate_circle_crossing(40, seed=3, cfg=cfg, batch_size=448)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.pos, w.pos)
    assert ra.simulated == rb.simulated
    a.save(tmp_path / "a.npz")  # same seed, same bytes: no wall time inside the file
    b.save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    assert "wall_time_s" not in a.meta["report"]
    c, _ = generate_circle_crossing(40, seed=4, cfg=cfg, batch_size=64)
    assert not np.array_equal(a.pos, c.pos)
    assert a.meta["seed"] == 3 and a.meta["config"]["num_agents"] == 3


def test_fewer_recordings_are_the_first_of_more():
    """The result is the first num valid scenes in the order drawn, whatever else was in
    flight: generation stops waiting for scenes drawn after the num-th valid one, and
    that must not change which scenes are kept (nor their statistics)."""
    cfg = CircleCrossingConfig()
    few, r_few = generate_circle_crossing(8, seed=3, cfg=cfg, batch_size=64)
    many, r_many = generate_circle_crossing(30, seed=3, cfg=cfg, batch_size=64)
    np.testing.assert_array_equal(few.pos, many.pos[:8])
    np.testing.assert_array_equal(r_few.goal_time, r_many.goal_time[:8])
    np.testing.assert_array_equal(r_few.min_dist, r_many.min_dist[:8])
    assert r_few.simulated <= r_many.simulated


def test_batch_equals_loop_over_single_episodes():
    cfg = CircleCrossingConfig()
    from cpjax.sim.circle_crossing import sample_scene

    rng = np.random.default_rng(5)
    scenes = [sample_scene(rng, cfg) for _ in range(6)]
    S = jnp.asarray(np.stack([s for s, _ in scenes]), jnp.float32)
    G = jnp.asarray(np.stack([g for _, g in scenes]), jnp.float32)
    batch = jax.device_get(batch_simulator(cfg)(S, G))
    one = episode_simulator(cfg)
    for i in range(6):
        single = jax.device_get(one(S[i], G[i]))
        np.testing.assert_allclose(batch["pos"][i], single["pos"], atol=1e-5)
        assert (batch["reached"][i] == single["reached"]).all()


def test_bad_config_raises():
    with pytest.raises(ValueError, match="num_agents"):
        generate_circle_crossing(5, 0, CircleCrossingConfig(num_agents=0))
    with pytest.raises(ValueError, match="could not place"):
        generate_circle_crossing(5, 0, CircleCrossingConfig(num_agents=60, circle_radius=1.0))


def test_a_second_generation_compiles_nothing():
    """The first state of a batch was jitted anew on every call (``jax.jit`` of a fresh
    lambda): one trace and one XLA compile per call. Now every piece is on the
    ``slot_fns`` cache, compiled once per config and shape."""
    from collections import Counter

    from cpjax.sim.circle_crossing import _slot_fns

    cfg = CircleCrossingConfig(num_agents=2)
    a, _ = generate_circle_crossing(4, seed=0, cfg=cfg, batch_size=8)
    events: Counter = Counter()

    def listen(name, _secs, **_kw):
        events[name] += 1

    traces = _slot_fns.cache.traces
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        b, _ = generate_circle_crossing(4, seed=1, cfg=cfg, batch_size=8)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert _slot_fns.cache.traces == traces  # none of its pieces traced again
    # nor anything else: no JAX trace or XLA compile at all (the listener does hear them:
    # the first call above compiled, and another config would)
    assert not {k: v for k, v in events.items() if "/jax/core/compile/" in k}
    assert not np.array_equal(a.pos, b.pos)
