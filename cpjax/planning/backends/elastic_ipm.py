"""A batched primal-dual interior point for the condensed *elastic* QP.

The condensed backend's hard QP (:mod:`cpjax.planning.qp.condense`) drops the region
rows' L1 slacks. Where the hard QP has no answer that is the elastic QP's too (the
regions cannot all be kept), the elastic QP over the inputs u f64[n] and one slack per
region row,

    min ½ uᵀ H u + gᵀ u + Σ_r ρ_r s_r
    s.t. G_e u + s ≥ lo_e,  s ≥ 0          (the region rows, "elastic")
         lo_h ≤ G_h u ≤ hi_h              (goal and state bounds, hard)
         u_lo ≤ u ≤ u_hi,

is solved here for a whole batch at once, in numpy: Mehrotra's predictor-corrector on
every QP of the batch in lock-step (no Python per QP). Each slack appears in one region
row and its own bound, so it is eliminated from the Newton system in closed form: the
system is the n × n matrix H + G_eᵀ E G_e + C_hᵀ D_h C_h with E = D_1 D_2 / (D_1 + D_2)
(D_1, D_2 the scalings of a region row and of its slack's bound), one batched inverse
(LU) per iteration for its two right-hand sides (n = 2M, 24 for the crowds' 12-step
horizon).

Rows without a bound (±:data:`~cpjax.planning.qp.condense.BIG`, e.g. the region rows of
absent agents) are kept as zero rows that are always met, so every QP of a batch has
the same shapes. A QP that has not met the tolerances in ``max_iter`` iterations is
reported as not converged (the backend hands it to the sparse reference).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.planning.qp.condense import BIG


@dataclasses.dataclass(frozen=True)
class IPMSettings:
    """Tolerances, relative to (1 + the largest term each residual sums), as OSQP's
    relative criteria: ``tol`` the primal residual and the total complementarity (the
    latter relative to 1 + |objective|), ``dual_tol`` the dual residual (with the
    crowds' prices ρ = 10⁴ and goal weights its Newton systems reach their floor near
    1e-7; PIQP, the reference, stops at eps_rel = 1e-7)."""

    tol: float = 1e-8
    dual_tol: float = 1e-6
    max_iter: int = 50
    #: a QP whose worst relative residual has not halved in this many iterations has
    #: stalled (its Newton systems are too ill-conditioned to go on): it stops, reported
    #: as not converged, and the batch does not wait for it
    stall: int = 6
    step: float = 0.995  # fraction of the step to the boundary


@dataclasses.dataclass(frozen=True)
class ElasticSolution:
    """b solutions: u f64[b, n]; s f64[b, m_e] the region rows' slacks, max(0, lo − G u);
    y_g f64[b, m_g] the rows' multipliers and y_u f64[b, n] the input bounds' (the
    backends' convention y = y_upper − y_lower, so a region row's is −λ ∈ [−ρ, 0]);
    ``converged`` bool[b]; ``iterations`` int[b]."""

    u: np.ndarray
    s: np.ndarray
    y_g: np.ndarray
    y_u: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray


def _bounded(d: np.ndarray) -> np.ndarray:
    return np.abs(d) < 0.5 * BIG


def solve_elastic(
    H: np.ndarray,
    g: np.ndarray,
    G: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    u_lo: np.ndarray,
    u_hi: np.ndarray,
    elastic: np.ndarray,
    rho: np.ndarray,
    settings: IPMSettings = IPMSettings(),
) -> ElasticSolution:
    """The elastic QPs of the module docstring, batched.

    H f64[b, n, n] (positive definite), g f64[b, n]; G f64[b, m_g, n] with lo, hi
    f64[b, m_g] (±BIG: none); u_lo, u_hi f64[b, n]; ``elastic`` bool[m_g] the rows that
    carry a slack (lower bound only: hi must be +BIG there); rho f64[b, m_e] their prices
    (> 0), in the order of the elastic rows.
    """
    H, g, G, lo, hi, u_lo, u_hi, rho = (
        np.asarray(a, np.float64) for a in (H, g, G, lo, hi, u_lo, u_hi, rho)
    )
    if g.ndim != 2:
        raise ValueError(f"g must be f64[b, n]; got shape {g.shape}")
    b, n = g.shape
    m_g = G.shape[1] if G.ndim == 3 else -1
    for name, a, shape in (
        ("H", H, (b, n, n)), ("G", G, (b, m_g, n)), ("lo", lo, (b, m_g)),
        ("hi", hi, (b, m_g)), ("u_lo", u_lo, (b, n)), ("u_hi", u_hi, (b, n)),
    ):  # fmt: skip
        if a.shape != shape:
            raise ValueError(
                f"{name} must have shape {shape} (b, m_g, n from g and G); got {a.shape}"
            )
    el = np.asarray(elastic)
    if el.dtype != bool or el.shape != (m_g,):
        raise ValueError(
            f"elastic must be a bool mask of G's {m_g} rows; got {el.dtype} of shape {el.shape}"
        )
    if np.any(_bounded(hi[:, el])):
        raise ValueError("an elastic row must have no upper bound (hi = +BIG)")
    if rho.shape != (b, int(el.sum())) or np.any(rho <= 0):
        raise ValueError(f"rho must be positive of shape {(b, int(el.sum()))}; got {rho.shape}")
    Ge = G[:, el]
    lo_e = lo[:, el]
    on_e = _bounded(lo_e)
    Ge = np.where(on_e[..., None], Ge, 0.0)
    lo_e = np.where(on_e, lo_e, -1.0)
    # the hard rows as C_h u ≥ d_h: lower sides, upper sides, the input bounds
    Gh = G[:, ~el]
    eye = np.broadcast_to(np.eye(n), (b, n, n))
    C = np.concatenate([Gh, -Gh, eye, -eye], axis=1)
    d = np.concatenate([lo[:, ~el], -hi[:, ~el], u_lo, -u_hi], axis=1)
    on_h = _bounded(d)
    C = np.where(on_h[..., None], C, 0.0)
    d = np.where(on_h, d, -1.0)
    Ct = np.swapaxes(C, 1, 2)
    Get = np.swapaxes(Ge, 1, 2)

    # the start: the middle of the input bounds, every row met with a margin of 1
    mid = np.where(_bounded(u_lo) & _bounded(u_hi), 0.5 * (u_lo + u_hi), np.clip(0.0, u_lo, u_hi))
    u = mid.copy()
    s = np.maximum(lo_e - _mv(Ge, u), 0.0) + 1.0
    w1 = _mv(Ge, u) + s - lo_e
    w3 = np.maximum(_mv(C, u) - d, 1.0)
    l1 = 0.5 * rho
    l2 = rho - l1
    l3 = np.ones_like(w3)
    m_all = 2 * lo_e.shape[1] + d.shape[1]

    done = np.zeros(b, bool)
    stalled = np.zeros(b, bool)
    best = np.full(b, np.inf)
    since = np.zeros(b, np.int64)
    iters = np.zeros(b, np.int64)
    tol, dual_tol = settings.tol, settings.dual_tol
    for _ in range(settings.max_iter):
        Hu, Gu, Cu, Gl, Cl = _mv(H, u), _mv(Ge, u), _mv(C, u), _mv(Get, l1), _mv(Ct, l3)
        r_du = Hu + g - Gl - Cl
        r_ds = rho - l1 - l2
        r_p1 = Gu + s - lo_e - w1
        r_p3 = Cu - d - w3
        gap = np.sum(w1 * l1, 1) + np.sum(s * l2, 1) + np.sum(w3 * l3, 1)
        obj = 0.5 * np.sum(u * Hu, 1) + np.sum(g * u, 1) + np.sum(rho * s, 1)
        # OSQP's criteria: residuals relative to the largest term they sum
        scale_p = 1.0 + _absmax(np.concatenate([Gu, lo_e, s, Cu, d], 1))
        # the inputs' stationarity and the slacks' apart: ρ ≈ 1e4 would loosen the former
        scale_u = 1.0 + _absmax(np.concatenate([Hu, g, Gl, Cl], 1))
        scale_s = 1.0 + _absmax(np.concatenate([rho, l1], 1))
        pres = np.maximum(_absmax(r_p1), _absmax(r_p3))
        dres = np.maximum(_absmax(r_du) / scale_u, _absmax(r_ds) / scale_s)
        worst = np.maximum(
            np.maximum(pres / scale_p, gap / (1 + np.abs(obj))), dres * (tol / dual_tol)
        )  # in units of tol
        done |= worst <= tol
        better = worst < 0.5 * best
        best = np.where(better, worst, best)
        since = np.where(better, 0, since + 1)
        stalled |= ~done & (since >= settings.stall)
        if (done | stalled).all():
            break
        iters += ~(done | stalled)
        D1, D2, D3 = l1 / w1, l2 / s, l3 / w3
        E = D1 * D2 / (D1 + D2)  # a region row and its slack's bound, the slack eliminated
        K = H + Get @ (E[..., None] * Ge) + Ct @ (D3[..., None] * C)
        K += 1e-13 * (1.0 + np.abs(K).max(axis=(1, 2)))[:, None, None] * np.eye(n)
        Kinv = np.linalg.inv(K)  # batched LU; two right-hand sides per iteration

        nt = _Newton(Ge, Get, C, Ct, w1, s, w3, D1, D2, D3, K, Kinv, r_p1, r_p3, r_ds, r_du)
        aff = nt.direction(-w1 * l1, -s * l2, -w3 * l3)
        _, ds_a, dl1_a, dl2_a, dw1_a, dw3_a, dl3_a = aff
        ap = _step_to_boundary((w1, dw1_a), (s, ds_a), (w3, dw3_a))
        ad = _step_to_boundary((l1, dl1_a), (l2, dl2_a), (l3, dl3_a))
        gap_aff = (
            np.sum((w1 + ap[:, None] * dw1_a) * (l1 + ad[:, None] * dl1_a), 1)
            + np.sum((s + ap[:, None] * ds_a) * (l2 + ad[:, None] * dl2_a), 1)
            + np.sum((w3 + ap[:, None] * dw3_a) * (l3 + ad[:, None] * dl3_a), 1)
        ) / m_all
        mu = gap / m_all
        sigma = np.clip(gap_aff / np.maximum(mu, 1e-300), 0.0, 1.0) ** 3
        sm = (sigma * mu)[:, None]
        du, ds, dl1, dl2, dw1, dw3, dl3 = nt.direction(
            -w1 * l1 + sm - dw1_a * dl1_a,
            -s * l2 + sm - ds_a * dl2_a,
            -w3 * l3 + sm - dw3_a * dl3_a,
        )
        ap = settings.step * _step_to_boundary((w1, dw1), (s, ds), (w3, dw3))
        ad = settings.step * _step_to_boundary((l1, dl1), (l2, dl2), (l3, dl3))
        ap = np.where(done | stalled, 0.0, ap)[:, None]
        ad = np.where(done | stalled, 0.0, ad)[:, None]
        u = u + ap * du
        s, w1, w3 = s + ap * ds, w1 + ap * dw1, w3 + ap * dw3
        l1, l2, l3 = l1 + ad * dl1, l2 + ad * dl2, l3 + ad * dl3

    # the answer in the backends' convention; the slacks exactly max(0, lo − G u)
    m_g = G.shape[1]
    m_h = m_g - lo_e.shape[1]
    y_g = np.zeros((b, m_g))
    y_g[:, el] = -np.where(on_e, np.clip(l1, 0.0, rho), 0.0)
    l3 = np.where(on_h, l3, 0.0)
    y_g[:, ~el] = l3[:, m_h : 2 * m_h] - l3[:, :m_h]
    y_u = l3[:, 2 * m_h + n :] - l3[:, 2 * m_h : 2 * m_h + n]
    s_exact = np.where(on_e, np.maximum(lo_e - _mv(Ge, u), 0.0), 0.0)
    return ElasticSolution(u, s_exact, y_g, y_u, done, iters)


@dataclasses.dataclass(frozen=True)
class _Newton:
    """One iteration's Newton system (the slacks eliminated): its directions for any
    complementarity right-hand sides rc1, rc2, rc3 (region rows, slack bounds, hard
    rows)."""

    Ge: np.ndarray
    Get: np.ndarray
    C: np.ndarray
    Ct: np.ndarray
    w1: np.ndarray
    s: np.ndarray
    w3: np.ndarray
    D1: np.ndarray
    D2: np.ndarray
    D3: np.ndarray
    K: np.ndarray
    Kinv: np.ndarray
    r_p1: np.ndarray
    r_p3: np.ndarray
    r_ds: np.ndarray
    r_du: np.ndarray

    def direction(self, rc1: np.ndarray, rc2: np.ndarray, rc3: np.ndarray) -> tuple:
        """(du, ds, dl1, dl2, dw1, dw3, dl3)."""
        D1, D2, D3 = self.D1, self.D2, self.D3
        b1 = rc1 / self.w1 - D1 * self.r_p1
        a = b1 + rc2 / self.s - self.r_ds
        rhs = (
            -self.r_du
            + _mv(self.Get, b1 - D1 * a / (D1 + D2))
            + _mv(self.Ct, rc3 / self.w3 - D3 * self.r_p3)
        )
        du = _mv(self.Kinv, rhs)
        du += _mv(self.Kinv, rhs - _mv(self.K, du))  # one step of iterative refinement
        Gdu = _mv(self.Ge, du)
        ds = (a - D1 * Gdu) / (D1 + D2)
        # the slack's equation dl1 + dl2 = r_ds exactly: the multiplier of the larger
        # scaling is the difference (its own formula would cancel catastrophically)
        dl1 = b1 - D1 * Gdu - D1 * ds
        dl2 = rc2 / self.s - D2 * ds
        big1 = D1 > D2
        dl1 = np.where(big1, self.r_ds - dl2, dl1)
        dl2 = np.where(big1, dl2, self.r_ds - dl1)
        dw1 = self.r_p1 + Gdu + ds
        dw3 = self.r_p3 + _mv(self.C, du)
        dl3 = rc3 / self.w3 - D3 * dw3
        return du, ds, dl1, dl2, dw1, dw3, dl3


def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product f64[b, m]."""
    return (A @ x[..., None])[..., 0]


def _absmax(a: np.ndarray) -> np.ndarray:
    return np.max(np.abs(a), axis=1, initial=0.0)


def _step_to_boundary(*pairs: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """f64[b]: the largest α ≤ 1 keeping every v + α dv ≥ 0."""
    alpha = np.ones(pairs[0][0].shape[0])
    for v, dv in pairs:
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(dv < 0, -v / dv, np.inf)
        alpha = np.minimum(alpha, np.min(ratio, axis=1, initial=np.inf))
    return alpha
