"""The kinematic bicycle of the paper's Sec. 5, and its linearisation.

State x = (p_x, p_y, θ, v), input u = (φ, a) (steering angle, acceleration):

    p_x' = p_x + Δ v cos θ
    p_y' = p_y + Δ v sin θ        (the paper prints x_t here: a typo)
    θ'   = θ + Δ (v / l) tan φ
    v'   = v + Δ a

Written for one step; ``jax.jacfwd`` gives the Jacobians and ``jax.vmap`` batches the
linearisation along a nominal trajectory.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

STATE_DIM, INPUT_DIM = 4, 2


@dataclasses.dataclass(frozen=True)
class Bicycle:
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
