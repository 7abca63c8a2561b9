"""A predictor that serves forecasts made elsewhere: the peers' cached Trajectron++
forecasts of ETH/UCY scenes (:mod:`cpjax.data.crowds`), behind cpjax's predictor protocol.

A cached forecast belongs to one (time, pedestrian) of one scene, not to a function of
an episode's past that cpjax could evaluate anywhere. :meth:`ExternalForecasts.for_episodes`
therefore aligns the file with a batch of :class:`~cpjax.data.crowds.CrowdEpisodes`: for
every run k, absolute step s and agent j, the forecast made at that time of that
pedestrian (``pred`` f32[S, N, H, 2, K], batch-last like the calibration sweep's
recordings). The prediction sweeps (:func:`~cpjax.predictors.prediction_sweep`,
:func:`~cpjax.predictors.score_sweep`) and so :func:`cpjax.conformal.calibrate` and the
episodes' up-front sweep then read it at every step, unchanged.

Rules of the alignment:

* An agent present at step t without a cached forecast (its first observed step, where
  Trajectron++ makes none) is predicted to stand still at its position at t; the
  ``has_forecast`` mask says where that happens.
* Each forecast remembers the position it was made from (the history's last entry). A
  recording whose agent is somewhere else at that step is not the one the forecasts
  were aligned to: its predictions there are NaN, so the calibration refuses its scores
  ("non-finite"), and :meth:`ExternalForecasts.check` names the first such step.
* ``predict`` (one episode) needs an alignment of one run (``K = 1``,
  :meth:`ExternalForecasts.subset`); the batched sweeps need the batch it was aligned to.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.data.crowds import CrowdEpisodes, Forecasts, SceneTracks, scene_tracks
from cpjax.data.trajectories import Trajectories
from cpjax.predictors.base import Predictor


@dataclasses.dataclass(frozen=True, eq=False)
class SceneForecasts:
    """One scene's forecasts on its time grid, whoever made them.

    Attributes:
      scene: the scene's name.
      ped_ids: i64[P] the pedestrian of each column (the tracks' own, sorted).
      pred: f32[S, P, H, 2] the forecast made at time index s of pedestrian p: its
        positions at s + 1 .. s + H (0 where ``has`` is False).
      has: bool[S, P] where a forecast was made.
      anchor: f32[S, P, 2] the position each forecast was made from.
      source: what made them (a file, a predictor), for result files.
    """

    scene: str
    ped_ids: np.ndarray
    pred: np.ndarray
    has: np.ndarray
    anchor: np.ndarray
    source: str = ""

    @property
    def horizon(self) -> int:
        return self.pred.shape[2]

    @classmethod
    def of_file(cls, fc: Forecasts, tracks: SceneTracks | None = None) -> SceneForecasts:
        """The cached forecasts of ``fc`` on the grid of its tracks (:func:`scene_tracks`):
        the row made at each (time, pedestrian), none at a pedestrian's first step."""
        tracks = scene_tracks(fc) if tracks is None else tracks
        S, P = tracks.row.shape
        has = tracks.row >= 0
        row, slot = tracks.row[has], tracks.slot[has]
        pred = np.zeros((S, P, fc.horizon, 2), np.float32)
        anchor = np.zeros((S, P, 2), np.float32)
        pred[has] = fc.pred[row, slot]
        anchor[has] = fc.history[row, slot, -1]
        return cls(fc.scene, tracks.ped_ids, pred, has, anchor, fc.path)


def align_scene(
    forecasts: SceneForecasts, episodes: CrowdEpisodes
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scene's forecasts at every step and agent of ``episodes``.

    Returns ``(pred f32[K, S, N, H, 2], has bool[K, S, N], anchor f32[K, S, N, 2])``:
    pred[k, s, j, κ−1] = the forecast of position s + κ made at absolute step s of
    run k for agent j (0 where ``has`` is False: padding, a step outside the scene or
    one without a forecast), and anchor the position it was made from.
    """
    sf = forecasts
    if sf.scene != episodes.scene:
        raise ValueError(
            f"the forecasts are of scene {sf.scene!r} but the episodes replay scene "
            f"{episodes.scene!r}; load the forecasts of {episodes.scene!r}."
        )
    ag = episodes.agents
    K, S, N, _ = ag.pos.shape
    ids = np.asarray(episodes.ped_ids)
    col = np.searchsorted(sf.ped_ids, ids)
    known = (col < len(sf.ped_ids)) & (sf.ped_ids[np.minimum(col, len(sf.ped_ids) - 1)] == ids)
    lost = (ids >= 0) & ~known
    if lost.any():
        k, j = np.argwhere(lost)[0]
        raise ValueError(
            f"pedestrian {ids[k, j]} of run {k} is not in the forecasts of scene "
            f"{sf.scene!r}; build the episodes from this file's scene_tracks."
        )
    times = np.asarray(episodes.frame)[:, None] - ag.t0 + np.arange(S)  # [K, S]
    inside = (times >= 0) & (times < sf.has.shape[0])
    ok = inside[:, :, None] & (ids >= 0)[:, None, :]  # [K, S, N]
    ti = np.where(ok, times[:, :, None], 0)
    ci = np.where(ok, col[:, None, :], 0)
    has = ok & sf.has[ti, ci]
    pred = np.where(has[..., None, None], sf.pred[ti, ci], 0.0).astype(np.float32)
    anchor = np.where(has[..., None], sf.anchor[ti, ci], 0.0).astype(np.float32)
    return pred, has, anchor


def align_forecasts(
    fc: Forecasts, episodes: CrowdEpisodes, tracks: SceneTracks | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cached forecasts of every step and agent of ``episodes``
    (:func:`align_scene` of :meth:`SceneForecasts.of_file`).

    Returns ``(pred f32[K, S, N, H, 2], has bool[K, S, N], anchor f32[K, S, N, 2])``:
    pred[k, s, j, κ−1] = the file's forecast of position s + κ made at absolute step s of
    run k for agent j (0 where ``has`` is False), and anchor the position it was made
    from (history's last entry).
    """
    if fc.scene != episodes.scene:
        raise ValueError(
            f"the forecasts are of scene {fc.scene!r} but the episodes replay scene "
            f"{episodes.scene!r}; load the forecasts of {episodes.scene!r}."
        )
    return align_scene(SceneForecasts.of_file(fc, tracks), episodes)


def _serve(pred, has, anchor, pos, valid, t, horizon):
    """One episode at absolute step t: pred f32[S, N, Hc, 2], has bool[S, N], anchor
    f32[S, N, 2], pos f32[S', N, 2], valid bool[S', N] -> f32[H, N, 2]."""
    fc = jnp.moveaxis(pred[t, :, :horizon], 0, 1)  # [H, N, 2]
    still = jnp.broadcast_to(pos[t], fc.shape)
    out = jnp.where(has[t][None, :, None], fc, still)
    moved = valid[t] & has[t] & jnp.any(pos[t] != anchor[t], axis=-1)
    return jnp.where(moved[None, :, None], jnp.nan, out)


class ExternalForecasts(Predictor):
    """Cached forecasts served at every step (see the module docstring).

    Args:
      pred: f32[K, S, N, Hc, 2] the forecast made at absolute step s of run k for agent j.
      has_forecast: bool[K, S, N] where a cached forecast exists.
      anchor: f32[K, S, N, 2] the position each forecast was made from.
      source: a short description for result files (the file read).
    """

    name = "external"

    def __init__(
        self, pred: np.ndarray, has_forecast: np.ndarray, anchor: np.ndarray, source: str = ""
    ):
        pred = np.asarray(pred, np.float32)
        has = np.asarray(has_forecast, bool)
        anchor = np.asarray(anchor, np.float32)
        if pred.ndim != 5 or pred.shape[-1] != 2:
            raise ValueError(f"pred must be f32[K, S, N, H, 2]; got shape {pred.shape}.")
        K, S, N, _, _ = pred.shape
        if has.shape != (K, S, N) or anchor.shape != (K, S, N, 2):
            raise ValueError(
                f"has_forecast must be bool[K, S, N] = {[K, S, N]} and anchor f32[K, S, N, 2]; "
                f"got {list(has.shape)} and {list(anchor.shape)}."
            )
        if not np.isfinite(pred[has]).all() or not np.isfinite(anchor[has]).all():
            raise ValueError("the cached forecasts hold NaN or inf where has_forecast is True.")
        self.pred, self.has_forecast, self.anchor, self.source = pred, has, anchor, str(source)

    @classmethod
    def for_episodes(
        cls, fc: Forecasts, episodes: CrowdEpisodes, tracks: SceneTracks | None = None
    ) -> ExternalForecasts:
        """The forecasts of ``fc`` aligned with ``episodes`` (:func:`align_forecasts`)."""
        return cls(*align_forecasts(fc, episodes, tracks), source=fc.path)

    @classmethod
    def of_scene(cls, forecasts: SceneForecasts, episodes: CrowdEpisodes) -> ExternalForecasts:
        """A scene's forecasts (any maker's, :class:`SceneForecasts`) aligned with
        ``episodes`` (:func:`align_scene`)."""
        return cls(*align_scene(forecasts, episodes), source=forecasts.source)

    @property
    def horizon(self) -> int:
        """Hc: the forecasts' length; a sweep may ask for any H ≤ Hc."""
        return self.pred.shape[3]

    @property
    def num_runs(self) -> int:
        return self.pred.shape[0]

    @property
    def params(self) -> tuple[jax.Array, jax.Array, jax.Array]:
        cached = self.__dict__.get("_params")
        if cached is None:  # batch-last, as the sweeps' recordings
            cached = (
                jnp.asarray(np.moveaxis(self.pred, 0, -1)),
                jnp.asarray(np.moveaxis(self.has_forecast, 0, -1)),
                jnp.asarray(np.moveaxis(self.anchor, 0, -1)),
            )
            self.__dict__["_params"] = cached
        return cached

    def subset(self, index: Sequence[int] | np.ndarray) -> ExternalForecasts:
        """The alignment of runs ``index`` (e.g. ``[k]`` for :meth:`predict`)."""
        i = np.atleast_1d(np.arange(self.num_runs)[index])
        return ExternalForecasts(self.pred[i], self.has_forecast[i], self.anchor[i], self.source)

    def _check_horizon(self, horizon: int) -> None:
        if not 1 <= int(horizon) <= self.horizon:
            raise ValueError(
                f"the cached forecasts reach {self.horizon} steps ahead; horizon={horizon} "
                f"asks for more: use H <= {self.horizon}."
            )

    def _check_runs(self, K: int) -> None:
        if K != self.num_runs:
            raise ValueError(
                f"these forecasts are aligned with {self.num_runs} runs, not the {K} recordings "
                "given; align them with the episodes you sweep "
                "(ExternalForecasts.for_episodes(forecasts, episodes)), or subset([k]) for one."
            )

    def predict(
        self, params: Any, pos: jax.Array, valid: jax.Array, t: jax.Array, horizon: int
    ) -> jax.Array:
        self._check_horizon(horizon)
        self._check_runs(1)
        pred, has, anchor = (p[..., 0] for p in params)
        return _serve(pred, has, anchor, pos, valid, jnp.asarray(t), horizon)

    def sweep_batch(
        self,
        params: Any,
        pos: jax.Array,
        valid: jax.Array,
        t0: int,
        T: int,
        horizon: int,
        limit: int | None = None,
    ) -> jax.Array:
        self._check_horizon(horizon)
        self._check_runs(pos.shape[-1])

        def one(pred, has, anchor, p, v):
            ts = t0 + jnp.arange(T)
            return jax.vmap(lambda t: _serve(pred, has, anchor, p, v, t, horizon))(ts)

        pred, has, anchor = params
        return jax.vmap(one, in_axes=-1, out_axes=-1)(pred, has, anchor, pos, valid)

    def sweep(
        self, params: Any, pos: jax.Array, valid: jax.Array, t0: int, T: int, horizon: int
    ) -> jax.Array:
        self._check_horizon(horizon)
        self._check_runs(1)
        pred, has, anchor = (p[..., 0] for p in params)
        ts = t0 + jnp.arange(T)
        return jax.vmap(lambda t: _serve(pred, has, anchor, pos, valid, t, horizon))(ts)

    def check(self, traj: Trajectories) -> None:
        """Raise ``ValueError`` unless ``traj`` holds the recordings the forecasts were
        aligned to (every present agent with a forecast at its anchor)."""
        self._check_runs(traj.num_recordings)
        S = min(traj.num_steps, self.pred.shape[1])
        pos, valid = traj.pos[:, :S], traj.valid[:, :S]
        has, anchor = self.has_forecast[:, :S], self.anchor[:, :S]
        moved = valid & has & np.any(pos != anchor, axis=-1)
        lost = has & ~valid
        bad = moved | lost
        if bad.any():
            k, s, j = np.argwhere(bad)[0]
            raise ValueError(
                f"recording {k}, step {s}, agent {j} is not the pedestrian the forecasts were "
                f"aligned to ({'absent' if lost[k, s, j] else 'elsewhere'}; {int(bad.sum())} "
                "such entries): align the forecasts with these episodes "
                "(ExternalForecasts.for_episodes) or pass the episodes they were aligned with."
            )

    def config(self) -> dict:
        return {"name": self.name, "source": self.source, "horizon": self.horizon}
