"""The cost J and its parts: the one place they are written.

* :func:`paper_cost`: the metric the paper reports, J = Σ_τ v_τ² of an executed
  trajectory (scenario 1's 414 / 367.1).
* :func:`mpc_cost`: the planner's objective, w_v Σ v² + w_u Σ (φ² + a²) (+ w_goal ‖p_M − g‖²
  + w_goal_path Σ_{k<M} ‖p_k − g‖² in "cost" goal mode). It is written once over an
  array library's ``sumsq``, so the SQP (numpy) and the CasADi reference
  (``casadi.sumsqr``) evaluate the same expression.
* :func:`qp_cost_terms`: the same objective as the QP's ½ zᵀ diag(P) z + qᵀ z, plus the
  SQP's proximal term and the slack price ρ; :func:`stage_cost_hessian` is its per-stage
  diagonal over (x_k, u_k), which the exact-Hessian curvature adds to.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from cpjax.planning.config import MPCConfig
    from cpjax.planning.qp.layout import QPStructure


def _np_sumsq(a: Any) -> float:
    return float(np.sum(np.asarray(a) ** 2))


def paper_cost(x: np.ndarray) -> np.ndarray:
    """The paper's J = Σ_{τ=1..T} v_τ² of executed trajectories x f[..., T+1, 4]."""
    return np.sum(np.asarray(x)[..., 1:, 3] ** 2, axis=-1)


def mpc_cost(
    cfg: MPCConfig,
    v: Any,
    u: Any,
    p_end: Any,
    goal: Any,
    sumsq: Callable[[Any], Any] = _np_sumsq,
    path_miss: Any = None,
) -> Any:
    """The planner's J of a plan: speeds v (x_1..x_M), inputs u, final position p_end;
    with ``cfg.w_goal_path`` > 0, ``path_miss`` is p_k − g of its positions k = 1..M−1
    (the caller broadcasts it in its array library)."""
    J = cfg.w_v * sumsq(v) + cfg.w_u * sumsq(u)
    if cfg.goal_mode == "cost":
        J = J + cfg.w_goal * sumsq(p_end - goal)
        if cfg.w_goal_path:
            if path_miss is None:
                raise ValueError(
                    "mpc_cost: MPCConfig.w_goal_path > 0 prices the plan's positions; pass "
                    "path_miss = p_k − g for k = 1..M−1."
                )
            J = J + cfg.w_goal_path * sumsq(path_miss)
    return J


def plan_cost(cfg: MPCConfig, xs: np.ndarray, us: np.ndarray, goal: np.ndarray) -> float:
    """:func:`mpc_cost` of a rollout xs f64[M+1, 4] (x_0 first) and its inputs us f64[M, 2]."""
    return mpc_cost(cfg, xs[1:, 3], us, xs[-1, :2], goal, path_miss=xs[1:-1, :2] - goal)


def prox_weights(cfg: MPCConfig) -> np.ndarray:
    """f64[2]: the SQP's proximal weights w_prox / u_max² on (φ, a)."""
    return cfg.w_prox / cfg.input_scale**2


def stage_cost_hessian(cfg: MPCConfig, M: int) -> np.ndarray:
    """f64[M, 6]: the diagonal of the QP cost's Hessian over (x_k, u_k) per stage (the
    proximal term included; x_0 is data, so stage 0's state part is 0)."""
    D = np.zeros((M, 6))
    D[:, 3] = 2 * cfg.w_v
    D[:, 4:] = 2 * cfg.w_u + 2 * prox_weights(cfg)
    if cfg.goal_mode == "cost":
        D[:, :2] = 2 * cfg.w_goal_path  # p_1..p_{M−1}
    D[0, :4] = 0.0
    return D


def qp_cost_terms(
    cfg: MPCConfig, st: QPStructure, us_nom: np.ndarray, goal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(P_diag f64[..., n], q f64[..., n]) of the QP around the nominal inputs us_nom
    f64[..., M, 2] (goal f64[..., 2]; leading axes are a batch): J's quadratic form, the
    proximal term w_p Σ (u − ū)² (its constant dropped) and ρ on each slack."""
    us_nom = np.asarray(us_nom, np.float64)
    goal = np.asarray(goal, np.float64)
    lead = us_nom.shape[:-2]
    M, n = st.M, st.n
    P = np.zeros(lead + (n,))
    q = np.zeros(lead + (n,))
    P[..., st.xi(np.arange(1, M + 1), 3)] = 2 * cfg.w_v
    w_p = prox_weights(cfg)
    u_part = slice(st.n_x, st.n_x + st.n_u)
    P[..., u_part] = np.broadcast_to(2 * cfg.w_u + 2 * w_p, us_nom.shape).reshape(lead + (-1,))
    q[..., u_part] = (-2 * w_p * us_nom).reshape(lead + (-1,))
    if cfg.goal_mode == "cost":
        for dim in (0, 1):
            P[..., st.xi(M, dim)] += 2 * cfg.w_goal
            q[..., st.xi(M, dim)] += -2 * cfg.w_goal * goal[..., dim]
            if cfg.w_goal_path and M > 1:
                k = np.arange(1, M)
                P[..., st.xi(k, dim)] += 2 * cfg.w_goal_path
                q[..., st.xi(k, dim)] += -2 * cfg.w_goal_path * goal[..., dim, None]
    if st.slack:
        w = np.repeat(region_weights(cfg, st.n_r), st.N)  # row (k−1)·N + j's weight
        q[..., st.n_x + st.n_u :] = cfg.rho * np.tile(w, 2 if st.swept else 1)
    return P, q


def region_weights(cfg: MPCConfig, n_r: int) -> np.ndarray:
    """f64[n_r]: the relative price of the region slack at the plan's steps k = 1..n_r,
    slack_decay^(k−1) with soft regions, ones with hard ones (their elastic penalty is one
    price, :attr:`MPCConfig.slack_decay`). The QPs' slack costs, the SQP's merit and the
    Ipopt reference all price a region's miss at ρ times this weight."""
    if not cfg.slack or cfg.slack_decay == 1.0:
        return np.ones(n_r)
    return cfg.slack_decay ** np.arange(n_r, dtype=np.float64)


def weighted_misses(cfg: MPCConfig, reg: np.ndarray, dead: float) -> np.ndarray:
    """The region misses reg f64[..., n_r, N] beyond the dead zone, each weighted by its
    step's :func:`region_weights` (unsummed; with one price they are returned as they are)."""
    miss = np.maximum(reg - dead, 0.0)
    if not cfg.slack or cfg.slack_decay == 1.0:
        return miss  # one price: no weights to apply (the merit's hot path)
    return miss * region_weights(cfg, reg.shape[-2])[:, None]


def cost_constant(cfg: MPCConfig, goal: np.ndarray, M: int) -> float:
    """The constant J adds beside the QP's quadratic form of an M-step plan
    ((w_goal + (M − 1) w_goal_path) ‖g‖² in "cost" mode)."""
    if cfg.goal_mode != "cost":
        return 0.0
    return (cfg.w_goal + (M - 1) * cfg.w_goal_path) * float(goal @ goal)
