"""MPC: dynamics linearisation, QP assembly, solvers, and the planner's guarantees."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.planning import (
    MPCConfig,
    OSQPBackend,
    QPSolversBackend,
    Status,
    assemble,
    dense,
    solve_mpc,
    structure_for,
)
from cpjax.planning.dynamics import Bicycle
from cpjax.planning.qp import QPInputs, assemble_batch, goal_polygon

jax.config.update("jax_enable_x64", False)


def test_step_is_the_paper_model_with_the_typo_fixed():
    b = Bicycle(dt=0.5, length=1.0)
    x = jnp.array([1.0, 2.0, 0.3, 2.0])
    u = jnp.array([0.2, -1.0])
    nx = np.asarray(b.step(x, u))
    ref = [1 + 0.5 * 2 * np.cos(0.3), 2 + 0.5 * 2 * np.sin(0.3), 0.3 + 0.5 * 2 * np.tan(0.2), 1.5]
    np.testing.assert_allclose(nx, ref, rtol=1e-6)


def test_linearization_matches_finite_differences():
    b = Bicycle(dt=0.125)
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(5, 4)) * [2, 2, 1, 2]
    us = rng.normal(size=(5, 2)) * [0.3, 2]
    A, B, c = (np.asarray(a, np.float64) for a in b.linearize(jnp.asarray(xs), jnp.asarray(us)))
    f = lambda x, u: np.asarray(b.step(jnp.asarray(x), jnp.asarray(u)), np.float64)  # noqa: E731
    h = 1e-3
    for k in range(5):
        for i in range(4):
            e = np.zeros(4)
            e[i] = h
            fd = (f(xs[k] + e, us[k]) - f(xs[k] - e, us[k])) / (2 * h)
            np.testing.assert_allclose(A[k][:, i], fd, atol=2e-3)
        for i in range(2):
            e = np.zeros(2)
            e[i] = h
            fd = (f(xs[k], us[k] + e) - f(xs[k], us[k] - e)) / (2 * h)
            np.testing.assert_allclose(B[k][:, i], fd, atol=2e-3)
        # the affine model is exact at the nominal point
        np.testing.assert_allclose(A[k] @ xs[k] + B[k] @ us[k] + c[k], f(xs[k], us[k]), atol=1e-4)


def _tiny_problem(slack=True, safety="samples"):
    cfg = MPCConfig(slack=slack, goal_sides=4, w_u=0.1, w_prox=0.5, safety=safety)
    st = structure_for(cfg, M=2, H=2, N=1)
    x0 = np.array([0.0, 0.0, 0.1, 1.0])
    us = np.array([[0.1, 0.5], [-0.1, 0.2]])
    b = Bicycle(cfg.dt)
    xs = np.asarray(b.rollout(jnp.asarray(x0), jnp.asarray(us)), np.float64)
    A, B, c = (
        np.asarray(a, np.float64) for a in b.linearize(jnp.asarray(xs[:-1]), jnp.asarray(us))
    )
    Y = np.array([[[1.0, 0.5]], [[1.0, 0.4]]])
    radius = np.array([0.3, 0.35])
    goal = np.array([0.3, 0.05])
    data = assemble(cfg, st, x0, A, B, c, xs, us, Y, np.ones((2, 1), bool), radius, goal, 0.5)
    return cfg, st, x0, A, B, c, xs, us, Y, radius, goal, data


def test_assembled_qp_equals_hand_built_dense():
    cfg, st, x0, A, B, c, xs, us, Y, radius, goal, data = _tiny_problem()
    P, q, Amat, lo, hi = dense(st, data)
    # variables: x1 (0-3), x2 (4-7), u0 (8-9), u1 (10-11), s11 (12), s21 (13)
    n = 14
    Pref = np.zeros((n, n))
    Pref[3, 3] = Pref[7, 7] = 2 * cfg.w_v
    wp = cfg.w_prox / np.array([cfg.phi_max, cfg.a_max]) ** 2
    for k in range(2):
        for e in range(2):
            Pref[8 + 2 * k + e, 8 + 2 * k + e] = 2 * cfg.w_u + 2 * wp[e]
    np.testing.assert_allclose(P, Pref)
    qref = np.zeros(n)
    qref[8:12] = (-2 * wp * us).ravel()
    qref[12:] = cfg.rho
    np.testing.assert_allclose(q, qref)
    rows = []
    # dynamics k=0: x1 - B0 u0 = c0 + A0 x0
    for d in range(4):
        r = np.zeros(n)
        r[d] = 1
        r[8:10] = -B[0][d]
        rows.append((r, c[0][d] + A[0][d] @ x0, c[0][d] + A[0][d] @ x0))
    # dynamics k=1: x2 - A1 x1 - B1 u1 = c1
    for d in range(4):
        r = np.zeros(n)
        r[4 + d] = 1
        r[0:4] = -A[1][d]
        r[10:12] = -B[1][d]
        rows.append((r, c[1][d], c[1][d]))
    # regions: n·p_k + s_k >= radius + n·Y
    for k in range(2):
        p = xs[k + 1, :2]
        nvec = (p - Y[k, 0]) / np.linalg.norm(p - Y[k, 0])
        r = np.zeros(n)
        r[4 * k : 4 * k + 2] = nvec
        r[12 + k] = 1
        rows.append((r, radius[k] + nvec @ Y[k, 0], np.inf))
    # goal square on p_2
    normals, apo = goal_polygon(4)
    for a in normals:
        r = np.zeros(n)
        r[4:6] = a
        rows.append((r, -np.inf, a @ goal + cfg.r_goal * apo))
    # bounds
    xlo = [cfg.box[0], cfg.box[2], -np.inf, cfg.v_min] * 2
    xhi = [cfg.box[1], cfg.box[3], np.inf, cfg.v_max] * 2
    scale = np.array([cfg.phi_max, cfg.a_max])
    ulo = np.maximum(-scale, us - 0.5 * scale).ravel()
    uhi = np.minimum(scale, us + 0.5 * scale).ravel()
    for i in range(n):
        r = np.zeros(n)
        r[i] = 1
        lo_i = (xlo + list(ulo) + [0, 0])[i]
        hi_i = (xhi + list(uhi) + [np.inf, np.inf])[i]
        rows.append((r, lo_i, hi_i))
    np.testing.assert_allclose(Amat, np.stack([r for r, _, _ in rows]), atol=1e-12)
    np.testing.assert_allclose(lo, [v for _, v, _ in rows], atol=1e-9)
    np.testing.assert_allclose(hi, [v for _, _, v in rows], atol=1e-9)


def _closest_by_sampling(D0, D1, r0, r1, n=200001):
    """The naive minimiser of ‖D0 + s(D1 − D0)‖ − ((1−s) r0 + s r1) on a dense grid."""
    s = np.linspace(0.0, 1.0, n)
    f = np.linalg.norm(D0 + s[:, None] * (D1 - D0), axis=1) - ((1 - s) * r0 + s * r1)
    i = int(np.argmin(f))
    return s[i], f[i]


def test_swept_closest_point_matches_dense_sampling():
    from cpjax.planning.geometry import swept_closest

    rng = np.random.default_rng(0)
    for _ in range(300):
        D0, D1 = rng.normal(0, 1, 2), rng.normal(0, 1, 2)
        r0, r1 = rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0)
        if rng.random() < 0.2:  # radii that grow faster than the relative motion
            D1 = D0 + 0.05 * rng.normal(0, 1, 2)
        s, f, Ds = swept_closest(D0, D1, r0, r1)
        s_ref, f_ref = _closest_by_sampling(D0, D1, r0, r1)
        assert f == pytest.approx(f_ref, abs=1e-8)
        np.testing.assert_allclose(Ds, D0 + s * (D1 - D0), atol=1e-12)


def test_swept_qp_equals_hand_built_rows():
    """Continuous safety: each interval's two rows share the normal of the nominal's
    closest point (found here by dense sampling), the first interval's start row is data
    (x0 and the agents' observed positions Y0), and the two slacks are priced ρ·s* and
    ρ·(1 − s*) (floored)."""
    from cpjax.planning.qp.assemble import SLACK_PRICE_FLOOR, QPInputs, assemble_batch

    cfg, st, x0, A, B, c, xs, us, Y, radius, goal, _ = _tiny_problem(safety="continuous")
    assert st.swept and st.n_s == 4 and st.m == 8 + 4 + 4 + st.n
    Y0 = np.array([[1.0, 0.6]])
    inputs = QPInputs(x0, A, B, c, xs, us, Y, np.ones((2, 1), bool), radius, goal, 0.5, None, Y0)
    data = assemble_batch(cfg, st, [inputs])[0]
    P, q, Amat, lo, hi = dense(st, data)
    # the intervals: [x0, p1] from Y0 (radius ε) to Y1, [p1, p2] from Y1 to Y2
    ends = [
        (x0[:2] - Y0[0], xs[1, :2] - Y[0, 0], cfg.eps, radius[0]),
        (xs[1, :2] - Y[0, 0], xs[2, :2] - Y[1, 0], radius[0], radius[1]),
    ]
    R0 = 8
    for k, (D0, D1, r0, r1) in enumerate(ends):
        s, _ = _closest_by_sampling(D0, D1, r0, r1)
        Ds = D0 + s * (D1 - D0)
        nvec = Ds / np.linalg.norm(Ds)
        if k == 0 and nvec @ D0 < r0:  # the first interval's normal is rotated
            continue
        end_row = np.zeros(st.n)
        end_row[4 * k : 4 * k + 2] = nvec
        end_row[12 + k] = 1
        np.testing.assert_allclose(Amat[R0 + k], end_row, atol=1e-4)
        assert lo[R0 + k] == pytest.approx(radius[k] + nvec @ Y[k, 0], abs=1e-4)
        start_row = np.zeros(st.n)
        if k == 1:
            start_row[0:2] = nvec
        start_row[14 + k] = 1
        np.testing.assert_allclose(Amat[R0 + 2 + k], start_row, atol=1e-4)
        Yp = Y0[0] if k == 0 else Y[0, 0]
        rhs = r0 + nvec @ Yp - (nvec @ x0[:2] if k == 0 else 0.0)
        assert lo[R0 + 2 + k] == pytest.approx(rhs, abs=1e-4)
        assert q[12 + k] == pytest.approx(cfg.rho * max(s, SLACK_PRICE_FLOOR), rel=1e-3)
        assert q[14 + k] == pytest.approx(cfg.rho * max(1 - s, SLACK_PRICE_FLOOR), rel=1e-3)


def test_the_first_interval_normal_keeps_its_start_row_reachable():
    """Where the nominal's normal leaves the (fixed) start short of r0, it is rotated
    towards the start just enough that the start row holds with equality."""
    from cpjax.planning.qp.assemble import first_interval_normal

    rng = np.random.default_rng(1)
    for _ in range(200):
        D0 = rng.normal(0, 1, 2) * 2
        r0 = rng.uniform(0.1, 0.9) * np.linalg.norm(D0)
        ang = rng.uniform(0, 2 * np.pi)
        n = np.array([np.cos(ang), np.sin(ang)])
        out = first_interval_normal(n[None], D0[None], np.array([r0]))[0]
        assert np.linalg.norm(out) == pytest.approx(1.0)
        if n @ D0 >= r0:
            np.testing.assert_allclose(out, n)
        else:
            assert out @ D0 == pytest.approx(r0, abs=1e-9)
            # rotated on n's side of D0, so no further than needed from n
            assert out @ n >= (D0 / np.linalg.norm(D0)) @ n - 1e-9


def test_osqp_agrees_with_a_second_solver():
    from cpjax.planning.backends import OSQPSettings, PIQPBackend

    cfg, st, *_, data = _tiny_problem()
    # tight OSQP tolerances: the test is that both solve the same QP (at the default
    # eps = 1e-4 OSQP is accurate to ~1e-4 relative to the problem's scale)
    a = OSQPBackend(OSQPSettings(eps_abs=1e-7, eps_rel=1e-7)).solve(st, data)
    for solver in ("piqp", "clarabel"):
        b = QPSolversBackend(solver).solve(st, data)
        np.testing.assert_allclose(a.x, b.x, atol=1e-5)
    # the native PIQP backend returns the same primal and, in OSQP's convention, duals
    c = PIQPBackend().solve(st, data)
    np.testing.assert_allclose(c.x, a.x, atol=1e-5)
    np.testing.assert_allclose(c.y, a.y, atol=1e-5)


def _pass_standing(cfg, C=0.5, start=(-5.0, 0.0)):
    T = 20
    x0 = np.array([start[0], start[1], 0.0, 0.0])
    Y = np.tile(np.array([[0.0, 0.1]]), (T, 1, 1))
    return solve_mpc(cfg, x0, Y, np.ones((T, 1), bool), np.full(T, C), np.array([5.0, 0.0])), Y


def test_robot_passes_standing_agent_at_distance():
    cfg = MPCConfig(eps=0.2)
    sol, Y = _pass_standing(cfg)
    assert sol.status in (Status.SOLVED, Status.MAX_ITER)
    d = np.linalg.norm(sol.x[1:, :2] - Y[:, 0], axis=-1)
    assert d.min() >= cfg.eps + 0.5 - cfg.feas_tol
    assert np.linalg.norm(sol.x[-1, :2] - [5.0, 0.0]) <= cfg.r_goal + cfg.feas_tol
    assert sol.slack <= cfg.feas_tol
    # the dynamics hold exactly: x is the nonlinear rollout of u
    b = Bicycle(cfg.dt)
    np.testing.assert_allclose(
        sol.x, b.rollout(jnp.asarray(sol.x[0]), jnp.asarray(sol.u)), atol=1e-4
    )


def test_infeasible_start_reported_not_raised_and_slack_recovers():
    hard = MPCConfig(max_iter=8)
    sol, _ = _pass_standing(hard, C=2.0, start=(-0.5, 0.1))  # starts inside the region
    assert sol.status is Status.INFEASIBLE
    soft = MPCConfig(max_iter=30, slack=True)
    sol, _ = _pass_standing(soft, C=2.0, start=(-0.5, 0.1))
    assert sol.status is not Status.INFEASIBLE and sol.u is not None
    assert sol.slack > 0


def test_infinite_region_is_infeasible():
    sol, _ = _pass_standing(MPCConfig(), C=np.inf)
    assert sol.status is Status.INFEASIBLE and sol.u is None


def test_warm_start_needs_fewer_qp_iterations():
    cfg, st, *_, data = _tiny_problem()
    be = OSQPBackend()
    first = be.solve(st, data)
    data.q = data.q + 1e-3  # a nearby problem, same pattern
    cold = OSQPBackend().solve(st, data)
    warm = be.solve(st, data, first.x, first.y)
    assert warm.iterations < cold.iterations
    assert be.setups == 1


def test_bad_config_raises():
    with pytest.raises(ValueError, match="goal_mode"):
        MPCConfig(goal_mode="soft")
    with pytest.raises(ValueError, match="C must be"):
        solve_mpc(
            MPCConfig(),
            np.zeros(4),
            np.zeros((3, 1, 2)),
            np.ones((3, 1), bool),
            np.ones(2),
            np.zeros(2),
        )


def test_open_and_closed_loop_episode_keep_distance_from_a_standing_agent():
    from cpjax.conformal import table_from_scores
    from cpjax.episodes import closed_loop, open_loop
    from cpjax.predictors import ConstantVelocity

    T = 8
    cfg = MPCConfig(max_iter=15, dt=0.25)
    # one standing agent at (0, 0.1); a table with C = 0.4 everywhere
    pos = np.tile(np.array([[[0.0, 0.1]]], np.float32), (T + 2, 1, 1))
    valid = np.ones((T + 2, 1), bool)
    scores = np.full((50, T, T), 0.4)
    table = table_from_scores(scores, 0.5, T)
    x0 = np.array([-2.0, 0.0, 0.0, 0.0])
    goal = np.array([2.0, 0.0])
    for run in (open_loop, closed_loop):
        res = run(cfg, ConstantVelocity(), table, pos, valid, 1, x0, goal)
        assert res.x.shape == (T + 1, 4) and res.u.shape == (T, 2)
        assert res.margin.min() >= 0.4 - cfg.feas_tol, run.__name__
        assert not res.fallback.any() and res.goal_reached
        assert res.cost == pytest.approx(float(np.sum(res.x[1:, 3] ** 2)))


def test_exact_hessian_converges_where_gauss_newton_crawls():
    exact, _ = _pass_standing(MPCConfig(max_iter=30))
    gn, _ = _pass_standing(MPCConfig(max_iter=30, exact_hessian=False))
    assert exact.status is Status.SOLVED and exact.iterations < 30
    assert exact.cost <= gn.cost + 1e-6
    assert exact.slack <= MPCConfig().feas_tol


def test_cold_restart_recovers_a_solve_the_straight_guess_loses():
    # instance 0 of experiments/bench_mpc.py: from the straight guess the SQP stalls
    # 1.7 m short of the goal; a detour guess solves it (below Ipopt's J = 354.9)
    import dataclasses

    rng = np.random.default_rng(0)
    T = 20
    cfg = MPCConfig()
    x0 = np.array([-5 + rng.uniform(-0.5, 0.5), rng.uniform(-1, 1), rng.uniform(-0.2, 0.2), 0.0])
    goal = np.array([5 + rng.uniform(-0.5, 0.5), rng.uniform(-1, 1)])
    p = np.stack([rng.uniform(-2.5, 2.5, 3), rng.uniform(-2, 2, 3)], -1)
    ang = rng.uniform(0, 2 * np.pi, 3)
    v = rng.uniform(0, 1, 3)[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    Y = p[None] + np.arange(1, T + 1)[:, None, None] * cfg.dt * v[None]
    C = 0.3 + 0.02 * np.arange(T)
    present = np.ones((T, 3), bool)
    once = solve_mpc(dataclasses.replace(cfg, cold_restarts=()), x0, Y, present, C, goal)
    assert once.status is Status.INFEASIBLE
    best = solve_mpc(cfg, x0, Y, present, C, goal)
    assert best.status is Status.SOLVED and best.cost < 355.0
    assert best.iterations > once.iterations  # the restarts' iterations are counted


def test_bulk_assembly_equals_one_qp_at_a_time_and_the_naive_curvature_terms():
    """The lock-step driver assembles a round's QPs together: each must equal its own
    assembly, and the curvature's linear and constant terms must equal the naive
    −B z̄ and ½ z̄ᵀ B z̄ written out per stage."""
    cfg, st, x0, A, B, c, xs, us, Y, radius, goal, _ = _tiny_problem()
    rng = np.random.default_rng(0)
    blocks = rng.normal(size=(2, 6, 6))
    blocks = blocks @ blocks.transpose(0, 2, 1)
    present = np.ones((2, 1), bool)
    inputs = [
        QPInputs(x0, A, B, c, xs, us, Y, present, radius, goal, 0.5),
        QPInputs(x0 + 0.1, A, B, c + 0.01, xs, us * 0.5, Y + 0.2, ~present, radius, goal, 0.2),
        QPInputs(x0, A, B, c, xs, us, Y, present, radius + 0.1, goal - 0.1, 0.3, blocks),
    ]
    bulk = assemble_batch(cfg, st, inputs)
    for i, d in zip(inputs, bulk, strict=True):
        one = assemble(
            cfg,
            st,
            i.x0,
            i.A,
            i.B,
            i.c,
            i.xs,
            i.us,
            i.Y,
            i.present,
            i.radius,
            i.goal,
            i.trust,
            i.blocks,
        )
        for f in ("P_diag", "q", "A_vals", "l", "u"):
            np.testing.assert_allclose(getattr(one, f), getattr(d, f), rtol=1e-14, atol=1e-14)
        assert one.const == pytest.approx(d.const, rel=1e-14)
    plain = bulk[0].q.copy()
    plain_shift = assemble(cfg, st, x0, A, B, c, xs, us, Y, present, radius + 0.1, goal - 0.1, 0.3)
    q = plain_shift.q.copy()
    const = 0.0
    for k in range(2):
        zbar = np.concatenate([xs[k], us[k]])
        Bz = blocks[k] @ zbar
        for a, var in enumerate(st.stage_vars(k)):
            if var >= 0:
                q[var] -= Bz[a]
        const += 0.5 * zbar @ Bz
    np.testing.assert_allclose(bulk[2].q, q, atol=1e-12)
    assert bulk[2].const == pytest.approx(const)
    assert bulk[2].P_blocks is blocks and not np.array_equal(plain, bulk[2].q)
