"""Predictor specs as the command line and the studies name them: one place that turns
"cv" or a checkpoint directory into a predictor."""

from __future__ import annotations

from pathlib import Path

from cpjax.predictors.base import Predictor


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
