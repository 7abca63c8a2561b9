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

from cpjax.compile import cached
from cpjax.predictors.base import Predictor

MODELS = ("lstm", "social_lstm")


def _apply(module: nn.Module, params: Any, *args: Any) -> Any:
    """``module.apply(params, *args)``: the module's output (flax types ``apply``'s
    result as the output or (output, variables), as its ``mutable`` argument asks; none
    is passed here)."""
    return module.apply(params, *args)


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
        from cpjax.validate import check_int, check_real

        n = "LSTMConfig."
        if self.model not in MODELS:
            raise ValueError(f"unknown model {self.model!r}; choose one of {MODELS}.")
        for f in ("hidden", "embed", "grid_n", "pool_dim"):
            check_int(n + f, getattr(self, f), 1)
        check_real(n + "cell_side", self.cell_side, 0.0, lo_open=True)
        check_real(n + "scale", self.scale, 0.0, lo_open=True)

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


def _sigmoid(z):
    """The logistic function as 0.5 tanh(z / 2) + 0.5: the same function, and on CPU
    XLA's tanh is markedly faster than its logistic (the sweep's gates are a third of
    its time)."""
    return 0.5 * jnp.tanh(0.5 * z) + 0.5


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
        new_carry, h = nn.OptimizedLSTMCell(cfg.hidden, gate_fn=_sigmoid, name="lstm")(carry, x)
        keep = present[:, None]
        new_carry = jax.tree.map(lambda n_, o: jnp.where(keep, n_, o), new_carry, carry)
        # residual output: the next increment is the input increment plus a learned
        # correction, zero at initialisation (the untrained model is constant velocity)
        out = inc + nn.Dense(2, kernel_init=nn.initializers.zeros, name="output")(new_carry[1])
        return new_carry, out


def zero_carry(cfg: LSTMConfig, N: int) -> tuple[jax.Array, jax.Array]:
    z = jnp.zeros((N, cfg.hidden), jnp.float32)
    return (z, z)


