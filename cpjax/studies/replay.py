"""Replay one episode of a sweep: the robot, the agents, the predictions and the regions.

A sweep keeps every episode of every cell (``<stem>_episodes/<cell id>.npz``, written by
:func:`cpjax.episodes.sweep.run_cells`) but not the agents or the predictions, which are
large: they are rebuilt from the study's config (``config.toml`` beside the results),
the cached recordings and the cached predictor, and checked against the digests the
cell's row carries, so a replay never draws an episode against the wrong data.

    cpjax replay results/sweeps --cell "delta=0.1,H=10,mode=closed" --episode 137 --gif e.gif
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Replayed:
    """One episode drawn: the cell's row, the episode's index and the files written."""

    row: dict[str, Any]
    episode: int
    files: list[Path]
    recomputed: bool = False  # the cell's per-episode file was missing and was rebuilt


def find_cell(rows: list[dict[str, Any]], key: str) -> dict[str, Any]:
    """The row ``key`` names: a cell id (or a unique prefix of one), or
    ``delta=D,H=H,mode=M`` (any order; mode defaults to closed)."""
    key = key.strip()
    if "=" in key:
        want: dict[str, Any] = {"mode": "closed"}
        for part in key.split(","):
            name, _, value = part.partition("=")
            name = name.strip()
            if name not in ("delta", "H", "mode"):
                raise ValueError(f"--cell {key!r}: unknown field {name!r} (use delta, H, mode).")
            want[name] = value.strip()
        hits = [
            r
            for r in rows
            if ("delta" not in want or float(want["delta"]) == float(r["delta"]))
            and ("H" not in want or int(want["H"]) == int(r["H"]))
            and want["mode"] == r["mode"]
        ]
    else:
        hits = [r for r in rows if str(r.get("cell_id", "")).startswith(key)]
    if len(hits) != 1:
        have = ", ".join(
            f"{r.get('cell_id', '?')[:8]} (delta={r['delta']},H={r['H']},mode={r['mode']})"
            for r in rows
        )
        what = "no cell" if not hits else f"{len(hits)} cells"
        raise ValueError(f"--cell {key!r} matches {what}; the sweep has: {have}.")
    return hits[0]


def replay(
    results: str | Path,
    cell: str,
    episode: int,
    *,
    png: str | Path | None = None,
    gif: str | Path | None = None,
    cache_dir: str | Path = "cache",
    progress: bool = False,
) -> Replayed:
    """Draw episode ``episode`` of the sweep cell ``cell`` of the results folder
    ``results`` (a snapshot at its closest approach to ``png``, default
    ``results/replay_<cell>_e<k>.png``; with ``gif``, an animation too)."""
    from cpjax import configfile
    from cpjax.episodes.runner import Predictions
    from cpjax.episodes.sweep import SweepFiles, load_cell, read_cells
    from cpjax.plots import figures as figs
    from cpjax.studies.base import Context, Laps, Prepared
    from cpjax.studies.cache import StudyCache
    from cpjax.studies.config import SweepConfig
    from cpjax.studies.scenario1 import scene_run_fields
    from cpjax.studies.sweep import JSONL, SweepStudy

    results = Path(results)
    if not results.is_dir():
        raise FileNotFoundError(f"{results} is not a results folder of cpjax sweep.")
    jsonl, config = results / JSONL, results / "config.toml"
    for f in (jsonl, config):
        if not f.exists():
            raise FileNotFoundError(f"{f} is missing: is {results} the folder cpjax sweep wrote?")
    row = find_cell(read_cells(jsonl), cell)
    cid = row.get("cell_id")
    if not cid:
        raise ValueError(
            f"{jsonl} was written by an older cpjax (its rows have no cell ids); rerun the "
            "sweep into a new folder to replay its episodes."
        )
    path = SweepFiles(jsonl).cell(cid)
    study = SweepStudy(configfile.load(SweepConfig, config))
    ctx = Context(results, StudyCache(cache_dir), Laps("replay", progress), progress)
    data = study.data(ctx)
    predictor, info = study.predictor(data, ctx)
    sc = study.scenario
    ours = scene_run_fields(sc, Prepared(data, predictor, info, None), data.test)
    theirs = row.get("run", {})
    differ = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
    if differ:
        raise ValueError(
            f"the study rebuilt from {config} and the cache {cache_dir} differs from the run "
            f"of cell {cid} in {', '.join(differ)}; replay with the cache that run used."
        )
    recomputed = not path.exists()
    if recomputed:  # e.g. committed results, which leave the bulky per-episode files out
        _recompute_cell(study, row, data, predictor, path, progress)
    result, ids, table = load_cell(path)
    check_cell(path, row, result, ids, table, sc, jsonl, recomputed)
    if not (int(episode) == episode and 0 <= episode < len(ids)):
        raise ValueError(f"--episode {episode} is outside 0..{len(ids) - 1} (the cell's episodes).")
    k = int(episode)
    test = data.test
    if not np.array_equal(ids, np.arange(test.num_recordings)):
        raise ValueError(f"{path} holds episodes {ids[:5]}..., not the study's test set.")
    # the predictions of every episode, so the figure's title carries the cell's verdict
    preds = Predictions.of(predictor, test, table.T, max(1, int(row["H"])))
    scene = figs.Scene(test, preds, table, sc.goal, sc.mpc.r_goal)
    stem = f"replay_{cid[:8]}_e{k}"
    files = [figs.episode_snapshot(scene, result, k, Path(png or results / f"{stem}.png"))]
    if gif:
        files.append(figs.episode_animation(scene, result, k, Path(gif)))
    return Replayed(row, k, files, recomputed)


def check_cell(
    path: Path,
    row: dict[str, Any],
    result: Any,
    ids: np.ndarray,
    table: Any,
    sc: Any,
    jsonl: Path,
    recomputed: bool,
) -> None:
    """Refuse a cell's per-episode file that is not the one its row was written from:
    its digest (``episodes_digest``, rows since issue #30; the recomputed file of a
    cell without one is ours and only logged), its episode count, x0 (every episode's
    first state) and goal (the goal test recomputed from the final positions) against
    the study's config, the regions C_{κ|0} and the metrics recounted from its episodes
    (:func:`cpjax.report.record.record_differences`). Raises ``ValueError`` naming the
    file and what differs."""
    from cpjax.episodes.sweep import cell_digest
    from cpjax.io import read_npz
    from cpjax.report.record import episode_arrays, record_differences

    problems = []
    want = row.get("episodes_digest")
    have = cell_digest(read_npz(path))
    if want is None:
        log.warning(
            "%s: its row in %s holds no digest (a sweep of an older cpjax); checked against "
            "the row's metrics only",
            path,
            jsonl,
        )
    elif have != want:
        if recomputed:
            log.warning("cell %s recomputed: its file's digest differs from the row's", path)
        else:
            problems.append(f"its digest {have} is not the row's {want}")
    n = row.get("metrics", {}).get("episodes")
    if n is not None and len(ids) != n:
        problems.append(f"it holds {len(ids)} episodes, the row {n}")
    x0 = np.asarray(sc.x0, np.float64)
    start = np.asarray(result.x)[:, 0]
    off = ~np.all(np.isclose(start, x0, rtol=0, atol=1e-9), axis=-1)
    if off.any():
        k = int(np.argmax(off))
        problems.append(
            f"x0: episode {k} starts at {tuple(np.round(start[k], 4).tolist())}, the row's "
            f"run at {tuple(x0.tolist())}"
        )
    final = np.asarray(result.x)[:, -1, :2]
    reached = np.linalg.norm(final - np.asarray(sc.goal), axis=-1) <= (
        sc.mpc.r_goal + sc.mpc.feas_tol
    )
    if not np.array_equal(reached, np.asarray(result.goal_reached)):
        k = int(np.argmax(reached != np.asarray(result.goal_reached)))
        problems.append(
            f"goal: episode {k} ends at {tuple(np.round(final[k], 4).tolist())}, which "
            f"{'reaches' if reached[k] else 'misses'} the goal {tuple(sc.goal)}, but is "
            f"marked {'reached' if result.goal_reached[k] else 'missed'}"
        )
    C0 = [None if c is None else float(c) for c in row.get("C_t0", [])]
    ours = [None if np.isnan(c) else float(c) for c in table.C[0]]
    if C0 and not (
        len(C0) == len(ours)
        and all(a == b or (a is not None and b is not None and np.isclose(a, b)) for a, b in
                zip(C0, ours, strict=True))
    ):  # fmt: skip
        problems.append("its regions C_{κ|0} are not the row's")
    problems += record_differences(episode_arrays(result, table), row.get("metrics", {}))
    if problems:
        raise ValueError(
            f"{path} does not match its row (cell {row.get('cell_id')}) in {jsonl}: "
            f"{'; '.join(problems)}. It was edited or left by another run: delete it "
            "(cpjax replay then recomputes the cell) or rerun the sweep."
        )


def _recompute_cell(study, row, data, predictor, path: Path, progress: bool) -> None:
    """Rerun a cell whose per-episode file is missing and save it at ``path``; warn if
    it does not give the row's metrics (timings aside: the episodes are deterministic)."""
    import shutil
    import tempfile

    from cpjax.episodes.metrics import without_timings
    from cpjax.episodes.sweep import SweepFiles
    from cpjax.studies.cells import run_sweep

    sc = study.scenario
    log.warning("cell %s has no per-episode file; recomputing its episodes", row["cell_id"])
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp) / "cell.jsonl"
        fresh = run_sweep(
            sc.mpc,
            predictor,
            data.cal,
            data.test,
            np.array(sc.x0),
            np.array(sc.goal),
            T=sc.T,
            deltas=[row["delta"]],
            horizons=[row["H"]],
            modes=[row["mode"]],
            out=scratch,
            solver=sc.solver,
            workers=sc.workers,
            processes=sc.processes,
            progress=progress,
            extra={"predictor": row.get("predictor")},
        )[0]
        if fresh["cell_id"] != row["cell_id"]:
            raise RuntimeError(f"recomputed cell id {fresh['cell_id']} != {row['cell_id']}")
        if without_timings(fresh["metrics"]) != without_timings(row["metrics"]):
            log.warning(
                "cell %s recomputed: its metrics differ from the row's (another machine or "
                "library version?); drawing the recomputed episodes",
                row["cell_id"],
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(SweepFiles(scratch).cell(row["cell_id"]), path)
