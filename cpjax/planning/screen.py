"""The agents an MPC problem's regions can bind: an exact screen by the robot's reach.

Among crowds most pedestrians of a scene are far from the robot, yet every one of them
brings its region rows (and their slacks) into every QP of every SQP iteration. Over a
plan of n_r region steps the robot cannot leave the disc its speed allows: with the
bicycle's explicit step p_{k+1} = p_k + Δ v_k (cos θ_k, sin θ_k) and the speed bound
|v_k| ≤ v̄ for k ≥ 1 (a hard row of every QP; v_0 is the state now),

    ‖p_k − p_0‖ ≤ Δ (|v_0| + (k − 1) v̄),

and every point of the chord [p_{k−1}, p_k] lies in that disc too. Agent j's region over
interval k (the chord of the agent from Ŷ_{k−1} to Ŷ_k, Ŷ_0 its observed position, or
Ŷ_1 where that is unknown) can therefore hold against every plan the robot can drive when

    dist(p_0, [Ŷ_{k−1,j}, Ŷ_{k,j}]) > Δ (|v_0| + (k − 1) v̄) + max(r_{k−1}, r_k) + margin,

with r_k = ε + L·C_{t+k|t} (r_0 = r_1). An agent for which this holds at every k where it
is present is dropped from the problem. The problem left has the same feasible set and
the same cost: the dropped constraints are implied by the dynamics and the speed bound,
so every feasible plan of one is feasible for the other, and a solution keeps the dropped
regions strictly (their multipliers are zero). The SQP's iterates may differ, since its
QPs no longer carry the tangent half-planes of the far agents (which can cut off points
the discs do not), but it solves the same problem. ``margin`` covers the QP solvers'
tolerance on the speed rows and the shared cold start's clearance price (0.5 m beyond a
region). An infinite radius keeps its agent (the problem is then
infeasible, as without the screen).

:func:`reachable_agents` is the screen (batched over episodes);
:func:`agent_columns` turns its mask into the padded columns a problem is built from.
"""

from __future__ import annotations

import numpy as np

#: metres added to the reach bound: the shared cold start's clearance price reaches
#: 0.5 m beyond a region (drivers.SEED_CLEARANCE), plus the QP solvers' tolerance
SCREEN_MARGIN = 0.6

#: the smallest number of agent columns of a screened problem: the kept agents are padded
#: to a power of two from here (absent columns), so problems share a few QP shapes
MIN_COLUMNS = 8


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """f64[...]: the distance from points p f[..., 2] to the segments [a, b] f[..., 2]."""
    ab = b - a
    den = np.sum(ab * ab, axis=-1)
    s = np.clip(np.sum((p - a) * ab, axis=-1) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    return np.linalg.norm(a + s[..., None] * ab - p, axis=-1)


def reachable_agents(
    x0: np.ndarray,
    Y: np.ndarray,
    present: np.ndarray,
    radius: np.ndarray,
    Y0: np.ndarray | None,
    dt: float,
    v_bar: float,
    margin: float = SCREEN_MARGIN,
    first_speed: np.ndarray | None = None,
) -> np.ndarray:
    """bool[B, N]: the agents whose regions a plan of the robot can reach (see the module
    docstring); the others cannot bind.

    Args:
      x0: f[B, 4] the robots' states (p_x, p_y, θ, v). Y: f[B, n_r, N, 2] the predicted
        positions Ŷ_{t+k|t}, k = 1..n_r. present: bool[B, n_r, N] (or [B, N]: present at
        every k). radius: f[B, n_r] the region radii ε + L·C (inf: keep every present
        agent). Y0: f[B, N, 2] the agents' observed positions now (NaN: unknown) or
        None. dt: the step Δ (s). v_bar: the speed bound max(|v_min|, |v_max|) (m/s).
      margin: metres added to the bound (≥ 0).
      first_speed: f[B] the largest speed of the first step (m/s); None: |v_0|, the bicycle's,
        whose first step its state fixes (the unicycle's is its first command,
        :func:`cpjax.planning.dynamics.first_step_reach`).
    """
    x0 = np.asarray(x0, np.float64)
    Y = np.asarray(Y, np.float64)
    B, n_r, N, _ = Y.shape
    present = np.broadcast_to(
        present[:, None, :] if np.ndim(present) == 2 else present, (B, n_r, N)
    )
    radius = np.asarray(radius, np.float64).reshape(B, n_r)
    if not (dt > 0 and v_bar >= 0 and margin >= 0):
        raise ValueError(
            f"reachable_agents needs dt > 0, v_bar >= 0 and margin >= 0; got dt={dt}, "
            f"v_bar={v_bar}, margin={margin}."
        )
    start = np.empty_like(Y)
    start[:, 1:] = Y[:, :-1]
    first = Y[:, 0] if Y0 is None else np.asarray(Y0, np.float64)
    start[:, 0] = np.where(np.isfinite(first), first, Y[:, 0])
    dist = _segment_distance(x0[:, None, None, :2], start, Y)  # [B, n_r, N]
    k = np.arange(1, n_r + 1)
    v1 = (
        np.abs(x0[:, 3:4])
        if first_speed is None
        else np.asarray(first_speed, np.float64).reshape(B, 1)
    )
    reach = dt * (v1 + (k - 1)[None, :] * v_bar)  # [B, n_r]
    r_prev = np.concatenate([radius[:, :1], radius[:, :-1]], axis=1)
    bound = reach + np.maximum(radius, r_prev) + margin
    # NaN distances (a present agent without a prediction) are kept: never drop blindly
    near = ~(dist > bound[:, :, None])
    return np.any(present & near, axis=1)


def agent_columns(keep: np.ndarray, N: int | None = None) -> np.ndarray:
    """int64[W]: the columns of the kept agents (``keep`` bool[N] of one problem), in
    order, padded with −1 (an absent column) to W, the next power of two from
    :data:`MIN_COLUMNS`, capped at ``N`` (default len(keep)) when that is at least the
    count kept."""
    keep = np.asarray(keep, bool)
    N = len(keep) if N is None else N
    idx = np.nonzero(keep)[0]
    W = MIN_COLUMNS
    while W < len(idx):
        W *= 2
    W = max(min(W, N), len(idx))
    return np.concatenate([idx, np.full(W - len(idx), -1)]).astype(np.int64)
