"""The values of QPs around nominal trajectories (the layout: :mod:`.layout`).

:func:`assemble_batch` builds the values of b QPs of one structure in one vectorised
pass (the lock-step driver hands it every problem of a round that shares a pattern);
:func:`assemble` is its b = 1 case.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.compile import cached
from cpjax.planning import objective
from cpjax.planning.config import MPCConfig
from cpjax.planning.geometry import closest_of_ends, interval_ends
from cpjax.planning.qp.layout import QPStructure

INF = np.inf

#: m: where the nominal lies beyond the workspace box, the box is widened to it plus this
#: (the nominal is a float32 rollout: the QP's linearised point differs by ~1e-6 m)
BOX_CUSHION = 1e-3

#: the smallest weight of a swept interval's two slack prices (ρ·max(s*, floor),
#: ρ·max(1 − s*, floor)): a row whose end is not the closest point stays priced
SLACK_PRICE_FLOOR = 0.05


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
    const: float = 0.0  # the model's constant beyond ½ zᵀPz + qᵀz (from the blocks)


@dataclasses.dataclass(frozen=True)
class QPInputs:
    """What one QP is built from (the arguments of :func:`assemble`), with the optional
    curvature ``blocks`` f64[M, 6, 6] of ½ (z − z̄)ᵀ B (z − z̄) around the nominal."""

    x0: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    Y: np.ndarray
    present: np.ndarray
    radius: np.ndarray
    goal: np.ndarray
    trust: float
    blocks: np.ndarray | None = None
    Y0: np.ndarray | None = None  # f64[N, 2] agents' observed positions (NaN: unknown)


@cached("planning.qp.assemble.goal_polygon", maxsize=16)
def goal_polygon(sides: int) -> tuple[np.ndarray, float]:
    """Outward normals f64[G, 2] (read-only, cached) and the apothem factor cos(π/G) of
    the inscribed G-gon."""
    ang = (np.arange(sides) + 0.5) * 2 * np.pi / sides
    normals = np.stack([np.cos(ang), np.sin(ang)], -1)
    normals.flags.writeable = False
    return normals, float(np.cos(np.pi / sides))


def first_interval_normal(n: np.ndarray, D0: np.ndarray, r0: np.ndarray) -> np.ndarray:
    """The normals f64[..., 2] of the first interval, whose start D0 f[..., 2] (robot −
    agent now) is data: where the nominal's normal n leaves D0 short of r0 (nᵀD0 < r0),
    it is rotated towards D0/‖D0‖ just far enough that nᵀD0 = r0, so the interval's
    start row holds and its end row asks for a reachable half-plane; where ‖D0‖ < r0
    (a collision now, no plan keeps out) it is D0/‖D0‖."""
    d = np.linalg.norm(D0, axis=-1)
    u0 = D0 / np.maximum(d, 1e-12)[..., None]
    short = np.sum(n * D0, axis=-1) < r0
    phi = np.arccos(np.clip(r0 / np.maximum(d, 1e-12), -1.0, 1.0))  # angle from u0
    side = np.sign(u0[..., 0] * n[..., 1] - u0[..., 1] * n[..., 0])  # n's side of u0
    side = np.where(side == 0, 1.0, side)
    ang = np.arctan2(u0[..., 1], u0[..., 0]) + side * phi
    rotated = np.stack([np.cos(ang), np.sin(ang)], -1)
    out = np.where((short & (d > 1e-12))[..., None], rotated, n)
    return out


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
    blocks: np.ndarray | None = None,
) -> QPData:
    """The QP values around the nominal trajectory (no observed agent positions: with a
    swept structure the first interval is kept at its end; pass :class:`QPInputs` with
    ``Y0`` to :func:`assemble_batch` for the whole interval).

    Args:
      x0: f64[4] current state x_t. A, B, c: the linearisation along the nominal,
        f64[M, 4, 4], [M, 4, 2], [M, 4]. xs_nom: f64[M+1, 4] nominal states (x0 first);
        us_nom: f64[M, 2].
      Y: f64[n_r, N, 2] predicted agent positions Ŷ_{t+k|t}; present: bool[n_r, N].
      radius: f64[n_r] region radius ε + L·C_{t+k|t} (finite).
      goal: f64[2]. trust: trust-region radius (fraction of the input bounds).
      blocks: optional curvature f64[M, 6, 6] over (x_k, u_k) (see :class:`QPInputs`).
    """
    inputs = QPInputs(x0, A, B, c, xs_nom, us_nom, Y, present, radius, goal, trust, blocks)
    return assemble_batch(cfg, st, [inputs])[0]


def assemble_batch(cfg: MPCConfig, st: QPStructure, inputs: list[QPInputs]) -> list[QPData]:
    """The values of b QPs of structure ``st`` in one vectorised pass (see
    :func:`assemble` for the fields); the QPData are views into shared [b, ·] arrays."""

    def stack(name):
        return np.stack([np.asarray(getattr(i, name), np.float64) for i in inputs])

    N = st.N
    Y0 = np.stack(
        [np.full((N, 2), np.nan) if i.Y0 is None else np.asarray(i.Y0, np.float64) for i in inputs]
    )
    curved = {k: i.blocks for k, i in enumerate(inputs) if i.blocks is not None}
    blocks = None
    if curved:
        blocks = np.zeros((len(inputs), st.M, 6, 6))
        blocks[list(curved)] = np.stack(list(curved.values()))
    arrays = assemble_arrays(
        cfg,
        st,
        stack("x0"),
        stack("A"),
        stack("B"),
        stack("c"),
        stack("xs"),
        stack("us"),
        stack("Y"),
        np.stack([np.asarray(i.present, bool) for i in inputs]),
        stack("radius"),
        stack("goal"),
        np.array([float(i.trust) for i in inputs]),
        blocks,
        np.array([i.blocks is not None for i in inputs]),
        Y0,
    )
    return qp_datas(arrays, [i.blocks for i in inputs])


def qp_datas(arrays: dict, blocks: list) -> list[QPData]:
    """One :class:`QPData` per row of :func:`assemble_arrays`' output (views), with each
    QP's own curvature blocks (None where it has none)."""
    P, q, A_vals, lo, hi, const = (arrays[k] for k in ("P_diag", "q", "A_vals", "l", "u", "const"))
    return [
        QPData(P[k], q[k], A_vals[k], lo[k], hi[k], blocks[k], float(const[k]))
        for k in range(len(P))
    ]


