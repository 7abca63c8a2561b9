"""Nonconformity scores R_{τ|t} for one episode (vmapped over recordings by the caller).

The score is a prediction error, so its one formula lives with the predictors
(:func:`cpjax.predictors.metrics.episode_scores`); conformal/ reads it under its own name.
"""

from cpjax.predictors.metrics import SCORES, check_score, episode_scores

__all__ = ["SCORES", "check_score", "episode_scores"]
