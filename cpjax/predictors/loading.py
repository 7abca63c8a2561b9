"""Predictor specs as the command line and the studies name them: one place that turns
"cv" or a checkpoint directory into a predictor, and one that trains a study's predictor
or reads it back from its checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cpjax.data.trajectories import Trajectories
from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig

#: the models a study can name: constant velocity (no training) and the recurrent ones
MODELS = ("cv", "lstm", "social_lstm")


def load_predictor(spec: str | Path, num_agents: int | None = None) -> Predictor:
    """ "cv" (constant velocity, no parameters) or a checkpoint directory written by
    ``cpjax train`` / :func:`cpjax.predictors.checkpoint.save` (``num_agents`` for a
    social LSTM checked against the data)."""
    if str(spec) == "cv":
        from cpjax.predictors.constant_velocity import ConstantVelocity

        return ConstantVelocity()
    from cpjax.predictors.checkpoint import load

    if num_agents is None:
        return load(spec)
    return load(spec, num_agents=num_agents)


def train_or_load(
    model: str,
    train_set: Trajectories,
    config: TrainConfig,
    directory: str | Path | None,
    progress: bool = True,
    val: Trajectories | None = None,
    architecture: dict[str, Any] | None = None,
) -> tuple[Predictor, dict[str, Any]]:
    """A study's predictor: constant velocity ("cv", nothing to train), or an LSTM /
    social LSTM read from the checkpoint in ``directory`` when one is there, else trained
    on ``train_set`` with ``config`` and saved there (with its training log and config).
    ``val``: the recordings early stopping watches (None: ``config.val_fraction`` of
    ``train_set``, :func:`cpjax.predictors.train.train`). ``architecture``: keyword
    arguments of the model's :class:`~cpjax.predictors.lstm.LSTMConfig` (None: its
    defaults; a checkpoint read back keeps the architecture it was saved with).

    The caller names ``directory`` by everything that made the model (the studies key it
    by the training data's content too, so regenerated data retrain it). Returns
    ``(predictor, info)``; info (for the result files) holds the name, the training log
    (without timings, as the checkpoint holds it), the training's wall time when it ran
    here, and whether the checkpoint was read from the cache.
    """
    if model not in MODELS:
        raise ValueError(f"predictor must be cv, lstm or social_lstm; got {model!r}.")
    if model == "cv":
        return load_predictor("cv"), {"name": "constant_velocity"}
    if directory is None:
        raise ValueError(f"a {model} needs a checkpoint directory to train into or read.")
    d = Path(directory)
    if (d / "predictor.json").exists():
        from cpjax.predictors.checkpoint import load

        pred = load(d, num_agents=train_set.num_agents)
        log = pred.checkpoint_meta["extra"]["train_log"]
        return pred, {"name": model, "train_log": log, "cached_checkpoint": True}
    from cpjax.predictors.checkpoint import save
    from cpjax.predictors.lstm import LSTMConfig
    from cpjax.predictors.train import train

    arch = LSTMConfig(model=model, **(architecture or {}))
    pred, log = train(train_set, model_config=arch, config=config, val=val, progress=progress)
    # no timings in the checkpoint: the same training gives the same bytes (the wall
    # time goes to the study's metrics.json through info, beside the log)
    log_dict = log.to_dict(timings=False)
    save(pred, d, {"train_log": log_dict, "train_config": config.to_dict()})
    return pred, {
        "name": model,
        "train_log": log_dict,
        "train_wall_time_s": log.wall_time_s,
        "cached_checkpoint": False,
    }
