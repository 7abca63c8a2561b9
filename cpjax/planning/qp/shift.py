"""Warm starts one mission step later: the previous QP solution, shifted one stage."""

from __future__ import annotations

import numpy as np

from cpjax.compile import cached
from cpjax.planning.qp.layout import QPStructure


@cached("planning.qp.shift.shift_index", maxsize=256)
def shift_index(old: QPStructure, new: QPStructure) -> tuple[np.ndarray, np.ndarray]:
    """Where each variable and row of ``new`` sits in ``old`` one stage earlier (-1: new).

    ``new`` is the problem one mission step later: its stage k is ``old``'s stage k + 1.
    """
    if (
        old.N != new.N
        or old.slack != new.slack
        or old.swept != new.swept
        or new.goal_rows not in (0, old.goal_rows)
    ):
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
        if new.swept:
            zs[new.si_start(kr[ok][:, None], j).ravel()] = old.si_start(
                kr[ok][:, None] + 1, j
            ).ravel()
    ys = np.full(new.m, -1, np.int64)
    kd = np.arange(M)
    ok = kd + 1 < old.M
    ys[(4 * kd[ok][:, None] + np.arange(4)).ravel()] = (
        4 * (kd[ok][:, None] + 1) + np.arange(4)
    ).ravel()
    R0n, R0o = new.rows_regions.start, old.rows_regions.start
    kr = np.arange(1, n_r + 1)
    ok = kr + 1 <= old.n_r
    j = np.arange(N)
    ys[(R0n + (kr[ok][:, None] - 1) * N + j).ravel()] = (R0o + kr[ok][:, None] * N + j).ravel()
    if new.swept:
        S0n, S0o = new.rows_region_starts.start, old.rows_region_starts.start
        ys[(S0n + (kr[ok][:, None] - 1) * N + j).ravel()] = (S0o + kr[ok][:, None] * N + j).ravel()
    _goal_and_bound_rows(old, new, zs, ys)
    return zs, ys


def shift_qp(
    old: QPStructure, x: np.ndarray, y: np.ndarray, st: QPStructure
) -> tuple[np.ndarray, np.ndarray]:
    """A primal-dual warm start f64[n], f64[m] for ``st`` from the previous step's QP
    solution (``x``, ``y`` of structure ``old``), shifted one stage (new entries 0)."""
    zs, ys = shift_index(old, st)
    return _gather(x, zs), _gather(y, ys)


def agent_index(old: QPStructure, cols: np.ndarray) -> tuple[QPStructure, np.ndarray, np.ndarray]:
    """The structure with agent columns ``cols`` int[W] of ``old`` (−1: a new column), and
    where each of its variables and rows sits in ``old`` (−1: new), at the same stages.

    A screened problem (:mod:`cpjax.planning.screen`) keeps a different set of agents
    each step; the previous QP solution's slacks and region multipliers follow their
    agents to the new columns, the states, inputs and the goal rows stay where they are.
    """
    from cpjax.planning.qp.layout import qp_structure

    cols = np.asarray(cols, np.int64)
    if np.any(cols >= old.N):
        raise ValueError(f"agent columns {cols} reach past the old problem's {old.N} agents.")
    W = len(cols)
    new = qp_structure(old.M, old.n_r, W, old.slack, old.goal_rows, old.swept)
    kr = np.arange(1, new.n_r + 1)[:, None]
    have = np.broadcast_to(cols >= 0, (new.n_r, W))
    jo = np.broadcast_to(np.maximum(cols, 0), (new.n_r, W))
    zs = np.full(new.n, -1, np.int64)
    zs[: new.n_x + new.n_u] = np.arange(new.n_x + new.n_u)
    if new.slack:
        zs[new.si(kr, np.arange(W)).ravel()] = np.where(have, old.si(kr, jo), -1).ravel()
        if new.swept:
            zs[new.si_start(kr, np.arange(W)).ravel()] = np.where(
                have, old.si_start(kr, jo), -1
            ).ravel()
    ys = np.full(new.m, -1, np.int64)
    ys[new.rows_dynamics] = np.arange(4 * old.M)
    region = (kr - 1) * W + np.arange(W)
    region_old = np.where(have, (kr - 1) * old.N + jo, -1)
    R0n, R0o = new.rows_regions.start, old.rows_regions.start
    ys[(R0n + region).ravel()] = np.where(region_old >= 0, R0o + region_old, -1).ravel()
    if new.swept:
        S0n, S0o = new.rows_region_starts.start, old.rows_region_starts.start
        ys[(S0n + region).ravel()] = np.where(region_old >= 0, S0o + region_old, -1).ravel()
    _goal_and_bound_rows(old, new, zs, ys)
    return new, zs, ys


def select_agents(
    old: QPStructure, x: np.ndarray, y: np.ndarray, cols: np.ndarray
) -> tuple[QPStructure, np.ndarray, np.ndarray]:
    """A warm start (structure, x f64[n], y f64[m]) on agent columns ``cols`` of the QP
    solution (``x``, ``y``) of ``old`` (:func:`agent_index`; new entries 0)."""
    new, zs, ys = agent_index(old, cols)
    return new, _gather(x, zs), _gather(y, ys)


def _goal_and_bound_rows(
    old: QPStructure, new: QPStructure, zs: np.ndarray, ys: np.ndarray
) -> None:
    """Fill ``ys`` for ``new``'s goal rows (in order) and its bound rows (one per variable,
    following the variables' map ``zs``)."""
    g = np.arange(new.goal_rows)
    ys[new.rows_goal.start + g] = old.rows_goal.start + g
    has = zs >= 0
    ys[new.rows_bounds.start + np.arange(new.n)[has]] = old.rows_bounds.start + zs[has]


def _gather(v: np.ndarray, index: np.ndarray) -> np.ndarray:
    """v at ``index`` (−1: a new entry, 0)."""
    return np.where(index >= 0, v[np.maximum(index, 0)], 0.0)
