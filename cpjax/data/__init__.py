"""Trajectory data: the container, splits and file formats."""

from cpjax.data.trajectories import FORMAT_VERSION, Trajectories, split_indices, subsample

__all__ = ["FORMAT_VERSION", "Trajectories", "split_indices", "subsample"]
