import jax
import jax.numpy as jnp
import numpy as np

from cpjax.predictors import ConstantVelocity
from cpjax.sim import random_walkers


def test_predict_matches_formula():
    tr = random_walkers(1, seed=0)
    pos, valid = jnp.asarray(tr.pos[0]), jnp.asarray(tr.valid[0])
    out = ConstantVelocity().predict((), pos, valid, 10, 5)
    v = tr.pos[0, 10] - tr.pos[0, 9]
    ref = tr.pos[0, 10][None] + np.arange(1, 6)[:, None, None] * v[None]
    np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-6)


def test_sweep_equals_per_t_calls():
    tr = random_walkers(1, seed=1)
    cv = ConstantVelocity()
    pos, valid = jnp.asarray(tr.pos[0]), jnp.asarray(tr.valid[0])
    sweep = cv.sweep((), pos, valid, 20, 10, 7)
    for i in range(10):
        np.testing.assert_allclose(sweep[i], cv.predict((), pos, valid, 20 + i, 7), atol=1e-6)
    # t0 = 0 uses the generic path and the t = 0 rule (no past: velocity 0)
    s0 = cv.sweep((), pos, valid, 0, 3, 2)
    np.testing.assert_allclose(s0[0], jnp.broadcast_to(pos[0], (2,) + pos[0].shape))


def test_causal_future_never_read():
    tr = random_walkers(1, seed=2)
    cv = ConstantVelocity()
    pos, valid = jnp.asarray(tr.pos[0]), jnp.asarray(tr.valid[0])
    t = 15
    noisy = pos.at[t + 1 :].add(100.0)
    f = jax.jit(lambda p: cv.predict((), p, valid, t, 6))
    np.testing.assert_array_equal(f(pos), f(noisy))
    s = jax.jit(lambda p: cv.sweep((), p, valid, 10, 6, 4))
    a, b = s(pos), s(pos.at[16:].add(100.0))
    np.testing.assert_array_equal(a, b)  # t <= 15 throughout


def test_masked_agent_stands_still_and_others_unchanged():
    tr = random_walkers(1, seed=3)
    cv = ConstantVelocity()
    pos, valid = jnp.asarray(tr.pos[0]), jnp.asarray(tr.valid[0])
    v2 = valid.at[9, 1].set(False)
    a = cv.predict((), pos, valid, 10, 3)
    b = cv.predict((), pos, v2, 10, 3)
    np.testing.assert_array_equal(a[:, [0, 2]], b[:, [0, 2]])
    np.testing.assert_allclose(b[:, 1], jnp.broadcast_to(pos[10, 1], (3, 2)))
