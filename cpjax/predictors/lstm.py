"""Recurrent predictors: a per-agent LSTM and the social LSTM of Alahi et al. (2016).

Both share one flax core, applied to all N agents of an episode at once with weights
shared across agents:

* input: the agent's normalised position increment ``(p_s − p_{s−1}) / scale``
  embedded by Dense(64) + ReLU (TrajNet++'s ``InputEmbedding``);
* social LSTM only: social pooling of the neighbours' hidden states on an occupancy grid
  centred on the agent (below), embedded by Dense(64) + ReLU and concatenated;
* an LSTM cell with ``hidden`` = 128 features (the paper's depth d = 128);
* output: the next normalised increment, as the input increment plus Dense(2) of the
  hidden state (a residual connection whose Dense starts at zero, so the untrained
  model is constant velocity and training learns the correction; a point prediction,
  where TrajNet++'s models output a bivariate Gaussian: cpjax only needs the mean).

Prediction is recursive, as the paper's Sec. 2.2: after the observed past, the model's
own increments are fed back. The calibration sweep encodes each recording once and
branches an H-step rollout from the hidden state at every mission step t.

Social pooling (``GridBasedPooling`` of trajnetplusplusbaselines, type ``social``,
constructor defaults ``cell_side = 2.0`` m, ``n = 4``, hidden states compressed to 16
dims by a Dense layer): an n × n grid of ``cell_side`` cells centred on agent i; the
compressed hidden states of present neighbours j ≠ i whose position falls in a cell are
summed into it (Alahi et al. sum; TrajNet++ assigns); neighbours outside the grid are
not seen.

Masks: an agent absent at step s keeps its LSTM state; an agent absent at s−1 gets a
zero increment at s; absent agents are never pooled.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.predictors.base import Predictor

MODELS = ("lstm", "social_lstm")


@dataclasses.dataclass(frozen=True)
class LSTMConfig:
    """Architecture of the recurrent predictors (see the module docstring)."""

    model: str = "lstm"
    hidden: int = 128
    embed: int = 64
    grid_n: int = 4
    cell_side: float = 2.0
    pool_dim: int = 16
    scale: float = 1.0  # increments are divided by this (set from the training data)

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"unknown model {self.model!r}; choose one of {MODELS}.")
        if self.hidden < 1 or self.embed < 1 or self.grid_n < 1 or self.cell_side <= 0:
            raise ValueError(f"invalid LSTM config {self}.")
        if not np.isfinite(self.scale) or self.scale <= 0:
            raise ValueError(f"scale must be a positive number; got {self.scale}.")

    @property
    def social(self) -> bool:
        return self.model == "social_lstm"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def social_grid(pos: jax.Array, present: jax.Array, n: int, cell_side: float) -> jax.Array:
    """Occupancy of neighbours on each agent's grid: bool[N, N, n*n].

    ``grid[i, j, c]`` is True when agent j ≠ i is present (and so is i) and lies in cell
    c of the n × n grid of side ``cell_side`` centred on agent i (row-major over x, y).
    """
    N = pos.shape[0]
    rel = pos[None, :, :] - pos[:, None, :]  # [i, j, 2]: j relative to i
    o = jnp.floor(rel / cell_side + n / 2).astype(jnp.int32)
    inside = jnp.all((o >= 0) & (o < n), axis=-1)
    inside = inside & present[None, :] & present[:, None] & ~jnp.eye(N, dtype=bool)
    cell = o[..., 0] * n + o[..., 1]
    return (cell[..., None] == jnp.arange(n * n)) & inside[..., None]


class RecurrentCore(nn.Module):
    """One time step for all agents of an episode."""

    cfg: LSTMConfig

    @nn.compact
    def __call__(self, carry, inc, pos, present):
        """carry: (c, h) f32[N, hidden]; inc, pos: f32[N, 2]; present: bool[N].

        Returns (carry, out f32[N, 2]); absent agents keep their carry.
        """
        cfg = self.cfg
        x = nn.relu(nn.Dense(cfg.embed, name="input_embedding")(inc))
        if cfg.social:
            hs = nn.Dense(cfg.pool_dim, name="hidden_encoding")(carry[1])  # [N, pool_dim]
            grid = social_grid(pos, present, cfg.grid_n, cfg.cell_side).astype(hs.dtype)
            pooled = jnp.einsum("ijc,jd->icd", grid, hs).reshape(pos.shape[0], -1)
            x = jnp.concatenate(
                [x, nn.relu(nn.Dense(cfg.embed, name="pool_embedding")(pooled))], -1
            )
        new_carry, h = nn.OptimizedLSTMCell(cfg.hidden, name="lstm")(carry, x)
        keep = present[:, None]
        new_carry = jax.tree.map(lambda n_, o: jnp.where(keep, n_, o), new_carry, carry)
        # residual output: the next increment is the input increment plus a learned
        # correction, zero at initialisation (the untrained model is constant velocity)
        out = inc + nn.Dense(2, kernel_init=nn.initializers.zeros, name="output")(new_carry[1])
        return new_carry, out


def zero_carry(cfg: LSTMConfig, N: int):
    z = jnp.zeros((N, cfg.hidden), jnp.float32)
    return (z, z)


class LSTMPredictor(Predictor):
    """The LSTM (``model="lstm"``) or social LSTM (``model="social_lstm"``) predictor.

    A thin shell around ``cfg`` and ``params``; build one with
    :func:`cpjax.predictors.train.train` or :func:`cpjax.predictors.checkpoint.load`.
    """

    CHUNK = 64  # recordings per chunk of the calibration sweep

    def __init__(self, cfg: LSTMConfig, params: Any):
        self.cfg = cfg
        self._params = params
        self.core = RecurrentCore(cfg)
        self.name = cfg.model

    @property
    def params(self):
        return self._params

    @staticmethod
    def init_params(config: LSTMConfig, key: jax.Array, num_agents: int = 3):
        core = RecurrentCore(config)
        N = num_agents
        return core.init(
            key, zero_carry(config, N), jnp.zeros((N, 2)), jnp.zeros((N, 2)), jnp.ones(N, bool)
        )

    def config(self) -> dict:
        return {"name": self.name, **self.cfg.to_dict()}

    # --- pure pieces ---------------------------------------------------------------------
    def encode(self, params, pos, valid, upto=None):
        """Run the core along a recording from step 0 (whose increment is 0).

        Args:
          pos: f32[S, N, 2]; valid: bool[S, N]; upto: optional traced step index after
            which the state is frozen (causal prediction at t = upto).
        Returns:
          (carries, outs): the carry after consuming each step s, stacked on a leading
          axis [S, ...], and the predicted normalised increment for s+1, f32[S, N, 2].
        """
        cfg = self.cfg
        N = pos.shape[1]
        prev_pos = jnp.concatenate([pos[:1], pos[:-1]], 0)
        prev_valid = jnp.concatenate([jnp.zeros_like(valid[:1]), valid[:-1]], 0)
        inc = jnp.where((valid & prev_valid)[..., None], (pos - prev_pos) / cfg.scale, 0.0)
        steps = jnp.arange(pos.shape[0])

        def step(carry_out, xs):
            carry, out = carry_out
            inc_s, pos_s, valid_s, s = xs
            new_carry, new_out = self.core.apply(params, carry, inc_s, pos_s, valid_s)
            if upto is not None:
                live = s <= upto
                new_carry = jax.tree.map(lambda a, b: jnp.where(live, a, b), new_carry, carry)
                new_out = jnp.where(live, new_out, out)
            return (new_carry, new_out), (new_carry, new_out)

        init = (zero_carry(cfg, N), jnp.zeros((N, 2), jnp.float32))
        last, (carries, outs) = jax.lax.scan(step, init, (inc, pos, valid, steps))
        return (carries, outs) if upto is None else last

    def rollout(self, params, carry, out, pos, present, horizon: int):
        """Recursive H-step prediction from one state.

        Args:
          carry: (c, h) f32[N, hidden] after consuming the last observed step.
          out: f32[N, 2] its predicted normalised increment; pos: f32[N, 2] the last
            observed positions; present: bool[N].
        Returns:
          f32[H, N, 2] predicted positions.
        """
        scale = self.cfg.scale

        def step(c, _):
            carry, out, p = c
            p = p + scale * out
            carry, out = self.core.apply(params, carry, out, p, present)
            return (carry, out, p), p

        _, preds = jax.lax.scan(step, (carry, out, pos), None, length=horizon)
        return preds

    # --- the predictor protocol ----------------------------------------------------------
    def predict(self, params, pos, valid, t, horizon):
        t = jnp.asarray(t)
        carry, out = self.encode(params, pos, valid, upto=t)
        return self.rollout(params, carry, out, pos[t], valid[t], horizon)

    def sweep(self, params, pos, valid, t0, T, horizon, limit=None):
        """Encode once, then branch a rollout from every t (see the protocol).

        ``limit``: optional static length of the real recording; predictions of steps
        >= limit are not computed (they are returned as 0). The branches still running
        at rollout step κ are those with t0 + t + κ < limit, a prefix of the branches,
        so each step runs on a static slice.
        """
        S_enc = t0 + T
        carries, outs = self.encode(params, pos[:S_enc], valid[:S_enc])
        carry = jax.tree.map(lambda x: x[t0:S_enc], carries)  # [T, N, hidden]
        out, p, present = outs[t0:S_enc], pos[t0:S_enc], valid[t0:S_enc]
        if limit is None:
            return jax.vmap(lambda c, o, q, v: self.rollout(params, c, o, q, v, horizon))(
                carry, out, p, present
            )
        scale = self.cfg.scale
        step = jax.vmap(lambda c, o, q, v: self.core.apply(params, c, o, q, v))
        preds = []
        for k in range(1, horizon + 1):
            n = int(np.clip(limit - t0 - k, 0, T))  # branches whose τ = t0+t+k < limit
            if n == 0:
                preds.append(jnp.zeros((T,) + p.shape[1:], p.dtype))
                continue
            carry, out, p, present = jax.tree.map(lambda x, n=n: x[:n], (carry, out, p, present))
            p = p + scale * out
            preds.append(jnp.pad(p, ((0, T - n), (0, 0), (0, 0))))
            if k < horizon:
                carry, out = step(carry, out, p, present)
        return jnp.stack(preds, axis=1)  # [T, H, N, 2]

    def sweep_batch(self, params, pos, valid, t0, T, horizon, limit=None):
        # The recurrent kernel wants recordings on a leading axis; chunks of CHUNK
        # recordings (lax.map) keep the gate tensors of one step in cache and bound memory.
        p = jnp.moveaxis(pos, -1, 0)
        v = jnp.moveaxis(valid, -1, 0)
        K = p.shape[0]
        C = min(self.CHUNK, K)
        pad = (-K) % C
        if pad:
            p = jnp.concatenate([p, jnp.zeros((pad,) + p.shape[1:], p.dtype)])
            v = jnp.concatenate([v, jnp.zeros((pad,) + v.shape[1:], v.dtype)])

        def chunk(xs):
            return jax.vmap(lambda a, b: self.sweep(params, a, b, t0, T, horizon, limit))(*xs)

        pred = jax.lax.map(
            chunk, (p.reshape((-1, C) + p.shape[1:]), v.reshape((-1, C) + v.shape[1:]))
        )
        pred = pred.reshape((-1,) + pred.shape[2:])[:K]
        return jnp.moveaxis(pred, 0, -1)
