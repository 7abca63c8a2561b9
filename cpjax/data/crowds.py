"""Real crowds around a robot: cached forecasts of ETH/UCY scenes and the episodes they
replay (issue #28; docs/crowds.md).

The conformal-MPC peers (ACP-MPC, ECP-MPC, conformal controllers) run a robot through
real ETH/UCY scenes with cached Trajectron++ forecasts. Users pass the folder (or the
file) of those forecasts themselves; cpjax never assumes where the data live.

* :func:`load_forecasts` reads one scene's npz (``frame``, ``ped_id``, ``valid``,
  ``history``, ``pred``, ``future``; no pickle) and checks it, naming the file and the fix.
* :func:`scene_tracks` puts every pedestrian of the scene on the regular time grid of
  the forecasts (one step per time index, 0.4 s), from the histories and the futures; it
  checks that every source of a position agrees exactly and records which forecast row
  was made at each (time, pedestrian).
* :func:`crowd_episodes` replays the tracks around a robot: one recording per
  :class:`CrowdTask` (a start time, a start pose and a goal), each with its own
  pedestrian count, padded to the batch's largest and masked (``valid``), in the
  :class:`~cpjax.data.trajectories.Trajectories` layout every layer reads.
* :func:`protocol_tasks` gives the peers' runs (the scene's start pose and goal from each
  of its start times); :func:`random_tasks` a seeded set of start/goal pairs across the
  scene's walkable area (:func:`walkable_cells`) and start times, for studies at scale.

:class:`CrowdProtocol` holds the peers' settings (step, radii, unicycle limits, horizon,
steps, warm-up, goal tolerance) and :data:`SCENE_TASKS` their start pose and goal per
scene, both as the forecasts' README states them (ECP-MPC's evaluation).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cpjax.data.trajectories import Trajectories
from cpjax.validate import check_int, check_real, check_seed

#: the arrays of a forecast file (see the forecasts' README)
FORECAST_KEYS = ("frame", "ped_id", "valid", "history", "pred", "future")


@dataclasses.dataclass(frozen=True)
class CrowdProtocol:
    """The peers' navigation protocol (ECP-MPC's evaluation, the forecasts' README).

    Attributes:
      dt: s per step (the forecasts' 0.4 s).
      robot_radius, ped_radius: disc radii (m); a collision is a centre distance strictly
        below their sum (:attr:`collision_distance`).
      v_min, v_max: forward speed limits of the unicycle (m/s).
      w_min, w_max: turn-rate limits (rad/s).
      horizon: planning horizon (steps).
      steps: mission steps per run.
      warmup: the first steps only observe (the robot stands still) so online methods
        have a calibration window.
      goal_tolerance: the goal is reached within this distance (m).
      start_frames: the time indices each scene is run from.
    """

    dt: float = 0.4
    robot_radius: float = 0.4
    ped_radius: float = 1.0 / math.sqrt(2.0)
    v_min: float = -0.8
    v_max: float = 0.8
    w_min: float = -0.7
    w_max: float = 0.7
    horizon: int = 12
    steps: int = 100
    warmup: int = 15
    goal_tolerance: float = 0.6
    start_frames: tuple[int, ...] = (100, 200, 300)

    def __post_init__(self):
        check_real("CrowdProtocol.dt", self.dt, 0.0, lo_open=True)
        for name in ("robot_radius", "ped_radius", "goal_tolerance"):
            check_real(f"CrowdProtocol.{name}", getattr(self, name), 0.0)
        if not self.v_min <= 0 <= self.v_max or not self.w_min <= 0 <= self.w_max:
            raise ValueError(
                f"CrowdProtocol speed limits must contain 0 (the robot can stand still); got "
                f"v in [{self.v_min}, {self.v_max}], w in [{self.w_min}, {self.w_max}]."
            )
        check_int("CrowdProtocol.horizon", self.horizon, 1)
        steps = check_int("CrowdProtocol.steps", self.steps, 1)
        check_int("CrowdProtocol.warmup", self.warmup, 0, steps - 1)
        object.__setattr__(self, "start_frames", tuple(int(f) for f in self.start_frames))

    @property
    def collision_distance(self) -> float:
        """Robot radius + pedestrian radius: a centre distance below it is a collision."""
        return self.robot_radius + self.ped_radius


@dataclasses.dataclass(frozen=True)
class SceneTask:
    """A start pose (x, y, heading) and a goal (x, y), in the scene's world frame (m, rad)."""

    start: tuple[float, float, float]
    goal: tuple[float, float]


#: the peers' start pose and goal per scene (the forecasts' README, ECP-MPC's evaluation)
SCENE_TASKS = {
    "zara1": SceneTask((12.0, 5.0, math.pi), (3.0, 6.0)),
    "hotel": SceneTask((-1.5, 0.0, -math.pi / 2), (2.0, -6.0)),
    "eth": SceneTask((5.0, 1.0, math.pi / 2), (3.0, 10.0)),
}


@dataclasses.dataclass(frozen=True, eq=False)
class Forecasts:
    """One scene's cached forecasts (F forecast times, P slots, see the README).

    Attributes:
      scene: the scene's name (the file's stem).
      path: the file read.
      frame: i64[F] time index of each forecast (steps of ``dt``), strictly increasing.
      ped_id: i64[F, P] pedestrian id, −1 where the slot is empty.
      valid: bool[F, P] a pedestrian (with a forecast) is present.
      history: f64[F, P, L, 2] observed positions up to and including that time, most
        recent last; NaN before the track starts.
      pred: f64[F, P, H, 2] the forecast of the next H positions.
      future: f64[F, P, H, 2] the positions that followed; NaN after the track ends.
      dt: s per time index.
    """

    scene: str
    path: str
    frame: np.ndarray
    ped_id: np.ndarray
    valid: np.ndarray
    history: np.ndarray
    pred: np.ndarray
    future: np.ndarray
    dt: float = 0.4

    @property
    def horizon(self) -> int:
        """H: the forecast's length (steps)."""
        return self.pred.shape[2]

    @property
    def history_length(self) -> int:
        """L: the observed steps of each history (the current one included)."""
        return self.history.shape[2]


def forecast_file(path: str | Path, scene: str | None = None) -> Path:
    """The forecast file of ``scene`` in folder ``path``, or ``path`` itself when it is a
    file (then ``scene``, when given, must be its stem)."""
    path = Path(path)
    if path.is_dir():
        if scene is None:
            raise ValueError(f"{path} is a folder: pass scene= (one of {_scenes_in(path)}).")
        f = path / f"{scene}.npz"
        if not f.exists():
            raise FileNotFoundError(
                f"no forecasts of scene {scene!r} in {path} (it holds {_scenes_in(path)}); "
                "pass one of those scenes, or the folder that holds this one."
            )
        return f
    if not path.exists():
        raise FileNotFoundError(
            f"no forecast file at {path}; pass the folder of the cached forecasts (e.g. "
            "trajectronpp_forecasts/) with scene=, or the scene's .npz."
        )
    if scene is not None and path.stem != scene:
        raise ValueError(
            f"{path} holds the forecasts of scene {path.stem!r} (by its name), not {scene!r}; "
            f"pass scene={path.stem!r} or the file of {scene!r}."
        )
    return path


def _scenes_in(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.npz"))


def load_forecasts(path: str | Path, scene: str | None = None, dt: float = 0.4) -> Forecasts:
    """Read and check one scene's cached forecasts (never unpickles).

    Args:
      path: the forecasts' folder (with ``scene``) or one scene's ``.npz``.
      scene: the scene's name (``eth``, ``hotel``, ``zara1``, ...).
      dt: seconds per time index (0.4 for these files).
    Raises:
      FileNotFoundError: no such file (the message lists the scenes the folder holds).
      ValueError: a damaged file, a missing array, inconsistent shapes, an id without a
        pedestrian, or a forecast that is not finite; each names the file and the fix.
    """
    from cpjax.io import read_npz

    f = forecast_file(path, scene)
    what = "a scene's cached forecasts (frame, ped_id, valid, history, pred, future)"
    z = read_npz(f, FORECAST_KEYS, what)
    fix = "; re-convert the scene's forecasts or restore the file."
    frame = np.asarray(z["frame"])
    ped_id, valid = np.asarray(z["ped_id"]), np.asarray(z["valid"])
    hist, pred, fut = (np.asarray(z[k], np.float64) for k in ("history", "pred", "future"))
    if frame.ndim != 1 or not np.issubdtype(frame.dtype, np.integer):
        raise ValueError(f"{f}: frame must be i64[F]; got {frame.dtype}{list(frame.shape)}{fix}")
    F = len(frame)
    if F == 0 or ped_id.ndim != 2 or ped_id.shape[0] != F or valid.shape != ped_id.shape:
        raise ValueError(
            f"{f}: ped_id and valid must be [F, P] with F = {F} forecast times; got "
            f"{list(ped_id.shape)} and {list(valid.shape)}{fix}"
        )
    P = ped_id.shape[1]
    if valid.dtype != bool:
        raise ValueError(f"{f}: valid must be boolean; got {valid.dtype}{fix}")
    if hist.ndim != 4 or hist.shape[:2] != (F, P) or hist.shape[3] != 2 or hist.shape[2] < 1:
        raise ValueError(f"{f}: history must be f64[F, P, L, 2]; got {list(hist.shape)}{fix}")
    if pred.ndim != 4 or pred.shape[:2] != (F, P) or pred.shape[3] != 2 or pred.shape != fut.shape:
        raise ValueError(
            f"{f}: pred and future must be f64[F, P, H, 2] alike; got {list(pred.shape)} and "
            f"{list(fut.shape)}{fix}"
        )
    if np.any(np.diff(frame) <= 0) or frame[0] < 0:
        raise ValueError(f"{f}: frame must be non-negative and strictly increasing{fix}")
    if np.any(valid != (ped_id >= 0)):
        raise ValueError(f"{f}: valid must be True exactly where ped_id >= 0{fix}")
    for r in range(F):
        ids = ped_id[r][valid[r]]
        if len(np.unique(ids)) != len(ids):
            raise ValueError(f"{f}: pedestrian listed twice at frame {frame[r]}{fix}")
    bad = valid & ~(np.isfinite(pred).all(axis=(2, 3)) & np.isfinite(hist[:, :, -1]).all(-1))
    if bad.any():
        r, p = np.argwhere(bad)[0]
        raise ValueError(
            f"{f}: {int(bad.sum())} present pedestrians have a non-finite forecast or current "
            f"position; the first at frame {frame[r]}, pedestrian {ped_id[r, p]}{fix}"
        )
    return Forecasts(
        f.stem,
        str(f),
        frame.astype(np.int64),
        ped_id.astype(np.int64),
        valid,
        hist,
        pred,
        fut,
        float(check_real("dt", dt, 0.0, lo_open=True)),
    )


@dataclasses.dataclass(frozen=True, eq=False)
class SceneTracks:
    """Every pedestrian of a scene on the forecasts' time grid (one step per index).

    Attributes:
      pos: f64[S, P, 2] positions at time index s (NaN where absent).
      present: bool[S, P].
      ped_ids: i64[P] the pedestrians, sorted.
      row: i64[S, P] the forecast row (index into ``Forecasts.frame``) made at (s, p),
        −1 where none (a pedestrian's first observed step has none).
      slot: i64[S, P] that forecast's slot, −1 where none.
      scene: the scene's name; dt: s per step.
    """

    pos: np.ndarray
    present: np.ndarray
    ped_ids: np.ndarray
    row: np.ndarray
    slot: np.ndarray
    scene: str
    dt: float

    @property
    def num_steps(self) -> int:
        return self.pos.shape[0]


def scene_tracks(fc: Forecasts) -> SceneTracks:
    """The scene's tracks from the forecasts' histories and futures.

    Each position is written from every source that holds it (the current position of a
    forecast, the earlier entries of its history, the entries of its future); they must
    agree exactly, as the README states, else ``ValueError`` names the first conflict.
    """
    ids = np.unique(fc.ped_id[fc.valid])
    col = {int(p): j for j, p in enumerate(ids)}
    L, H = fc.history_length, fc.horizon
    S = int(fc.frame[-1]) + H + 1
    P = len(ids)
    pos = np.full((S, P, 2), np.nan)
    row = np.full((S, P), -1, np.int64)
    slot = np.full((S, P), -1, np.int64)
    rows, slots = np.nonzero(fc.valid)
    cols = np.array([col[int(i)] for i in fc.ped_id[rows, slots]], np.int64)
    t = fc.frame[rows]
    row[t, cols] = rows
    slot[t, cols] = slots
    # every (time, pedestrian, position) the file states, histories and futures alike
    steps = np.concatenate([t[:, None] + np.arange(-L + 1, 1), t[:, None] + np.arange(1, H + 1)], 1)
    vals = np.concatenate([fc.history[rows, slots], fc.future[rows, slots]], 1)  # [n, L+H, 2]
    who = np.broadcast_to(cols[:, None], steps.shape)
    ok = np.isfinite(vals).all(-1) & (steps >= 0)
    s, j, v = steps[ok], who[ok], vals[ok]
    pos[s, j] = v
    differ = np.any(pos[s, j] != v, axis=-1)  # the last write won; compare every source
    if differ.any():
        i = int(np.argmax(differ))
        raise ValueError(
            f"{fc.path}: the histories and futures disagree on pedestrian {ids[j[i]]} at time "
            f"index {s[i]} ({pos[s[i], j[i]].tolist()} against {v[i].tolist()}); the file is "
            "not one recording of complete tracks: re-convert the scene's forecasts."
        )
    present = np.isfinite(pos).all(-1)
    return SceneTracks(pos, present, ids.astype(np.int64), row, slot, fc.scene, fc.dt)


@dataclasses.dataclass(frozen=True)
class CrowdTask:
    """One run: the robot starts at ``start`` (x, y, heading) at time index ``frame``
    (mission step 0) and drives to ``goal`` (x, y)."""

    frame: int
    start: tuple[float, float, float]
    goal: tuple[float, float]


@dataclasses.dataclass(frozen=True, eq=False)
class CrowdEpisodes:
    """K runs through one scene: the replayed pedestrians and the robot's tasks.

    Attributes:
      agents: :class:`~cpjax.data.trajectories.Trajectories` pos f32[K, S, N, 2], valid
        bool[K, S, N]; mission step t of run k is time index ``frame[k] + t``, absolute
        step ``agents.t0 + t``; S = t0 + T + H (every forecast cell of every mission step
        t < T has its truth). N is the largest pedestrian count of the batch; the other
        runs' extra agents are padding (never valid).
      start: f64[K, 3] the robot's start pose (x, y, heading).
      goal: f64[K, 2].
      frame: i64[K] the time index of mission step 0.
      ped_ids: i64[K, N] the pedestrian of each agent column, −1 for padding.
      steps: T, the mission steps; horizon: H, the forecast steps past the last one.
      scene: the scene's name.
    """

    agents: Trajectories
    start: np.ndarray
    goal: np.ndarray
    frame: np.ndarray
    ped_ids: np.ndarray
    steps: int
    horizon: int
    scene: str

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def num_pedestrians(self) -> np.ndarray:
        """i64[K]: each run's own pedestrian count (its non-padding agents)."""
        return (self.ped_ids >= 0).sum(axis=1)

    def time_index(self, k: int, s: int) -> int:
        """The scene's time index of absolute step ``s`` of run ``k``."""
        return int(self.frame[k]) + int(s) - self.agents.t0


#: the observed steps of a run up to and including its mission step 0 (t0 = HISTORY − 1),
#: as the cached forecasts' histories hold them
HISTORY = 8


def visible(tracks: SceneTracks, first_step: str = "hidden") -> np.ndarray:
    """bool[S, P]: where the runs of :func:`crowd_episodes` show each pedestrian.

    ``"hidden"`` (the peers' view) from its first forecast on (a pedestrian's first
    observed step has none); ``"shown"``: wherever it is present."""
    if first_step not in ("hidden", "shown"):
        raise ValueError(f"first_step must be 'hidden' or 'shown'; got {first_step!r}.")
    present = tracks.present
    if first_step == "hidden":
        has = tracks.row >= 0
        first = np.where(has.any(axis=0), np.argmax(has, axis=0), tracks.num_steps)
        present = present & (np.arange(tracks.num_steps)[:, None] >= first[None])
    return present


def crowd_episodes(
    tracks: SceneTracks,
    tasks: Sequence[CrowdTask],
    steps: int,
    horizon: int,
    history: int = HISTORY,
    first_step: str = "hidden",
) -> CrowdEpisodes:
    """Replay the scene's pedestrians around one robot per task.

    Args:
      tracks: :func:`scene_tracks` of the scene.
      tasks: the runs (:func:`protocol_tasks`, :func:`random_tasks`).
      steps: T, mission steps per run.
      horizon: H, steps kept past the last mission step so every forecast made during
        the mission can be scored.
      history: observed steps up to and including mission step 0 (t0 = history − 1).
      first_step: a pedestrian's first observed step has no forecast (Trajectron++ needs
        two). ``"hidden"`` (the default, the peers' view: their loop sees only the
        pedestrians with a forecast) marks that step invalid, so a pedestrian enters the
        run with its first forecast; ``"shown"`` keeps it (a predictor must then guess a
        newcomer from one position).
    Returns:
      :class:`CrowdEpisodes`; a run's agents are the pedestrians present at any of its
      steps, in id order; positions are the tracks' own values (exact, cast to float32).
    """
    T = check_int("steps", steps, 1)
    H = check_int("horizon", horizon, 1)
    t0 = check_int("history", history, 1) - 1
    if not tasks:
        raise ValueError("tasks is empty: pass at least one CrowdTask.")
    S = t0 + T + H
    last = tracks.num_steps - 1
    present = visible(tracks, first_step)
    cols, frames = [], []
    for task in tasks:
        f = int(task.frame)
        if f - t0 < 0 or f + T > last:
            raise ValueError(
                f"a run from time index {f} needs indices {f - t0}..{f + T} of scene "
                f"{tracks.scene!r}, which has 0..{last}; choose a start time in "
                f"[{t0}, {last - T}] (valid_starts lists them)."
            )
        window = present[f - t0 : f - t0 + S]
        cols.append(np.flatnonzero(window.any(axis=0)))
        frames.append(f)
    K, N = len(tasks), max(1, max(len(c) for c in cols))
    pos = np.zeros((K, S, N, 2), np.float32)
    valid = np.zeros((K, S, N), bool)
    ped_ids = np.full((K, N), -1, np.int64)
    padded = np.concatenate([present, np.zeros((S, present.shape[1]), bool)])
    ppos = np.concatenate([tracks.pos, np.full((S, *tracks.pos.shape[1:]), np.nan)])
    for k, (f, c) in enumerate(zip(frames, cols, strict=True)):
        n = len(c)
        v = padded[f - t0 : f - t0 + S][:, c]
        valid[k, :, :n] = v
        pos[k, :, :n] = np.where(v[..., None], ppos[f - t0 : f - t0 + S][:, c], 0.0)
        ped_ids[k, :n] = tracks.ped_ids[c]
    start = np.array([t.start for t in tasks], np.float64)
    goal = np.array([t.goal for t in tasks], np.float64)
    if start.shape != (K, 3) or goal.shape != (K, 2) or not np.isfinite(start).all():
        raise ValueError("each task needs a finite start (x, y, heading) and goal (x, y).")
    meta = {"source": "crowds", "scene": tracks.scene, "steps": T, "horizon": H}
    meta["first_step"] = first_step
    agents = Trajectories(pos, valid, tracks.dt, t0, meta)
    return CrowdEpisodes(
        agents, start, goal, np.array(frames, np.int64), ped_ids, T, H, tracks.scene
    )


def protocol_tasks(scene: str, protocol: CrowdProtocol | None = None) -> list[CrowdTask]:
    """The peers' runs of ``scene``: its start pose and goal (:data:`SCENE_TASKS`) from
    each of the protocol's start times."""
    protocol = protocol or CrowdProtocol()
    if scene not in SCENE_TASKS:
        raise ValueError(
            f"the peers' protocol has no start and goal for scene {scene!r}; it has "
            f"{sorted(SCENE_TASKS)}. Pass your own CrowdTask list for other scenes."
        )
    task = SCENE_TASKS[scene]
    return [CrowdTask(f, task.start, task.goal) for f in protocol.start_frames]


def valid_starts(tracks: SceneTracks, steps: int, history: int = 8, stride: int = 1) -> np.ndarray:
    """i64[n]: every start time a run of ``steps`` mission steps fits (its history and
    its steps inside the scene), every ``stride``-th one."""
    t0 = check_int("history", history, 1) - 1
    T = check_int("steps", steps, 1)
    out = np.arange(t0, tracks.num_steps - T, check_int("stride", stride, 1))
    if out.size == 0:
        raise ValueError(f"scene {tracks.scene!r} is too short for runs of {T} steps.")
    return out


def walkable_cells(tracks: SceneTracks, cell: float = 0.5) -> tuple[np.ndarray, float]:
    """The scene's walkable area: the cells of a ``cell``-metre grid that a pedestrian
    crossed at some time. Returns (f64[n, 2] their lower-left corners, cell)."""
    c = check_real("cell", cell, 0.0, lo_open=True)
    xy = tracks.pos[tracks.present]
    corners = np.unique(np.floor(xy / c).astype(np.int64), axis=0) * c
    return corners.astype(np.float64), c


def random_tasks(
    tracks: SceneTracks,
    n: int,
    *,
    seed: int,
    steps: int,
    history: int = 8,
    min_distance: float = 5.0,
    max_distance: float = math.inf,
    clearance: float | None = None,
    cell: float = 0.5,
    max_tries: int = 1000,
) -> list[CrowdTask]:
    """A seeded set of ``n`` runs across the scene's walkable area and time.

    Each run draws, from ``numpy.random.default_rng(seed)``: a start time uniformly from
    :func:`valid_starts`; a start and a goal uniformly over :func:`walkable_cells` (a
    cell, then a uniform point inside it); the pair is redrawn until the goal is at least
    ``min_distance`` m (and at most ``max_distance`` m, e.g. what the robot can drive in
    the run) from the start and the start is more than ``clearance`` m (default the
    protocol's collision distance) from every pedestrian present at the start time.
    The heading points at the goal.
    """
    n = check_int("n", n, 1)
    rng = np.random.default_rng(check_seed("seed", seed))
    d_min = check_real("min_distance", min_distance, 0.0)
    d_max = (
        max_distance
        if max_distance == math.inf
        else check_real("max_distance", max_distance, d_min)
    )
    clear = CrowdProtocol().collision_distance if clearance is None else clearance
    clear = check_real("clearance", clear, 0.0)
    starts = valid_starts(tracks, steps, history)
    corners, c = walkable_cells(tracks, cell)
    out = []
    for _ in range(n):
        f = int(rng.choice(starts))
        here = tracks.pos[f][tracks.present[f]]
        for _ in range(max_tries):
            a, b = corners[rng.integers(len(corners), size=2)] + rng.uniform(0, c, (2, 2))
            far = d_min <= np.linalg.norm(b - a) <= d_max
            free = here.size == 0 or np.linalg.norm(here - a, axis=-1).min() > clear
            if far and free:
                break
        else:
            raise ValueError(
                f"no start/goal pair {d_min:g} to {d_max:g} m apart with {clear:g} m clearance "
                f"found in {max_tries} draws at time index {f} of scene {tracks.scene!r}; lower "
                "min_distance or clearance, or raise max_distance."
            )
        heading = math.atan2(b[1] - a[1], b[0] - a[0])
        out.append(CrowdTask(f, (float(a[0]), float(a[1]), heading), (float(b[0]), float(b[1]))))
    return out


def calibration_tasks(
    tracks: SceneTracks,
    before: int,
    steps: int,
    horizon: int,
    history: int = 8,
    stride: int = 1,
) -> list[CrowdTask]:
    """Runs for calibration that end before time index ``before``: every ``stride``-th
    start whose whole window (history, ``steps`` mission steps and the ``horizon`` their
    forecasts reach) lies at indices < ``before``. Pass the first observed index of the
    test runs (``min(frame) − t0``) so calibration never sees a test step (the time
    split of docs/crowds.md). The robot's pose plays no part in calibration: the tasks
    carry the scene's origin as start and goal."""
    t0 = check_int("history", history, 1) - 1
    T, H = check_int("steps", steps, 1), check_int("horizon", horizon, 1)
    b = check_int("before", before, 0)
    last = b - (T + H)  # a run from f uses indices f - t0 .. f + T + H - 1 < before
    frames = range(t0, last + 1, check_int("stride", stride, 1))
    if len(frames) == 0:
        raise ValueError(
            f"no calibration run of {T} steps (+{H} forecast steps, {t0 + 1} observed) ends "
            f"before time index {b} of scene {tracks.scene!r}; shorten the runs or "
            "calibrate on another scene."
        )
    return [CrowdTask(f, (0.0, 0.0, 0.0), (0.0, 0.0)) for f in frames]
