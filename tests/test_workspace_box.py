"""The workspace box of the SQP's QPs (issue #28: among crowds a robot that left the box,
by a linearisation error or a fallback step, was infeasible for the rest of its run,
since p_1 is fixed by the state now): the box reaches out to the nominal's positions
where they lie beyond it, and only there."""

import importlib

import numpy as np

from cpjax.planning import MPCConfig, solve_mpc
from cpjax.planning.backends import make_backend
from cpjax.planning.qp.assemble import BOX_CUSHION, QPInputs, assemble_batch
from cpjax.planning.qp.layout import structure_for
from cpjax.types import Status

CFG = MPCConfig(
    dt=0.4, eps=0.5, slack=True, rho=1e4, goal_mode="cost", w_goal=10.0, v_min=-0.8,
    v_max=0.8, a_max=4.0, box=(-5.0, 5.0, -5.0, 5.0), max_iter=40,
)  # fmt: skip
Y = np.full((6, 1, 2), 30.0)  # one agent, far away
PRESENT = np.ones((6, 1), bool)
C = np.full(6, 0.1)


def _solve(x0, goal, solver):
    return solve_mpc(CFG, x0, Y, PRESENT, C, goal, backend=make_backend(solver), steps=6)


def test_a_robot_outside_the_box_heading_out_plans_its_way_back_on_every_backend():
    x0 = np.array([5.2, 0.0, 0.0, 0.8])  # 0.2 m beyond x_max, at full speed outwards
    for solver in ("condensed", "piqp", "osqp"):
        s = _solve(x0, np.array([0.0, 0.0]), solver)
        assert s.status in (Status.SOLVED, Status.MAX_ITER), solver
        v = x0[3] + CFG.dt * np.cumsum(s.u[:, 1])
        assert np.abs(v).max() <= CFG.v_max + 1e-6
        assert s.x[-1, 0] < x0[0], solver  # on its way back in


def _bounds(xs):
    st = structure_for(CFG, 6, 6, 1)
    A = np.tile(np.eye(4), (6, 1, 1))
    inputs = QPInputs(
        xs[0], A, np.zeros((6, 4, 2)), np.zeros((6, 4)), xs, np.zeros((6, 2)), Y, PRESENT,
        CFG.eps + C, np.zeros(2), 1.0,
    )  # fmt: skip
    d = assemble_batch(CFG, st, [inputs])[0]
    rows = slice(st.rows_bounds.start, st.rows_bounds.start + st.n_x)
    return d.l[rows].reshape(6, 4), d.u[rows].reshape(6, 4)


def test_the_box_widens_to_a_nominal_beyond_it_and_is_the_box_elsewhere():
    xs = np.zeros((7, 4))
    xs[:, 0] = np.linspace(0.0, 3.0, 7)
    lo, hi = _bounds(xs)
    assert np.all(lo[:, 0] == -5.0) and np.all(hi[:, 0] == 5.0)  # inside: the box itself
    assert np.all(lo[:, 3] == CFG.v_min) and np.all(hi[:, 3] == CFG.v_max)
    xs[:, 0] = np.linspace(4.0, 7.0, 7)  # leaves the box at x = 5
    lo, hi = _bounds(xs)
    np.testing.assert_allclose(hi[:, 0], np.maximum(5.0, xs[1:, 0] + BOX_CUSHION))
    assert np.all(lo[:, 0] == -5.0) and np.all(hi[:, 1] == 5.0)
    assert np.all(hi[:, 3] == CFG.v_max)  # the speed bounds never widen


def test_without_the_widening_the_same_start_is_infeasible(monkeypatch):
    # the check can fail: the hard box (a "widening" 1 m short of the nominal leaves the
    # box as it was) is infeasible from this start
    asm = importlib.import_module("cpjax.planning.qp.assemble")
    monkeypatch.setattr(asm, "BOX_CUSHION", -1.0)
    s = _solve(np.array([5.2, 0.0, 0.0, 0.8]), np.zeros(2), "piqp")
    assert s.status == Status.INFEASIBLE
