"""Training of the recurrent predictors with optax.

The loss has two terms, both on normalised increments/positions:

* **teacher forcing**: one-step prediction of every increment along the whole recording,
  the true past fed in. Cheap, and it trains the encoder on every step.
* **rollout**: from ``rollout_branches`` random steps a of each recording, the model's own
  predictions are fed back for ``rollout_horizon`` steps and the mean Euclidean distance
  of the predicted positions to the truth is the loss (the ADE; a squared loss let a few
  large interaction errors dominate and made the typical prediction worse than constant
  velocity). This is how the predictor is used (the paper's recursive
  prediction, the calibration sweep and the MPC), so it trains out the compounding
  error that teacher forcing alone leaves.

Both are used (weights ``teacher_weight``, ``rollout_weight``): teacher forcing alone
trains one-step prediction only, while the regions are built from up to H-step rollouts.
By default the rollout branches start in the mission window [t0, S-2], the steps at which
the calibration sweep and the MPC branch.

Adam with linear warm-up and cosine decay, global-norm clipping, seeded minibatches,
early stopping on a validation split held out of the training recordings.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from cpjax.data.trajectories import Trajectories, split_indices
from cpjax.predictors.config import TrainConfig
from cpjax.predictors.lstm import LSTMConfig, LSTMPredictor


class TrainingDiverged(FloatingPointError):
    """The training loss became NaN or infinite; nothing is returned or written."""


@dataclasses.dataclass
class TrainLog:
    """What training did, epoch by epoch (losses are the training objective)."""

    train_loss: list = dataclasses.field(default_factory=list)
    val_loss: list = dataclasses.field(default_factory=list)
    best_epoch: int = -1
    best_val_loss: float = float("inf")
    steps: int = 0
    wall_time_s: float = 0.0
    stopped_early: bool = False

    def to_dict(self, timings: bool = True) -> dict:
        """The log as a dict; ``timings=False`` leaves out ``wall_time_s``, for files that
        must repeat byte for byte (a checkpoint's predictor.json)."""
        d = dataclasses.asdict(self)
        if not timings:
            del d["wall_time_s"]
        return d


def increment_scale(traj: Trajectories) -> float:
    """The std of valid one-step increments (both coordinates pooled), the normaliser."""
    v = traj.valid[:, 1:] & traj.valid[:, :-1]
    inc = np.diff(traj.pos, axis=1)[v]
    if inc.size == 0:
        raise ValueError("no valid increments in the training data (all agents masked).")
    s = float(np.sqrt(np.mean(inc.astype(np.float64) ** 2)))
    if not np.isfinite(s) or s <= 0:
        raise ValueError(f"the training data have no motion (increment scale {s}).")
    return s


def episode_loss(
    pred: LSTMPredictor,
    params: Any,
    pos: jax.Array,
    valid: jax.Array,
    key: jax.Array,
    tcfg: TrainConfig,
    a_min: int = 1,
) -> jax.Array:
    """Loss of one recording. pos f32[S + Hr, N, 2] (padded with invalid steps); rollout
    branches start at random steps in [a_min, S-2]."""
    Hr = tcfg.rollout_horizon
    S = pos.shape[0] - Hr
    scale = pred.cfg.scale
    carries, outs = pred.encode(params, pos[:S], valid[:S])
    # teacher forcing: outs[s] predicts the increment s -> s+1
    inc = (pos[1:S] - pos[: S - 1]) / scale
    m = (valid[1:S] & valid[: S - 1])[..., None]
    tf = jnp.sum(jnp.where(m, (outs[: S - 1] - inc) ** 2, 0.0)) / jnp.maximum(m.sum() * 2, 1)
    # rollout from random branch steps a in [a_min, S-2]
    a = jax.random.randint(key, (tcfg.rollout_branches,), a_min, S - 1)
    carry = jax.tree.map(lambda x: x[a], carries)

    def branch(c, o, ai):
        p0 = pos[ai]
        preds = pred.rollout(params, c, o, p0, valid[ai], Hr)  # [Hr, N, 2]
        idx = ai + 1 + jnp.arange(Hr)
        truth, ok = pos[idx], valid[idx] & valid[ai][None]
        d2 = jnp.sum(((preds - truth) / scale) ** 2, -1)
        err = jnp.sqrt(jnp.where(ok, d2, 0.0) + 1e-12)  # Euclidean, as ADE and the scores
        return jnp.sum(jnp.where(ok, err, 0.0)), ok.sum()

    se, cnt = jax.vmap(branch)(carry, outs[a], a)
    ro = se.sum() / jnp.maximum(cnt.sum(), 1)
    return tcfg.teacher_weight * tf + tcfg.rollout_weight * ro


def _pad(traj: Trajectories, Hr: int):
    K, S, N, _ = traj.pos.shape
    pos = np.concatenate([traj.pos, np.zeros((K, Hr, N, 2), np.float32)], 1)
    valid = np.concatenate([traj.valid, np.zeros((K, Hr, N), bool)], 1)
    return pos, valid


def train(
    data: Trajectories,
    model: str = "lstm",
    *,
    model_config: LSTMConfig | None = None,
    config: TrainConfig = TrainConfig(),
    val: Trajectories | None = None,
    progress: bool = False,
) -> tuple[LSTMPredictor, TrainLog]:
    """Train an LSTM or social LSTM on ``data`` (the train split).

    Args:
      data: training recordings. Unless ``val`` is given, ``config.val_fraction`` of
        them (seeded) is held out for early stopping.
      model: "lstm" or "social_lstm" (ignored when ``model_config`` is given).
      model_config: architecture; its ``scale`` is replaced by the training data's.
    Returns:
      (predictor with the best validation parameters, training log).
    """
    start = time.perf_counter()
    tcfg = config
    if data.num_steps < 3:
        raise ValueError(f"recordings need at least 3 steps to train on; got {data.num_steps}.")
    if val is None:
        n_val = max(1, int(round(tcfg.val_fraction * len(data))))
        if len(data) - n_val < 1:
            raise ValueError(f"need at least 2 training recordings; got {len(data)}.")
        i_val, i_tr = split_indices(len(data), [n_val, len(data) - n_val], seed=tcfg.seed)
        val, data = data.subset(i_val), data.subset(i_tr)
    mcfg = model_config or LSTMConfig(model=model)
    mcfg = dataclasses.replace(mcfg, scale=increment_scale(data))
    key = jax.random.key(tcfg.seed)
    key, k_init = jax.random.split(key)
    params = LSTMPredictor.init_params(mcfg, k_init, data.num_agents)
    pred = LSTMPredictor(mcfg, params)

    steps_per_epoch = max(1, len(data) // tcfg.batch_size)
    total = steps_per_epoch * tcfg.epochs
    schedule = optax.warmup_cosine_decay_schedule(
        0.0, tcfg.lr, min(tcfg.warmup_steps, max(1, total // 10)), max(total, 2), tcfg.lr * 0.05
    )
    opt = optax.chain(optax.clip_by_global_norm(tcfg.clip_norm), optax.adam(schedule))
    opt_state = opt.init(params)

    a_min = max(1, min(data.t0, data.num_steps - 2)) if tcfg.branch_from_t0 else 1

    def batch_loss(params, pos, valid, key):
        keys = jax.random.split(key, pos.shape[0])
        losses = jax.vmap(lambda p, v, k: episode_loss(pred, params, p, v, k, tcfg, a_min))(
            pos, valid, keys
        )
        return losses.mean()

    @jax.jit
    def update(params, opt_state, pos, valid, key):
        loss, grads = jax.value_and_grad(batch_loss)(params, pos, valid, key)
        upd, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, upd), opt_state, loss

    eval_loss = jax.jit(batch_loss)
    tr_pos, tr_valid = _pad(data, tcfg.rollout_horizon)
    va_pos, va_valid = _pad(val, tcfg.rollout_horizon)
    va_key = jax.random.key(tcfg.seed + 1)  # fixed branches: comparable across epochs

    def val_loss(params):
        tot, n = 0.0, 0
        for i in range(0, len(va_pos), 256):
            b = slice(i, i + 256)
            m = len(va_pos[b])
            tot += (
                float(eval_loss(params, va_pos[b], va_valid[b], jax.random.fold_in(va_key, i))) * m
            )
            n += m
        return tot / n

    log = TrainLog()
    best = params
    rng = np.random.default_rng(tcfg.seed)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=tcfg.epochs, desc=f"train {mcfg.model}", unit="epoch")
    bad_epochs = 0
    for epoch in range(tcfg.epochs):
        perm = rng.permutation(len(tr_pos))
        losses = []
        for s in range(steps_per_epoch):
            b = perm[s * tcfg.batch_size : (s + 1) * tcfg.batch_size]
            key, k = jax.random.split(key)
            params, opt_state, loss = update(params, opt_state, tr_pos[b], tr_valid[b], k)
            losses.append(float(loss))
            log.steps += 1
        if not np.isfinite(losses).all():
            first = int(np.argmin(np.isfinite(losses)))
            raise TrainingDiverged(
                f"training diverged: the loss is {losses[first]} at epoch {epoch}, step "
                f"{log.steps - len(losses) + first}; lower the learning rate (now "
                f"{tcfg.lr:g}) or check the data. No model was kept."
            )
        vl = val_loss(params)
        if not np.isfinite(vl):
            raise TrainingDiverged(
                f"training diverged: the validation loss is {vl} after epoch {epoch}; lower "
                f"the learning rate (now {tcfg.lr:g}) or check the data. No model was kept."
            )
        log.train_loss.append(float(np.mean(losses)))
        log.val_loss.append(vl)
        if vl < log.best_val_loss:
            log.best_val_loss, log.best_epoch, best, bad_epochs = vl, epoch, params, 0
        else:
            bad_epochs += 1
        if bar is not None:
            bar.set_postfix(loss=f"{log.train_loss[-1]:.4f}", val=f"{vl:.4f}")
            bar.update(1)
        if bad_epochs >= tcfg.patience:
            log.stopped_early = True
            break
    if bar is not None:
        bar.close()
    if log.best_epoch < 0:  # unreachable with finite losses; kept as the last guard
        raise TrainingDiverged("training kept no epoch (no finite validation loss).")
    log.wall_time_s = time.perf_counter() - start
    return LSTMPredictor(mcfg, best), log
