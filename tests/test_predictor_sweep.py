"""The prediction sweep and the prediction errors of cpjax.predictors: one kernel gives
the calibration scores and the episodes' predictions, equal to a naive loop; ADE/FDE
equal their definition."""

import numpy as np
import pytest

from cpjax.conformal import calibration_scores
from cpjax.predictors import (
    ConstantVelocity,
    ade_fde,
    displacement,
    prediction_sweep,
    score_sweep,
)
from cpjax.sim.synthetic import WalkerConfig, random_walkers


@pytest.fixture(scope="module")
def walkers():
    traj = random_walkers(7, 4, WalkerConfig(num_steps=14, t0=4))
    valid = traj.valid.copy()
    valid[2, 9:, 1] = False  # an agent that leaves
    return type(traj)(traj.pos, valid, traj.dt, traj.t0)


def test_one_kernel_gives_the_same_scores_and_a_naive_loop_the_predictions(walkers):
    cv = ConstantVelocity()
    T, H = 6, 5  # t0 + T + H > S: the last cells are undefined
    pred, scores, defined = prediction_sweep(cv, walkers, T, H)
    R, defined2 = score_sweep(cv, walkers, T, H)
    cal, _ = calibration_scores(cv, walkers, T, H)
    np.testing.assert_array_equal(np.asarray(scores), np.moveaxis(np.asarray(R), -1, 0))
    np.testing.assert_array_equal(np.asarray(scores), np.asarray(cal))
    np.testing.assert_array_equal(defined, defined2)
    t0, S = walkers.t0, walkers.num_steps
    pred = np.asarray(pred)
    for k in range(len(walkers)):
        for t in range(T):
            a = t0 + t
            h = min(H, S - 1 - a)
            want = np.asarray(cv.predict((), walkers.pos[k], walkers.valid[k], a, h))
            np.testing.assert_allclose(pred[t, :h, :, :, k], want, rtol=0, atol=1e-6)
            for kappa in range(1, h + 1):
                ok = walkers.valid[k, a] & walkers.valid[k, a + kappa]
                err = np.linalg.norm(walkers.pos[k, a + kappa] - want[kappa - 1], axis=-1)
                naive = err[ok].max() if ok.any() else 0.0
                assert scores[k, t, kappa - 1] == pytest.approx(naive, abs=1e-5)
            assert defined[t, :h].all() and not defined[t, h:].any()


def test_ade_and_fde_are_the_mean_and_final_displacement_of_the_counted_errors():
    rng = np.random.default_rng(0)
    pred, truth = rng.normal(size=(2, 5, 4, 3, 2))
    ok = rng.random((5, 4, 3)) < 0.7
    err = displacement(pred, truth)
    ade, fde = ade_fde(err, ok)
    naive = [np.hypot(*(pred[tuple(i)] - truth[tuple(i)])) for i in np.argwhere(ok)]
    assert ade == pytest.approx(np.mean(naive))
    final = [np.hypot(*(pred[a, -1, j] - truth[a, -1, j])) for a, j in np.argwhere(ok[:, -1])]
    assert fde == pytest.approx(np.mean(final))
    assert ade_fde(err) == pytest.approx((err.mean(), err[:, -1].mean()))
    with pytest.raises(ValueError, match="shape"):
        ade_fde(err, ok[:, :2])
