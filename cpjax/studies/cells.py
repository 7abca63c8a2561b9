"""The study's side of a sweep: which cells, their tables, and what determines them.

A δ × H sweep (:class:`~cpjax.studies.sweep.SweepStudy`, ``cpjax sweep``) is a grid of
cells (:func:`sweep_cells`: every δ × H of the closed loop, the open loop once per δ at
H = T), each cell calibrated at its own δ (:func:`delta_tables`: one score sweep of the
calibration recordings at the largest H, sorted once; every δ's table is an order
statistic of the same sorted scores), and the digests of everything else that
determines a cell (:func:`run_fields`: planner, predictor, data, start, goal, T, solver,
version), which every cell id hashes. :func:`run_sweep` puts them together and hands
them to :func:`cpjax.episodes.sweep.run_cells`, which runs the cells resumably.

The episodes are imported here at module level: import this module inside a hook, not
from :mod:`cpjax.studies` (which stays cheap for the command line).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.conformal.quantile import InsufficientCalibrationData, min_calibration_size
from cpjax.conformal.table import (
    RegionTable,
    calibration_scores,
    check_horizon,
    table_from_scores,
)
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.result import BatchResult, Predictions
from cpjax.episodes.sweep import Cell, run_cells
from cpjax.io import array_digest
from cpjax.planning.config import MPCConfig
from cpjax.predictors.base import Predictor
from cpjax.types import Mode

__all__ = ["check_calibration_size", "delta_tables", "run_fields", "run_sweep", "sweep_cells"]


def run_fields(
    cfg: MPCConfig,
    predictor: Predictor,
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
    import jax

    from cpjax import __version__

    params = jax.tree_util.tree_leaves(getattr(predictor, "params", None))
    planner = json.dumps(cfg.to_dict(), sort_keys=True, default=str)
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


def sweep_cells(
    deltas: Iterable[float], horizons: Iterable[int], modes: Iterable[str | Mode], T: int
) -> list[Cell]:
    """The δ × H × mode grid in the order of the sweep's rows: per mode, per δ (in
    order, repeats dropped), per H (sorted, repeats dropped); the open loop once per δ at
    H = T whatever ``horizons`` says (Theorem 2). An H > T, or a mode that is not one,
    is refused by value."""
    hs = sorted(set(horizons))
    for H in hs:  # before any file: a row labelled H > T would hold H = T's results
        check_horizon(H, T, "the sweep's H")
    cells = []
    for mode in dict.fromkeys(Mode.of(m) for m in modes):
        for d in dict.fromkeys(deltas):
            for H in [T] if mode == Mode.OPEN else hs:
                cells.append(Cell(d, H, mode))
    return cells


def check_calibration_size(cells: Sequence[Cell], K: int, T: int) -> None:
    """Refuse, before the first cell rather than midway, a δ whose regions K calibration
    recordings cannot make finite over T steps."""
    for d in sorted({c.delta for c in cells}):
        need = min_calibration_size(d, T)
        if K < need:
            raise InsufficientCalibrationData(
                f"δ={d:g} over T={T} needs at least K={need} calibration recordings "
                f"for finite regions; the sweep has K={K}. Drop that δ or add recordings."
            )


def delta_tables(
    predictor: Predictor, cal: Trajectories, T: int, H_max: int, cells: Sequence[Cell]
) -> dict[Cell, RegionTable]:
    """Each cell's Bonferroni table at its own δ over T steps and its H: one score sweep
    of ``cal`` at ``H_max`` (scores f32[K, T, H_max], sorted once over K, with
    ``defined`` bool[T, H_max]); every δ's table is an order statistic of the same
    sorted scores, its first H columns. Refuses a δ that ``cal`` cannot calibrate
    (:func:`check_calibration_size`) before the score sweep."""
    check_calibration_size(cells, cal.num_recordings, T)
    scores, defined = calibration_scores(predictor, cal, T, H_max)
    sorted_scores = np.sort(np.asarray(scores), axis=0)
    return {
        c: table_from_scores(sorted_scores[:, :, : c.H], c.delta, T, defined=defined[:, : c.H])
        for c in cells
    }


def run_sweep(
    cfg: MPCConfig,
    predictor: Predictor,
    cal: Trajectories,
    test: Trajectories,
    x0: np.ndarray,
    goal: np.ndarray,
    *,
    T: int,
    deltas: Iterable[float],
    horizons: Iterable[int],
    modes: Iterable[str | Mode] = (Mode.CLOSED,),
    out: str | Path,
    solver: str = "condensed",
    workers: int = 2,
    processes: int = 1,
    executor: Executor | None = None,
    chunk: int | None = None,
    progress: bool = True,
    extra: dict[str, Any] | None = None,
    on_cell: Callable[[Cell, BatchResult, RegionTable, Predictions], Any] | None = None,
    lock: bool = True,
) -> list[dict[str, Any]]:
    """Run every (δ, H, mode) cell not yet in ``out`` and return all cells' rows.

    The cells are :func:`sweep_cells` (the open loop once per δ at H = T); the cells
    still to run are calibrated by :func:`delta_tables` (the score sweep at the largest
    H of the grid, run only if some cell is left); every row carries the
    :func:`run_fields` of this run. :func:`cpjax.episodes.sweep.run_cells` runs them:
    its docstring says how a run resumes, what a row holds, and the arguments from
    ``solver`` on (``on_cell`` sees each computed cell's :class:`Cell`, BatchResult,
    RegionTable and Predictions; ``chunk``: episodes per task; ``lock``: a second run
    into ``out`` stops at once).
    """
    cells = sweep_cells(deltas, horizons, modes, T)
    H_max = max((c.H for c in cells), default=T)  # the score sweep's (all cells')

    def calibrate(todo: Sequence[Cell]) -> Mapping[Cell, RegionTable]:
        return delta_tables(predictor, cal, T, H_max, todo)

    fields = run_fields(cfg, predictor, cal, test, x0, goal, T, solver, extra)
    return run_cells(
        cfg, predictor, test, x0, goal, T=T, cells=cells, calibrate=calibrate, fields=fields,
        out=out, solver=solver, workers=workers, processes=processes, executor=executor,
        chunk=chunk, progress=progress, extra=extra, on_cell=on_cell, lock=lock,
    )  # fmt: skip
