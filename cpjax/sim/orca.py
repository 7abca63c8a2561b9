"""ORCA agent–agent collision avoidance (van den Berg et al. 2011), in JAX.

The semantics follow RVO2's ``Agent::computeNewVelocity`` and ``linearProgram1/2/3``
(agent–agent part; scenario 1 has no static obstacles): the ORCA half-plane of each of the
``max_neighbors`` nearest neighbours within ``neighbor_dist``, the already-colliding case
(cut-off circle of one time step), the incremental 2-D linear program that finds the
permitted velocity closest to the preferred one inside the max-speed disc, and the 3-D
fallback (``linearProgram3``) that minimises the largest violation when the half-planes
are infeasible. All agents update synchronously, as in ``RVOSimulator::doStep``.

Everything is written for one agent or one episode with a fixed agent count and a
presence mask; ``jax.vmap`` adds agents and episodes. Loops over lines run with masks so
every agent runs the same program; they are unrolled for up to ``UNROLL_MAX_LINES``
lines (so XLA fuses them across the batch) and ``lax.fori_loop`` beyond.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from cpjax.validate import check_int, check_real

RVO_EPSILON = 1e-5
UNROLL_MAX_LINES = 8  # loops over up to this many lines are unrolled (XLA fuses them)


def _loop(M, body, init):
    """``lax.fori_loop(0, M, body, init)``, unrolled in Python for small static M."""
    if M <= UNROLL_MAX_LINES:
        carry = init
        for i in range(M):
            carry = body(i, carry)
        return carry
    return jax.lax.fori_loop(0, M, body, init)


@dataclasses.dataclass(frozen=True)
class OrcaParams:
    """ORCA agent parameters (RVO2 names). Defaults are TrajNet++'s circle-crossing
    simulator ``rvo2.PyRVOSimulator(1/fps, 10, 10, 5, 5, 0.3, 1)``
    (trajnetdataset/controlled_data.py, ``generate_orca_trajectory``), except the time
    step, which cpjax sets to 1/64 s so that 8 steps make one Δ = 1/8 s sample."""

    time_step: float = 1.0 / 64.0
    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    radius: float = 0.3
    max_speed: float = 1.0

    def __post_init__(self):
        n = "OrcaParams."
        check_real(n + "time_step", self.time_step, 0.0, lo_open=True)
        check_real(n + "neighbor_dist", self.neighbor_dist, 0.0, lo_open=True)
        check_int(n + "max_neighbors", self.max_neighbors, 1)
        check_real(n + "time_horizon", self.time_horizon, 0.0, lo_open=True)
        check_real(n + "radius", self.radius, 0.0)
        check_real(n + "max_speed", self.max_speed, 0.0, lo_open=True)


def det(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.sum(a * b, axis=-1)


def _normalize(v: jax.Array) -> jax.Array:
    n = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return jnp.where(n > 0, v / jnp.where(n > 0, n, 1.0), 0.0)


# --- the linear programs -----------------------------------------------------------------
# A set of lines is (point f32[M, 2], direction f32[M, 2], active bool[M]); the permitted
# side of line i is det(direction_i, point_i - v) <= 0 (left of the direction).


def linear_program1(
    point: jax.Array,
    direction: jax.Array,
    active: jax.Array,
    line_no: ArrayLike,
    radius: ArrayLike,
    opt: jax.Array,
    direction_opt: ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """Best point on line ``line_no`` subject to the lines before it and the disc.

    Returns ``(ok bool[], result f32[2])``, RVO2's ``linearProgram1``.
    """
    p, d = point[line_no], direction[line_no]
    dot = _dot(p, d)
    disc = dot * dot + radius * radius - _dot(p, p)
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    t_left, t_right = -dot - sq, -dot + sq
    M = point.shape[0]
    before = active & (jnp.arange(M) < line_no)
    den = det(d, direction)  # [M]
    num = det(direction, p - point)  # [M]
    parallel = jnp.abs(den) <= RVO_EPSILON
    fail_parallel = jnp.any(before & parallel & (num < 0.0))
    t = num / jnp.where(parallel, 1.0, den)
    right = before & ~parallel & (den >= 0.0)
    left = before & ~parallel & (den < 0.0)
    t_right = jnp.minimum(t_right, jnp.min(jnp.where(right, t, jnp.inf)))
    t_left = jnp.maximum(t_left, jnp.max(jnp.where(left, t, -jnp.inf)))
    ok = (disc >= 0.0) & ~fail_parallel & (t_left <= t_right)
    t_opt = _dot(d, opt - p)
    t_closest = jnp.clip(t_opt, t_left, t_right)
    t_dir = jnp.where(_dot(opt, d) > 0.0, t_right, t_left)
    result = p + jnp.where(direction_opt, t_dir, t_closest) * d
    return ok, result


def linear_program2(
    point: jax.Array,
    direction: jax.Array,
    active: jax.Array,
    radius: ArrayLike,
    opt: jax.Array,
    direction_opt: ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """Incremental 2-D LP (RVO2's ``linearProgram2``).

    Returns ``(fail i32[], result f32[2])``: ``fail`` is the index of the first line that
    made the program infeasible, or M when it succeeded.
    """
    M = point.shape[0]
    opt_sq = _dot(opt, opt)
    outside = opt * radius / jnp.sqrt(jnp.where(opt_sq > 0, opt_sq, 1.0))
    init = jnp.where(direction_opt, opt * radius, jnp.where(opt_sq > radius**2, outside, opt))

    def body(i, carry):
        fail, result = carry
        violated = active[i] & (det(direction[i], point[i] - result) > 0.0) & (fail == M)
        ok, new = linear_program1(point, direction, active, i, radius, opt, direction_opt)
        result = jnp.where(violated & ok, new, result)
        fail = jnp.where(violated & ~ok, i, fail)
        return fail, result

    return _loop(M, body, (jnp.int32(M), init))


def linear_program3(
    point: jax.Array,
    direction: jax.Array,
    active: jax.Array,
    begin_line: ArrayLike,
    radius: ArrayLike,
    result: jax.Array,
) -> jax.Array:
    """Fallback when the 2-D LP is infeasible (RVO2's ``linearProgram3``, no obstacle
    lines): minimise the largest penetration of the remaining half-planes."""
    M = point.shape[0]
    idx = jnp.arange(M)

    def body(i, carry):
        result, distance = carry
        d_i, p_i = direction[i], point[i]
        violated = (i >= begin_line) & active[i] & (det(d_i, p_i - result) > distance)
        den = det(d_i, direction)  # [M]
        parallel = jnp.abs(den) <= RVO_EPSILON
        same = parallel & (_dot(d_i, direction) > 0.0)
        coef = det(direction, p_i - point) / jnp.where(parallel, 1.0, den)
        proj_point = jnp.where(parallel[:, None], 0.5 * (p_i + point), p_i + coef[:, None] * d_i)
        proj_dir = _normalize(direction - d_i)
        proj_active = active & (idx < i) & ~same
        opt = jnp.stack([-d_i[1], d_i[0]])
        fail, new = linear_program2(proj_point, proj_dir, proj_active, radius, opt, True)
        new_result = jnp.where(fail < M, result, new)
        result = jnp.where(violated, new_result, result)
        distance = jnp.where(violated, det(d_i, p_i - result), distance)
        return result, distance

    result, _ = _loop(M, body, (result, jnp.float32(0.0)))
    return result


def solve_velocity(
    point: jax.Array, direction: jax.Array, active: jax.Array, radius: ArrayLike, pref: jax.Array
) -> jax.Array:
    """The permitted velocity closest to ``pref``: LP2, then LP3 if it failed."""
    M = point.shape[0]
    fail, result = linear_program2(point, direction, active, radius, pref, False)
    fallback = linear_program3(point, direction, active, fail, radius, result)
    return jnp.where(fail < M, fallback, result)


# --- ORCA lines and one simulation step --------------------------------------------------


def orca_lines(
    pos_a: jax.Array,
    vel_a: jax.Array,
    pos_b: jax.Array,
    vel_b: jax.Array,
    radius_a: ArrayLike,
    radius_b: ArrayLike,
    tau: ArrayLike,
    time_step: ArrayLike,
) -> tuple[jax.Array, jax.Array]:
    """ORCA half-planes of agent a induced by neighbours b (RVO2's agent lines).

    Args:
      pos_a, vel_a: f32[2]. pos_b, vel_b: f32[M, 2] neighbours. radius_*: f32[] / f32[M].
      tau: time horizon; time_step: simulation step (for the already-colliding case).
    Returns:
      (point f32[M, 2], direction f32[M, 2]).
    """
    rel_pos = pos_b - pos_a
    rel_vel = vel_a - vel_b
    dist_sq = _dot(rel_pos, rel_pos)
    R = radius_a + radius_b
    R_sq = R * R
    inv_tau = 1.0 / tau
    # no collision
    w = rel_vel - inv_tau * rel_pos
    w_len_sq = _dot(w, w)
    dot1 = _dot(w, rel_pos)
    on_cutoff = (dot1 < 0.0) & (dot1 * dot1 > R_sq * w_len_sq)
    w_len = jnp.sqrt(jnp.where(w_len_sq > 0, w_len_sq, 1.0))
    unit_w = w / w_len[:, None]
    dir_cut = jnp.stack([unit_w[:, 1], -unit_w[:, 0]], -1)
    u_cut = (R * inv_tau - w_len)[:, None] * unit_w
    leg = jnp.sqrt(jnp.maximum(dist_sq - R_sq, 0.0))
    safe_d = jnp.where(dist_sq > 0, dist_sq, 1.0)[:, None]
    x, y = rel_pos[:, 0], rel_pos[:, 1]
    left = jnp.stack([x * leg - y * R, x * R + y * leg], -1) / safe_d
    right = -jnp.stack([x * leg + y * R, -x * R + y * leg], -1) / safe_d
    dir_leg = jnp.where((det(rel_pos, w) > 0.0)[:, None], left, right)
    u_leg = _dot(rel_vel, dir_leg)[:, None] * dir_leg - rel_vel
    # collision: cut-off circle of one time step
    inv_dt = 1.0 / time_step
    wc = rel_vel - inv_dt * rel_pos
    wc_len = jnp.linalg.norm(wc, axis=-1)
    unit_wc = wc / jnp.where(wc_len > 0, wc_len, 1.0)[:, None]
    dir_col = jnp.stack([unit_wc[:, 1], -unit_wc[:, 0]], -1)
    u_col = (R * inv_dt - wc_len)[:, None] * unit_wc

    colliding = (dist_sq <= R_sq)[:, None]
    direction = jnp.where(colliding, dir_col, jnp.where(on_cutoff[:, None], dir_cut, dir_leg))
    u = jnp.where(colliding, u_col, jnp.where(on_cutoff[:, None], u_cut, u_leg))
    return vel_a + 0.5 * u, direction


def neighbors(
    pos: jax.Array, present: jax.Array, a: ArrayLike, neighbor_dist: ArrayLike, max_neighbors: int
) -> tuple[jax.Array, jax.Array]:
    """Indices i32[M] of agent a's nearest neighbours within range, nearest first, and
    their mask bool[M] (M = min(max_neighbors, N-1)), as RVO2's kd-tree query gives."""
    N = pos.shape[0]
    M = max(0, min(max_neighbors, N - 1))
    d2 = jnp.sum((pos - pos[a]) ** 2, axis=-1)
    eligible = present & (jnp.arange(N) != a) & (d2 < neighbor_dist**2)
    key = jnp.where(eligible, d2, jnp.inf)
    order = jnp.argsort(key, stable=True)[:M]
    return order, eligible[order]


def new_velocity(
    a: ArrayLike,
    pos: jax.Array,
    vel: jax.Array,
    pref: jax.Array,
    present: jax.Array,
    radius: jax.Array,
    params: OrcaParams,
) -> jax.Array:
    """Agent a's ORCA velocity f32[2] (RVO2 ``computeNewVelocity``, agents only)."""
    idx, active = neighbors(pos, present, a, params.neighbor_dist, params.max_neighbors)
    if idx.shape[0] == 0:  # a lone agent: the preferred velocity clipped to max speed
        s = jnp.linalg.norm(pref[a])
        return pref[a] * jnp.minimum(1.0, params.max_speed / jnp.where(s > 0, s, 1.0))
    point, direction = orca_lines(
        pos[a],
        vel[a],
        pos[idx],
        vel[idx],
        radius[a],
        radius[idx],
        params.time_horizon,
        params.time_step,
    )
    return solve_velocity(point, direction, active, params.max_speed, pref[a])


def orca_step(
    pos: jax.Array,
    vel: jax.Array,
    pref: jax.Array,
    present: jax.Array,
    radius: jax.Array,
    params: OrcaParams,
) -> tuple[jax.Array, jax.Array]:
    """One synchronous ORCA step for one episode.

    Args:
      pos, vel, pref: f32[N, 2] positions, current and preferred velocities.
      present: bool[N] agents taking part (absent ones neither move nor count).
      radius: f32[N].
    Returns:
      (pos, vel) after the step.
    """
    N = pos.shape[0]
    new_vel = jax.vmap(lambda a: new_velocity(a, pos, vel, pref, present, radius, params))(
        jnp.arange(N)
    )
    new_vel = jnp.where(present[:, None], new_vel, 0.0)
    return pos + params.time_step * new_vel, new_vel