def assemble_arrays(
    cfg: MPCConfig,
    st: QPStructure,
    x0: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    c: np.ndarray,
    xs: np.ndarray,
    us: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    radius: np.ndarray,
    goal: np.ndarray,
    trust: np.ndarray,
    blocks: np.ndarray | None,
    have: np.ndarray,
    Y0: np.ndarray,
) -> dict:
    """The values of b QPs of structure ``st`` from stacked inputs (the fields of
    :class:`QPInputs` with a leading batch axis; ``blocks`` f64[b, M, 6, 6] used where
    ``have``, Y0 NaN where unknown), as stacked arrays f64[b, ·]: ``P_diag``, ``q``,
    ``A_vals``, ``l``, ``u``, ``const``, with ``blocks`` and ``have`` passed through."""
    b = len(x0)
    M, N, n_r = st.M, st.N, st.n_r
    n = st.n
    # cost: J's quadratic form (objective.py), the SQP's proximal term, the slack price
    P, q = objective.qp_cost_terms(cfg, st, us, goal)
    # A values in the pattern's order
    p_nom = xs[:, 1 : n_r + 1, :2]  # [b, n_r, 2]
    if st.swept:
        # each interval [k-1, k] is kept by two rows sharing the normal n* of the
        # nominal's closest point (geometry.closest_of_ends): nᵀ(p_k − Ŷ_k) >= r_k and
        # nᵀ(p_{k-1} − Ŷ_{k-1}) >= r_{k-1}, p_0 = x0 moved to the bound
        D0, D1, r0, r1, known = interval_ends(xs[:, :n_r, :2], p_nom, Y, radius, cfg.eps, Y0)
        s_star, _, diff = closest_of_ends(D0, D1, r0, r1, known)
        Yp = xs[:, :n_r, None, :2] - D0  # the predictions at the intervals' starts
    else:
        diff = p_nom[:, :, None, :] - Y  # [b, n_r, N, 2]
    dist = np.linalg.norm(diff, axis=-1)
    far = dist > 1e-9
    normal = np.where(far[..., None], diff / np.maximum(dist, 1e-9)[..., None], [1.0, 0.0])
    if st.swept:
        rot = first_interval_normal(normal[:, 0], D0[:, 0], r0[:, 0])
        normal[:, 0] = np.where(known[:, 0, :, None], rot, normal[:, 0])
    normals, apothem = goal_polygon(cfg.goal_sides)
    vals = [
        np.ones((b, 4 * M)),
        (-A[:, 1:]).reshape(b, -1),
        (-B).reshape(b, -1),
        normal[..., 0].reshape(b, -1),
        normal[..., 1].reshape(b, -1),
    ]
    if st.slack:
        vals.append(np.ones((b, n_r * N)))
    if st.swept:  # the intervals' starts: p_{k-1}, k >= 2, and their slacks
        vals += [normal[:, 1:, :, 0].reshape(b, -1), normal[:, 1:, :, 1].reshape(b, -1)]
        if st.slack:
            vals.append(np.ones((b, n_r * N)))
            # the two slacks of an interval are priced ρ·s* (end) and ρ·(1 − s*) (start):
            # at the nominal both rows miss by the interval's violation −f(s*), so the
            # price is ρ·(violation), and moving p_k (p_{k-1}) changes it at s* (1 − s*)
            # times the rate, Danskin's gradient of min_s f; a floor keeps both rows hard
            # in practice where one end is the closest point
            # (times the step's weight, objective.region_weights: ones at one price)
            w_k = objective.region_weights(cfg, n_r)[None, :, None]
            w_end = (np.maximum(s_star, SLACK_PRICE_FLOOR) * w_k).reshape(b, -1)
            w_start = (np.maximum(1.0 - s_star, SLACK_PRICE_FLOOR) * w_k).reshape(b, -1)
            sl = st.n_x + st.n_u
            q[:, sl : sl + n_r * N] = cfg.rho * w_end
            q[:, sl + n_r * N : sl + 2 * n_r * N] = cfg.rho * w_start
    if st.goal_rows:
        vals += [np.broadcast_to(normals[:, 0], (b, st.goal_rows))]
        vals += [np.broadcast_to(normals[:, 1], (b, st.goal_rows))]
    vals.append(np.ones((b, n)))
    A_vals = np.concatenate(vals, axis=1)
    # bounds of the rows
    lo = np.full((b, st.m), -INF)
    hi = np.full((b, st.m), INF)
    dyn = c.copy()
    dyn[:, 0] += np.einsum("bij,bj->bi", A[:, 0], x0)
    lo[:, st.rows_dynamics] = hi[:, st.rows_dynamics] = dyn.reshape(b, -1)
    rhs = radius[:, :, None] + np.sum(normal * Y, axis=-1)  # [b, n_r, N]
    if st.swept:
        R = st.rows_regions.start + n_r * N
        lo[:, st.rows_regions.start : R] = np.where(present, rhs, -INF).reshape(b, -1)
        rhs_s = r0 + np.sum(normal * Yp, axis=-1)
        # interval 1 starts at x0 (data): its row is nᵀ(x0 − Y0) >= r_0 − s (no variable)
        rhs_s[:, 0] -= np.einsum("bjd,bd->bj", normal[:, 0], x0[:, :2])
        lo[:, st.rows_region_starts] = np.where(present & known, rhs_s, -INF).reshape(b, -1)
    else:
        lo[:, st.rows_regions] = np.where(present, rhs, -INF).reshape(b, -1)
    if st.goal_rows:
        hi[:, st.rows_goal] = goal @ normals.T + cfg.r_goal * apothem
    scale = cfg.input_scale
    u_c = np.clip(us, -scale, scale)  # a QP solution may overshoot a bound by ~1e-7
    du = trust[:, None, None] * scale
    bounds = st.rows_bounds
    x_lo = np.tile([cfg.box[0], cfg.box[2], -INF, cfg.v_min], M)
    x_hi = np.tile([cfg.box[1], cfg.box[3], INF, cfg.v_max], M)
    # the workspace box reaches out to the nominal's positions where they lie beyond it:
    # p_1 = p_0 + Δ v_0 (cos θ_0, sin θ_0) is fixed by the state now, so a robot that
    # leaves the box (by a linearisation error, a fallback step) made every QP
    # infeasible for the rest of its run. The nominal (δu = 0, inside the trust region)
    # then stays feasible, and no iterate goes farther out than the one before.
    p_all = xs[:, 1 : M + 1, :2]  # [b, M, 2]
    box_lo, box_hi = np.array(cfg.box[0::2]), np.array(cfg.box[1::2])  # (x, y) each
    if np.any((p_all < box_lo) | (p_all > box_hi)):
        lo3, hi3 = np.tile(x_lo.reshape(M, 4), (b, 1, 1)), np.tile(x_hi.reshape(M, 4), (b, 1, 1))
        lo3[..., :2] = np.minimum(lo3[..., :2], p_all - BOX_CUSHION)
        hi3[..., :2] = np.maximum(hi3[..., :2], p_all + BOX_CUSHION)
        x_lo, x_hi = lo3.reshape(b, -1), hi3.reshape(b, -1)
    nx, nu = st.n_x, st.n_u
    lo[:, bounds.start : bounds.start + nx] = x_lo
    hi[:, bounds.start : bounds.start + nx] = x_hi
    lo[:, bounds.start + nx : bounds.start + nx + nu] = np.maximum(-scale, u_c - du).reshape(b, -1)
    hi[:, bounds.start + nx : bounds.start + nx + nu] = np.minimum(scale, u_c + du).reshape(b, -1)
    lo[:, bounds.start + nx + nu :] = 0.0
    # curvature blocks: ½ (z − z̄)ᵀ B (z − z̄) adds −B z̄ to q and ½ z̄ᵀ B z̄ to the constant
    const = np.zeros(b)
    curved = np.nonzero(have)[0]
    if len(curved):
        assert blocks is not None, "curvature blocks flagged in `have` but none given"
        blk = blocks[curved]  # [k, M, 6, 6]
        zbar = np.concatenate([xs[curved, :-1], us[curved]], axis=2)  # (x_k, u_k) [k, M, 6]
        Bz = np.einsum("bkij,bkj->bki", blk, zbar)
        rows = curved[:, None]
        idx = st.stage_index
        q[rows, idx[:, 4:].ravel()] -= Bz[:, :, 4:].reshape(len(curved), -1)
        q[rows, idx[1:, :4].ravel()] -= Bz[:, 1:, :4].reshape(len(curved), -1)
        const[curved] = 0.5 * np.sum(zbar * Bz, axis=(1, 2))
    return dict(P_diag=P, q=q, A_vals=A_vals, l=lo, u=hi, const=const, blocks=blocks, have=have)


def dense(st: QPStructure, data: QPData) -> tuple[np.ndarray, ...]:
    """(P, q, A, l, u) as dense arrays (P symmetric), for tests and other solvers."""
    A = np.zeros((st.m, st.n))
    r, c = st.coo
    np.add.at(A, (r, c), data.A_vals)
    Pu = st.P_csc(data).toarray()
    P = Pu + Pu.T - np.diag(np.diag(Pu))
    return P, data.q, A, data.l, data.u
