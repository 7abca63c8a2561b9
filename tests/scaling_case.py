"""A small sweep shared by tests/test_scaling.py and the driver it kills (a subprocess
imports this file): synthetic crossing agents, the constant-velocity predictor, OSQP."""

import numpy as np

from cpjax.data import Trajectories
from cpjax.planning import MPCConfig
from cpjax.predictors import ConstantVelocity

T = 8
CFG = MPCConfig(max_iter=15, dt=0.25, slack=True, rho=1e4)
X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])


def episodes(B: int, seed: int) -> Trajectories:
    """B recordings of 2 agents walking across the robot's path (t0 = 2)."""
    rng = np.random.default_rng(seed)
    S = 2 + T + 1
    pos = np.zeros((B, S, 2, 2), np.float32)
    for b in range(B):
        for j in range(2):
            p0 = np.array([rng.uniform(-1, 1), rng.uniform(-3, -2) * (1 if j else -1)])
            v = np.array([rng.uniform(-0.2, 0.2), rng.uniform(0.5, 1.0) * (-1 if j else 1)])
            pos[b, :, j] = p0 + (np.arange(S)[:, None] - 2) * CFG.dt * v
    return Trajectories(pos, dt=CFG.dt, t0=2)


def tiny_scenario1(**kw):
    """Scenario 1 at test size: 175 ORCA recordings (170 calibrate, 4 test), constant
    velocity, T = 8, one process; ``kw`` overrides."""
    import dataclasses

    from cpjax.studies import Scenario1Config

    base = dict(recordings=175, split=(1, 170, 4), predictor="cv", T=8, processes=1)
    return dataclasses.replace(Scenario1Config(), **{**base, **kw})


def sweep(out, executor=None, chunk=2, B=8, deltas=(0.5, 0.9), horizons=(4, 8), **kw):
    from cpjax.studies.cells import run_sweep

    return run_sweep(
        CFG,
        ConstantVelocity(),
        episodes(60, seed=3),
        episodes(B, seed=4),
        X0,
        GOAL,
        T=T,
        deltas=list(deltas),
        horizons=list(horizons),
        out=out,
        solver="osqp",
        workers=1,
        executor=executor,
        chunk=chunk,
        progress=False,
        **kw,
    )


if __name__ == "__main__":  # the driver a test kills: python scaling_case.py OUT
    import sys

    sweep(sys.argv[1])


def die_once(marker: str, value):
    """A task whose first attempt kills its worker process (the marker file remembers)."""
    import os
    from pathlib import Path

    if not Path(marker).exists():
        Path(marker).write_text("died")
        os._exit(9)
    return value
