"""Trajectory predictors behind one protocol (see ``cpjax.predictors.base``)."""

from cpjax.predictors.base import Predictor
from cpjax.predictors.constant_velocity import ConstantVelocity

__all__ = ["ConstantVelocity", "Predictor"]
