"""Batch Monte Carlo evaluation: lock-step episodes, metrics, δ × H sweeps."""

from cpjax.eval.runner import BatchResult, Predictions, braking, run_episodes

__all__ = ["BatchResult", "Predictions", "braking", "run_episodes"]
