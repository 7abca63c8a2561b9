"""The real-time iteration's acceptance test (MPCConfig.rti), checked solve by solve on
the closed loop of tests/test_realtime.py's swaying crossing scene.

A solve may stop early (Status.RTI) only at a step that (a) was not cut by the trust
region and (b) meets the hard constraints. Every SQP call is recorded (its problem, its
last QP's nominal inputs and trust radius, its Solution), so both halves are asserted
as properties of the returned plans rather than as pinned costs:

* a solve that returned RTI applied a step shorter than 0.9 × the trust radius of the
  QP that produced it (the "full step" the test names), and its plan meets the goal;
* an RTI-enabled solve that failed (INFEASIBLE) fails in the converged SQP too: the early
  stop never turns a problem the SQP solves into a failure (a stop at an infeasible
  iterate would, and then cost a cold restart).
"""

import dataclasses

import numpy as np
import pytest
import test_realtime as scene

from cpjax.episodes import run_episodes
from cpjax.planning.backends import make_backend
from cpjax.planning.feasibility import violations
from cpjax.planning.sqp import core, solve_mpc_batch
from cpjax.planning.sqp.requests import SolveQP
from cpjax.predictors import ConstantVelocity
from cpjax.types import USABLE, Status

FAST = scene.FAST


def _recorder(log: list):
    """core.sqp, recording each call's problem, last QP request and Solution."""
    sqp = core.sqp

    def recorded(cfg, problem, backend, cold=False, u_init=None):
        gen = sqp(cfg, problem, backend, cold, u_init)
        last = None
        try:
            req = next(gen)
            while True:
                if isinstance(req, SolveQP):
                    last = req
                req = gen.send((yield req))
        except StopIteration as stop:
            log.append(dict(cfg=cfg, problem=problem, cold=cold, last_qp=last, sol=stop.value))
            return stop.value

    return recorded


@pytest.fixture(scope="module")
def solves():
    """Every SQP call of the real-time closed loop on the scene (4 episodes, T = 10)."""
    log: list = []
    mp = pytest.MonkeyPatch()
    mp.setattr(core, "sqp", _recorder(log))
    try:
        ep, table = scene._episodes(), scene._table()
        r = run_episodes(FAST, ConstantVelocity(), table, ep, scene.X0, scene.GOAL, mode="closed")
    finally:
        mp.undo()
    assert r.goal_reached.all()
    return log


def _rti_enabled(s) -> bool:
    p = s["problem"]
    return s["cfg"].rti and not s["cold"] and (p.continues or p.first)


def test_an_rti_stop_takes_a_full_step_that_meets_the_goal(solves):
    stopped = [s for s in solves if s["sol"].status is Status.RTI]
    assert stopped, "the acceptance test never passed: nothing checked"
    for s in stopped:
        assert _rti_enabled(s)
        cfg, sol, qp = s["cfg"], s["sol"], s["last_qp"].inputs
        # the step from the QP's nominal inputs to the returned plan, scaled by the bounds
        # (what the trust region boxes): inside the box, not on its boundary
        step = float(np.max(np.abs(sol.u - qp.us) / cfg.input_scale))
        assert step < 0.9 * qp.trust, (step, qp.trust)
        # the hard constraints: the goal (the regions carry slack here) within feas_tol,
        # where a goal row is posed (not in a one-step solve, whose p_M no input moves)
        p = s["problem"]
        zeros = np.zeros(np.shape(p.C))
        _, goal_v = violations(
            cfg, sol.x, np.asarray(p.Y), p.present, zeros, p.goal, len(sol.u) > 1
        )
        assert goal_v <= cfg.feas_tol


def test_an_rti_enabled_solve_fails_only_where_the_converged_sqp_fails(solves):
    """Re-solve every RTI-enabled problem the closed loop saw without real-time
    iterations (and without the cold restarts that hide a first solve's failure): where
    the RTI solve came back INFEASIBLE, so must the converged one."""
    enabled = [s for s in solves if _rti_enabled(s)]
    assert len(enabled) >= 20
    converged = dataclasses.replace(FAST, rti=False, cold_restarts=())
    failed = [s for s in enabled if s["sol"].status is Status.INFEASIBLE]
    redo = solve_mpc_batch(
        converged, [s["problem"] for s in failed], [make_backend("osqp") for _ in failed]
    )
    for s, again in zip(failed, redo, strict=True):
        assert again.status not in USABLE, (s["sol"].iterations, again.status, again.iterations)
