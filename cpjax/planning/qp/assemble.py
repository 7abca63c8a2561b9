"""The values of one QP around a nominal trajectory (the layout: :mod:`.layout`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.planning import objective
from cpjax.planning.config import MPCConfig
from cpjax.planning.qp.layout import QPStructure

INF = np.inf


@dataclasses.dataclass
class QPData:
    """Values of one QP: P's diagonal, q, A's COO values (pattern order), l, u, and
    optional per-stage Hessian blocks ``P_blocks`` f64[M, 6, 6] over (x_k, u_k) (the
    Lagrangian curvature of the dynamics; for k = 0 only the u part counts, x_0 is data).
    """

    P_diag: np.ndarray
    q: np.ndarray
    A_vals: np.ndarray
    l: np.ndarray
    u: np.ndarray
    P_blocks: np.ndarray | None = None


def goal_polygon(sides: int) -> tuple[np.ndarray, float]:
    """Outward normals f64[G, 2] and the apothem factor cos(π/G) of the inscribed G-gon."""
    ang = (np.arange(sides) + 0.5) * 2 * np.pi / sides
    return np.stack([np.cos(ang), np.sin(ang)], -1), float(np.cos(np.pi / sides))


def assemble(
    cfg: MPCConfig,
    st: QPStructure,
    x0: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    c: np.ndarray,
    xs_nom: np.ndarray,
    us_nom: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    radius: np.ndarray,
    goal: np.ndarray,
    trust: float,
) -> QPData:
    """The QP values around the nominal trajectory.

    Args:
      x0: f64[4] current state x_t. A, B, c: the linearisation along the nominal,
        f64[M, 4, 4], [M, 4, 2], [M, 4]. xs_nom: f64[M+1, 4] nominal states (x0 first);
        us_nom: f64[M, 2].
      Y: f64[n_r, N, 2] predicted agent positions Ŷ_{t+k|t}; present: bool[n_r, N].
      radius: f64[n_r] region radius ε + L·C_{t+k|t} (finite).
      goal: f64[2]. trust: trust-region radius (fraction of the input bounds).
    """
    M, N, n_r = st.M, st.N, st.n_r
    n = st.n
    # cost: J's quadratic form (objective.py), the SQP's proximal term, the slack price
    P, q = objective.qp_cost_terms(cfg, st, us_nom, goal)
    # A values in the pattern's order
    vals = [np.ones(4 * M), (-A[1:]).ravel(), (-B).ravel()]
    p_nom = xs_nom[1 : n_r + 1, :2]  # [n_r, 2]
    diff = p_nom[:, None, :] - Y  # [n_r, N, 2]
    dist = np.linalg.norm(diff, axis=-1)
    normal = np.where(dist[..., None] > 1e-9, diff / np.maximum(dist, 1e-9)[..., None], 0.0)
    normal = np.where((dist > 1e-9)[..., None], normal, np.array([1.0, 0.0]))
    vals += [normal[..., 0].ravel(), normal[..., 1].ravel()]
    if st.slack:
        vals.append(np.ones(n_r * N))
    normals, apothem = goal_polygon(cfg.goal_sides)
    if st.goal_rows:
        vals += [normals[:, 0], normals[:, 1]]
    vals.append(np.ones(n))
    A_vals = np.concatenate(vals)
    # bounds of the rows
    m = st.m
    lo = np.full(m, -INF)
    hi = np.full(m, INF)
    dyn = c.copy()
    dyn[0] = dyn[0] + A[0] @ x0
    lo[st.rows_dynamics] = hi[st.rows_dynamics] = dyn.ravel()
    rhs = radius[:, None] + np.sum(normal * Y, axis=-1)  # [n_r, N]
    lo[st.rows_regions] = np.where(present, rhs, -INF).ravel()
    if st.goal_rows:
        hi[st.rows_goal] = normals @ goal + cfg.r_goal * apothem
    xlo = np.tile([cfg.box[0], cfg.box[2], -INF, cfg.v_min], M)
    xhi = np.tile([cfg.box[1], cfg.box[3], INF, cfg.v_max], M)
    scale = cfg.input_scale
    u_c = np.clip(us_nom, -scale, scale)  # a QP solution may overshoot a bound by ~1e-7
    ulo = np.maximum(-scale, u_c - trust * scale).ravel()
    uhi = np.minimum(scale, u_c + trust * scale).ravel()
    lo[st.rows_bounds] = np.concatenate([xlo, ulo, np.zeros(st.n_s)])
    hi[st.rows_bounds] = np.concatenate([xhi, uhi, np.full(st.n_s, INF)])
    return QPData(P, q, A_vals, lo, hi)


def dense(st: QPStructure, data: QPData) -> tuple[np.ndarray, ...]:
    """(P, q, A, l, u) as dense arrays (P symmetric), for tests and other solvers."""
    A = np.zeros((st.m, st.n))
    r, c = st.coo
    np.add.at(A, (r, c), data.A_vals)
    Pu = st.P_csc(data).toarray()
    P = Pu + Pu.T - np.diag(np.diag(Pu))
    return P, data.q, A, data.l, data.u
