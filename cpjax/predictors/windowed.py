"""A cpjax predictor's forecasts of a whole crowd scene, each made from a fixed window of
observed steps (issue #28; docs/crowds.md).

The LSTMs of the crowds study are trained on ETH/UCY windows of ``obs`` observed steps
(:func:`cpjax.data.ethucy.windows`, 8 at 0.4 s), as the cached Trajectron++ forecasts
are made from 8-step histories. So at every time index s of a scene they predict from
the window s − obs + 1 .. s of the scene's observations, never from a longer past than
they were trained on. The window holds every observed position, a pedestrian's first
one too, though the crowd runs show a pedestrian only from its first forecast on
(:func:`cpjax.data.crowds.visible`, the peers' view): Trajectron++ made that first
forecast from both observations, and a predictor given only the second would see a
newcomer standing still (``history="shown"``, the forecasts before 2026-12-22, whose
calibration maxima at κ = 1 were exactly such a newcomer's first step, 2.41 m in eth).

Such a forecast depends on the scene's time alone, not on the run: a run's agents are
every pedestrian it shows at any of its steps, and from its mission step 0 on
(t0 = obs − 1) the window lies inside the run, so every run through s holds the same
window with the same pedestrians (and padding, which is never present). The forecasts
are therefore made once per scene (:func:`window_forecasts`, one batched call per
``chunk`` times, each window's pedestrians gathered into one padded width) and served
to any batch of runs by alignment, as the cached ones are
(:meth:`cpjax.predictors.external.ExternalForecasts.of_scene`): the calibration sweep
and the closed loop read them through the predictor protocol unchanged.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.data.crowds import SceneTracks, visible
from cpjax.predictors.base import Predictor
from cpjax.predictors.external import SceneForecasts
from cpjax.validate import check_int

#: what a forecast's window holds: every observation, or what the runs show
HISTORIES = ("observed", "shown")


def scene_windows(
    tracks: SceneTracks, obs: int, first_step: str = "hidden", multiple: int = 8
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The observation window of every time index at which a pedestrian is shown.

    Returns ``(times i64[A], cols i64[A, W], pos f32[A, obs, W, 2], valid bool[A, obs,
    W])``: window a ends at time index ``times[a]`` (its last step, obs − 1, is that
    time); its columns are the pedestrians (column indices into ``tracks``, in id order)
    shown at some step of it, padded with −1 to the width W (the largest such count,
    rounded up to ``multiple``); positions are 0 where not shown, steps before the
    scene's first never shown.
    """
    obs = check_int("obs", obs, 1)
    shown = visible(tracks, first_step)
    S, P = shown.shape
    pos = np.where(shown[..., None], tracks.pos, 0.0).astype(np.float32)
    pad_v = np.concatenate([np.zeros((obs - 1, P), bool), shown])
    pad_p = np.concatenate([np.zeros((obs - 1, P, 2), np.float32), pos])
    times = np.flatnonzero(shown.any(axis=1))
    steps = times[:, None] + np.arange(obs)  # rows of the padded arrays
    in_window = pad_v[steps].any(axis=1)  # [A, P]
    n = int(in_window.sum(axis=1).max(initial=1))
    W = int(math.ceil(max(n, 1) / multiple) * multiple)
    cols = np.full((len(times), W), -1, np.int64)
    for a, row in enumerate(in_window):
        c = np.flatnonzero(row)
        cols[a, : len(c)] = c
    safe = np.maximum(cols, 0)[:, None, :]  # [A, 1, W]
    wv = np.take_along_axis(pad_v[steps], safe, axis=2) & (cols >= 0)[:, None, :]
    wp = np.take_along_axis(pad_p[steps], safe[..., None], axis=2)
    wp = np.where(wv[..., None], wp, 0.0).astype(np.float32)
    return times, cols, wp, wv


def window_forecasts(
    predictor: Predictor,
    tracks: SceneTracks,
    obs: int,
    horizon: int,
    first_step: str = "hidden",
    chunk: int = 128,
    history: str = "observed",
) -> SceneForecasts:
    """``predictor``'s forecast of every pedestrian the runs show (``first_step``, as
    :func:`~cpjax.data.crowds.crowd_episodes`) at every time index of the scene, from
    its window of ``obs`` steps (:func:`scene_windows`): ``predict`` at the window's
    last step, ``horizon`` steps ahead, with every pedestrian of the window as an agent
    (the social LSTM pools them; padding is never present). ``history``: "observed"
    (the window holds every observation, as Trajectron++'s histories do) or "shown"
    (only what the runs show). ``chunk`` windows per compiled call (one shape for the
    scene)."""
    H = check_int("horizon", horizon, 1)
    chunk = check_int("chunk", chunk, 1)
    if history not in HISTORIES:
        raise ValueError(f"history must be one of {HISTORIES}; got {history!r}.")
    inputs = "shown" if history == "observed" else first_step
    times, cols, wp, wv = scene_windows(tracks, obs, inputs)
    A, W = cols.shape
    t = jnp.asarray(obs - 1)

    def build():
        return jax.vmap(lambda params, p, v: predictor.predict(params, p, v, t, H), (None, 0, 0))

    f = predictor.jitted(("window_forecasts", obs, H), build)
    out = np.zeros((A, H, W, 2), np.float32)
    for i in range(0, A, chunk):
        p, v = wp[i : i + chunk], wv[i : i + chunk]
        m = len(p)
        if m < chunk:  # the last chunk padded to the compiled shape
            p = np.concatenate([p, np.zeros((chunk - m,) + p.shape[1:], p.dtype)])
            v = np.concatenate([v, np.zeros((chunk - m,) + v.shape[1:], v.dtype)])
        out[i : i + m] = np.asarray(f(predictor.params, jnp.asarray(p), jnp.asarray(v)))[:m]
    shown = visible(tracks, first_step)
    S, P = shown.shape
    pred = np.zeros((S, P, H, 2), np.float32)
    has = np.zeros((S, P), bool)
    a, w = np.nonzero(cols >= 0)
    s, c = times[a], cols[a, w]
    keep = shown[s, c]  # a forecast of each pedestrian shown at the window's end
    a, w, s, c = a[keep], w[keep], s[keep], c[keep]
    pred[s, c] = np.moveaxis(out, 1, 2)[a, w]
    has[s, c] = True
    anchor = np.where(has[..., None], tracks.pos, 0.0).astype(np.float32)
    if not np.isfinite(pred[has]).all():
        raise FloatingPointError(
            f"{predictor.name} made non-finite forecasts of scene {tracks.scene!r}; "
            "retrain it (the checkpoint may be damaged)."
        )
    source = f"{predictor.name} on {obs}-step windows of scene {tracks.scene}"
    return SceneForecasts(tracks.scene, tracks.ped_ids, pred, has, anchor, source)
