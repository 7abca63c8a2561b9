"""Moved to :mod:`cpjax.studies` (#15). This name stays only for the import of
``experiments/bench_episodes.py`` (changed elsewhere at the moment); it goes when that
script imports :class:`cpjax.studies.Scenario1Config`."""

from cpjax.studies.config import Scenario1Config

__all__ = ["Scenario1Config"]
