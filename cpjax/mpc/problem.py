"""The MPC problem (the paper's eq. open_loop) as a sparse QP around a nominal trajectory.

At mission step t the decision variables are the states x_{t+1..T} and inputs u_{t..T-1}
(states are kept so the QP stays sparse), plus optional slacks s ≥ 0 on the region
constraints. With M = T − t steps and n_r = min(H, M) region steps:

    z = [x_1, ..., x_M (4M) | u_0, ..., u_{M-1} (2M) | s_{k,j}, k = 1..n_r, j = 1..N]

(x_k is the state at τ = t + k). The rows of A, in order:

* dynamics, 4M equalities: x_{k+1} − A_k x_k − B_k u_k = c_k (x_0 = x_t is data);
* regions, N·n_r rows: n_{kj}ᵀ p_k + s_{kj} ≥ ε + L·C_{t+k|t} + n_{kj}ᵀ Ŷ_{t+k|t,j}, the
  tangent half-plane of the disc at the current iterate (n = unit vector from Ŷ to the
  iterate's position): an inner approximation of the disc's outside, so a point feasible
  for the QP lies outside every disc;
* goal (terminal mode), G rows: the inscribed G-gon of the disc ‖p_M − g‖ ≤ r_goal;
* bounds, one identity row per variable: speed and workspace box on states, steering and
  acceleration (intersected with the SQP trust region) on inputs, s ≥ 0.

Cost ½zᵀPz + qᵀz: Σ_k w_v v_k² + w_u Σ_k (φ_k² + a_k²) + ρ Σ s (+ w_g ‖p_M − g‖² in
"cost" goal mode). The sparsity pattern depends only on (M, n_r, N, slack, goal mode),
so a solver workspace is set up once per pattern and updated with new values.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
from functools import cached_property

import numpy as np
import scipy.sparse as sp

INF = np.inf


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Planner settings. Defaults follow the paper's scenario 1 where it gives them.

    Attributes:
      dt, length: the bicycle's Δ and l (Sec. 5: l = 1).
      eps: the safety distance ε in c(p, Y) = min_j ‖p − Y_j‖ − ε; L: Lipschitz constant
        of c (1 for this c).
      phi_max, a_max: steering (rad) and acceleration (m/s²) bounds.
      v_min, v_max: speed bounds (m/s). box: workspace (x_min, x_max, y_min, y_max).
      w_v: weight of Σ v² (the paper's J). w_u: small input regularisation.
      goal_mode: "terminal" (‖p_T − g‖ ≤ r_goal as a polygon, scenario 1) or "cost"
        (w_goal ‖p_T − g‖² in J, scenario 2). goal_sides: polygon sides.
      slack: slack variables on the region constraints with L1 penalty rho.
      mu_hard: without slack, the SQP still solves elastic QPs with this penalty and
        reports INFEASIBLE when the converged solution needs slack.
      w_prox: proximal weight of the SQP: w_prox Σ ((u − ū) / u_max)² in each QP, which
        damps the iterates and vanishes at convergence (u = ū).
      max_iter, tol: SQP iterations and step tolerance (on inputs). From rest a cold
        solve needs ~25–50 iterations (docs/mpc.md), hence 80.
      max_iter_warm: the iteration cap of a warm-started solve (the closed loop's
        re-solves from the shifted plan, in the manner of real-time iteration schemes);
        None: max_iter. A capped solve whose plan meets the constraints is MAX_ITER,
        a usable plan.
      cold_restarts: when a cold solve (no u_init) fails (INFEASIBLE, SOLVER_ERROR), it is
        restarted from guesses that steer by ±these angles (rad) in the first half of the
        mission and back in the second (a detour left or right); the best result is
        kept (SOLVED over MAX_ITER over failures, then lower cost). From rest the
        straight guess can leave the SQP in a poor basin next to an agent.
      exact_hessian: add the dynamics' Lagrangian curvature (from the QP duals, per
        stage, PSD-projected) to the QP Hessian; needs a backend that returns duals
        (OSQP). Without it the SQP is Gauss-Newton-like and converges linearly.
      tol_merit: stop when the QP predicts a relative merit decrease below this (it
        should sit above the QP solver's accuracy).
      trust_init, trust_max: trust-region radius on the inputs (scaled by the bounds).
      feas_tol: nonlinear constraint tolerance for SOLVED (m).
    """

    dt: float = 0.125
    length: float = 1.0
    eps: float = 0.0
    L: float = 1.0
    phi_max: float = 0.6
    a_max: float = 8.0
    v_min: float = 0.0
    v_max: float = 8.0
    box: tuple[float, float, float, float] = (-10.0, 10.0, -10.0, 10.0)
    w_v: float = 1.0
    w_u: float = 1e-3
    goal_mode: str = "terminal"
    r_goal: float = 0.25
    goal_sides: int = 16
    w_goal: float = 10.0
    slack: bool = False
    rho: float = 1e3
    mu_hard: float = 1e3
    exact_hessian: bool = True
    tol_merit: float = 5e-5
    w_prox: float = 1.0
    max_iter: int = 80
    max_iter_warm: int | None = None
    cold_restarts: tuple[float, ...] = (0.15, -0.15, 0.3, -0.3)
    tol: float = 1e-3
    trust_init: float = 0.5
    trust_max: float = 2.0
    feas_tol: float = 1e-3

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                real = isinstance(x, numbers.Real) and not isinstance(x, bool | np.bool_)
                if real and not np.isfinite(x):
                    raise ValueError(
                        f"MPCConfig.{f.name} must be finite; got {v!r}. (For the safety "
                        "distance use eps = cpjax.eval.safety.SAFETY_DISTANCE.)"
                        if f.name == "eps"
                        else f"MPCConfig.{f.name} must be finite; got {v!r}."
                    )
        if self.eps < 0:
            raise ValueError(
                f"MPCConfig.eps (the safety distance ε in c = min‖p − Y‖ − ε) must be >= 0; "
                f"got {self.eps}. A negative ε shifts the margin so that no collision can be "
                "counted; use the bodies' radii (cpjax.eval.safety.SAFETY_DISTANCE = 0.5 m)."
            )
        for name in ("L", "rho", "mu_hard", "w_v", "w_u", "w_goal", "w_prox", "r_goal"):
            if getattr(self, name) < 0:
                raise ValueError(f"MPCConfig.{name} must be >= 0; got {getattr(self, name)}.")
        for name in ("tol", "tol_merit", "trust_init", "trust_max", "feas_tol"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MPCConfig.{name} must be > 0; got {getattr(self, name)}.")
        if self.max_iter < 1 or (self.max_iter_warm is not None and self.max_iter_warm < 1):
            raise ValueError(
                f"MPCConfig.max_iter and max_iter_warm must be >= 1; got {self.max_iter}, "
                f"{self.max_iter_warm}."
            )
        bx = self.box
        if len(bx) != 4 or not (bx[0] < bx[1] and bx[2] < bx[3]):
            raise ValueError(
                f"MPCConfig.box must be (x_min, x_max, y_min, y_max) with min < max; got {bx}."
            )
        if self.goal_mode not in ("terminal", "cost"):
            raise ValueError(f"goal_mode must be 'terminal' or 'cost'; got {self.goal_mode!r}.")
        if self.dt <= 0 or self.length <= 0:
            raise ValueError(f"dt and length must be positive; got {self.dt}, {self.length}.")
        if self.v_min > self.v_max or self.phi_max <= 0 or self.a_max <= 0:
            raise ValueError("need v_min <= v_max and positive phi_max, a_max.")
        if self.goal_sides < 3:
            raise ValueError(f"goal_sides must be >= 3; got {self.goal_sides}.")

    @property
    def input_scale(self) -> np.ndarray:
        return np.array([self.phi_max, self.a_max])


@dataclasses.dataclass(frozen=True)
class QPStructure:
    """Index bookkeeping and the fixed sparsity pattern of one problem shape."""

    M: int  # steps t..T-1
    n_r: int  # region steps
    N: int  # agents
    slack: bool
    goal_rows: int  # 0 in "cost" goal mode

    @property
    def n_x(self) -> int:
        return 4 * self.M

    @property
    def n_u(self) -> int:
        return 2 * self.M

    @property
    def n_s(self) -> int:
        return self.n_r * self.N if self.slack else 0

    @property
    def n(self) -> int:
        return self.n_x + self.n_u + self.n_s

    @property
    def m(self) -> int:
        return 4 * self.M + self.N * self.n_r + self.goal_rows + self.n

    def xi(self, k, d):
        """Variable index of state component d at step k = 1..M."""
        return 4 * (np.asarray(k) - 1) + d

    def ui(self, k, e):
        """Variable index of input component e at step k = 0..M-1."""
        return self.n_x + 2 * np.asarray(k) + e

    def si(self, k, j):
        return self.n_x + self.n_u + (np.asarray(k) - 1) * self.N + j

    @cached_property
    def coo(self) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of every A entry, in the order :meth:`A_values` fills them."""
        M, N, n_r = self.M, self.N, self.n_r
        rows, cols = [], []
        k = np.arange(M)
        d = np.arange(4)
        # dynamics: identity on x_{k+1}
        rows.append((4 * k[:, None] + d).ravel())
        cols.append(self.xi(k[:, None] + 1, d).ravel())
        # dynamics: -A_k on x_k for k >= 1 (dense 4x4 blocks)
        kk = np.arange(1, M)
        r = 4 * kk[:, None, None] + d[None, :, None]
        c = self.xi(kk[:, None, None], d[None, None, :])
        rows.append(np.broadcast_to(r, (M - 1, 4, 4)).ravel())
        cols.append(np.broadcast_to(c, (M - 1, 4, 4)).ravel())
        # dynamics: -B_k on u_k (dense 4x2 blocks)
        e = np.arange(2)
        r = 4 * k[:, None, None] + d[None, :, None]
        c = self.ui(k[:, None, None], e[None, None, :])
        rows.append(np.broadcast_to(r, (M, 4, 2)).ravel())
        cols.append(np.broadcast_to(c, (M, 4, 2)).ravel())
        # regions: n_x, n_y on p_k (+ slack)
        R0 = 4 * M
        kr = np.arange(1, n_r + 1)
        j = np.arange(N)
        row = R0 + (kr[:, None] - 1) * N + j[None, :]  # [n_r, N]
        for dim in (0, 1):
            rows.append(row.ravel())
            cols.append(np.broadcast_to(self.xi(kr[:, None], dim), row.shape).ravel())
        if self.slack:
            rows.append(row.ravel())
            cols.append(self.si(kr[:, None], j[None, :]).ravel())
        # goal polygon on p_M
        G0 = R0 + N * n_r
        g = np.arange(self.goal_rows)
        for dim in (0, 1):
            rows.append(G0 + g)
            cols.append(np.full(self.goal_rows, self.xi(M, dim)))
        # bounds: identity
        B0 = G0 + self.goal_rows
        rows.append(B0 + np.arange(self.n))
        cols.append(np.arange(self.n))
        return np.concatenate(rows).astype(np.int64), np.concatenate(cols).astype(np.int64)

    @cached_property
    def csc_pattern(self) -> tuple[sp.csc_matrix, np.ndarray]:
        """The CSC matrix of the pattern and the permutation COO order -> CSC data."""
        r, c = self.coo
        order = np.arange(len(r), dtype=np.float64) + 1.0  # tag entries by COO position
        A = sp.csc_matrix((order, (r, c)), shape=(self.m, self.n))
        A.sort_indices()
        if A.nnz != len(r):
            raise AssertionError("duplicate entries in the QP pattern")
        perm = A.data.astype(np.int64) - 1
        return A, perm

    def stage_vars(self, k: int) -> np.ndarray:
        """Variable indices of (x_k, u_k), -1 for x_0 (data, not a variable)."""
        xs = self.xi(k, np.arange(4)) if k >= 1 else np.full(4, -1)
        return np.concatenate([xs, self.ui(k, np.arange(2))])

    @cached_property
    def stage_index(self) -> np.ndarray:
        """int[M, 6] variable indices of (x_k, u_k) per stage, 0 for x_0 (data)."""
        return np.stack([np.maximum(self.stage_vars(k), 0) for k in range(self.M)])

    @cached_property
    def P_pattern(self):
        """Upper-triangular P pattern: the diagonal plus the per-stage (x_k, u_k) blocks.

        Returns (CSC template, index of each diagonal entry in its data, and for each
        stage an int[6, 6] map to data indices, -1 where unused)."""
        entries = {(i, i) for i in range(self.n)}
        for k in range(self.M):
            v = self.stage_vars(k)
            for a in range(6):
                for b in range(6):
                    if v[a] >= 0 and v[b] >= 0 and v[a] <= v[b]:
                        entries.add((int(v[a]), int(v[b])))
        rc = np.array(sorted(entries, key=lambda e: (e[1], e[0])))  # CSC order
        tmpl = sp.csc_matrix(
            (np.arange(len(rc), dtype=np.float64) + 1, (rc[:, 0], rc[:, 1])), (self.n, self.n)
        )
        tmpl.sort_indices()
        order = tmpl.data.astype(np.int64) - 1  # tag -> entry in rc
        data_index = np.empty(len(rc), np.int64)
        data_index[order] = np.arange(len(rc))
        pos = {(int(r), int(c)): int(data_index[i]) for i, (r, c) in enumerate(rc)}
        diag = np.array([pos[(i, i)] for i in range(self.n)])
        blocks = np.full((self.M, 6, 6), -1, np.int64)
        for k in range(self.M):
            v = self.stage_vars(k)
            for a in range(6):
                for b in range(6):
                    if v[a] >= 0 and v[b] >= 0 and v[a] <= v[b]:
                        blocks[k, a, b] = pos[(int(v[a]), int(v[b]))]
        return tmpl, diag, blocks

    def P_values(self, data) -> np.ndarray:
        tmpl, diag, blocks = self.P_pattern
        vals = np.zeros(tmpl.nnz)
        np.add.at(vals, diag, data.P_diag)
        if data.P_blocks is not None:
            m = blocks >= 0
            np.add.at(vals, blocks[m], np.asarray(data.P_blocks)[m])
        return vals

    def P_csc(self, data) -> sp.csc_matrix:
        tmpl, _, _ = self.P_pattern
        out = tmpl.copy()
        out.data = self.P_values(data)
        return out

    def A_csc(self, values: np.ndarray) -> sp.csc_matrix:
        A, perm = self.csc_pattern
        out = A.copy()
        out.data = np.asarray(values, np.float64)[perm]
        return out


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


@functools.lru_cache(maxsize=256)
def _structure(M: int, n_r: int, N: int, slack: bool, goal_rows: int) -> QPStructure:
    return QPStructure(M=M, n_r=n_r, N=N, slack=slack, goal_rows=goal_rows)


@functools.lru_cache(maxsize=256)
def _shift_index(old: QPStructure, new: QPStructure) -> tuple[np.ndarray, np.ndarray]:
    """Where each variable and row of ``new`` sits in ``old`` one stage earlier (-1: new).

    ``new`` is the problem one mission step later: its stage k is ``old``'s stage k + 1.
    """
    if old.N != new.N or old.slack != new.slack or new.goal_rows not in (0, old.goal_rows):
        raise ValueError(f"cannot shift a QP of {old} onto {new}: different layout.")
    M, n_r, N = new.M, new.n_r, new.N
    zs = np.full(new.n, -1, np.int64)
    k = np.arange(1, M + 1)
    if M + 1 <= old.M:
        zs[new.xi(k[:, None], np.arange(4)).ravel()] = old.xi(k[:, None] + 1, np.arange(4)).ravel()
    k0 = np.arange(M)
    ok = k0 + 1 < old.M
    zs[new.ui(k0[ok][:, None], np.arange(2)).ravel()] = old.ui(
        k0[ok][:, None] + 1, np.arange(2)
    ).ravel()
    if new.slack:
        kr = np.arange(1, n_r + 1)
        ok = kr + 1 <= old.n_r
        j = np.arange(N)
        zs[new.si(kr[ok][:, None], j).ravel()] = old.si(kr[ok][:, None] + 1, j).ravel()
    ys = np.full(new.m, -1, np.int64)
    kd = np.arange(M)
    ok = kd + 1 < old.M
    ys[(4 * kd[ok][:, None] + np.arange(4)).ravel()] = (
        4 * (kd[ok][:, None] + 1) + np.arange(4)
    ).ravel()
    R0n, R0o = 4 * M, 4 * old.M
    kr = np.arange(1, n_r + 1)
    ok = kr + 1 <= old.n_r
    j = np.arange(N)
    ys[(R0n + (kr[ok][:, None] - 1) * N + j).ravel()] = (R0o + kr[ok][:, None] * N + j).ravel()
    G0n, G0o = R0n + N * n_r, R0o + N * old.n_r
    g = np.arange(new.goal_rows)
    ys[G0n + g] = G0o + g
    B0n, B0o = G0n + new.goal_rows, G0o + old.goal_rows
    has = zs >= 0
    ys[B0n + np.arange(new.n)[has]] = B0o + zs[has]
    return zs, ys


def shift_qp(prev: tuple, st: QPStructure) -> tuple[np.ndarray, np.ndarray]:
    """A primal-dual warm start f64[n], f64[m] for ``st`` from the previous step's QP
    solution ``prev = (structure, x, y)``, shifted one stage (new entries 0)."""
    old, x, y = prev
    zs, ys = _shift_index(old, st)
    return np.where(zs >= 0, x[np.maximum(zs, 0)], 0.0), np.where(
        ys >= 0, y[np.maximum(ys, 0)], 0.0
    )


def structure_for(cfg: MPCConfig, M: int, H: int, N: int) -> QPStructure:
    """The (cached, so its patterns are built once) structure of one problem shape."""
    return _structure(
        M, min(H, M), N, cfg.slack, cfg.goal_sides if cfg.goal_mode == "terminal" else 0
    )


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
    # cost
    P = np.zeros(n)
    q = np.zeros(n)
    P[st.xi(np.arange(1, M + 1), 3)] = 2 * cfg.w_v
    w_p = (cfg.w_prox / cfg.input_scale**2)[None, :]  # [1, 2]
    P[st.n_x : st.n_x + st.n_u] = (2 * cfg.w_u + 2 * np.broadcast_to(w_p, us_nom.shape)).ravel()
    q[st.n_x : st.n_x + st.n_u] = (-2 * w_p * us_nom).ravel()
    if cfg.goal_mode == "cost":
        for dim in (0, 1):
            P[st.xi(M, dim)] += 2 * cfg.w_goal
            q[st.xi(M, dim)] += -2 * cfg.w_goal * goal[dim]
    if st.slack:
        q[st.n_x + st.n_u :] = cfg.rho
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
    lo[: 4 * M] = hi[: 4 * M] = dyn.ravel()
    R0 = 4 * M
    rhs = radius[:, None] + np.sum(normal * Y, axis=-1)  # [n_r, N]
    lo[R0 : R0 + N * n_r] = np.where(present, rhs, -INF).ravel()
    G0 = R0 + N * n_r
    if st.goal_rows:
        hi[G0 : G0 + st.goal_rows] = normals @ goal + cfg.r_goal * apothem
    B0 = G0 + st.goal_rows
    xlo = np.tile([cfg.box[0], cfg.box[2], -INF, cfg.v_min], M)
    xhi = np.tile([cfg.box[1], cfg.box[3], INF, cfg.v_max], M)
    scale = cfg.input_scale
    u_c = np.clip(us_nom, -scale, scale)  # a QP solution may overshoot a bound by ~1e-7
    ulo = np.maximum(-scale, u_c - trust * scale).ravel()
    uhi = np.minimum(scale, u_c + trust * scale).ravel()
    lo[B0 : B0 + n] = np.concatenate([xlo, ulo, np.zeros(st.n_s)])
    hi[B0 : B0 + n] = np.concatenate([xhi, uhi, np.full(st.n_s, INF)])
    return QPData(P, q, A_vals, lo, hi)


def dense(st: QPStructure, data: QPData) -> tuple[np.ndarray, ...]:
    """(P, q, A, l, u) as dense arrays (P symmetric), for tests and other solvers."""
    A = np.zeros((st.m, st.n))
    r, c = st.coo
    np.add.at(A, (r, c), data.A_vals)
    Pu = st.P_csc(data).toarray()
    P = Pu + Pu.T - np.diag(np.diag(Pu))
    return P, data.q, A, data.l, data.u
