"""The robot models the planner knows, and their linearisation: the kinematic bicycle of
the paper's Sec. 5, and the peers' unicycle (issue #28).

Both share the state x = (p_x, p_y, θ, v). The bicycle's input is u = (φ, a) (steering
angle, acceleration):

    p_x' = p_x + Δ v cos θ
    p_y' = p_y + Δ v sin θ        (the paper prints x_t here: a typo)
    θ'   = θ + Δ (v / l) tan φ
    v'   = v + Δ a

The unicycle's is u = (ω, v_cmd) (turn rate, speed command; the turning input first, as
the bicycle's φ), with v the speed last applied (ECP-MPC's loop: the new speed moves the
robot along the old heading):

    p_x' = p_x + Δ v_cmd cos θ
    p_y' = p_y + Δ v_cmd sin θ
    θ'   = θ + Δ ω
    v'   = v_cmd

Each is written for one step; ``jax.jacfwd`` gives the Jacobians and ``jax.vmap`` batches
the linearisation along a nominal trajectory. :func:`model_of` picks the one an
:class:`~cpjax.planning.config.MPCConfig` names (``cfg.model``), and the few rules that
depend on what the inputs mean (the speeds they reach, braking, a cold guess, how far
the first step can go) live here beside the models.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from cpjax.planning.config import MPCConfig

STATE_DIM, INPUT_DIM = 4, 2


class _Model:
    """Jacobians, linearisation and rollout of a one-step model ``step``."""

    def step(self, x: jax.Array, u: jax.Array) -> jax.Array:  # pragma: no cover
        raise NotImplementedError

    def jacobians(self, x: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(A f32[4, 4], B f32[4, 2]) = (∂f/∂x, ∂f/∂u) at (x, u)."""
        return jax.jacfwd(self.step, argnums=(0, 1))(x, u)

    def linearize(self, xs: jax.Array, us: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Affine model along a nominal trajectory.

        Args:
          xs: f32[M, 4] nominal states x̄_k; us: f32[M, 2] nominal inputs ū_k.
        Returns:
          (A f32[M, 4, 4], B f32[M, 4, 2], c f32[M, 4]) with
          f(x, u) ≈ A_k x + B_k u + c_k near (x̄_k, ū_k), c_k = f(x̄, ū) − A x̄ − B ū.
        """

        def one(x, u):
            A, B = self.jacobians(x, u)
            return A, B, self.step(x, u) - A @ x - B @ u

        return jax.vmap(one)(xs, us)

    def rollout(self, x0: jax.Array, us: jax.Array) -> jax.Array:
        """States f32[M+1, 4] from x0 under inputs f32[M, 2] (x0 first)."""

        def body(x, u):
            nx = self.step(x, u)
            return nx, nx

        _, xs = jax.lax.scan(body, x0, us)
        return jnp.concatenate([x0[None], xs], 0)


@dataclasses.dataclass(frozen=True)
class Bicycle(_Model):
    dt: float = 0.125  # Δ, s
    length: float = 1.0  # l, m

    def step(self, x: jax.Array, u: jax.Array) -> jax.Array:
        """x f32[4], u f32[2] -> next state f32[4]."""
        px, py, th, v = x[0], x[1], x[2], x[3]
        phi, a = u[0], u[1]
        d = self.dt
        return jnp.stack(
            [
                px + d * v * jnp.cos(th),
                py + d * v * jnp.sin(th),
                th + d * v / self.length * jnp.tan(phi),
                v + d * a,
            ]
        )


@dataclasses.dataclass(frozen=True)
class Unicycle(_Model):
    """The peers' unicycle in the bicycle's state layout (module docstring); its limits
    are the planner's bounds (MPCConfig: |ω| ≤ phi_max, v_cmd in [v_min, v_max]), kept
    by the QP, not clipped here (``cpjax.episodes.unicycle.Unicycle`` is the plant that
    clips, as a motor saturates, and steps through this model)."""

    dt: float = 0.4  # Δ, s

    def step(self, x: jax.Array, u: jax.Array) -> jax.Array:
        """x f32[4], u f32[2] = (ω, v_cmd) -> next state f32[4]."""
        px, py, th = x[0], x[1], x[2]
        w, v = u[0], u[1]
        d = self.dt
        return jnp.stack([px + d * v * jnp.cos(th), py + d * v * jnp.sin(th), th + d * w, v])


#: the robot models :attr:`MPCConfig.model` names
MODELS = ("bicycle", "unicycle")


def model_of(cfg: MPCConfig) -> Bicycle | Unicycle:
    """The one-step model ``cfg.model`` names, at cfg's Δ (and the bicycle's l)."""
    if cfg.model == "unicycle":
        return Unicycle(cfg.dt)
    return Bicycle(cfg.dt, cfg.length)


def speeds(cfg: MPCConfig, v0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The speeds f64[B, M] inputs u f[B, M, 2] reach from speeds v0 f[B] (after each
    step): the bicycle integrates its acceleration, the unicycle's is its command."""
    u = np.asarray(u, np.float64)
    if cfg.model == "unicycle":
        return u[..., 1].copy()
    return np.asarray(v0, np.float64)[:, None] + cfg.dt * np.cumsum(u[..., 1], axis=1)


def braking(cfg: MPCConfig, M: int, v0: float) -> np.ndarray:
    """Inputs f64[M, 2] that bring the robot from speed v0 to a stop (never reversing:
    from a negative speed, the robot driving backwards, towards 0 too). The bicycle
    brakes at most a_max; the unicycle stops at once (v_cmd = 0, no turn)."""
    u = np.zeros((M, 2))
    if cfg.model == "unicycle":
        return u
    v = float(v0)
    for k in range(M):
        a = float(np.clip(-v / cfg.dt, -cfg.a_max, cfg.a_max))
        u[k, 1] = a
        v += cfg.dt * a
    return u


def first_step_reach(cfg: MPCConfig, v0: np.ndarray) -> np.ndarray:
    """f64[B]: how far the robot can move in its first step from speeds v0 f[B] (m/s of
    Δ): the bicycle's first step is fixed by its state (|v0|), the unicycle's by its
    first command (at most max(|v_min|, |v_max|))."""
    v0 = np.abs(np.asarray(v0, np.float64))
    if cfg.model == "unicycle":
        return np.full_like(v0, max(abs(cfg.v_min), abs(cfg.v_max)))
    return v0
