"""LSTM and social LSTM: training, the all-t sweep, checkpoints, masks, pooling."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.conformal import calibrate
from cpjax.data import Trajectories
from cpjax.predictors import checkpoint
from cpjax.predictors.lstm import LSTMConfig, LSTMPredictor, social_grid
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
def test_sweep_equals_per_t_calls(model, walkers):
    pr = _random_predictor(model)
    pos, valid = jnp.asarray(walkers.pos[0]), jnp.asarray(walkers.valid[0])
    sweep = jax.jit(lambda p, v: pr.sweep(pr.params, p, v, 10, 8, 6))(pos, valid)
    limited = jax.jit(lambda p, v: pr.sweep(pr.params, p, v, 10, 8, 6, limit=22))(pos, valid)
    one = jax.jit(lambda p, v, t: pr.predict(pr.params, p, v, t, 6))
    for i in range(8):
        ref = one(pos, valid, 10 + i)
        np.testing.assert_allclose(sweep[i], ref, rtol=1e-5, atol=1e-5)
        n = min(6, 22 - 1 - (10 + i))  # steps below the limit
        np.testing.assert_allclose(limited[i, :n], ref[:n], rtol=1e-5, atol=1e-5)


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


def test_no_recompilation_on_second_call(walkers):
    pr = _random_predictor("lstm")
    calibrate(pr, walkers, 0.5, 8, 6)
    fn = next(v for k, v in pr._jit_cache.items() if k[0] == "calibration_sweep")
    calibrate(pr, random_walkers(6, seed=9, config=WalkerConfig(num_steps=30, t0=10)), 0.5, 8, 6)
    assert fn._cache_size() == 1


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
