"""The lock-step episode runner, its metrics, and the QP shift used for warm starts."""

import jax.numpy as jnp
import numpy as np
import pytest
import scaling_case

from cpjax.conformal import table_from_scores
from cpjax.episodes import BatchResult, closed_loop, run_episodes
from cpjax.episodes.metrics import summarize
from cpjax.planning import MPCConfig
from cpjax.planning.dynamics import Bicycle
from cpjax.planning.qp import shift_qp, structure_for
from cpjax.predictors import ConstantVelocity

T = 8
CFG = MPCConfig(max_iter=15, dt=0.25, slack=True, rho=1e4)


def _episodes(B=3, seed=0):
    """B recordings of 2 agents walking straight across the robot's path (t0 = 2)."""
    return scaling_case.episodes(B, seed)


def _table(C=0.3):
    return table_from_scores(np.full((50, T, T), C), 0.5, T)


X0 = np.array([-3.0, 0.0, 0.0, 0.0])
GOAL = np.array([3.0, 0.0])


def test_batch_equals_one_episode_at_a_time_and_metrics_match_a_loop():
    ep = _episodes()
    table = _table()
    r = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode="closed", workers=2)
    assert r.x.shape == (3, T + 1, 4) and r.status.shape == (3, T)
    for b in range(3):
        one = closed_loop(CFG, ConstantVelocity(), table, ep.pos[b], ep.valid[b], 2, X0, GOAL)
        np.testing.assert_allclose(one.x, r.x[b], atol=1e-5)
        assert list(one.status) == list(r.status[b])
    # the executed trajectory is the nonlinear plant's rollout of the applied inputs
    bike = Bicycle(CFG.dt, CFG.length)
    for b in range(3):
        xs = np.asarray(bike.rollout(jnp.asarray(X0), jnp.asarray(r.u[b])))
        np.testing.assert_allclose(xs, r.x[b], atol=1e-4)
    # margins, costs and violations by a plain loop
    for b in range(3):
        for tau in range(1, T + 1):
            d = min(np.hypot(*(r.x[b, tau, :2] - ep.pos[b, 2 + tau, j])) for j in range(2))
            assert r.margin[b, tau - 1] == pytest.approx(d - CFG.eps, abs=1e-5)
        assert r.cost[b] == pytest.approx(sum(r.x[b, k, 3] ** 2 for k in range(1, T + 1)))
    m = summarize(r, table)
    assert m.violations.count == sum(bool((r.margin_cont[b] < 0).any()) for b in range(3))
    assert m.episodes == 3 and m.verdict.value in ("HELD", "NOT_ESTABLISHED")
    assert r.goal_reached.all() and not r.failed.any()


def test_open_loop_is_one_solve_and_closed_loop_is_cheaper_or_equal():
    ep = _episodes(2, seed=1)
    table = _table()
    o = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode="open")
    c = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode="closed")
    assert o.status.shape == (2, 1)
    assert (o.margin >= -1e-3).all() and (c.margin >= -1e-3).all()  # CV is exact here
    assert c.cost.mean() <= o.cost.mean() * 1.02


def test_failed_solves_fall_back_and_keep_the_episode():
    ep = _episodes(2)
    C = np.full((50, T, T), 0.3)
    table = table_from_scores(C, 0.5, T)
    table.C[3:5] = np.inf  # regions the planner cannot meet at t = 3, 4
    r = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode="closed")
    assert r.B == 2
    assert (r.status[:, 3:5] == "infeasible").all()
    assert r.fallback[:, 3:5].all() and not r.fallback[:, :3].any()
    m = summarize(r, table)
    assert m.infeasible_steps.count == 4 and m.episodes_with_fallback.count == 2
    # a run with fallbacks cannot establish the guarantee (the theorem assumes none)
    assert m.verdict.value == "NOT_ESTABLISHED"
    assert m.verdict.premises["no_fallback"] == 2
    assert any("fallback" in r for r in m.verdict.reasons)


