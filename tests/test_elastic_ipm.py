"""The batched elastic interior point (planning.backends.elastic_ipm) against an
independent solve of the same QPs with the slacks as explicit variables (PIQP through
qpsolvers), and the condensed backend's ``elastic="ipm"`` path against the sparse
reference it replaces."""

import numpy as np
import pytest
import qpsolvers
from test_condensed import _problems

from cpjax.planning import dense
from cpjax.planning.backends import CondensedBackend, PIQPBackend, make_backend
from cpjax.planning.backends.elastic_ipm import IPMSettings, solve_elastic
from cpjax.planning.qp.condense import BIG
from cpjax.types import QPStatus


def _random(b=6, n=10, me=40, mh=8, seed=0):
    """b elastic QPs: region rows asking for more than the box allows (so slack is
    used), a third of them absent (lo = −BIG), two-sided hard rows, some one-sided."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(b, n, n))
    H = A @ A.transpose(0, 2, 1) / n + 0.05 * np.eye(n)
    g = rng.normal(size=(b, n))
    G = rng.normal(size=(b, me + mh, n))
    lo = np.concatenate(
        [rng.normal(size=(b, me)) * 3 + 2, -np.abs(rng.normal(size=(b, mh))) - 5], 1
    )
    hi = np.concatenate([np.full((b, me), BIG), np.abs(rng.normal(size=(b, mh))) + 5], 1)
    lo[:, : me // 3] = -BIG
    hi[:, me : me + 2] = BIG
    elastic = np.zeros(me + mh, bool)
    elastic[:me] = True
    rho = rng.uniform(1.0, 1e3, size=(b, me))
    u_lo, u_hi = -np.ones((b, n)), np.ones((b, n))
    return H, g, G, lo, hi, u_lo, u_hi, elastic, rho


def _explicit(k, H, g, G, lo, hi, u_lo, u_hi, elastic, rho):
    """QP k with its slacks as variables, solved by PIQP through qpsolvers: (u, s)."""
    n, me = H.shape[1], int(elastic.sum())
    P = np.zeros((n + me, n + me))
    P[:n, :n] = H[k]
    q = np.concatenate([g[k], rho[k]])
    rows, rhs = [], []
    for j, r in enumerate(np.nonzero(elastic)[0]):
        if lo[k, r] > -BIG / 2:  # G u + s >= lo
            row = np.zeros(n + me)
            row[:n], row[n + j] = -G[k, r], -1.0
            rows.append(row)
            rhs.append(-lo[k, r])
    for r in np.nonzero(~elastic)[0]:
        for sign, bound in ((-1.0, lo[k, r]), (1.0, hi[k, r])):
            if abs(bound) < BIG / 2:
                row = np.zeros(n + me)
                row[:n] = sign * G[k, r]
                rows.append(row)
                rhs.append(sign * bound)
    lb = np.concatenate([u_lo[k], np.zeros(me)])
    ub = np.concatenate([u_hi[k], np.full(me, np.inf)])
    x = qpsolvers.solve_qp(
        P,
        q,
        np.array(rows),
        np.array(rhs),
        lb=lb,
        ub=ub,
        solver="piqp",
        eps_abs=1e-10,
        eps_rel=1e-10,
    )
    return x[:n], x[n:]


def test_elastic_qps_equal_the_explicit_slack_solve():
    qp = _random()
    H, g, G, lo, hi, u_lo, u_hi, elastic, rho = qp
    sol = solve_elastic(*qp)
    assert sol.converged.all() and sol.iterations.max() < 30
    used = 0
    for k in range(len(g)):
        u, s = _explicit(k, *qp)
        f_ref = 0.5 * u @ H[k] @ u + g[k] @ u + rho[k] @ s
        f = 0.5 * sol.u[k] @ H[k] @ sol.u[k] + g[k] @ sol.u[k] + rho[k] @ sol.s[k]
        assert f == pytest.approx(f_ref, rel=1e-8)
        # strong convexity: ‖u − u*‖² ≤ 2 (f(u) − f*) / λ_min(H), both solves to tolerance
        lam_min = np.linalg.eigvalsh(H[k])[0]
        bound = np.sqrt(2 * (abs(f - f_ref) + 1e-9 * abs(f_ref)) / lam_min)
        assert np.abs(sol.u[k] - u).max() <= bound
        # the slacks are exactly max(0, lo − G u) on the present rows, 0 on the absent
        on = lo[k, elastic] > -BIG / 2
        gap = lo[k, elastic] - G[k][elastic] @ sol.u[k]
        np.testing.assert_allclose(sol.s[k], np.where(on, np.maximum(gap, 0.0), 0.0))
        used += int((sol.s[k] > 1e-6).sum())
        # multipliers: a region row's within [−ρ, 0], −ρ where its slack is positive;
        # stationarity H u + g + Gᵀ y_g + y_u = 0
        y_e = sol.y_g[k, elastic]
        assert np.all((y_e <= 1e-9) & (y_e >= -rho[k] - 1e-9))
        pos = sol.s[k] > 1e-6
        np.testing.assert_allclose(y_e[pos], -rho[k][pos], rtol=1e-6)
        r = H[k] @ sol.u[k] + g[k] + G[k].T @ sol.y_g[k] + sol.y_u[k]
        assert np.abs(r).max() <= 1e-6 * (1 + np.abs(rho[k]).max())
    assert used >= 10  # the slacks are used: not a test of hard QPs only


def test_absent_rows_change_nothing():
    H, g, G, lo, hi, u_lo, u_hi, elastic, rho = _random(b=3, seed=1)
    full = solve_elastic(H, g, G, lo, hi, u_lo, u_hi, elastic, rho)
    keep = ~(elastic & np.all(lo <= -BIG / 2, axis=0))
    me = int(elastic[keep].sum())
    rho_k = rho[:, keep[elastic]]
    cut = solve_elastic(
        H, g, G[:, keep], lo[:, keep], hi[:, keep], u_lo, u_hi, elastic[keep], rho_k
    )
    assert me < elastic.sum()
    np.testing.assert_allclose(full.u, cut.u, atol=1e-6)


def test_bad_input_is_refused_by_name():
    H, g, G, lo, hi, u_lo, u_hi, elastic, rho = _random(b=2)
    with pytest.raises(ValueError, match="rho"):
        solve_elastic(H, g, G, lo, hi, u_lo, u_hi, elastic, np.zeros_like(rho))
    with pytest.raises(ValueError, match="rho"):
        solve_elastic(H, g, G, lo, hi, u_lo, u_hi, elastic, rho[:, :-1])
    hi2 = hi.copy()
    hi2[:, 0] = 3.0
    with pytest.raises(ValueError, match="upper bound"):
        solve_elastic(H, g, G, lo, hi2, u_lo, u_hi, elastic, rho)
    with pytest.raises(ValueError, match="elastic"):
        CondensedBackend(elastic="simplex")
    with pytest.raises(ValueError, match="bool mask"):  # indices, not a mask
        solve_elastic(H, g, G, lo, hi, u_lo, u_hi, np.nonzero(elastic)[0], rho)
    with pytest.raises(ValueError, match="G must have shape"):
        solve_elastic(H, g, G[:, :, :-1], lo, hi, u_lo, u_hi, elastic, rho)


def test_contradictory_hard_rows_are_not_reported_converged():
    H, g, G, lo, hi, u_lo, u_hi, elastic, rho = _random(b=2, seed=2)
    k = len(elastic) - 1  # a hard row asking for G u >= 1e3 within the unit box
    lo[:, k], hi[:, k] = 1e3, BIG
    sol = solve_elastic(H, g, G, lo, hi, u_lo, u_hi, elastic, rho, IPMSettings(max_iter=40))
    assert not sol.converged.any()


@pytest.mark.parametrize("safety", ["continuous", "samples"])
def test_the_backend_answers_the_qps_that_need_slack_as_the_sparse_reference(safety):
    cfg, st, datas = _problems(n=6, trust=0.01, safety=safety)
    r0 = st.rows_regions.start
    for j, d in enumerate(datas):
        d.l[r0 + j] = 5.0  # 5 m more than a small step gives: no slack-free step
        if st.swept:  # an interval's start at p_0: a row no input moves, met or not
            d.l[st.rows_region_starts.start + j % 3] = 0.3 * (j % 2) - 0.1
    be = make_backend("condensed_ipm")
    res = be.solve_batch(st, datas)
    assert be.elastic_solves == 6 and be.fallbacks == 0
    for r, d in zip(res, datas, strict=True):
        assert r.status is QPStatus.SOLVED and r.raw_status == "ipm: solved"
        ref = PIQPBackend().solve(st, d)
        P, q, A, lo, hi = dense(st, d)
        f = 0.5 * r.x @ P @ r.x + q @ r.x
        f_ref = 0.5 * ref.x @ P @ ref.x + q @ ref.x
        assert f <= f_ref + 1e-6 * abs(f_ref)  # as good as the reference, or better
        np.testing.assert_allclose(r.x, ref.x, atol=1e-4)
        assert r.x[st.n_x + st.n_u :].max() > 1.0  # the slack is used
        # a point of the sparse QP meeting its KKT stationarity with the expanded duals
        Az = A @ r.x
        assert np.all(Az >= lo - 1e-7) and np.all(Az <= hi + 1e-7)
        scale = max(1.0, np.abs(r.y).max())
        np.testing.assert_allclose(P @ r.x + q + A.T @ r.y, 0.0, atol=1e-5 * scale)
        # and its multipliers (the SQP reads them): the reference's, row by row
        np.testing.assert_allclose(r.y, ref.y, atol=1e-4 * scale)
