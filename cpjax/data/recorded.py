"""Recorded agent trajectories from any simulator (CARLA, SUMO, a tracker): one documented
file format, a validating reader, and resampling to the MPC rate.

Format: one row per (episode, agent, time) sample.

* **CSV** with a header naming the columns ``agent_id,time,x,y`` and optionally
  ``episode`` (default 0): ``agent_id`` and ``episode`` integers, ``time`` in seconds,
  ``x, y`` in metres. Extra columns are ignored.
* **npz** with 1-D arrays of equal length named ``agent_id``, ``time``, ``x``, ``y`` and
  optionally ``episode`` (read with ``allow_pickle=False``).

Rows may come in any order. Checked, with errors naming the file, the row and the fix:
missing columns, unparsable or non-finite values, duplicate (episode, agent, time)
samples, and gaps longer than ``max_gap`` inside an agent's track.

:func:`to_trajectories` puts every episode on a common grid t_k = t_start + k·dt by
linear interpolation of each agent between its recorded samples; an agent is valid at
t_k only inside its recorded span (no extrapolation). Agents are ordered by id; an
episode with fewer agents than the largest one is padded with invalid agents.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cpjax.data.trajectories import Trajectories

COLUMNS = ("agent_id", "time", "x", "y")


@dataclass(frozen=True)
class Records:
    """Samples as flat arrays: episode i64[R], agent i64[R], time f64[R], x, y f64[R]."""

    episode: np.ndarray
    agent: np.ndarray
    time: np.ndarray
    x: np.ndarray
    y: np.ndarray

    def __len__(self) -> int:
        return len(self.time)


def _fail(path, msg: str):
    raise ValueError(f"{path}: {msg}")


def read_records(path: str | Path) -> Records:
    """Read and validate a CSV or npz recording file (see the module docstring)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no recording file at {path}")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                cols = {k: z[k] for k in z.files}
        except Exception as e:  # zip / format errors
            _fail(path, f"not a readable npz file ({e}); write it with numpy.savez.")
        missing = [c for c in COLUMNS if c not in cols]
        if missing:
            _fail(path, f"missing arrays {missing}; need {list(COLUMNS)} (+ optional episode).")
        n = len(cols["time"])
        for k in (*COLUMNS, "episode"):
            if k in cols and (cols[k].ndim != 1 or len(cols[k]) != n):
                _fail(
                    path, f"array {k!r} has shape {cols[k].shape}; all must be 1-D of length {n}."
                )
        rows = None
    else:
        cols, rows = _read_csv(path)
    ep = np.asarray(cols.get("episode", np.zeros(len(cols["time"]))))
    out = {}
    for name, arr, kind in (
        ("episode", ep, int),
        ("agent_id", cols["agent_id"], int),
        ("time", cols["time"], float),
        ("x", cols["x"], float),
        ("y", cols["y"], float),
    ):
        a = np.asarray(arr, np.float64)
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.argmax(bad))
            where = f"row {rows[i]}" if rows is not None else f"entry {i}"
            _fail(
                path,
                f"{name} is {a[i]} at {where}; every value must be finite "
                "(drop or fill the sample).",
            )
        if kind is int:
            if np.any(a != np.round(a)):
                i = int(np.argmax(a != np.round(a)))
                _fail(path, f"{name} must be an integer; got {a[i]} at entry {i}.")
            a = a.astype(np.int64)
        out[name] = a
    rec = Records(out["episode"], out["agent_id"], out["time"], out["x"], out["y"])
    if len(rec) == 0:
        _fail(path, "no samples.")
    key = np.stack([rec.episode, rec.agent], 1)
    order = np.lexsort((rec.time, rec.agent, rec.episode))
    keys, t = key[order], rec.time[order]
    same = np.all(keys[1:] == keys[:-1], axis=1) & (t[1:] == t[:-1])
    if same.any():
        i = order[int(np.argmax(same)) + 1]
        where = f"row {rows[i]}" if rows is not None else f"entry {i}"
        _fail(
            path,
            f"duplicate sample: episode {rec.episode[i]}, agent {rec.agent[i]}, time "
            f"{rec.time[i]} appears twice ({where}); keep one sample per time.",
        )
    return rec


def _read_csv(path: Path):
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return _parse_csv(path, f)
    except UnicodeDecodeError as e:
        line = _line_of_byte(path, e.start)
        _fail(path, f"line {line}: not UTF-8 text ({e.reason} at byte {e.start}); save as UTF-8.")


def _line_of_byte(path: Path, offset: int) -> int:
    """The 1-based line holding byte ``offset`` of ``path``."""
    with open(path, "rb") as f:
        return f.read(offset).count(b"\n") + 1


def _parse_csv(path: Path, f):
    reader = csv.reader(f)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        _fail(path, "empty file; need a header line agent_id,time,x,y.")
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        _fail(path, f"header {header} lacks {missing}; need agent_id,time,x,y (+ episode).")
    names = [c for c in (*COLUMNS, "episode") if c in header]
    idx = {c: header.index(c) for c in names}
    data: dict[str, list[float]] = {c: [] for c in names}
    rows = []
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            _fail(
                path,
                f"line {line_no} has {len(row)} fields; the header has {len(header)} "
                f"({','.join(header)}): {','.join(row)!r}",
            )
        for c in names:
            try:
                data[c].append(float(row[idx[c]]))
            except ValueError:
                _fail(path, f"line {line_no}: {c}={row[idx[c]]!r} is not a number.")
        rows.append(line_no)
    return {c: np.array(v) for c, v in data.items()}, rows


