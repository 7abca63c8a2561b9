"""Scenario-2 data: the intersection simulator and the recorded-trajectory importer."""

import numpy as np
import pytest

from cpjax.data.recorded import (
    Records,
    read_records,
    records_from_trajectories,
    to_trajectories,
    write_records,
)
from cpjax.sim.intersection import IntersectionConfig, generate_intersection, sample_scene

SMALL = IntersectionConfig(duration=20.0, history=2.0)


@pytest.fixture(scope="module")
def scenes():
    return generate_intersection(24, seed=3, cfg=SMALL, batch=24)


def test_pedestrians_never_overlap(scenes):
    traj, rep = scenes
    assert traj.pos.shape == (24, SMALL.num_steps, 4, 2) and traj.dt == pytest.approx(0.05)
    # ORCA keeps discs of radius r apart (up to its linearised step)
    assert rep["min_dist"].min() >= 2 * SMALL.orca.radius - 1e-2


def test_every_pedestrian_reaches_its_goal_or_the_episode_ends(scenes):
    traj, rep = scenes
    pos, goals = np.asarray(traj.pos, np.float64), rep["goals"]
    d = np.linalg.norm(pos - goals[:, None], axis=-1)  # [K, S, N]
    for k in range(len(pos)):
        for j in range(4):
            if not (d[k, :, j] < SMALL.goal_range).any():
                # still walking when the episode ended: it made progress towards its goal
                assert d[k, -1, j] < d[k, 0, j] - 1.0
            # (an arrived pedestrian stops; ORCA may nudge it aside for a passer-by)
    assert rep["goal_reached"].mean() > 0.5


def test_starts_and_goals_lie_on_walkable_areas():
    rng = np.random.default_rng(0)
    areas = SMALL.areas()

    def on(p):
        return any(a[0] <= p[0] <= a[1] and a[2] <= p[1] <= a[3] for a in areas)

    for _ in range(50):
        s, g, v = sample_scene(rng, SMALL)
        assert all(on(p) for p in s) and all(on(p) for p in g)
        assert np.all(np.linalg.norm(g - s, axis=1) >= SMALL.min_trip)
        assert np.all((v >= SMALL.speed_range[0]) & (v <= SMALL.speed_range[1]))


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_importer_round_trip_is_exact(tmp_path, scenes, suffix):
    traj = scenes[0].subset(np.arange(3))
    rec = records_from_trajectories(traj)
    path = write_records(tmp_path / f"r{suffix}", rec)
    back = read_records(path)
    for f in ("episode", "agent", "time", "x", "y"):
        np.testing.assert_array_equal(getattr(back, f), getattr(rec, f))
    again = to_trajectories(back, traj.dt, t_start=0.0, num_steps=traj.num_steps)
    np.testing.assert_array_equal(again.pos, traj.pos)
    np.testing.assert_array_equal(again.valid, traj.valid)


def test_resampling_recovers_an_analytic_trajectory():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0, 10, 400))  # irregular timestamps at ~40 Hz
    t[0], t[-1] = 0.0, 10.0

    def circle(t):
        return np.stack([3 * np.cos(0.4 * t), 3 * np.sin(0.4 * t)], -1)

    p = circle(t)
    rec = Records(np.zeros(400, np.int64), np.full(400, 7), t, p[:, 0], p[:, 1])
    traj = to_trajectories(rec, 0.5)
    assert traj.num_steps == 21 and traj.valid.all()
    grid = 0.5 * np.arange(21)
    # linear interpolation error ≤ h² |p''| / 8 with h ≲ 0.1 s, |p''| = 3 · 0.16
    np.testing.assert_allclose(traj.pos[0, :, 0], circle(grid), atol=1e-3)


def test_gaps_outside_spans_and_padding():
    t = np.array([0.0, 0.5, 1.0, 3.0, 3.5])
    rec = Records(
        np.zeros(7, np.int64),
        np.array([1] * 5 + [2] * 2),
        np.r_[t, 0.5, 1.0],
        np.r_[t, 0.0, 0.0],
        np.zeros(7),
    )
    with pytest.raises(ValueError, match="no sample between t=1.0 and t=3.0"):
        to_trajectories(rec, 0.5)
    traj = to_trajectories(rec, 0.5, allow_gaps=True)
    assert traj.valid[0, :, 0].tolist() == [True, True, True, False, False, False, True, True]
    # agent 2 exists only on [0.5, 1.0]: no extrapolation
    assert traj.valid[0, :, 1].tolist() == [False, True, True] + [False] * 5


def test_bad_files_get_clear_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("agent_id,time,x\n1,0.0,1.0\n")
    with pytest.raises(ValueError, match="lacks \\['y'\\]"):
        read_records(p)
    p.write_text("agent_id,time,x,y\n1,0.0,1.0,2.0\n1,0.5,nan,2.0\n")
    with pytest.raises(ValueError, match="x is nan at row 3"):
        read_records(p)
    p.write_text("agent_id,time,x,y\n1,0.0,1.0,2.0\n1,0.0,1.5,2.0\n")
    with pytest.raises(ValueError, match="duplicate sample"):
        read_records(p)
    p.write_text("agent_id,time,x,y\n1,zero,1.0,2.0\n")
    with pytest.raises(ValueError, match="line 2: time='zero' is not a number"):
        read_records(p)
    q = tmp_path / "bad.npz"
    q.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable npz"):
        read_records(q)
    with pytest.raises(FileNotFoundError):
        read_records(tmp_path / "missing.csv")