class LSTMPredictor(Predictor):
    """The LSTM (``model="lstm"``) or social LSTM (``model="social_lstm"``) predictor.

    A thin shell around ``cfg`` and ``params``; build one with
    :func:`cpjax.predictors.train.train` or :func:`cpjax.predictors.checkpoint.load`.
    """

    ROWS = 2048  # core rows per step of one chunk of the calibration sweep

    def __init__(self, cfg: LSTMConfig, params: Any):
        self.cfg = cfg
        self._params = params
        self.core = RecurrentCore(cfg)
        self.name = cfg.model
        #: the metadata of the checkpoint it was loaded from (checkpoint.load); else empty
        self.checkpoint_meta: dict[str, Any] = {}

    @property
    def params(self) -> Any:
        return self._params

    @staticmethod
    def init_params(config: LSTMConfig, key: jax.Array, num_agents: int = 3) -> Any:
        core = RecurrentCore(config)
        N = num_agents
        return core.init(
            key, zero_carry(config, N), jnp.zeros((N, 2)), jnp.zeros((N, 2)), jnp.ones(N, bool)
        )

    def config(self) -> dict:
        return {"name": self.name, **self.cfg.to_dict()}

    # --- pure pieces ---------------------------------------------------------------------
    def encode(
        self, params: Any, pos: jax.Array, valid: jax.Array, upto: jax.Array | None = None
    ) -> Any:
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
            new_carry, new_out = _apply(self.core, params, carry, inc_s, pos_s, valid_s)
            if upto is not None:
                live = s <= upto
                new_carry = jax.tree.map(lambda a, b: jnp.where(live, a, b), new_carry, carry)
                new_out = jnp.where(live, new_out, out)
            return (new_carry, new_out), (new_carry, new_out)

        init = (zero_carry(cfg, N), jnp.zeros((N, 2), jnp.float32))
        last, (carries, outs) = jax.lax.scan(step, init, (inc, pos, valid, steps))
        return (carries, outs) if upto is None else last

    def rollout(
        self,
        params: Any,
        carry: tuple[jax.Array, jax.Array],
        out: jax.Array,
        pos: jax.Array,
        present: jax.Array,
        horizon: int,
    ) -> jax.Array:
        """Recursive H-step prediction from one state.

        Args:
          carry: (c, h) f32[N, hidden] after consuming the last observed step.
          out: f32[N, 2] its predicted normalised increment; pos: f32[N, 2] the last
            observed positions; present: bool[N].
        Returns:
          f32[H, N, 2] predicted positions (H - 1 core calls: the first position comes
          from ``out``, each later one from the core fed the previous prediction).
        """
        scale = self.cfg.scale
        p1 = pos + scale * out
        if horizon == 1:
            return p1[None]

        def step(c, _):
            carry, out, p = c
            carry, out = _apply(self.core, params, carry, out, p, present)
            p = p + scale * out
            return (carry, out, p), p

        _, rest = jax.lax.scan(step, (carry, out, p1), None, length=horizon - 1)
        return jnp.concatenate([p1[None], rest])

    # --- the predictor protocol ----------------------------------------------------------
    def predict(
        self, params: Any, pos: jax.Array, valid: jax.Array, t: jax.Array, horizon: int
    ) -> jax.Array:
        t = jnp.asarray(t)
        carry, out = self.encode(params, pos, valid, upto=t)
        return self.rollout(params, carry, out, pos[t], valid[t], horizon)

    def sweep(
        self,
        params: Any,
        pos: jax.Array,
        valid: jax.Array,
        t0: int,
        T: int,
        horizon: int,
        limit: int | None = None,
    ) -> jax.Array:
        """Encode once, then branch a rollout from every t (see the protocol).

        ``limit``: optional static length of the real recording; predictions of steps
        >= limit are not computed (they are returned as 0).

        The branches' rollouts (branch t needs ``L_t - 1`` core calls for its ``L_t``
        predictions) are packed back to back into rows of equal length by
        :func:`branch_schedule`, so one ``lax.scan`` of ``W`` steps over ``R`` rows
        runs every needed core call and no other (the scenario-1 triangle, L_t = 20 - t,
        packs into 10 rows of 19 calls with no idle slot). A row that starts a branch
        loads that branch's encoder state.
        """
        S_enc = t0 + T
        carries, outs = self.encode(params, pos[:S_enc], valid[:S_enc])
        carry = jax.tree.map(lambda x: x[t0:S_enc], carries)  # [T, N, hidden]
        out, present = outs[t0:S_enc], valid[t0:S_enc]
        scale = self.cfg.scale
        p1 = pos[t0:S_enc] + scale * out  # κ = 1 of every branch: [T, N, 2]
        sched = branch_schedule(T, horizon, t0, limit)
        if sched.width == 0:  # horizon 1 or nothing past κ = 1 inside the recordings
            rest = jnp.zeros((T, horizon - 1) + p1.shape[1:], p1.dtype)
            return jnp.concatenate([p1[:, None], rest], axis=1)
        step = jax.vmap(lambda c, o, q, v: _apply(self.core, params, c, o, q, v))

        def body(state, xs):
            start, load = xs  # bool[R]: a branch starts here; i32[R]: which one
            init = (jax.tree.map(lambda x: x[load], carry), out[load], p1[load], present[load])
            state = jax.tree.map(
                lambda a, b: jnp.where(start.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
                init,
                state,
            )
            c, o, q, v = state
            c, o = step(c, o, q, v)
            q = q + scale * o
            return (c, o, q, v), q

        R = sched.rows
        zero = jax.tree.map(
            lambda x: jnp.zeros((R,) + x.shape[1:], x.dtype), (carry, out, p1, present)
        )
        _, emitted = jax.lax.scan(body, zero, (jnp.asarray(sched.start), jnp.asarray(sched.load)))
        flat = emitted.reshape((-1,) + p1.shape[1:])  # [W * R, N, 2]
        flat = jnp.concatenate([flat, jnp.zeros((1,) + p1.shape[1:], p1.dtype)])
        rest = flat[jnp.asarray(sched.cell)]  # [T, H - 1, N, 2]; undefined cells -> 0
        return jnp.concatenate([p1[:, None], rest], axis=1)

    def sweep_batch(
        self,
        params: Any,
        pos: jax.Array,
        valid: jax.Array,
        t0: int,
        T: int,
        horizon: int,
        limit: int | None = None,
    ) -> jax.Array:
        # The recurrent kernel wants recordings on a leading axis; chunks of recordings
        # (lax.map) sized so one step's gate tensors (about ROWS rows) stay in cache.
        p = jnp.moveaxis(pos, -1, 0)
        v = jnp.moveaxis(valid, -1, 0)
        K, N = p.shape[0], p.shape[2]
        rows_per_recording = max(1, branch_schedule(T, horizon, t0, limit).rows) * N
        C = int(np.clip(self.ROWS // rows_per_recording, 1, K))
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


@dataclasses.dataclass(frozen=True)
class BranchSchedule:
    """Static packing of the sweep's rollout branches into rows (see ``branch_schedule``).

    ``start``/``load`` bool/i32[W, R]: at scan step s, row r starts branch ``load[s, r]``
    (when ``start``); ``cell`` i32[T, H-1]: where the prediction of branch t at κ = j + 2
    lands in the flattened scan output [W * R] (``W * R``, one past the end, for cells
    the recordings do not reach).
    """

    width: int
    rows: int
    start: np.ndarray
    load: np.ndarray
    cell: np.ndarray


@cached("predictors.lstm.branch_schedule", maxsize=64)
def branch_schedule(T: int, horizon: int, t0: int, limit: int | None) -> BranchSchedule:
    """Pack the rollout branches of a sweep into rows of equal length.

    Branch t (absolute step t0 + t) predicts κ = 1..L_t with L_t = H, or
    min(H, limit - 1 - t0 - t) when the recordings end at ``limit``; it needs L_t - 1
    core calls (κ = 1 comes from the encoder). Branches are placed back to back, longest
    first, into the first row with room (first-fit decreasing) for each row length W
    from max(L_t - 1) up, and the (W, rows) with the fewest slots W * rows is kept, then
    the shortest W. Branches with no call (L_t <= 1) take no slot.
    """
    L = np.full(T, horizon, np.int64)
    if limit is not None:
        L = np.clip(limit - 1 - t0 - np.arange(T), 0, horizon)
    calls = np.maximum(L - 1, 0)
    order = sorted((b for b in range(T) if calls[b] > 0), key=lambda b: (-calls[b], b))
    cell = np.zeros((T, max(horizon - 1, 0)), np.int64)
    if not order:
        return BranchSchedule(0, 0, np.zeros((0, 0), bool), np.zeros((0, 0), np.int32), cell)
    best = None
    lo = int(calls.max())
    for W in range(lo, 2 * lo + 1):
        fill: list[int] = []
        place = {}
        for b in order:
            r = next((i for i, f in enumerate(fill) if f + calls[b] <= W), None)
            if r is None:
                r = len(fill)
                fill.append(0)
            place[b] = (r, fill[r])
            fill[r] += int(calls[b])
        if best is None or W * len(fill) < best[0] * len(best[1]):
            best = (W, fill, place)
    assert best is not None  # the loop tries at least one width
    W, fill, place = best
    R = len(fill)
    start = np.zeros((W, R), bool)
    load = np.zeros((W, R), np.int32)
    cell[:] = W * R
    for b, (r, s) in place.items():
        start[s, r] = True
        load[s, r] = b
        for j in range(calls[b]):  # the j-th call of branch b emits its κ = j + 2
            cell[b, j] = (s + j) * R + r
    return BranchSchedule(W, R, start, load, cell)