def write_records(path: str | Path, rec: Records) -> Path:
    """Write CSV (floats in repr, so a round trip is exact) or npz, by suffix."""
    from cpjax.io import atomic_path, atomic_save_npz

    path = Path(path)
    if path.suffix == ".npz":
        cols = dict(episode=rec.episode, agent_id=rec.agent, time=rec.time, x=rec.x, y=rec.y)
        return atomic_save_npz(path, compressed=False, **cols)
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["episode", *COLUMNS])
        for e, a, t, x, y in zip(rec.episode, rec.agent, rec.time, rec.x, rec.y, strict=True):
            w.writerow([int(e), int(a), repr(float(t)), repr(float(x)), repr(float(y))])
    return path


def records_from_trajectories(traj: Trajectories, t_offset: float = 0.0) -> Records:
    """The valid samples of ``traj`` as records (time = t_offset + step · dt)."""
    K, S, N, _ = traj.pos.shape
    e, s, a = np.nonzero(np.asarray(traj.valid))
    p = np.asarray(traj.pos, np.float64)[e, s, a]
    return Records(e.astype(np.int64), a.astype(np.int64), t_offset + s * traj.dt, p[:, 0], p[:, 1])


def to_trajectories(
    rec: Records,
    dt: float,
    *,
    t_start: float | None = None,
    num_steps: int | None = None,
    t0: int = 0,
    max_gap: float | None = None,
    allow_gaps: bool = False,
    source: str = "records",
) -> Trajectories:
    """Resample records onto the grid t_start + k·dt, k = 0..num_steps−1, per episode.

    Args:
      dt: the grid step (the MPC rate), s.
      t_start: grid origin per episode (default: each episode's first sample time).
      num_steps: grid length (default: the longest episode's span / dt + 1).
      t0: the index of mission step 0 on the grid (stored in the Trajectories).
      max_gap: the longest time between consecutive samples of an agent that is
        interpolated across (default 2.5 dt); a longer gap raises, or, with
        ``allow_gaps``, leaves the agent invalid inside it.
    Returns:
      Trajectories with pos f32[E, num_steps, N, 2], episodes in increasing id order,
      agents in increasing id order within each episode.
    """
    if not dt > 0:
        raise ValueError(f"dt must be positive; got {dt}.")
    max_gap = 2.5 * dt if max_gap is None else max_gap
    # one sort groups the samples by episode, then agent, then time; every track is a
    # contiguous slice (masks per episode and agent would cost O(episodes × samples))
    o = np.lexsort((rec.time, rec.agent, rec.episode))
    ep, ag, tt, xx, yy = rec.episode[o], rec.agent[o], rec.time[o], rec.x[o], rec.y[o]
    episodes, ep_start = np.unique(ep, return_index=True)
    ep_bounds = np.append(ep_start, len(ep))
    tracks = []  # per episode: (agent ids, their slice bounds)
    for a0, a1 in zip(ep_bounds[:-1], ep_bounds[1:], strict=True):
        agents, first = np.unique(ag[a0:a1], return_index=True)
        tracks.append((agents, np.append(first, a1 - a0) + a0))
    N = max(len(agents) for agents, _ in tracks)
    t_first, t_last = np.minimum.reduceat(tt, ep_start), np.maximum.reduceat(tt, ep_start)
    starts = t_first if t_start is None else np.full(len(episodes), float(t_start))
    spans = t_last - starts
    S = int(np.floor(max(spans) / dt + 1e-9)) + 1 if num_steps is None else int(num_steps)
    pos = np.zeros((len(episodes), S, N, 2), np.float32)
    valid = np.zeros((len(episodes), S, N), bool)
    for i, (e, (agents, bounds)) in enumerate(zip(episodes, tracks, strict=True)):
        grid = starts[i] + dt * np.arange(S)
        for j, a in enumerate(agents):
            sl = slice(bounds[j], bounds[j + 1])
            t, x, y = tt[sl], xx[sl], yy[sl]
            inside = (grid >= t[0] - 1e-9) & (grid <= t[-1] + 1e-9)
            if len(t) > 1:
                gaps = np.diff(t)
                big = gaps > max_gap + 1e-12
                if big.any() and not allow_gaps:
                    g = int(np.argmax(big))
                    raise ValueError(
                        f"{source}: episode {e}, agent {a} has no sample between t={t[g]} and "
                        f"t={t[g + 1]} ({gaps[g]:.3g} s > max_gap={max_gap:.3g} s); pass a "
                        "larger max_gap to interpolate across it, or allow_gaps=True to mark "
                        "the agent missing there."
                    )
                for g in np.nonzero(big)[0].tolist():
                    inside &= ~((grid > t[g] + 1e-9) & (grid < t[g + 1] - 1e-9))
            pos[i, inside, j, 0] = np.interp(grid[inside], t, x)
            pos[i, inside, j, 1] = np.interp(grid[inside], t, y)
            valid[i, inside, j] = True
    meta = {"source": source, "episodes": [int(e) for e in episodes], "dt": dt}
    return Trajectories(pos, valid, dt, t0, meta)
