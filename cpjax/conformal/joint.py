"""Joint regions without the union bound: one calibrated score over many cells.

Theorem 1 splits δ over T cells (δ̄ = δ/T), so each region is a 1−δ/T quantile. Instead
(Cleaveland, Lee, Pappas, Lindemann, AAAI 2024), take one score per recording over a set
of cells 𝒞 (e.g. all τ at t = 0, all one-step cells, or every cell),

    S^{(i)} = max_{(t, κ) ∈ 𝒞} R^{(i)}_{t+κ|t} / σ_{t, κ},

with normalisers σ > 0 fitted on a split *disjoint* from the calibration split, and set
C_{t+κ|t} = q · σ_{t, κ} with q the exact conformal quantile of S at level δ (Lemma 1 with
δ̄ = δ, computed by :func:`cpjax.conformal.quantile.conformal_quantile`). Then all regions
in 𝒞 hold jointly with probability ≥ 1−δ: no division by the number of cells.

Normalisers:

* ``"quantile"`` (simple): σ = the per-cell (1−δ) quantile of the fit split's scores;
* ``"std"``: the per-cell standard deviation;
* ``"lp"`` (optimised): the σ that minimise Σ σ subject to a CVaR version of the joint
  coverage constraint on the fit split, CVaR_{1−δ}( max_cells (R − σ) ) ≤ 0, a linear
  program (Rockafellar–Uryasev) solved with scipy's HiGHS. The AAAI 2024 method states
  the same objective with the exact quantile and solves a mixed-integer / linear
  complementarity program with Gurobi; the CVaR constraint is its convex (LP)
  relaxation. Any σ > 0 keeps the guarantee, because q is calibrated afterwards on data
  the fit never saw.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpjax.conformal.quantile import (
    Number,
    check_delta,
    check_scores,
    conformal_quantile,
    quantile_index,
)
from cpjax.conformal.table import RegionTable

NORMALISERS = ("quantile", "std", "lp")
CELL_SETS = ("t0", "one_step", "all")


def cell_mask(kind: str, T: int, H: int, defined: np.ndarray | None = None) -> np.ndarray:
    """bool[T, H]: the cells a joint region covers.

    ``"t0"``: C_{τ|0} for τ = 1..min(H, T) (eq. thm1_1); ``"one_step"``: C_{t+1|t} for
    t = 0..T-1 (eq. thm1_2); ``"all"``: every cell. Restricted to ``defined``.
    """
    m = np.zeros((T, H), bool)
    if kind == "t0":
        m[0, : min(H, T)] = True
    elif kind == "one_step":
        m[:, 0] = True
    elif kind == "all":
        m[:] = True
    else:
        raise ValueError(f"unknown cell set {kind!r}; choose one of {CELL_SETS}.")
    return m if defined is None else m & defined


def fit_normalisers(
    fit_scores: np.ndarray, mask: np.ndarray, delta: Number, method: str = "quantile"
) -> np.ndarray:
    """σ f64[T, H] (> 0 on the masked cells, 1 elsewhere) from scores f[K_fit, T, H].

    These must come from recordings disjoint from the calibration set.
    """
    if method not in NORMALISERS:
        raise ValueError(f"unknown normaliser {method!r}; choose one of {NORMALISERS}.")
    d = float(check_delta(delta))
    R = np.asarray(fit_scores, np.float64)
    if R.ndim != 3 or R.shape[1:] != mask.shape:
        raise ValueError(f"fit scores must be [K, T, H] = [K, *{mask.shape}]; got {R.shape}.")
    check_scores(R, "fit scores", np.asarray(mask, bool)[None])
    if R.shape[0] < 2:
        raise ValueError(f"need at least 2 recordings to fit normalisers; got {R.shape[0]}.")
    cells = R[:, mask]  # [K, n]
    if method == "quantile":
        s = np.quantile(cells, 1 - d, axis=0)
    elif method == "std":
        s = cells.std(axis=0)
    else:
        s = _lp_normalisers(cells, d)
    floor = max(1e-9, 1e-6 * float(np.max(cells, initial=0.0)))
    sigma = np.ones(mask.shape)
    sigma[mask] = np.maximum(s, floor)
    return sigma


def _lp_normalisers(cells: np.ndarray, delta: float) -> np.ndarray:
    """min Σ_c σ_c  s.t.  η + 1/(δK) Σ_i ξ_i ≤ 0,  ξ_i ≥ R_ic − σ_c − η,  ξ ≥ 0.

    The first two constraints say CVaR_{1−δ}(max_c (R_ic − σ_c)) ≤ 0, which implies
    that at least a (1−δ) fraction of the fit recordings lie inside all regions.
    """
    from scipy.optimize import linprog
    from scipy.sparse import coo_matrix, hstack, vstack

    K, n = cells.shape
    # variables: sigma (n), eta (1), xi (K)
    c = np.concatenate([np.ones(n), [0.0], np.zeros(K)])
    # R_ic - sigma_c - eta - xi_i <= 0  ->  -sigma_c - eta - xi_i <= -R_ic
    rows = np.arange(K * n)
    i_idx = np.repeat(np.arange(K), n)
    c_idx = np.tile(np.arange(n), K)
    A_sig = coo_matrix((-np.ones(K * n), (rows, c_idx)), shape=(K * n, n))
    A_eta = coo_matrix((-np.ones(K * n), (rows, np.zeros(K * n, int))), shape=(K * n, 1))
    A_xi = coo_matrix((-np.ones(K * n), (rows, i_idx)), shape=(K * n, K))
    A1 = hstack([A_sig, A_eta, A_xi])
    b1 = -cells.reshape(-1)
    A2 = coo_matrix(np.concatenate([np.zeros(n), [1.0], np.full(K, 1.0 / (delta * K))])[None])
    A = vstack([A1, A2]).tocsr()
    b = np.concatenate([b1, [0.0]])
    bounds = [(0, None)] * n + [(None, None)] + [(0, None)] * K
    res = linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"the normaliser LP failed: {res.message}")
    return res.x[:n]


@dataclasses.dataclass(frozen=True, eq=False)
class JointRegions:
    """A joint region table and how it was made.

    ``table`` has the cells of ``mask`` filled (C = q σ) and NaN elsewhere, so the MPC
    and the coverage code take it like a Bonferroni table.
    """

    table: RegionTable
    sigma: np.ndarray
    q: float
    mask: np.ndarray
    normaliser: str


def joint_table(
    fit_scores: np.ndarray,
    cal_scores: np.ndarray,
    delta: Number,
    cells: str | np.ndarray = "all",
    normaliser: str = "quantile",
    defined: np.ndarray | None = None,
    score: str = "max",
    on_infinite: str = "raise",
) -> JointRegions:
    """Joint regions over ``cells`` from fit-split and calibration-split scores.

    Args:
      fit_scores: f[K_fit, T, H] scores of recordings used only to fit σ.
      cal_scores: f[K, T, H] calibration scores (disjoint from the fit recordings).
      delta: overall failure probability; the quantile uses δ itself (no /T).
      cells: "t0", "one_step", "all", or a bool[T, H] mask.
      normaliser: "quantile" (simple), "std", or "lp" (optimised).
      defined: bool[T, H] cells the data cover (default all).
      on_infinite: "raise" (default) or "warn", as in :func:`table_from_scores`.
    """
    d = check_delta(delta)
    cal = np.asarray(cal_scores, np.float64)
    if cal.ndim != 3:
        raise ValueError(f"calibration scores must be [K, T, H]; got {cal.shape}.")
    T, H = cal.shape[1:]
    if defined is None:
        defined = np.ones((T, H), bool)
    mask = cell_mask(cells, T, H, defined) if isinstance(cells, str) else np.asarray(cells)
    if mask.shape != (T, H) or not mask.any():
        raise ValueError(f"the cell mask must be a non-empty bool[{T}, {H}].")
    check_scores(cal, "calibration scores", mask[None])
    sigma = fit_normalisers(fit_scores, mask, d, normaliser)
    S = (cal[:, mask] / sigma[mask]).max(axis=1)  # [K]
    q = float(conformal_quantile(S[:, None], d, on_infinite=on_infinite)[0])
    C = np.where(mask, q * sigma, np.nan)
    K = cal.shape[0]
    table = RegionTable(
        C=C,
        delta=float(d),
        delta_bar=float(d),
        K=K,
        p=quantile_index(K, d),
        T=T,
        score=score,
        method=f"joint-{normaliser}-{cells if isinstance(cells, str) else 'mask'}",
        joint=True,
    )
    return JointRegions(table, sigma, q, mask, normaliser)
