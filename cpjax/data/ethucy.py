"""ETH/UCY pedestrian data in the Social-GAN ``frame ped x y`` text format.

Users pass the folder (or files) themselves; cpjax never assumes where the data live.

* :func:`read_scene` parses one file (tab or space separated, 4 columns) and checks every
  line, naming the file and line of the first bad one.
* :func:`scene_grid` puts a scene on a regular time grid (``frame_step`` frame ids per
  sample, 10 for these files = 0.4 s), optionally resampled to another step by linear
  interpolation within each track (tracks have no internal gaps).
* :func:`windows` cuts fixed-size recordings of ``obs + pred`` samples around a focal
  pedestrian present over the whole window; the other agents are the ``num_agents − 1``
  pedestrians nearest to it at the last observed sample, chosen from observed samples
  only, so nothing about the future decides who is in the recording. Agents entering or
  leaving are masked. Mission step 0 is the last observed sample (``t0 = obs − 1``).
* :func:`load_benchmark` reads a leave-one-out benchmark from ``splits.json``.
* :func:`scene_split` gives the train and val parts of every scene that is none of the
  benchmarks it excludes (a predictor trained on them has seen none of their steps).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.data.trajectories import Trajectories

DATASET_DT = 0.4  # s between annotations (every 10 frame ids at 25 fps)
BENCHMARKS = ("eth", "hotel", "univ", "zara1", "zara2")


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """One scene file: rows f64[n, 4] of (frame, ped, x, y), sorted by frame."""

    path: str
    rows: np.ndarray

    @property
    def num_rows(self) -> int:
        return len(self.rows)

    @property
    def pedestrians(self) -> np.ndarray:
        return np.unique(self.rows[:, 1])


def read_scene(path: str | Path) -> Scene:
    """Parse a ``frame ped x y`` file; a malformed line raises naming file and line."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no ETH/UCY file at {path}")
    try:
        return _parse_scene(path)
    except UnicodeDecodeError as e:
        with open(path, "rb") as f:
            lineno = f.read(e.start).count(b"\n") + 1
        raise ValueError(
            f"{path}:{lineno}: not UTF-8/ASCII text ({e.reason} at byte {e.start}); ETH/UCY "
            "files are plain-text 'frame ped x y' lines."
        ) from None


def _parse_scene(path: Path) -> Scene:
    rows = []
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            parts = line.split()
            if len(parts) != 4:
                raise ValueError(
                    f"{path}:{lineno}: expected 4 columns (frame ped x y), found "
                    f"{len(parts)}: {line.strip()!r}"
                )
            try:
                vals = [float(p) for p in parts]
            except ValueError:
                raise ValueError(
                    f"{path}:{lineno}: non-numeric value in {line.strip()!r}"
                ) from None
            if not np.all(np.isfinite(vals)):
                raise ValueError(f"{path}:{lineno}: NaN or inf in {line.strip()!r}")
            rows.append(vals)
    if not rows:
        raise ValueError(f"{path}: no data rows.")
    arr = np.asarray(rows, np.float64)
    order = np.argsort(arr[:, 0], kind="stable")
    return Scene(str(path), arr[order])


@dataclasses.dataclass(frozen=True, eq=False)
class SceneGrid:
    """A scene on a regular grid: ``pos`` f64[F, P, 2], ``present`` bool[F, P],
    ``frame`` f64[F] (frame id of each sample, fractional when resampled), ``dt``."""

    pos: np.ndarray
    present: np.ndarray
    frame: np.ndarray
    ped_ids: np.ndarray
    dt: float
    path: str


def scene_grid(scene: Scene, frame_step: float = 10.0, dt: float = DATASET_DT) -> SceneGrid:
    """Put ``scene`` on a regular grid with ``dt`` seconds per sample.

    ``frame_step`` frame ids are ``DATASET_DT`` seconds. With ``dt`` ≠ 0.4 each track is
    linearly interpolated onto the new grid between its first and last annotation.
    """
    if dt <= 0:
        raise ValueError(f"dt must be positive; got {dt}.")
    r = scene.rows
    f0, f1 = r[:, 0].min(), r[:, 0].max()
    step = frame_step * dt / DATASET_DT
    frames = f0 + step * np.arange(int(np.floor((f1 - f0) / step + 1e-9)) + 1)
    peds = scene.pedestrians
    F, P = len(frames), len(peds)
    pos = np.zeros((F, P, 2))
    present = np.zeros((F, P), bool)
    for j, pid in enumerate(peds):
        tr = r[r[:, 1] == pid]
        fr = tr[:, 0]
        if np.any(np.diff(fr) <= 0):
            raise ValueError(f"{scene.path}: pedestrian {pid:g} has repeated frame ids.")
        if np.any(np.abs(np.diff(fr) - frame_step) > 1e-6):
            raise ValueError(
                f"{scene.path}: pedestrian {pid:g} has a gap or an irregular step in its "
                f"frame ids (expected every {frame_step:g})."
            )
        inside = (frames >= fr[0] - 1e-6) & (frames <= fr[-1] + 1e-6)
        pos[inside, j, 0] = np.interp(frames[inside], fr, tr[:, 2])
        pos[inside, j, 1] = np.interp(frames[inside], fr, tr[:, 3])
        present[inside, j] = True
    return SceneGrid(pos, present, frames, peds, dt, scene.path)


