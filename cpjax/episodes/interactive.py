"""The agents of a closed loop: replayed recordings, or pedestrians that react to the robot.

The runner's closed loop (:func:`cpjax.episodes.runner.run_episodes`) asks its agents
four things per mission step t, for all B episodes at once:

* ``forecast(t)`` -> f32[H, N, 2, B]: the predictions Ŷ_{t+κ|t}, κ = 1..H;
* ``present(t)`` -> bool[B, N]: the agents present at t;
* ``advance(t, x_t, x_next)``: the agents move from t to t + 1 while the robots move
  from x_t to x_next (f64[B, 4]);
* ``revealed(t)`` -> (f64[B, H], bool[B, H]): after the move, the scores
  R_{t+1 | t+1−κ} of the predictions that just became scorable (column κ − 1), and which
  exist (t + 1 − κ ≥ 0) — what a region policy updates on
  (:mod:`cpjax.episodes.policies`);

and, for agents that move, at the end ``finish()``: the recordings they produced and
every prediction and score, which the runner measures margins and coverage against.

:class:`ReplayedAgents` are the recordings (the paper's Assumption 1: the agents ignore
the robot), with every prediction from the one up-front sweep
(:func:`cpjax.predictors.prediction_sweep`). :class:`ReactiveAgents` are scenario 1's
ORCA pedestrians with the robot among them (:mod:`cpjax.sim.reactive`): they start from
the recorded scene and its history, the predictor is called each step on the history so
far (no sweep: the future does not exist yet), and the scores come from the same score
function as the sweep's (:func:`cpjax.predictors.metrics.episode_scores`) on the
recordings as they are produced.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.compile import jit_cached
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.crowd_policies import egocentric_revealed
from cpjax.episodes.policies import revealed_cells
from cpjax.predictors.base import Predictor
from cpjax.predictors.metrics import episode_scores
from cpjax.sim.reactive import ReactiveConfig, Scenes, scenes_at_start, sim_config_of, step_scenes


def diagonal(scores: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray]:
    """The cells scored after mission step t from scores f[B, T, H]: column κ − 1 holds
    R_{t+1|t+1−κ} (0 where t + 1 − κ < 0), with bool[B, H] True where it exists."""
    B, _, H = scores.shape
    src, ok = revealed_cells(t, H)
    R = np.asarray(scores[:, np.maximum(src, 0), np.arange(H)], np.float64)
    return np.where(ok[None], R, 0.0), np.broadcast_to(ok, (B, H))


def observed_at(pos: np.ndarray, valid: np.ndarray, s: int) -> np.ndarray:
    """f64[B, N, 2]: positions pos f[B, S, N, 2] at absolute step s, NaN where not valid."""
    p = np.asarray(pos[:, s], np.float64)
    return np.where(np.asarray(valid)[:, s, :, None], p, np.nan)


class ReplayedAgents:
    """The recorded agents, with the up-front prediction sweep (``predictions``: a
    :class:`~cpjax.episodes.runner.Predictions` of ``episodes``, of which the policy is
    shown the first ``H`` horizons: the table's)."""

    def __init__(self, episodes: Trajectories, predictions, H: int | None = None):
        self.episodes = episodes
        self.predictions = predictions
        self._valid = np.asarray(episodes.valid)
        # a shared sweep may reach further than the table: the policy sees H columns
        self._scores = np.asarray(predictions.scores)[:, :, :H]

    def forecast(self, t: int) -> np.ndarray:
        return self.predictions.pred[t]

    def present(self, t: int) -> np.ndarray:
        return self._valid[:, self.episodes.t0 + t]

    def observed(self, t: int) -> np.ndarray:
        """f64[B, N, 2]: the agents' positions at mission step t (NaN where absent)."""
        return observed_at(self.episodes.pos, self._valid, self.episodes.t0 + t)

    def history(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(f32[B, S, N, 2], bool[B, S, N]): the recordings up to mission step t
        (S = t0 + t + 1)."""
        s = self.episodes.t0 + t + 1
        return np.asarray(self.episodes.pos[:, :s]), self._valid[:, :s]

    def advance(self, t: int, x_t: np.ndarray, x_next: np.ndarray) -> None:
        pass  # the recordings do not react

    def revealed(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        return diagonal(self._scores, t)

    def egocentric_revealed(self, t: int, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The egocentric scores of the cells revealed after step t at the robot's plans
        f[B, T, H, 2] (:func:`~cpjax.episodes.crowd_policies.egocentric_revealed`)."""
        ep = self.episodes
        return egocentric_revealed(t, plans, self.predictions.pred, ep.pos, self._valid, ep.t0)


def step_predictions(
    predictor: Predictor, pos: np.ndarray, valid: np.ndarray, t: int, H: int
) -> np.ndarray:
    """The predictions f32[B, H, N, 2] of B episodes made at absolute step ``t`` from their
    recordings pos f32[B, S, N, 2], valid bool[B, S, N] (only steps ≤ t are read): one
    jitted, vmapped call of ``predictor.predict`` (compiled once per shape)."""

    def build():
        def fn(params, p, v, tt):
            return jax.vmap(lambda pb, vb: predictor.predict(params, pb, vb, tt, H))(p, v)

        return fn

    fn = predictor.jitted(("step_predict", int(H)), build)
    return np.asarray(fn(predictor.params, jnp.asarray(pos), jnp.asarray(valid), jnp.int32(t)))


@jit_cached("episodes.interactive.score_fn", maxsize=16)
def _score_fn(t0: int, score: str):
    """Scores f32[B, T, H] of predictions f32[T, H, N, 2, B] against batch-last
    recordings (the sweep's score function)."""

    def fn(pred, pos, valid):
        return jnp.moveaxis(episode_scores(pred, pos, valid, t0, score), -1, 0)

    return fn


class ReactiveAgents:
    """Scenario 1's ORCA pedestrians with the robot among them (see the module
    docstring and :mod:`cpjax.sim.reactive`).

    Args:
      predictor: called each step on the history so far.
      episodes: the recorded test episodes whose scenes the agents start from (their
        history up to mission step 0 is kept as recorded).
      T, H: mission steps and prediction horizon.
      config: :class:`~cpjax.sim.reactive.ReactiveConfig`.
      score: the score of the cells ("max", as the runner's prediction sweep).
    """

    def __init__(
        self,
        predictor,
        episodes: Trajectories,
        T: int,
        H: int,
        config: ReactiveConfig,
        score: str = "max",
    ):
        if predictor is None:
            raise ValueError("reactive agents need a predictor: it is called every step.")
        self.config = config
        self.sim = config.sim if config.sim is not None else sim_config_of(episodes)
        self.predictor, self.T, self.H, self.score = predictor, int(T), int(H), score
        t0 = self.t0 = int(episodes.t0)
        scenes, _ = scenes_at_start(episodes, self.sim)
        recorded = np.asarray(episodes.pos)
        # the history is the recorded one; ORCA's velocities come from the re-run
        self.scenes = Scenes(recorded[:, t0].copy(), scenes.vel, scenes.goal)
        B, _, N, _ = recorded.shape
        S = t0 + T + 1
        self.pos = np.zeros((B, S, N, 2), np.float32)
        self.pos[:, : t0 + 1] = recorded[:, : t0 + 1]
        self.valid = np.asarray(episodes.valid)[:, :S].copy()
        self.dt = float(episodes.dt)
        self.meta = {**dict(episodes.meta), "reactive": config.to_dict()}
        self.pred = np.zeros((T, H, N, 2, B), np.float32)
        self._scores: np.ndarray | None = None

    def forecast(self, t: int) -> np.ndarray:
        Y = step_predictions(self.predictor, self.pos, self.valid, self.t0 + t, self.H)
        self.pred[t] = np.moveaxis(Y, 0, -1)
        return self.pred[t]

    def present(self, t: int) -> np.ndarray:
        return self.valid[:, self.t0 + t]

    def observed(self, t: int) -> np.ndarray:
        """f64[B, N, 2]: the agents' positions at mission step t (NaN where absent)."""
        return observed_at(self.pos, self.valid, self.t0 + t)

    def history(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(f32[B, S, N, 2], bool[B, S, N]): the agents' positions so far, up to mission
        step t (S = t0 + t + 1)."""
        s = self.t0 + t + 1
        return self.pos[:, :s], self.valid[:, :s]

    def advance(self, t: int, x_t: np.ndarray, x_next: np.ndarray) -> None:
        c = self.config
        self.scenes = step_scenes(
            self.scenes, x_t[:, :2], x_next[:, :2], self.sim, c.robot_radius, c.visible
        )
        self.pos[:, self.t0 + t + 1] = self.scenes.pos
        self._scores = None

    def scores(self) -> np.ndarray:
        """f32[B, T, H]: the scores of every prediction made so far against the
        recordings so far (cells not yet revealed hold meaningless values)."""
        if self._scores is None:
            pad = self.H  # so every (t, κ) slice exists; the padding is invalid
            pos = np.pad(self.pos, ((0, 0), (0, pad), (0, 0), (0, 0)))
            valid = np.pad(self.valid, ((0, 0), (0, pad), (0, 0)))
            fn = _score_fn(self.t0, self.score)
            R = fn(
                jnp.asarray(self.pred),
                jnp.asarray(np.moveaxis(pos, 0, -1)),
                jnp.asarray(np.moveaxis(valid, 0, -1)),
            )
            self._scores = np.asarray(R)
        return self._scores

    def revealed(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        return diagonal(self.scores(), t)

    def egocentric_revealed(self, t: int, plans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The egocentric scores of the cells revealed after step t at the robot's plans
        f[B, T, H, 2] (:func:`~cpjax.episodes.crowd_policies.egocentric_revealed`)."""
        return egocentric_revealed(t, plans, self.pred, self.pos, self.valid, self.t0)

    def finish(self) -> tuple[Trajectories, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(the recordings the agents produced, as Trajectories with mission steps
        0..T; (pred f32[T, H, N, 2, B], scores f32[B, T, H], defined bool[T, H]))."""
        traj = Trajectories(self.pos, self.valid, self.dt, self.t0, self.meta)
        t = np.arange(self.T)[:, None]
        kappa = np.arange(1, self.H + 1)[None, :]
        defined = self.t0 + t + kappa <= self.pos.shape[1] - 1
        return traj, (self.pred.copy(), self.scores().copy(), defined)
