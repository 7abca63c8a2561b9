"""LSTM and social LSTM: training, the all-t sweep, checkpoints, masks, pooling."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.conformal import calibrate
from cpjax.data import Trajectories
from cpjax.predictors import ConstantVelocity, checkpoint
from cpjax.predictors.lstm import LSTMConfig, LSTMPredictor, branch_schedule, social_grid
from cpjax.predictors.train import TrainConfig, train
from cpjax.sim import WalkerConfig, random_walkers


def _random_predictor(model, seed=0, scale=0.15):
    cfg = LSTMConfig(model=model, scale=scale, hidden=32, embed=16)
    params = LSTMPredictor.init_params(cfg, jax.random.key(seed))
    # perturb the zero-initialised output layer so predictions depend on the LSTM
    params = jax.tree.map(
        lambda x: x + 0.05 * jax.random.normal(jax.random.key(seed + 1), x.shape), params
    )
    return LSTMPredictor(cfg, params)


@pytest.fixture(scope="module")
def walkers():
    return random_walkers(6, seed=0, config=WalkerConfig(num_steps=30, t0=10, arena=3.0))


@pytest.mark.parametrize("model", ["lstm", "social_lstm"])
@pytest.mark.parametrize("H, limit", [(6, 22), (8, 19)])  # 19: a triangle packed in pairs
def test_sweep_equals_per_t_calls(model, H, limit, walkers):
    pr = _random_predictor(model)
    pos, valid = jnp.asarray(walkers.pos[0]), jnp.asarray(walkers.valid[0])
    sweep = jax.jit(lambda p, v: pr.sweep(pr.params, p, v, 10, 8, H))(pos, valid)
    limited = jax.jit(lambda p, v: pr.sweep(pr.params, p, v, 10, 8, H, limit=limit))(pos, valid)
    one = jax.jit(lambda p, v, t: pr.predict(pr.params, p, v, t, H))
    for i in range(8):
        ref = one(pos, valid, 10 + i)
        np.testing.assert_allclose(sweep[i], ref, rtol=1e-5, atol=1e-5)
        n = min(H, limit - 1 - (10 + i))  # steps below the limit
        np.testing.assert_allclose(limited[i, :n], ref[:n], rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(limited[i, n:], 0.0)


@pytest.mark.parametrize(
    "T, H, t0, limit",
    [
        (20, 20, 20, 41),
        (20, 20, 20, None),
        (8, 6, 10, 22),
        (30, 10, 10, 71),
        (7, 5, 3, 9),
        (5, 1, 2, None),
        (6, 4, 2, 6),
    ],
)
def test_branch_schedule_emits_every_needed_cell_once(T, H, t0, limit):
    """Replay the packed rows: every (t, κ >= 2) inside the recordings is computed in
    exactly one slot, at the place ``cell`` names, and nothing else is asked for."""
    s = branch_schedule(T, H, t0, limit)
    L = np.full(T, H) if limit is None else np.clip(limit - 1 - t0 - np.arange(T), 0, H)
    need = {(t, k) for t in range(T) for k in range(2, L[t] + 1)}
    assert s.width * s.rows >= len(need)
    seen = {}
    for r in range(s.rows):
        assert s.start[0, r]  # every row starts a branch at step 0
        for step in range(s.width):
            if s.start[step, r]:
                b, k = int(s.load[step, r]), 2
            else:
                k += 1
            if k <= L[b]:
                assert (b, k) not in seen
                seen[(b, k)] = step * s.rows + r
    assert set(seen) == need
    for t in range(T):
        for k in range(2, H + 1):
            assert s.cell[t, k - 2] == seen.get((t, k), s.width * s.rows)
    if (T, H, t0, limit) == (20, 20, 20, 41):  # scenario 1: 190 calls, no idle slot
        assert (s.width, s.rows) == (19, 10)


@pytest.mark.parametrize("model", ["lstm", "social_lstm"])
def test_sweep_batch_chunks_equal_per_recording_sweeps(model, walkers):
    pr = _random_predictor(model)
    pr.ROWS = 40  # 1 recording per chunk at limit 19 (4 rows x 3 agents): 6 chunks
    pos, valid = walkers.batch_last_arrays()
    out = jax.jit(lambda p, v: pr.sweep_batch(pr.params, p, v, 10, 8, 8, 19))(pos, valid)
    one = jax.jit(lambda p, v: pr.sweep(pr.params, p, v, 10, 8, 8, 19))
    for k in range(len(walkers)):
        ref = one(jnp.asarray(walkers.pos[k]), jnp.asarray(walkers.valid[k]))
        np.testing.assert_allclose(out[..., k], ref, rtol=1e-5, atol=1e-5)


def test_plain_lstm_learns_what_its_own_past_holds():
    """Walkers on circles: constant velocity drifts off, a trained LSTM follows the turn
    (scenario 1's ORCA walkers hold almost nothing of this kind; see docs/predictors.md)."""
    cfg = WalkerConfig(num_agents=2, num_steps=24, t0=12, heading_noise=0.0, turn_rate=1.2)
    data = random_walkers(400, seed=0, config=cfg)
    tr, te = data.split([300, 100], seed=0)
    tcfg = TrainConfig(epochs=25, batch_size=32, rollout_horizon=11, warmup_steps=20)
    pr, _ = train(tr, model_config=LSTMConfig(hidden=32, embed=16), config=tcfg)

    def ade(f):
        pred = jax.vmap(lambda p, v: f(p, v, 12, 11))(jnp.asarray(te.pos), jnp.asarray(te.valid))
        return float(np.linalg.norm(np.asarray(pred) - te.pos[:, 13:24], axis=-1).mean())

    cv = ConstantVelocity()
    ade_cv = ade(lambda p, v, t, h: cv.predict((), p, v, t, h))
    ade_lstm = ade(lambda p, v, t, h: pr.predict(pr.params, p, v, t, h))
    assert ade_lstm < 0.5 * ade_cv, (ade_lstm, ade_cv)


@pytest.mark.parametrize("model", ["lstm", "social_lstm"])
def test_causal_and_masked_agents_change_nothing(model, walkers):
    pr = _random_predictor(model)
    pos, valid = jnp.asarray(walkers.pos[1]), jnp.asarray(walkers.valid[1])
    f = jax.jit(lambda p, v: pr.predict(pr.params, p, v, 15, 5))
    base = f(pos, valid)
    np.testing.assert_array_equal(base, f(pos.at[16:].add(50.0), valid))  # future unseen
    v2 = valid.at[:, 2].set(False)
    masked = f(pos, v2)
    moved = f(pos.at[:, 2].add(jnp.array([0.4, -0.3])), v2)  # masked agent moves
    np.testing.assert_array_equal(masked[:, :2], moved[:, :2])


def test_social_grid_sees_only_neighbours_inside():
    pos = jnp.array([[0.0, 0.0], [1.0, 1.0], [3.9, 0.0], [4.1, 0.0], [-0.5, 0.5]])
    present = jnp.array([True, True, True, True, False])
    g = social_grid(pos, present, n=4, cell_side=2.0)  # grid spans [-4, 4)^2 around i
    seen = g[0].any(-1)
    assert seen.tolist() == [False, True, True, False, False]
    # agent 1 at (+1, +1) from agent 0 falls in cell (x=2, y=2) -> 2*4+2
    assert int(jnp.argmax(g[0, 1])) == 10


def test_social_lstm_ignores_agents_outside_grid(walkers):
    pr = _random_predictor("social_lstm")
    pos = jnp.asarray(walkers.pos[2])
    valid = jnp.asarray(walkers.valid[2])
    far = pos.at[:, 2].set(pos[:, 2] + 100.0)  # agent 2 far away: outside every grid
    farther = pos.at[:, 2].set(pos[:, 2] + 200.0)
    f = jax.jit(lambda p: pr.predict(pr.params, p, valid, 12, 5))
    a, b = f(far), f(farther)
    np.testing.assert_array_equal(a[:, :2], b[:, :2])
    near = f(pos)  # the same agent inside the grids changes the others' predictions
    assert not np.allclose(near[:, :2], a[:, :2])


def test_plain_lstm_agents_are_independent(walkers):
    pr = _random_predictor("lstm")
    pos, valid = jnp.asarray(walkers.pos[3]), jnp.asarray(walkers.valid[3])
    f = jax.jit(lambda p: pr.predict(pr.params, p, valid, 12, 5))
    np.testing.assert_allclose(f(pos)[:, :2], f(pos.at[:, 2].add(0.7))[:, :2], atol=1e-6)


@pytest.mark.filterwarnings("ignore::cpjax.conformal.InfiniteRegionsWarning")
def test_no_recompilation_on_second_call(walkers):
    pr = _random_predictor("lstm")
    kw = dict(on_infinite="warn")  # K = 6 is too few for finite regions; only jit matters
    calibrate(pr, walkers, 0.5, 8, 6, **kw)
    n = pr.compiles
    other = random_walkers(6, seed=9, config=WalkerConfig(num_steps=30, t0=10))
    calibrate(pr, other, 0.5, 8, 6, **kw)
    assert pr.compiles == n == 1


@pytest.mark.parametrize("model", ["lstm", "social_lstm"])
def test_checkpoint_round_trip(model, walkers, tmp_path):
    pr = _random_predictor(model)
    checkpoint.save(pr, tmp_path / "m", extra={"note": "test"})
    back = checkpoint.load(tmp_path / "m")
    assert back.cfg == pr.cfg and back.checkpoint_meta["extra"] == {"note": "test"}
    pos, valid = jnp.asarray(walkers.pos[0]), jnp.asarray(walkers.valid[0])
    a = pr.sweep(pr.params, pos, valid, 10, 5, 4)
    b = back.sweep(back.params, pos, valid, 10, 5, 4)
    np.testing.assert_array_equal(a, b)


def test_checkpoint_mismatch_is_a_clear_error(tmp_path):
    pr = _random_predictor("lstm")
    checkpoint.save(pr, tmp_path / "m")
    meta = json.loads((tmp_path / "m/predictor.json").read_text())
    meta["model_config"]["hidden"] = 64
    (tmp_path / "m/predictor.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not match the model"):
        checkpoint.load(tmp_path / "m")
    (tmp_path / "m/params.msgpack").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="SHA-256 differs"):
        checkpoint.load(tmp_path / "m")
    del meta["params_sha256"]  # a checkpoint from before the hash: the structure check
    (tmp_path / "m/predictor.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not match the model"):
        checkpoint.load(tmp_path / "m")
    with pytest.raises(FileNotFoundError, match="not a cpjax predictor checkpoint"):
        checkpoint.load(tmp_path / "nothing")


def test_bad_model_name():
    with pytest.raises(ValueError, match="unknown model"):
        LSTMConfig(model="transformer")


def test_training_overfits_tiny_dataset():
    data = random_walkers(4, seed=3, config=WalkerConfig(num_steps=16, t0=4, heading_noise=1.5))
    tcfg = TrainConfig(
        epochs=400,
        batch_size=4,
        lr=2e-2,
        warmup_steps=10,
        patience=10_000,
        rollout_horizon=6,
        rollout_branches=4,
    )
    mcfg = LSTMConfig(hidden=64, embed=32)
    pred, log = train(data, model_config=mcfg, config=tcfg, val=data)
    first = log.val_loss[0]
    assert min(log.val_loss) < first / 10, (first, min(log.val_loss))
    assert log.best_epoch == int(np.argmin(log.val_loss))
    assert isinstance(pred.cfg.scale, float) and pred.cfg.scale > 0


def test_training_rejects_bad_data():
    still = Trajectories(np.zeros((4, 5, 2, 2), np.float32), dt=0.1)
    with pytest.raises(ValueError, match="no motion"):
        train(still, config=TrainConfig(epochs=1))
