"""Trajectory predictors behind one protocol (see ``cpjax.predictors.base``)."""

from cpjax.predictors.base import Predictor
from cpjax.predictors.constant_velocity import ConstantVelocity
from cpjax.predictors.loading import load_predictor

__all__ = ["ConstantVelocity", "Predictor", "load_predictor"]