def test_result_round_trip(tmp_path):
    r = run_episodes(CFG, ConstantVelocity(), _table(), _episodes(2), X0, GOAL, mode="open")
    r.save_npz(tmp_path / "r.npz")
    back = BatchResult.load_npz(tmp_path / "r.npz")
    np.testing.assert_array_equal(back.x, r.x)
    np.testing.assert_array_equal(back.status, r.status)
    assert back.mode == "open"


def test_bad_runner_input_is_named():
    with pytest.raises(ValueError, match="mode"):
        run_episodes(CFG, ConstantVelocity(), _table(), _episodes(1), X0, GOAL, mode="loop")
    short = table_from_scores(np.full((50, T, 3), 0.3), 0.5, T)
    with pytest.raises(ValueError, match="open loop"):
        run_episodes(CFG, ConstantVelocity(), short, _episodes(1), X0, GOAL, mode="open")
    with pytest.raises(ValueError, match="solver"):
        run_episodes(CFG, ConstantVelocity(), _table(), _episodes(1), X0, GOAL, solver="cplex")


def test_qp_shift_moves_every_stage_one_step_earlier():
    cfg = MPCConfig(slack=True)
    old, new = structure_for(cfg, 4, 4, 2), structure_for(cfg, 3, 3, 2)
    x = np.arange(old.n, dtype=float)
    y = -np.arange(old.m, dtype=float)
    xs, ys = shift_qp(old, x, y, new)
    for k in range(1, 4):  # states: new x_k is old x_{k+1}
        for d in range(4):
            assert xs[new.xi(k, d)] == x[old.xi(k + 1, d)]
    for k in range(3):
        for e in range(2):
            assert xs[new.ui(k, e)] == x[old.ui(k + 1, e)]
    for k in range(1, 4):
        for j in range(2):
            assert xs[new.si(k, j)] == x[old.si(k + 1, j)]
    # dynamics rows and region rows shift; bound rows follow their variables
    assert ys[0] == y[4] and ys[4 * 3] == y[4 * 4 + 2]
    B0n, B0o = new.m - new.n, old.m - old.n
    assert ys[B0n + new.xi(1, 0)] == y[B0o + old.xi(2, 0)]


def test_piqp_backend_matches_osqp_with_the_same_duals():
    from cpjax.planning import OSQPBackend, solve_mpc
    from cpjax.planning.backends import PIQPBackend

    Y = np.tile(np.array([[0.0, 0.1]]), (20, 1, 1))
    args = (MPCConfig(), np.array([-5.0, 0, 0, 0]), Y, np.ones((20, 1), bool), np.full(20, 0.5))
    a = solve_mpc(*args, np.array([5.0, 0.0]), backend=OSQPBackend())
    b = solve_mpc(*args, np.array([5.0, 0.0]), backend=PIQPBackend())
    assert b.status.value in ("solved", "max_iter")
    assert b.cost == pytest.approx(a.cost, rel=5e-3)


