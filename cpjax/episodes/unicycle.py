"""The unicycle of the conformal-MPC peers' crowd protocol (issue #28), beside the
paper's bicycle (:mod:`cpjax.planning.dynamics`, :class:`cpjax.episodes.plant.Plant`).

State x = (p_x, p_y, θ, v), input u = (v_cmd, ω) (forward speed, turn rate):

    v'   = clip(v_cmd, v_min, v_max)
    p_x' = p_x + Δ v' cos θ
    p_y' = p_y + Δ v' sin θ
    θ'   = θ + Δ clip(ω, ω_min, ω_max)

as the peers step their robot (ECP-MPC's evaluation loop: the new speed moves the robot
along the old heading). The fourth state is the speed last applied, so a unicycle state
has the bicycle's layout (p_x, p_y, θ, v) and the episodes' arrays keep their shapes.
The limits are the plant's: a command beyond them is clipped, as a motor saturates.
Written for one step; ``jax.vmap`` batches it in :class:`UnicyclePlant`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.compile import CountedJit
from cpjax.data.crowds import CrowdProtocol
from cpjax.planning.dynamics import Unicycle as PlanningUnicycle
from cpjax.validate import check_real


@dataclasses.dataclass(frozen=True)
class Unicycle:
    """Δ (s) and the speed and turn-rate limits (each range must contain 0)."""

    dt: float = 0.4
    v_min: float = -0.8
    v_max: float = 0.8
    w_min: float = -0.7
    w_max: float = 0.7

    def __post_init__(self):
        check_real("Unicycle.dt", self.dt, 0.0, lo_open=True)
        check_real("Unicycle.v_min", self.v_min, None, 0.0)
        check_real("Unicycle.v_max", self.v_max, 0.0)
        check_real("Unicycle.w_min", self.w_min, None, 0.0)
        check_real("Unicycle.w_max", self.w_max, 0.0)

    @classmethod
    def of(cls, protocol: CrowdProtocol) -> Unicycle:
        """The protocol's step and limits."""
        p = protocol
        return cls(p.dt, p.v_min, p.v_max, p.w_min, p.w_max)

    def step(self, x: jax.Array, u: jax.Array) -> jax.Array:
        """x f32[4], u f32[2] = (v_cmd, ω), the peers' order -> next state f32[4]: the
        commands clipped to the limits, then the planner's unicycle
        (:class:`cpjax.planning.dynamics.Unicycle`, inputs (ω, v_cmd)) steps them."""
        v = jnp.clip(u[0], self.v_min, self.v_max)
        w = jnp.clip(u[1], self.w_min, self.w_max)
        return PlanningUnicycle(self.dt).step(x, jnp.stack([w, v]))

    def jacobians(self, x: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(A f32[4, 4], B f32[4, 2]) = (∂f/∂x, ∂f/∂u) at (x, u); ∂/∂u is 0 in a
        saturated input."""
        return jax.jacfwd(self.step, argnums=(0, 1))(x, u)

    def rollout(self, x0: jax.Array, us: jax.Array) -> jax.Array:
        """States f32[M+1, 4] from x0 under inputs f32[M, 2] (x0 first)."""

        def body(x, u):
            nx = self.step(x, u)
            return nx, nx

        _, xs = jax.lax.scan(body, x0, us)
        return jnp.concatenate([x0[None], xs], 0)


class UnicyclePlant:
    """rollout(x0 f64[B, 4], u f64[B, M, 2]) -> states f64[B, M+1, 4] (x0 first), in
    float32 inside XLA, as :class:`~cpjax.episodes.plant.Plant` does for the bicycle.
    ``compiles`` counts compiled shapes."""

    def __init__(self, model: Unicycle):
        self.model = model
        self._fn = CountedJit(jax.vmap(model.rollout))

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        x0, u = np.asarray(x0), np.asarray(u)
        if x0.ndim != 2 or x0.shape[1] != 4 or u.ndim != 3 or u.shape[::2] != (len(x0), 2):
            raise ValueError(
                f"x0 must be f[B, 4] (x, y, heading, speed) and u f[B, M, 2] (speed, turn "
                f"rate); got {x0.shape} and {u.shape}."
            )
        f32 = np.float32
        return np.asarray(self._fn(x0.astype(f32), u.astype(f32)), np.float64)

    @property
    def compiles(self) -> int:
        return self._fn.compiles


def pose_state(pose: np.ndarray) -> np.ndarray:
    """f64[B, 4] unicycle states at rest from poses f[B, 3] (x, y, heading), e.g. a
    :class:`~cpjax.data.crowds.CrowdEpisodes`' ``start``."""
    pose = np.asarray(pose, np.float64)
    if pose.ndim != 2 or pose.shape[1] != 3:
        raise ValueError(f"poses must be f[B, 3] (x, y, heading); got {pose.shape}.")
    return np.concatenate([pose, np.zeros((len(pose), 1))], axis=1)
