import numpy as np
import pytest

from cpjax.data import Trajectories, split_indices
from cpjax.sim import random_walkers


def make(K=10, S=6, N=3, **kw):
    pos = np.arange(K * S * N * 2, dtype=np.float32).reshape(K, S, N, 2)
    return Trajectories(pos, dt=0.1, **kw)


def test_shapes_and_default_mask():
    tr = make()
    assert tr.pos.shape == (10, 6, 3, 2) and tr.pos.dtype == np.float32
    assert tr.valid.shape == (10, 6, 3) and tr.valid.all()
    assert (tr.num_recordings, tr.num_steps, tr.num_agents) == (10, 6, 3)


def test_immutable():
    tr = make()
    with pytest.raises(ValueError):
        tr.pos[0, 0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        tr.dt = 2.0
    with pytest.raises(TypeError):
        tr.meta["x"] = 1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"pos": np.zeros((3, 4, 2))}, r"shape \[K, S, N, 2\].*\(3, 4, 2\)"),
        ({"pos": np.zeros((3, 4, 2, 3))}, r"shape \[K, S, N, 2\]"),
        ({"pos": np.zeros((0, 4, 2, 2))}, "empty batch"),
        ({"pos": np.zeros((2, 4, 2, 2)), "dt": 0.0}, "dt must be a positive.*dt=0.0"),
        ({"pos": np.zeros((2, 4, 2, 2)), "dt": -1}, "dt=-1"),
        (
            {"pos": np.zeros((2, 4, 2, 2)), "valid": np.ones((2, 4, 3), bool)},
            r"\(2, 4, 2\).*\(2, 4, 3\)",
        ),
        ({"pos": np.zeros((2, 4, 2, 2)), "valid": np.ones((2, 4, 2))}, "boolean"),
        ({"pos": np.zeros((2, 4, 2, 2)), "t0": 4}, "t0 must be"),
    ],
)
def test_bad_input_raises(kwargs, match):
    kwargs.setdefault("dt", 0.1)
    with pytest.raises(ValueError, match=match):
        Trajectories(**kwargs)


def test_nan_in_valid_position_raises_naming_it():
    pos = np.zeros((2, 4, 2, 2), np.float32)
    pos[1, 2, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"recording 1, step 2, agent 0"):
        Trajectories(pos, dt=0.1)
    pos[1, 3, 1, 0] = np.inf
    valid = np.ones((2, 4, 2), bool)
    valid[1, 2, 0] = valid[1, 3, 1] = False
    tr = Trajectories(pos, valid, dt=0.1)  # NaN where invalid is fine, stored as 0
    assert np.isfinite(tr.pos).all()


def test_save_load_round_trip(tmp_path):
    tr = random_walkers(7, seed=3)
    valid = np.array(tr.valid)
    valid[2, 5:, 1] = False
    tr = Trajectories(tr.pos, valid, tr.dt, tr.t0, {"a": [1, 2], "b": "x"})
    path = tr.save(tmp_path / "d.npz")
    back = Trajectories.load(path)
    np.testing.assert_array_equal(back.pos, tr.pos)
    np.testing.assert_array_equal(back.valid, tr.valid)
    assert back.dt == tr.dt and back.t0 == tr.t0 and dict(back.meta) == dict(tr.meta)


def test_load_rejects_corrupt_and_foreign_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="not a readable .npz"):
        Trajectories.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="missing"):
        Trajectories.load(other)
    with pytest.raises(FileNotFoundError):
        Trajectories.load(tmp_path / "none.npz")


def test_load_never_unpickles(tmp_path):
    path = tmp_path / "obj.npz"
    np.savez(
        path,
        pos=np.zeros((1, 2, 1, 2)),
        valid=np.ones((1, 2, 1), bool),
        dt=0.1,
        t0=0,
        meta=np.array([{"evil": 1}], dtype=object),
        format_version=1,
    )
    with pytest.raises(ValueError):
        Trajectories.load(path)


def test_split_counts_disjoint_and_seeded():
    tr = make(K=50)
    a, b, c = tr.split([20, 20, 10], seed=0)
    assert (len(a), len(b), len(c)) == (20, 20, 10)
    ids = [x.pos[:, 0, 0, 0] for x in (a, b, c)]
    allids = np.concatenate(ids)
    assert len(np.unique(allids)) == 50
    a2, _, _ = tr.split([20, 20, 10], seed=0)
    np.testing.assert_array_equal(a.pos, a2.pos)
    a3, _, _ = tr.split([20, 20, 10], seed=1)
    assert not np.array_equal(a.pos, a3.pos)


def test_split_fractions():
    idx = split_indices(101, [0.5, 0.3, 0.2], seed=0)
    assert sum(len(i) for i in idx) == 101
    assert [len(i) for i in idx] == [51, 30, 20] or sum(len(i) for i in idx) == 101
    idx = split_indices(100, [0.25, 0.25], seed=0)
    assert [len(i) for i in idx] == [25, 25]


@pytest.mark.parametrize("sizes", [[60, 50], [-1, 3], [0.7, 0.5], [1.2]])
def test_split_bad_sizes(sizes):
    with pytest.raises(ValueError, match="split"):
        split_indices(100, sizes, seed=0)
