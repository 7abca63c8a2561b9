"""The condensed QP: the sparse QP of :mod:`.layout` with the states eliminated.

The dynamics rows x_{k+1} = A_k x_k + B_k u_k + d_k (x_0 data, d_0 holding A_0 x_0) give
every state as an affine function of the inputs, X = S u + w (S f64[b, M, 4, 2M] block
lower-triangular). Substituted into the sparse QP's cost and rows, the *hard* QP over
the inputs alone is

    min ½ uᵀ H u + gᵀ u   s.t.   lo ≤ G u ≤ hi  (regions, goal, state bounds),
                                 u_lo ≤ u ≤ u_hi  (input bounds ∩ trust region),

n = 2M variables against 4M + 2M + slacks in the sparse form. The region rows' L1
slacks are not variables here: a solution whose region multipliers stay within their
slack prices is, with zero slack, the elastic QP's solution too (the exact-penalty
argument: s = 0 with the slack bound's multiplier ρ_r − λ_r ≥ 0 meets the elastic
KKT conditions), so :mod:`cpjax.planning.backends.condensed` hands the rest (an
infeasible hard QP, a multiplier above its price) to the sparse reference.

:func:`condense` builds the b problems of one structure in one vectorised pass;
:func:`expand` maps a condensed primal-dual solution back to the sparse QP's variables
and rows (states from S u + w, dynamics multipliers from the adjoint recursion of the
sparse KKT conditions), so the SQP reads it as it reads any backend's.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.compile import cached
from cpjax.planning.qp.layout import QPStructure

#: a bound beyond this is no bound (the condensed rows are passed to solvers with finite
#: sentinels in place of ±inf)
BIG = 1e20


@dataclasses.dataclass(frozen=True)
class _Index:
    """Where one structure's sparse entries sit (positions in A's COO values)."""

    A_pos: np.ndarray  # int[M, 4, 4]: −A_k entries (row k = 0 unused: x_0 is data)
    B_pos: np.ndarray  # int[M, 4, 2]: −B_k entries
    ineq_rows: np.ndarray  # int[R]: the sparse rows of regions and goal
    ineq_state: np.ndarray  # int[R]: the state k (1..M) a row reads, 0 for none
    ineq_cx: np.ndarray  # int[R]: position of its coefficient on p_k's x (−1: none)
    ineq_cy: np.ndarray  # int[R]
    ineq_slack: np.ndarray  # int[R]: its slack variable (−1: none)


@cached("planning.qp.condense.index_of", maxsize=128)
def index_of(st: QPStructure) -> _Index:
    """The entry positions of ``st``'s pattern the condensing reads (cached)."""
    r, c = st.coo
    pos = np.arange(len(r))
    M = st.M
    A_pos = np.full((M, 4, 4), -1, np.int64)
    B_pos = np.full((M, 4, 2), -1, np.int64)
    dyn = r < 4 * M
    k_row, d_row = r // 4, r % 4
    on_x = c < st.n_x
    on_u = (c >= st.n_x) & (c < st.n_x + st.n_u)
    k_col = c // 4 + 1  # the state a column belongs to
    sel = dyn & on_x & (k_col == k_row)
    A_pos[k_row[sel], d_row[sel], c[sel] % 4] = pos[sel]
    sel = dyn & on_u
    B_pos[k_row[sel], d_row[sel], (c[sel] - st.n_x) % 2] = pos[sel]
    rows = np.arange(st.rows_regions.start, st.rows_goal.stop)
    R = len(rows)
    state = np.zeros(R, np.int64)
    cx = np.full(R, -1, np.int64)
    cy = np.full(R, -1, np.int64)
    slack = np.full(R, -1, np.int64)
    ineq = (r >= rows[0]) & (r < rows[-1] + 1) if R else np.zeros(len(r), bool)
    for p in pos[ineq]:
        i = r[p] - rows[0]
        if c[p] < st.n_x:
            state[i] = c[p] // 4 + 1
            (cx if c[p] % 4 == 0 else cy)[i] = p
        elif c[p] >= st.n_x + st.n_u:
            slack[i] = c[p]
    return _Index(A_pos, B_pos, rows, state, cx, cy, slack)


