"""The sparse QP of one MPC step: variables, row blocks and sparsity patterns.

At mission step t the decision variables are the states x_{t+1..T} and inputs u_{t..T-1}
(states are kept so the QP stays sparse), plus optional slacks s ≥ 0 on the region
constraints. With M = T − t steps and n_r = min(H, M) region steps:

    z = [x_1, ..., x_M (4M) | u_0, ..., u_{M-1} (2M) | s_{k,j}, k = 1..n_r, j = 1..N]

(x_k is the state at τ = t + k). The row blocks of A, in order, each a named slice of
:class:`QPStructure` (``rows_dynamics``, ``rows_regions``, ``rows_goal``, ``rows_bounds``):

* dynamics, 4M equalities: x_{k+1} − A_k x_k − B_k u_k = c_k (x_0 = x_t is data);
* regions, N·n_r rows: n_{kj}ᵀ p_k + s_{kj} ≥ ε + L·C_{t+k|t} + n_{kj}ᵀ Ŷ_{t+k|t,j}, the
  tangent half-plane of the disc at the current iterate (n = unit vector from Ŷ to the
  iterate's position): an inner approximation of the disc's outside, so a point feasible
  for the QP lies outside every disc. With ``swept`` (``MPCConfig.safety ==
  "continuous"``) each (k, j) keeps the whole interval [k−1, k] with two rows sharing one
  normal n: nᵀ p_k + s_{kj} ≥ r_k + nᵀ Ŷ_k (the "end" rows, in the block above) and
  nᵀ p_{k−1} + s'_{kj} ≥ r_{k−1} + nᵀ Ŷ_{k−1} (the "start" rows, N·n_r more,
  ``rows_region_starts``, with slacks s' of their own after s; p_0 is data), n the
  normal of the nominal's closest point on the interval (for the first interval, whose
  start is data, rotated where it leaves that start short). Both are linear along the
  interval, so a QP point meeting them keeps the chord outside the moving disc: again an
  inner approximation (:mod:`cpjax.planning.geometry`);
* goal (terminal mode), G rows: the inscribed G-gon of the disc ‖p_M − g‖ ≤ r_goal;
* bounds, one identity row per variable: speed and workspace box on states, steering and
  acceleration (intersected with the SQP trust region) on inputs, s ≥ 0.

The sparsity pattern depends only on (M, n_r, N, slack, goal rows, swept), so a solver
workspace is set up once per pattern and updated with new values; :func:`qp_structure`
caches one structure (and its patterns) per shape.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from cpjax.compile import cached
from cpjax.planning.config import MPCConfig

if TYPE_CHECKING:
    pass


@dataclasses.dataclass(frozen=True)
class QPStructure:
    """Index bookkeeping and the fixed sparsity pattern of one problem shape."""

    M: int  # steps t..T-1
    n_r: int  # region steps
    N: int  # agents
    slack: bool
    goal_rows: int  # 0 in "cost" goal mode
    swept: bool = False  # region rows over whole intervals (entries on p_{k-1} too)

    @property
    def n_x(self) -> int:
        return 4 * self.M

    @property
    def n_u(self) -> int:
        return 2 * self.M

    @property
    def n_s(self) -> int:
        """Slack variables: one per region row (end rows, then the swept start rows)."""
        return self.n_region_rows if self.slack else 0

    @property
    def n(self) -> int:
        return self.n_x + self.n_u + self.n_s

    @property
    def n_region_rows(self) -> int:
        return self.N * self.n_r * (2 if self.swept else 1)

    @property
    def m(self) -> int:
        return 4 * self.M + self.n_region_rows + self.goal_rows + self.n

    # The row blocks of A, in order (the one place the row offsets are computed).
    @property
    def rows_dynamics(self) -> slice:
        """4M equalities x_{k+1} − A_k x_k − B_k u_k = c_k."""
        return slice(0, 4 * self.M)

    @property
    def rows_regions(self) -> slice:
        """The region rows: N·n_r tangent half-planes, row (k−1)·N + j for step k and agent
        j, then (``swept``) the N·n_r rows of the intervals' starts."""
        start = 4 * self.M
        return slice(start, start + self.n_region_rows)

    @property
    def rows_region_starts(self) -> slice:
        """The swept structure's rows at the intervals' starts, (k−1)·N + j (empty
        without ``swept``)."""
        start = 4 * self.M + self.N * self.n_r
        return slice(start, self.rows_regions.stop)

    @property
    def rows_goal(self) -> slice:
        """The goal polygon's rows (none in "cost" goal mode)."""
        start = self.rows_regions.stop
        return slice(start, start + self.goal_rows)

    @property
    def rows_bounds(self) -> slice:
        """One identity row per variable (state box, input bounds ∩ trust region, s ≥ 0)."""
        return slice(self.rows_goal.stop, self.m)

    def xi(self, k: ArrayLike, d: ArrayLike) -> np.ndarray:
        """Variable index of state component d at step k = 1..M."""
        return 4 * (np.asarray(k) - 1) + d

    def ui(self, k: ArrayLike, e: ArrayLike) -> np.ndarray:
        """Variable index of input component e at step k = 0..M-1."""
        return self.n_x + 2 * np.asarray(k) + e

    def si(self, k: ArrayLike, j: ArrayLike) -> np.ndarray:
        """Variable index of the slack of region row (k, j) (an interval's end)."""
        return self.n_x + self.n_u + (np.asarray(k) - 1) * self.N + j

    def si_start(self, k: ArrayLike, j: ArrayLike) -> np.ndarray:
        """Variable index of the slack of a swept interval's start row (k, j)."""
        return self.si(k, j) + self.n_r * self.N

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
        R0 = self.rows_regions.start
        kr = np.arange(1, n_r + 1)
        j = np.arange(N)
        row = R0 + (kr[:, None] - 1) * N + j[None, :]  # [n_r, N]
        for dim in (0, 1):
            rows.append(row.ravel())
            cols.append(np.broadcast_to(self.xi(kr[:, None], dim), row.shape).ravel())
        if self.slack:
            rows.append(row.ravel())
            cols.append(self.si(kr[:, None], j[None, :]).ravel())
        if self.swept:  # the intervals' starts: p_{k-1} for k = 2..n_r (p_0 is data), slack
            row_s = row + N * n_r
            for dim in (0, 1):
                rows.append(row_s[1:].ravel())
                cols.append(
                    np.broadcast_to(self.xi(kr[1:, None] - 1, dim), row_s[1:].shape).ravel()
                )
            if self.slack:
                rows.append(row_s.ravel())
                cols.append(self.si_start(kr[:, None], j[None, :]).ravel())
        # goal polygon on p_M
        G0 = self.rows_goal.start
        g = np.arange(self.goal_rows)
        for dim in (0, 1):
            rows.append(G0 + g)
            cols.append(np.full(self.goal_rows, self.xi(M, dim)))
        # bounds: identity
        B0 = self.rows_bounds.start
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
    def P_pattern(self) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray]:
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

    def P_values(self, data: Any) -> np.ndarray:  # a QPData (qp.assemble imports this)
        tmpl, diag, blocks = self.P_pattern
        vals = np.zeros(tmpl.nnz)
        np.add.at(vals, diag, data.P_diag)
        if data.P_blocks is not None:
            m = blocks >= 0
            np.add.at(vals, blocks[m], np.asarray(data.P_blocks)[m])
        return vals

    def P_csc(self, data: Any) -> sp.csc_matrix:  # a QPData
        tmpl, _, _ = self.P_pattern
        out = tmpl.copy()
        out.data = self.P_values(data)
        return out

    def A_csc(self, values: np.ndarray) -> sp.csc_matrix:
        A, perm = self.csc_pattern
        out = A.copy()
        out.data = np.asarray(values, np.float64)[perm]
        return out


@cached("planning.qp.layout.qp_structure", maxsize=256)
def qp_structure(
    M: int, n_r: int, N: int, slack: bool, goal_rows: int, swept: bool = False
) -> QPStructure:
    """The cached structure of one shape (its patterns are built once)."""
    return QPStructure(M=M, n_r=n_r, N=N, slack=slack, goal_rows=goal_rows, swept=swept)


def structure_for(cfg: MPCConfig, M: int, H: int, N: int) -> QPStructure:
    """The structure of the problem with M steps, horizon H and N agents under ``cfg``."""
    return qp_structure(
        M,
        min(H, M),
        N,
        cfg.slack,
        cfg.goal_sides if cfg.goal_mode == "terminal" else 0,
        cfg.safety == "continuous",
    )
