"""Trajectory predictors behind one protocol (see ``cpjax.predictors.base``), their
prediction sweeps, errors (ADE/FDE, the per-cell score) and training settings."""

from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig
from cpjax.predictors.constant_velocity import ConstantVelocity
from cpjax.predictors.loading import load_predictor, train_or_load
from cpjax.predictors.metrics import ade_fde, displacement
from cpjax.predictors.sweep import prediction_sweep, score_sweep

__all__ = [
    "ConstantVelocity",
    "Predictor",
    "TrainConfig",
    "ade_fde",
    "displacement",
    "load_predictor",
    "prediction_sweep",
    "score_sweep",
    "train_or_load",
]