@dataclasses.dataclass
class Condensed:
    """b condensed QPs of one structure (see the module docstring).

    H f64[b, n, n], g f64[b, n] (n = 2M); G f64[b, m_g, n] with bounds lo, hi f64[b, m_g]
    (±:data:`BIG` for none); u_lo, u_hi f64[b, n]; ``const`` f64[b] the cost constant;
    S f64[b, M, 4, n] and w f64[b, M, 4] the states' affine map; ``rows_state`` the
    (k, d) of each state-bound row; ``stateless`` f64[b, R] the lower bounds of the
    region rows that read no variable (must be ≤ 0 for the hard QP to be feasible).
    """

    H: np.ndarray
    g: np.ndarray
    G: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    const: np.ndarray
    S: np.ndarray
    w: np.ndarray
    A: np.ndarray  # f64[b, M, 4, 4] the dynamics (A_k, k ≥ 1)
    state_rows: np.ndarray  # int[m_s, 2] (k, d) of the state-bound rows
    ineq_used: np.ndarray  # int[m_i] which region/goal rows are in G (the others read no u)
    stateless_lo: np.ndarray  # f64[b, R − m_i] lower bounds of the rows left out
    data: dict  # the sparse values stacked f64[b, ·]: A_vals, l, u, P_diag, q, blocks

    def take(self, idx: np.ndarray) -> Condensed:
        """The problems ``idx`` (int[k]) of the batch, the structure's fields shared."""
        shared = ("state_rows", "ineq_used")
        fields = {
            f.name: (v if f.name in shared else v[idx])
            for f in dataclasses.fields(self)
            if f.name != "data"
            for v in [getattr(self, f.name)]
        }
        data = {k: (None if v is None else v[idx]) for k, v in self.data.items()}
        return Condensed(**fields, data=data)


def stacked(datas: list) -> dict:
    """The sparse QP values of b QPs stacked f64[b, ·] (``blocks``: f64[b, M, 6, 6], zero
    where a QP has none, with ``have`` bool[b])."""
    out = {k: _stack(datas, k) for k in ("A_vals", "l", "u", "P_diag", "q")}
    blocks = [d.P_blocks for d in datas]
    out["have"] = np.array([bl is not None for bl in blocks])
    if out["have"].any():
        shape = next(bl for bl in blocks if bl is not None).shape
        out["blocks"] = np.stack([np.zeros(shape) if bl is None else bl for bl in blocks])
    else:
        out["blocks"] = None
    return out


def bad_values(sd: dict) -> np.ndarray:
    """bool[b]: the QPs whose values a solver must not see (non-finite costs or matrix
    entries, NaN bounds, l > u), as :func:`~cpjax.planning.backends.base.invalid` finds
    them one at a time."""
    bad = ~np.isfinite(sd["P_diag"]).all(1) | ~np.isfinite(sd["q"]).all(1)
    bad |= ~np.isfinite(sd["A_vals"]).all(1)
    if sd["blocks"] is not None:
        bad |= ~np.isfinite(sd["blocks"]).reshape(len(bad), -1).all(1)
    bad |= np.isnan(sd["l"]).any(1) | np.isnan(sd["u"]).any(1) | (sd["l"] > sd["u"]).any(1)
    return bad


def _stack(datas, name):
    return np.stack([np.asarray(getattr(d, name), np.float64) for d in datas])


