"""Simulators that generate agent trajectories."""

from cpjax.sim.synthetic import WalkerConfig, random_walkers

__all__ = ["WalkerConfig", "random_walkers"]
