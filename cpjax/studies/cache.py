"""The studies' cache: simulated recordings and trained predictors, each stored under a
name made from everything that made it, and rebuilt when missing.

Recordings are ``<name>.npz`` files (:meth:`StudyCache.trajectories`); predictors are
checkpoint folders ``models/<tag>_<key>`` (:meth:`StudyCache.predictor`), keyed by the
study's identity of the training data, the training config and the training data's
content, so regenerated data retrain the model instead of reusing a stale checkpoint.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cpjax.data.trajectories import Trajectories
from cpjax.predictors.base import Predictor
from cpjax.predictors.config import TrainConfig
from cpjax.predictors.loading import train_or_load


def cache_key(obj: Any) -> str:
    """A short stable hash of a JSON-serialisable description (cache file names)."""
    return hashlib.sha1(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:10]


def data_digest(traj: Trajectories) -> str:
    """A short hash of a Trajectories' arrays (cache keys of models trained on them)."""
    return traj.digest()


@dataclasses.dataclass(frozen=True)
class PredictorSpec:
    """The predictor a study trains (or reads back).

    Attributes:
      model: "cv" (constant velocity, nothing to train), "lstm" or "social_lstm".
      train: the training settings.
      tag: the checkpoint folder's prefix (e.g. "scenario1_lstm").
      identity: what names the training data beyond their content (recordings, split,
        seed, ...); part of the cache key.
      architecture: keyword arguments of the model's
        :class:`~cpjax.predictors.lstm.LSTMConfig` (e.g. ``{"hidden": 16}``; empty: its
        defaults); part of the cache key when not empty.
    """

    model: str
    train: TrainConfig
    tag: str
    identity: tuple = ()
    architecture: dict[str, Any] = dataclasses.field(default_factory=dict)


class StudyCache:
    """The cache folder of the studies (a thin shell: it holds the folder; what to build
    comes from the caller)."""

    def __init__(self, root: str | Path, create: bool = True):
        """``create``: make the folder now (False: a study that caches nothing, one
        writing a single metrics file, leaves no folder behind)."""
        self.root = Path(root)
        if create:
            self.root.mkdir(parents=True, exist_ok=True)

    def orca(
        self, num: int, seed: int, cfg: Any = None, progress: bool = True
    ) -> tuple[Trajectories, dict[str, Any]]:
        """Scenario-1 recordings (:func:`~cpjax.sim.circle_crossing.generate_circle_crossing`),
        simulated once and kept as ``orca_<num>_<seed>_<config hash>.npz``.

        Returns ``(traj, report)``: the generator's report dict, plus ``goal_time``
        f32[num, N] and ``min_dist`` f32[num] of each kept scene's whole walk (kept in a
        sidecar npz). The benchmarks of experiments/ read their data through it.
        """
        import numpy as np

        from cpjax.io import atomic_save_npz
        from cpjax.sim.circle_crossing import CircleCrossingConfig, generate_circle_crossing

        cfg = cfg or CircleCrossingConfig()
        path = self.root / f"orca_{num}_{seed}_{cache_key(cfg.to_dict())}.npz"
        walk = path.with_name(path.stem + "_walk.npz")
        if path.exists() and walk.exists():
            traj = Trajectories.load(path)
            with np.load(walk, allow_pickle=False) as z:
                arrays = {k: z[k] for k in ("goal_time", "min_dist")}
            return traj, {**traj.meta["report"], **arrays}
        traj, report = generate_circle_crossing(num, seed, cfg, progress=progress)
        traj.save(path)
        atomic_save_npz(walk, goal_time=report.goal_time, min_dist=report.min_dist)
        return traj, {
            **report.to_dict(),
            "goal_time": report.goal_time,
            "min_dist": report.min_dist,
        }

    def trajectories(self, name: str, make: Callable[[], Trajectories]) -> Trajectories:
        """The recordings cached as ``<name>.npz``, or ``make()``'s, saved there."""
        path = self.root / f"{name}.npz"
        if path.exists():
            return Trajectories.load(path)
        traj = make()
        traj.save(path)
        return traj

    def arrays(
        self, name: str, make: Callable[[], dict[str, Any]], required: tuple[str, ...] = ()
    ) -> dict[str, Any]:
        """The arrays cached as ``<name>.npz`` (``name`` may hold a folder), or
        ``make()``'s, saved there. A kept file that cannot be read (truncated, damaged,
        lacking a ``required`` member) is made afresh and replaced, with a warning
        naming it."""
        import warnings

        from cpjax.io import atomic_save_npz, read_npz

        path = self.root / f"{name}.npz"
        if path.exists():
            try:
                return read_npz(path, required, "a cached array file")
            except ValueError as e:
                warnings.warn(f"{e} Recomputing it.", stacklevel=2)
        arrays = make()
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_save_npz(path, **arrays)
        return arrays

    def checkpoint_dir(
        self, spec: PredictorSpec, train_set: Trajectories, val: Trajectories | None = None
    ) -> Path:
        """The checkpoint folder of ``spec`` trained on ``train_set`` (early stopping on
        ``val``; None: on a part of ``train_set``, the key of the studies before it)."""
        parts = [*spec.identity, spec.train.to_dict(), data_digest(train_set)]
        if val is not None:
            parts.append(data_digest(val))
        if spec.architecture:  # the default architecture keeps the keys from before it
            parts.append({"architecture": spec.architecture})
        key = cache_key(parts)
        return self.root / "models" / f"{spec.tag}_{key}"

    def predictor(
        self,
        spec: PredictorSpec,
        train_set: Trajectories,
        progress: bool = True,
        val: Trajectories | None = None,
    ) -> tuple[Predictor, dict[str, Any]]:
        """The study's predictor, trained on ``train_set`` (early stopping on ``val``
        when given, else on a part of ``train_set``) or read from its checkpoint
        (:func:`cpjax.predictors.train_or_load`). Returns (predictor, info).

        A ``val`` set is part of the checkpoint's name (its content's digest), beside
        ``spec.identity`` and the training data's."""
        d = None if spec.model == "cv" else self.checkpoint_dir(spec, train_set, val)
        return train_or_load(
            spec.model, train_set, spec.train, d, progress, val=val, architecture=spec.architecture
        )