def condense(st: QPStructure, datas: list | dict) -> Condensed:
    """The condensed hard QPs of b :class:`~cpjax.planning.qp.assemble.QPData` of one
    structure (or their :func:`stacked` values), in one vectorised pass over the batch."""
    ix = index_of(st)
    M, n = st.M, st.n_u
    sd = datas if isinstance(datas, dict) else stacked(datas)
    vals, lo_all, hi_all, P_diag, q = (sd[k] for k in ("A_vals", "l", "u", "P_diag", "q"))
    b = len(vals)
    A = np.zeros((b, M, 4, 4))
    A[:, 1:] = -vals[:, ix.A_pos[1:]]
    B = -vals[:, ix.B_pos]  # [b, M, 4, 2]
    d = lo_all[:, st.rows_dynamics].reshape(b, M, 4)
    # states X_k = S_k u + w_k, k = 1..M (stored at k − 1)
    S = np.zeros((b, M, 4, n))
    w = np.zeros((b, M, 4))
    S[:, 0, :, 0:2] = B[:, 0]
    w[:, 0] = d[:, 0]
    for k in range(1, M):
        S[:, k] = A[:, k] @ S[:, k - 1]
        S[:, k, :, 2 * k : 2 * k + 2] += B[:, k]
        w[:, k] = (A[:, k] @ w[:, k - 1, :, None])[..., 0] + d[:, k]
    # the cost: per state k the 4x4 Q_k, the x_k-u_k cross terms, per input the 2x2 R_k
    nx = st.n_x
    Px = P_diag[:, :nx].reshape(b, M, 4)
    Pu = P_diag[:, nx : nx + n].reshape(b, M, 2)
    qx = q[:, :nx].reshape(b, M, 4)
    qu = q[:, nx : nx + n]
    Q = np.einsum("bki,ij->bkij", Px, np.eye(4))
    R = np.einsum("bki,ij->bkij", Pu, np.eye(2))
    have = sd["have"]
    cross = np.zeros((b, M, 4, 2))  # at k − 1: the x_k-u_k block of stage k
    if have.any():
        blk = sd["blocks"]
        Q[:, :-1] += blk[:, 1:, :4, :4]  # the block of stage k sits on x_k, k >= 1
        cross[:, :-1] = blk[:, 1:, :4, 4:]
        R += blk[:, :, 4:, 4:]
    Sf = S.reshape(b, 4 * M, n)
    St = np.swapaxes(Sf, 1, 2)  # [b, n, 4M]
    QS = (Q @ S).reshape(b, 4 * M, n)
    Qw = (Q @ w[..., None])[..., 0]  # [b, M, 4]
    g = (St @ (Qw + qx).reshape(b, 4 * M, 1))[..., 0] + qu
    if have.any():
        # x_{k}ᵀ C_k u_k, k = 1..M-1: C_k at x_k's rows and u_k's columns of one [4M, n]
        # matrix; Sᵀ(QS + 2C) symmetrised below is SᵀQS + SᵀC + CᵀS
        Cbig = np.zeros((b, M, 4, M, 2))
        kk = np.arange(M - 1)
        Cbig[:, kk, :, kk + 1, :] = np.moveaxis(cross[:, :-1], 1, 0)
        QS += 2.0 * Cbig.reshape(b, 4 * M, n)
        g[:, 2:] += (np.swapaxes(cross[:, :-1], 2, 3) @ w[:, :-1, :, None]).reshape(b, -1)
    H = St @ QS
    diag = np.einsum("bkikj->bkij", H.reshape(b, M, 2, M, 2))  # a view of H's 2x2 blocks
    diag += R
    H = 0.5 * (H + np.swapaxes(H, 1, 2))
    const = 0.5 * np.sum(w * Qw, axis=(1, 2)) + np.sum(qx * w, axis=(1, 2))
    # rows: regions and goal that read a state, then the finite state bounds
    used = ix.ineq_state > 0
    k_i = ix.ineq_state[used] - 1
    cx = np.where(ix.ineq_cx[used] >= 0, vals[:, np.maximum(ix.ineq_cx[used], 0)], 0.0)
    cy = np.where(ix.ineq_cy[used] >= 0, vals[:, np.maximum(ix.ineq_cy[used], 0)], 0.0)
    Sx = np.ascontiguousarray(S[:, :, 0, :])  # [b, M, n]
    Sy = np.ascontiguousarray(S[:, :, 1, :])
    m_i = len(k_i)
    shift_i = cx * w[:, k_i, 0] + cy * w[:, k_i, 1]
    rows_i = ix.ineq_rows[used]
    lo_i, hi_i = lo_all[:, rows_i] - shift_i, hi_all[:, rows_i] - shift_i
    bnd = st.rows_bounds.start
    xlo = lo_all[:, bnd : bnd + nx].reshape(b, M, 4)
    xhi = hi_all[:, bnd : bnd + nx].reshape(b, M, 4)
    finite = (np.isfinite(xlo) | np.isfinite(xhi)).any(axis=0)  # [M, 4]
    ks, ds = np.nonzero(finite)
    lo_s, hi_s = xlo[:, ks, ds] - w[:, ks, ds], xhi[:, ks, ds] - w[:, ks, ds]
    G = np.empty((b, m_i + len(ks), n))
    np.multiply(cx[..., None], Sx[:, k_i], out=G[:, :m_i])
    G[:, :m_i] += cy[..., None] * Sy[:, k_i]
    G[:, m_i:] = S.reshape(b, 4 * M, n)[:, 4 * ks + ds]
    lo = np.clip(np.concatenate([lo_i, lo_s], axis=1), -BIG, BIG)
    hi = np.clip(np.concatenate([hi_i, hi_s], axis=1), -BIG, BIG)
    u_lo = lo_all[:, bnd + nx : bnd + nx + n]
    u_hi = hi_all[:, bnd + nx : bnd + nx + n]
    stateless = ix.ineq_rows[~used]
    return Condensed(
        H,
        g,
        G,
        lo,
        hi,
        u_lo,
        u_hi,
        const,
        S,
        w,
        A,
        np.stack([ks + 1, ds], axis=1),
        np.nonzero(used)[0],
        lo_all[:, stateless],
        sd,
    )


