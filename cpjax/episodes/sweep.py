"""δ × H (× controller) sweeps with shared work and resumable JSON-lines output.

Shared across cells: the calibration scores (one sweep, sorted once; every δ's table is
an order statistic of the same sorted scores) and the test predictions (one sweep at the
largest H; a cell with a smaller H reads the first H steps). Each finished cell is
appended to the JSONL file as one line and flushed; a rerun skips the cells already
there, so an interrupted sweep resumes without repeating or losing a cell (a torn last
line from a kill is dropped and that cell redone). Each row carries the digests of
everything else that determines it (:func:`run_fields`); a rerun with another planner,
predictor, data, start, goal, T, solver or version into the same file is refused with
the fields that differ, never resumed from stale cells.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.conformal.quantile import InsufficientCalibrationData, min_calibration_size
from cpjax.conformal.table import calibration_scores, table_from_scores
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.metrics import summarize
from cpjax.episodes.runner import Predictions, run_episodes
from cpjax.io import append_jsonl, array_digest, dumps_strict, loads_strict, read_jsonl
from cpjax.planning.config import MPCConfig


def cell_key(cell: dict[str, Any]) -> str:
    return json.dumps({k: cell[k] for k in ("delta", "H", "mode")}, sort_keys=True)


def run_fields(
    cfg: MPCConfig,
    predictor,
    cal: Trajectories,
    test: Trajectories,
    x0: np.ndarray,
    goal: np.ndarray,
    T: int,
    solver: str,
    extra: dict[str, Any] | None,
) -> dict[str, str]:
    """What determines a sweep's cells besides (δ, H, mode), each as a short digest: the
    planner, the predictor (its type, the row's ``extra`` and its parameters, if it has
    any), the calibration and test recordings, start, goal, T, the QP solver and the
    package version. Every row carries them; a rerun whose fields differ is refused."""
    import dataclasses

    import jax

    from cpjax import __version__

    params = jax.tree_util.tree_leaves(getattr(predictor, "params", None))
    planner = json.dumps(dataclasses.asdict(cfg), sort_keys=True, default=str)
    return {
        "planner": hashlib.sha1(planner.encode()).hexdigest()[:12],
        "predictor": f"{type(predictor).__name__}:{(extra or {}).get('predictor', '')}:"
        f"{array_digest(*params) if params else '-'}",
        "calibration_data": cal.digest(),
        "test_data": test.digest(),
        "x0": array_digest(np.asarray(x0, np.float64)),
        "goal": array_digest(np.asarray(goal, np.float64)),
        "T": str(int(T)),
        "solver": str(solver),
        "version": __version__,
    }


def _check_run(path: Path, rows: list[dict[str, Any]], fields: dict[str, str]) -> None:
    """Refuse a file whose cells another run computed, naming what differs."""
    for i, row in enumerate(rows, start=1):
        theirs = row.get("run")
        if theirs == fields:
            continue
        if not isinstance(theirs, dict):
            differ = "the file has no run fields (written by an older cpjax)"
        else:
            keys = sorted(k for k in set(fields) | set(theirs) if fields.get(k) != theirs.get(k))
            differ = "they differ in " + ", ".join(keys)
        raise ValueError(
            f"{path}:{i} holds a cell of another sweep run ({differ}); its cells would be "
            "stale here. Write to another --out, or delete the file to recompute."
        )


def read_cells(path: Path) -> list[dict[str, Any]]:
    """The rows of a sweep file (:func:`cpjax.io.read_jsonl`): a corrupt line in the
    middle raises ``ValueError`` naming the file and line; a torn last line (a kill during
    an append) is dropped and the file truncated to its complete lines, so appends stay
    valid JSONL and that cell is redone."""
    rows = read_jsonl(path)
    for i, row in enumerate(rows, start=1):
        if not isinstance(row, dict) or any(k not in row for k in ("delta", "H", "mode")):
            raise ValueError(
                f"{path}:{i}: not a sweep cell (needs delta, H and mode); is this the right file?"
            )
    return rows


def _append(path: Path, row: dict[str, Any]) -> None:
    """Append one cell as a strict JSON line (NaN → null, ±∞ → "inf"/"-inf"), fsynced."""
    append_jsonl(path, row)


def run_sweep(
    cfg: MPCConfig,
    predictor,
    cal: Trajectories,
    test: Trajectories,
    x0: np.ndarray,
    goal: np.ndarray,
    *,
    T: int,
    deltas: Iterable[float],
    horizons: Iterable[int],
    modes: Iterable[str] = ("closed",),
    out: str | Path,
    solver: str = "piqp",
    workers: int = 2,
    processes: int = 1,
    progress: bool = True,
    extra: dict[str, Any] | None = None,
    on_cell: Callable[[dict[str, Any], Any, Any, Predictions], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every (δ, H, mode) cell not yet in ``out`` and return all cells' rows.

    The open loop uses H = T whatever ``horizons`` says (Theorem 2), so it runs once per
    δ. Each row holds δ, H, mode, the metrics of :func:`~cpjax.episodes.metrics.summarize`
    and ``extra`` (e.g. the predictor's name). ``on_cell(cell, result, table, preds)``,
    if given, sees each cell computed in this run (its {δ, H, mode}, BatchResult,
    RegionTable and the shared Predictions) before its row is appended: e.g. to save
    per-episode records for the report (:func:`cpjax.report.record.record_cell`).
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fields = run_fields(cfg, predictor, cal, test, x0, goal, T, solver, extra)
    rows = read_cells(out)
    _check_run(out, rows, fields)
    done = {cell_key(c): c for c in rows}
    deltas, horizons, modes = list(deltas), sorted(set(horizons)), list(modes)
    cells = []
    for mode in modes:
        for d in deltas:
            for H in [T] if mode == "open" else horizons:
                cells.append({"delta": d, "H": H, "mode": mode})
    todo = [c for c in cells if cell_key(c) not in done]
    K = cal.num_recordings
    for d in sorted({c["delta"] for c in todo}):  # before the first cell, not midway
        need = min_calibration_size(d, T)
        if K < need:
            raise InsufficientCalibrationData(
                f"δ={d:g} over T={T} needs at least K={need} calibration recordings for "
                f"finite regions; the sweep has K={K}. Drop that δ or add recordings."
            )
    if todo:
        H_max = max(c["H"] for c in cells)
        scores, defined = calibration_scores(predictor, cal, T, H_max)
        sorted_scores = np.sort(np.asarray(scores), axis=0)
        preds = Predictions.of(predictor, test, T, H_max)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc="sweep cells", unit="cell")
        for c in todo:
            H = c["H"]
            table = table_from_scores(
                sorted_scores[:, :, :H], c["delta"], T, defined=defined[:, :H]
            )
            r = run_episodes(
                cfg,
                predictor,
                table,
                test,
                x0,
                goal,
                mode=c["mode"],
                H=c["H"],
                workers=workers,
                processes=processes,
                predictions=preds,
                solver=solver,
            )
            if on_cell is not None:
                on_cell(c, r, table, preds)
            row = {
                **c,
                **(extra or {}),
                "metrics": summarize(r, table),
                "C_t0": table.C[0].tolist(),
                "run": fields,
            }
            _append(out, row)
            # the row as it reads back from the file (strict JSON: NaN -> null, inf ->
            # "inf"), so fresh and resumed rows look the same
            done[cell_key(c)] = loads_strict(dumps_strict(row))
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"δ={c['delta']} H={c['H']} {c['mode']}")
        if bar is not None:
            bar.close()
    return [done[cell_key(c)] for c in cells]