def windows(
    grid: SceneGrid,
    obs: int = 8,
    pred: int = 12,
    num_agents: int = 3,
    stride: int = 1,
) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Fixed-size recordings around focal pedestrians.

    Returns ``(pos f32[W, obs+pred, N, 2], valid bool[W, obs+pred, N], info)`` where
    agent 0 is the focal pedestrian (present throughout) and ``info`` gives each window's
    start frame, split frame (the last observed one) and pedestrian ids.
    """
    if obs < 2 or pred < 1 or num_agents < 1 or stride < 1:
        raise ValueError(
            f"need obs >= 2, pred >= 1, num_agents >= 1, stride >= 1; got "
            f"{obs}, {pred}, {num_agents}, {stride}."
        )
    L = obs + pred
    F = grid.pos.shape[0]
    out_p, out_v, info = [], [], []
    for s in range(0, F - L + 1, stride):
        pres = grid.present[s : s + L]  # [L, P]
        focal = np.flatnonzero(pres.all(axis=0))
        last = s + obs - 1
        for fj in focal:
            cand = np.flatnonzero(grid.present[last] & (np.arange(grid.pos.shape[1]) != fj))
            d = np.linalg.norm(grid.pos[last, cand] - grid.pos[last, fj], axis=-1)
            others = cand[np.argsort(d, kind="stable")][: num_agents - 1]
            agents = np.concatenate([[fj], others]).astype(int)
            p = np.zeros((L, num_agents, 2), np.float32)
            v = np.zeros((L, num_agents), bool)
            p[:, : len(agents)] = grid.pos[s : s + L, agents]
            v[:, : len(agents)] = grid.present[s : s + L, agents]
            out_p.append(p)
            out_v.append(v)
            info.append(
                {
                    "start_frame": float(grid.frame[s]),
                    "split_frame": float(grid.frame[last]),
                    "ped_ids": grid.ped_ids[agents].tolist(),
                }
            )
    if not out_p:
        return (np.zeros((0, L, num_agents, 2), np.float32), np.zeros((0, L, num_agents), bool), [])
    return np.stack(out_p), np.stack(out_v), info


def load_files(
    paths: list[str | Path],
    obs: int = 8,
    pred: int = 12,
    num_agents: int = 3,
    dt: float = DATASET_DT,
    stride: int = 1,
    meta: dict | None = None,
) -> Trajectories:
    """Windows from several scene files, as one :class:`Trajectories` (t0 = obs − 1)."""
    ps, vs, files = [], [], []
    for path in paths:
        g = scene_grid(read_scene(path), dt=dt)
        p, v, _ = windows(g, obs, pred, num_agents, stride)
        ps.append(p)
        vs.append(v)
        files.append({"file": str(path), "windows": len(p)})
    pos = np.concatenate(ps)
    if len(pos) == 0:
        raise ValueError(f"no window of {obs}+{pred} samples fits in {list(map(str, paths))}.")
    return Trajectories(
        pos,
        np.concatenate(vs),
        dt=dt,
        t0=obs - 1,
        meta={
            "source": "ethucy",
            "obs": obs,
            "pred": pred,
            "num_agents": num_agents,
            "stride": stride,
            "files": files,
            **(meta or {}),
        },
    )


def _read_splits(spec: Path) -> dict:
    """``splits.json``: {"benchmarks": {name: {"train"|"val"|"test": [files]}}}."""
    try:
        doc = json.loads(spec.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{spec} is not valid JSON ({e}).") from None
    splits = doc.get("benchmarks") if isinstance(doc, dict) else None
    if not isinstance(splits, dict) or not all(isinstance(v, dict) for v in splits.values()):
        raise ValueError(
            f'{spec} must hold {{"benchmarks": {{name: {{"train": [...], "val": [...], '
            '"test": [...]}}}}; its top level has no such "benchmarks" object.'
        )
    return splits


def load_benchmark(
    root: str | Path,
    benchmark: str,
    split: str = "test",
    **kwargs: Any,
) -> Trajectories:
    """The ``split`` ("train", "val" or "test") of a leave-one-out benchmark, from the
    ``splits.json`` in ``root``; keyword arguments go to :func:`load_files`."""
    root = Path(root)
    spec = root / "splits.json"
    if not spec.exists():
        raise FileNotFoundError(f"{root} has no splits.json; pass the ETH/UCY folder.")
    splits = _read_splits(spec)
    if benchmark not in splits:
        raise ValueError(f"unknown benchmark {benchmark!r}; choose one of {sorted(splits)}.")
    if split not in splits[benchmark]:
        raise ValueError(f"unknown split {split!r}; choose train, val or test.")
    files = splits[benchmark][split]
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files) or not files:
        raise ValueError(
            f"{spec}: benchmarks.{benchmark}.{split} must be a non-empty list of file names; "
            f"got {files!r}."
        )
    files = [root / f for f in files]
    return load_files(files, meta={"benchmark": benchmark, "split": split}, **kwargs)


@dataclasses.dataclass(frozen=True)
class SceneSplit:
    """The scenes a predictor may train on (:func:`scene_split`).

    Attributes:
      scenes: the scene files' stems trained on (e.g. ``crowds_zara02``), sorted.
      train, val: their train and val parts (paths), in the order of ``scenes``.
      excluded: benchmark → the stems of its scene files (its test split), none of which
        is in ``scenes``.
    """

    scenes: tuple[str, ...]
    train: tuple[Path, ...]
    val: tuple[Path, ...]
    excluded: dict[str, tuple[str, ...]]


def _stem(name: str, suffix: str = "") -> str:
    stem = Path(name).stem
    return stem[: -len(suffix)] if suffix and stem.endswith(suffix) else stem


def scene_split(root: str | Path, exclude: Sequence[str], scenes: Sequence[str] = ()) -> SceneSplit:
    """The train and val parts of the ETH/UCY scenes that are none of the benchmarks
    ``exclude`` (their scene files are the benchmarks' test splits in ``splits.json``).

    A scene is a file stem of the folder's train parts (``train/<stem>_train.txt``, as
    ``splits.json`` lists them, with its ``val/<stem>_val.txt``). ``scenes`` names the
    ones to use (empty: every scene not excluded); naming an excluded scene is refused,
    naming the benchmark it belongs to, so a model trained on the split has never seen
    a step of an excluded benchmark.
    """
    root = Path(root)
    spec = root / "splits.json"
    if not spec.exists():
        raise FileNotFoundError(f"{root} has no splits.json; pass the ETH/UCY folder.")
    splits = _read_splits(spec)
    excluded = {}
    for b in exclude:
        if b not in splits or not isinstance(splits[b].get("test"), list):
            raise ValueError(
                f"{spec} has no benchmark {b!r} with a test split, so its scenes cannot be "
                f"left out of training; it has {sorted(splits)}."
            )
        excluded[b] = tuple(_stem(f) for f in splits[b]["test"])
    parts: dict[str, dict[str, str]] = {"train": {}, "val": {}}
    for bench in splits.values():
        for part in parts:
            for f in bench.get(part, []):
                parts[part][_stem(f, f"_{part}")] = f
    known = sorted(parts["train"])
    out = {s for stems in excluded.values() for s in stems}
    if scenes:
        for s in scenes:
            if s not in parts["train"]:
                raise ValueError(
                    f"{spec} lists no train part of scene {s!r}; the scenes are {known}."
                )
            owner = [b for b, stems in excluded.items() if s in stems]
            if owner:
                raise ValueError(
                    f"scene {s!r} belongs to benchmark {owner[0]!r}, which is left out of "
                    "training (calibration and test scenes are never training scenes); "
                    f"train on some of {[k for k in known if k not in out]}."
                )
        chosen = sorted(dict.fromkeys(scenes))
    else:
        chosen = [s for s in known if s not in out]
    if not chosen:
        raise ValueError(
            f"every scene of {spec} is excluded ({sorted(out)}): nothing is left to train on."
        )
    missing = [s for s in chosen if s not in parts["val"]]
    if missing:
        raise ValueError(f"{spec} lists no val part of scene(s) {missing}; add them.")
    return SceneSplit(
        tuple(chosen),
        tuple(root / parts["train"][s] for s in chosen),
        tuple(root / parts["val"][s] for s in chosen),
        excluded,
    )