def expand(
    st: QPStructure, c: Condensed, u: np.ndarray, y_g: np.ndarray, y_u: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The sparse QP's primal z f64[b, n_sparse] and dual y f64[b, m] (the backends'
    convention, y = y_upper − y_lower, P z + q + Aᵀ y = 0) of condensed solutions u
    f64[b, 2M] with duals y_g f64[b, m_g] of the rows G and y_u f64[b, 2M] of the input
    bounds (same convention); slacks are zero."""
    ix = index_of(st)
    sd = c.data
    b = len(u)
    M, nx, nu = st.M, st.n_x, st.n_u
    X = np.einsum("bkin,bn->bki", c.S, u) + c.w  # [b, M, 4]
    z = np.zeros((b, st.n))
    z[:, :nx] = X.reshape(b, -1)
    z[:, nx : nx + nu] = u
    y = np.zeros((b, st.m))
    m_i = len(c.ineq_used)
    rows_i = ix.ineq_rows[c.ineq_used]
    y[:, rows_i] = y_g[:, :m_i]
    bnd = st.rows_bounds.start
    ks, ds = c.state_rows[:, 0], c.state_rows[:, 1]
    y[:, bnd + 4 * (ks - 1) + ds] = y_g[:, m_i:]
    y[:, bnd + nx : bnd + nx + nu] = y_u
    if st.slack:  # stationarity in each slack: ρ_r + y_row + y_bound = 0
        q = sd["q"]
        used_slack = ix.ineq_slack >= 0
        rows_s = ix.ineq_rows[used_slack]
        sv = ix.ineq_slack[used_slack]
        y[:, bnd + sv] = -q[:, sv] - y[:, rows_s]
    # (P z + q + Aᵀ y_ineq + y_bounds) on the states, then the dynamics duals backwards:
    # λ_{k−1} = A_kᵀ λ_k − r_k (the sparse rows hold x_{k} − A_{k}... with I on x_{k+1})
    P_diag, q, vals = sd["P_diag"], sd["q"], sd["A_vals"]
    res = (P_diag[:, :nx] * z[:, :nx] + q[:, :nx]).reshape(b, M, 4)
    if sd["have"].any():
        blk = sd["blocks"]
        zeta = np.concatenate([X[:, :-1], u.reshape(b, M, 2)[:, 1:]], axis=2)  # stages 1..M-1
        res[:, :-1] += np.einsum("bkij,bkj->bki", blk[:, 1:, :4, :], zeta)
    used = ix.ineq_state > 0
    k_i = ix.ineq_state[used] - 1
    cxv = np.where(ix.ineq_cx[used] >= 0, vals[:, np.maximum(ix.ineq_cx[used], 0)], 0.0)
    cyv = np.where(ix.ineq_cy[used] >= 0, vals[:, np.maximum(ix.ineq_cy[used], 0)], 0.0)
    yi = y[:, ix.ineq_rows[used]]
    for dim, cv in ((0, cxv), (1, cyv)):
        np.add.at(res[:, :, dim], (slice(None), k_i), cv * yi)  # type: ignore[arg-type]  # numpy's stubs refuse a tuple index to ufunc.at; numpy takes it
    res += y[:, bnd : bnd + nx].reshape(b, M, 4)
    lam = np.zeros((b, M, 4))
    lam[:, M - 1] = -res[:, M - 1]
    for k in range(M - 1, 0, -1):
        lam[:, k - 1] = np.einsum("bji,bj->bi", c.A[:, k], lam[:, k]) - res[:, k - 1]
    y[:, :nx] = lam.reshape(b, -1)
    return z, y