def test_sweep_appends_cells_and_resumes_after_a_torn_line(tmp_path):
    import json

    from cpjax.episodes.sweep import read_cells
    from cpjax.studies.cells import run_sweep

    cal = _episodes(60, seed=3)
    test = _episodes(2, seed=4)
    out = tmp_path / "sweep.jsonl"
    kw = dict(T=T, deltas=[0.5, 0.9], horizons=[4], out=out, progress=False, solver="osqp")
    rows = run_sweep(CFG, ConstantVelocity(), cal, test, X0, GOAL, **kw)
    assert [(r["delta"], r["H"]) for r in rows] == [(0.5, 4), (0.9, 4)]
    lines = out.read_text().splitlines()
    first = json.loads(lines[0])
    first["marker"] = "kept"  # a resumed sweep must not redo this cell
    out.write_text(json.dumps(first) + "\n" + lines[1][: len(lines[1]) // 2])  # torn 2nd line
    rows = run_sweep(CFG, ConstantVelocity(), cal, test, X0, GOAL, **kw)
    cells = read_cells(out)
    assert len(cells) == 2 and cells[0]["marker"] == "kept" and rows[0]["marker"] == "kept"
    assert cells[1]["delta"] == 0.9 and "metrics" in cells[1]
    # a larger δ gives smaller regions: C(δ = 0.9) <= C(δ = 0.5) cell by cell
    assert np.all(np.array(cells[1]["C_t0"]) <= np.array(cells[0]["C_t0"]) + 1e-9)


def test_a_sweep_rerun_with_other_settings_is_refused_naming_them(tmp_path):
    """Cells are keyed by everything that determines them, not by (δ, H, mode) alone: a
    rerun with another start, planner or test set into the same file must stop and name
    the difference instead of resuming from stale cells."""
    import dataclasses

    from cpjax.episodes.sweep import read_cells
    from cpjax.studies.cells import run_sweep

    cal, test = _episodes(60, seed=3), _episodes(2, seed=4)
    out = tmp_path / "sweep.jsonl"
    kw = dict(T=T, deltas=[0.5], horizons=[4], out=out, progress=False, solver="osqp")
    run_sweep(CFG, ConstantVelocity(), cal, test, X0, GOAL, **kw)
    before = out.read_text()
    with pytest.raises(ValueError, match="differ in x0"):
        run_sweep(CFG, ConstantVelocity(), cal, test, X0 + [0.5, 0, 0, 0], GOAL, **kw)
    with pytest.raises(ValueError, match="differ in planner"):
        run_sweep(dataclasses.replace(CFG, rho=10.0), ConstantVelocity(), cal, test, X0, GOAL, **kw)
    with pytest.raises(ValueError, match="differ in test_data"):
        run_sweep(CFG, ConstantVelocity(), cal, _episodes(3, seed=9), X0, GOAL, **kw)
    assert out.read_text() == before  # nothing appended by a refused run
    # the same settings resume: no cell redone
    rows = run_sweep(CFG, ConstantVelocity(), cal, test, X0, GOAL, **kw)
    assert len(read_cells(out)) == 1 and rows[0]["run"]["solver"] == "osqp"
    # a file from before the run fields existed is refused too
    row = read_cells(out)[0]
    del row["run"]
    out.write_text(__import__("json").dumps(row) + "\n")
    with pytest.raises(ValueError, match="older cpjax"):
        run_sweep(CFG, ConstantVelocity(), cal, test, X0, GOAL, **kw)


def test_worker_processes_give_the_same_episodes():
    ep = _episodes(4, seed=5)
    table = _table()
    one = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode="closed")
    two = run_episodes(CFG, ConstantVelocity(), table, ep, X0, GOAL, mode="closed", processes=2)
    np.testing.assert_allclose(two.x, one.x, atol=1e-6)
    np.testing.assert_array_equal(two.status, one.status)
    np.testing.assert_array_equal(two.covered, one.covered)


def test_a_script_without_a_main_guard_gets_a_message_naming_it(tmp_path):
    """Worker processes are spawned and re-import the main module: without the guard the
    pool breaks, and the error must say why instead of a bare BrokenProcessPool."""
    import subprocess
    import sys

    script = tmp_path / "no_guard.py"
    script.write_text(
        "import numpy as np\n"
        "from cpjax.conformal import table_from_scores\n"
        "from cpjax.data import Trajectories\n"
        "from cpjax.episodes import run_episodes\n"
        "from cpjax.planning import MPCConfig\n"
        "from cpjax.predictors import ConstantVelocity\n"
        "pos = np.zeros((4, 11, 1, 2), np.float32)\n"
        "pos[..., 1] = 6.0\n"
        "ep = Trajectories(pos, dt=0.25, t0=2)\n"
        "table = table_from_scores(np.full((100, 8, 8), 0.1), 0.5, 8)\n"
        "cfg = MPCConfig(dt=0.25, max_iter=5)\n"
        "run_episodes(cfg, ConstantVelocity(), table, ep, np.array([-3.0, 0, 0, 0]),\n"
        "             np.array([3.0, 0.0]), processes=2)\n"
    )
    p = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert p.returncode != 0
    assert "__main__" in p.stderr and "processes=1" in p.stderr, p.stderr[-2000:]
