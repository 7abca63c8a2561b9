"""A sweep's cells (:class:`Cell`: δ, H, mode) run resumably, on any executor.

The study says which cells, with which tables, and what else determines them
(:mod:`cpjax.studies.cells`: the δ × H × mode grid, every δ's table from one sorted
score sweep, the run fields); :func:`run_cells` runs them. Shared across cells: the test
predictions (one sweep at the largest H; a cell with a smaller H reads the first H
steps; on Dask they are scattered to the workers once). The work is (cell × chunk)
tasks on a ``concurrent.futures`` executor (:mod:`cpjax.episodes.executors`); the
driver is the only writer:

* each finished chunk is saved (npz) and logged as one fsynced JSON line, so a killed
  run (driver or worker) redoes only the chunks it had not logged;
* once all chunks of a cell are in, the cell's per-episode file (``<cell id>.npz``, with
  episode ids; ``cpjax replay`` draws any episode of it) is written and the cell's row
  appended to the JSONL file; a rerun skips the cells already there (a torn last line
  from a kill is dropped and that cell redone);
* each row carries ``episodes_digest``, :func:`cell_digest` of its cell's per-episode
  file (timings aside), which ``cpjax replay`` checks before drawing from the file;
* each row carries its ``cell_id``, a hash of (δ, H, mode) and of the digests of
  everything else that determines it (the run fields the study passes in,
  :func:`cpjax.studies.cells.run_fields`); a rerun with another planner, predictor,
  data, start, goal, T, solver or version into the same file is refused with the fields
  that differ, never resumed from stale cells;
* a lock on the file makes a second concurrent run into it stop at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import numpy as np

from cpjax.conformal.table import RegionTable, check_horizon, table_arrays, table_of_arrays
from cpjax.data.trajectories import Trajectories
from cpjax.episodes.executors import chunks
from cpjax.episodes.metrics import summarize
from cpjax.episodes.runner import (
    BatchResult,
    ChunkSpec,
    Predictions,
    SharedEpisodes,
    concatenate,
    iter_chunks,
)
from cpjax.episodes.slack_check import slack_split
from cpjax.io import (
    OutputLock,
    append_jsonl,
    dumps_strict,
    loads_strict,
    npz_digest,
    read_jsonl,
    read_npz,
)
from cpjax.planning.config import MPCConfig
from cpjax.predictors.base import Predictor
from cpjax.types import Mode

log = logging.getLogger(__name__)


def _mode(value: Any, where: str) -> Mode:
    """``value`` as a :class:`~cpjax.types.Mode`, or a ValueError naming it and ``where``."""
    try:
        return Mode.of(value)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


@dataclasses.dataclass(frozen=True)
class Cell:
    """One cell of a sweep: its region level ``delta`` (δ), the steps planned ahead ``H``
    and the ``mode`` (open or closed loop). Hashable: the driver keys its cells by it.
    Its row in the JSON lines holds the same three fields (:meth:`to_dict`), and its id
    (:func:`cell_id`) hashes them."""

    delta: float
    H: int
    mode: Mode

    @classmethod
    def of(cls, row: Mapping[str, Any], where: str = "a sweep cell") -> Cell:
        """The cell of a sweep row (any mapping with ``delta``, ``H`` and ``mode``)."""
        return cls(row["delta"], row["H"], _mode(row["mode"], where))

    def to_dict(self) -> dict[str, Any]:
        """{"delta", "H", "mode"} as the cell's row holds them (the mode as its value)."""
        return {"delta": self.delta, "H": self.H, "mode": self.mode.value}

    def key(self) -> str:
        """The cell's fields as canonical JSON (sorted keys): what :func:`cell_id` hashes."""
        return json.dumps(self.to_dict(), sort_keys=True)

    def label(self) -> str:
        """ "δ=0.05 H=5 closed", for progress lines."""
        return f"δ={self.delta} H={self.H} {self.mode.value}"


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
        files = SweepFiles(
            path
            if not path.name.endswith(".chunks.jsonl")
            else (path.with_name(path.name[: -len(".chunks.jsonl")] + ".jsonl"))
        )
        raise ValueError(
            f"{path}:{i} holds a cell of another sweep run ({differ}); its cells would be "
            f"stale here. Write to another --out, or delete {files.cells}, {files.chunks} "
            f"and {files.episodes}/ to recompute."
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
        _mode(row["mode"], f"{path}:{i}")
    return rows


def _append(path: Path, row: dict[str, Any]) -> None:
    """Append one cell as a strict JSON line (NaN → null, ±∞ → "inf"/"-inf"), fsynced."""
    append_jsonl(path, row)


def cell_id(cell: Cell, fields: dict[str, str]) -> str:
    """The key of a cell: a hash of its (δ, H, mode) and of everything else that
    determines it (the run fields: planner, predictor, data, start, goal, T, solver,
    version)."""
    text = json.dumps({"cell": cell.to_dict(), "run": fields}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class SweepFiles:
    """Where a sweep whose cells go to ``cells`` (a JSONL file) writes the rest:

    * ``chunks``: ``<stem>.chunks.jsonl``, one line per finished chunk (cell id, episode
      range, file), appended and fsynced by the driver as each chunk completes;
    * ``episodes``: the folder ``<stem>_episodes/``: ``<cell id>.npz`` per finished cell
      (every episode's arrays, :meth:`BatchResult.save_npz`, with ``episode`` int[B] ids
      and the table it planned with; :func:`load_cell`), and ``chunks/`` holding the
      finished chunks of unfinished cells (removed once their cell is written).
    """

    cells: Path

    @property
    def chunks(self) -> Path:
        return self.cells.with_name(self.cells.stem + ".chunks.jsonl")

    @property
    def episodes(self) -> Path:
        return self.cells.with_name(self.cells.stem + "_episodes")

    def cell(self, cid: str) -> Path:
        return self.episodes / f"{cid}.npz"

    def chunk(self, cid: str, rng: range) -> Path:
        return self.episodes / "chunks" / f"{cid}-{rng.start}-{rng.stop}.npz"


#: a cell file's timings, left out of its digest: a recomputed cell gives the same one
TIMING_ARRAYS = ("wall_s", "solve_time_s")


def cell_digest(arrays: dict[str, Any]) -> str:
    """The digest a row holds of its cell's per-episode file (``episodes_digest``):
    :func:`cpjax.io.npz_digest` of its arrays, timings aside."""
    return npz_digest({k: v for k, v in arrays.items() if k not in TIMING_ARRAYS})


def load_cell(path: str | Path) -> tuple[BatchResult, np.ndarray, RegionTable]:
    """A finished cell's per-episode file: (BatchResult, episode ids int[B], the
    RegionTable it planned with). Errors name the file (:func:`cpjax.io.read_npz`)."""
    z = read_npz(path, ("episode", "C", "table"), "a sweep cell's episodes file")
    r = BatchResult.load_npz(path)
    try:
        return r, z["episode"], table_of_arrays(z)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


#: ``calibrate(todo)``: the table of each cell still to run (the study's calibration;
#: :func:`cpjax.studies.cells.delta_tables` for a δ × H sweep)
Calibrate = Callable[[Sequence[Cell]], Mapping[Cell, RegionTable]]


def run_cells(
    cfg: MPCConfig,
    predictor: Predictor,
    test: Trajectories,
    x0: np.ndarray,
    goal: np.ndarray,
    *,
    T: int,
    cells: Sequence[Cell],
    calibrate: Calibrate,
    fields: dict[str, str],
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
    """Run every cell of ``cells`` not yet in ``out`` and return all their rows, in the
    order of ``cells``.

    What the cells are, how each is calibrated and what else determines them is the
    study's (:func:`cpjax.studies.cells.run_sweep`: the δ × H × mode grid, the tables
    per δ from one sorted score sweep, the run fields); this runs them, resumably. Each
    row holds the cell's fields (:meth:`Cell.to_dict`), its ``cell_id``, ``extra``
    (e.g. the predictor's name), the metrics of
    :func:`~cpjax.episodes.metrics.summarize`, the table's C[0], the digest of its
    per-episode file and ``fields``.

    The work is (cell × chunk) tasks on ``executor`` (any ``concurrent.futures``
    executor, e.g. a Dask cluster's; default: ``processes`` local workers, or this
    process). The driver is the only writer: each finished chunk is saved and logged
    (:class:`SweepFiles`) as it completes, so a killed run redoes only the chunks it had
    not logged; a cell's row is appended once all its chunks are in. ``on_cell(cell,
    result, table, preds)``, if given, sees each cell computed in this run (its
    :class:`Cell`, BatchResult, RegionTable and the shared Predictions) before its row is
    appended: e.g. to save per-episode records for the report
    (:func:`cpjax.report.record.record_cell`); a dict it returns is merged into the
    row (the sweep study's ``record``: the digest of that record).

    Args:
      cells: the cells (each H ≤ T), in the order of the returned rows.
      calibrate: ``calibrate(todo)`` gives the table of each cell still to run; called
        once, before the first cell runs, and only if some cell is left.
      fields: the digests of what determines the cells besides their own fields
        (:func:`cpjax.studies.cells.run_fields`): every cell id hashes them, and a file
        whose rows or chunks hold other fields is refused, naming those that differ.
      chunk: episodes per task (default: B / the executor's width; all B in-process).
        Chunks logged with another size are recomputed.
      lock: hold a lock on ``out`` for the run: a second run into the same file stops at
        once (:class:`~cpjax.io.OutputLocked`).
    """
    cells = list(dict.fromkeys(cells))
    for c in cells:  # before any file: a row labelled H > T would hold H = T's results
        check_horizon(c.H, T, "the sweep's H")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    run = _Sweep(
        cfg=cfg, predictor=predictor, test=test, x0=x0, goal=goal, T=T, cells=cells,
        calibrate=calibrate, fields=fields, files=SweepFiles(out), solver=solver,
        workers=workers, processes=processes, executor=executor, chunk=chunk,
        progress=progress, extra=extra, on_cell=on_cell,
    )  # fmt: skip
    with OutputLock(out, kind="file") if lock else contextlib.nullcontext():
        return _run_cells(run)


@dataclasses.dataclass(frozen=True)
class _Sweep:
    """One :func:`run_cells` call's arguments (the cells deduplicated in order) and its
    files."""

    cfg: MPCConfig
    predictor: Any
    test: Trajectories
    x0: np.ndarray
    goal: np.ndarray
    T: int
    cells: list[Cell]
    calibrate: Calibrate
    fields: dict[str, str]
    files: SweepFiles
    solver: str
    workers: int
    processes: int
    executor: Any
    chunk: int | None
    progress: bool
    extra: dict[str, Any] | None
    on_cell: Callable[[Cell, BatchResult, RegionTable, Predictions], Any] | None


@dataclasses.dataclass
class _Cells:
    """The cells a sweep computes in this run, as their chunks come in: each cell's
    (cell, table) and finished chunks, the chunk ranges, and the rows so far (by cell)."""

    run: _Sweep
    fields: dict[str, str]
    done: dict[Cell, dict[str, Any]]
    ranges: list[range]
    preds: Predictions
    goal: np.ndarray  # f64[B, 2]
    tables: dict[str, tuple[Cell, RegionTable]] = dataclasses.field(default_factory=dict)
    parts: dict[str, dict[int, BatchResult]] = dataclasses.field(default_factory=dict)
    bar: Any = None

    def finish_ready(self, cid: str) -> None:
        """Write cell ``cid``'s per-episode file and row once all its chunks are in."""
        c, table = self.tables[cid]
        run, files, ranges = self.run, self.run.files, self.ranges
        if len(self.parts[cid]) < len(ranges):
            return
        r = concatenate([self.parts[cid][j] for j in range(len(ranges))])
        more = None
        if run.on_cell is not None:
            more = run.on_cell(c, r, table, self.preds)
        B = run.test.num_recordings
        r.save_npz(files.cell(cid), episode=np.arange(B), **table_arrays(table))
        # did its slack episodes have a slack-free plan? (Ipopt, at most 20 checked a cell)
        sc = slack_split(run.cfg, r, run.test, self.preds, self.goal, limit=20)
        m = dataclasses.replace(summarize(r, table), slack_check=sc).to_json()
        row = {
            **c.to_dict(),
            "cell_id": cid,
            **(run.extra or {}),
            "metrics": m,
            "C_t0": table.C[0].tolist(),
        }
        row.update(more if isinstance(more, dict) else {})
        # binds the per-episode file to this row: cpjax replay refuses one that differs
        row["episodes_digest"] = cell_digest(read_npz(files.cell(cid)))
        row["run"] = self.fields
        _append(files.cells, row)
        # the row as it reads back from the file (strict JSON: NaN -> null, inf ->
        # "inf"), so fresh and resumed rows look the same
        self.done[c] = loads_strict(dumps_strict(row))
        for rng in ranges:
            with contextlib.suppress(FileNotFoundError):
                files.chunk(cid, rng).unlink()
        del self.parts[cid]
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(c.label())


def _run_cells(run: _Sweep) -> list[dict[str, Any]]:
    """:func:`run_cells` inside its lock."""
    files, fields, cells = run.files, run.fields, run.cells
    rows = read_cells(files.cells)
    _check_run(files.cells, rows, fields)
    logged = read_jsonl(files.chunks)
    _check_run(files.chunks, logged, fields)
    done = {Cell.of(row): row for row in rows}
    todo = [c for c in cells if c not in done]
    if not todo:
        return [done[c] for c in cells]
    tables = run.calibrate(todo)  # before the first cell: a δ it cannot calibrate stops here
    executor = run.executor
    if executor is None and run.processes > 1:
        from cpjax.episodes.executors import local_pool

        executor = local_pool(run.processes)
    B = run.test.num_recordings
    x0 = np.broadcast_to(np.asarray(run.x0, np.float64), (B, 4)).copy()
    goal = np.broadcast_to(np.asarray(run.goal, np.float64), (B, 2)).copy()
    preds = Predictions.of(run.predictor, run.test, run.T, max(c.H for c in cells))
    ranges = chunks(B, run.chunk if executor is not None or run.chunk else B, executor)
    state = _Cells(run, fields, done, ranges, preds, goal)
    tasks = _plan_cells(state, todo, logged, tables)
    if run.progress:
        from tqdm import tqdm

        state.bar = tqdm(total=len(state.tables), desc="sweep cells", unit="cell")
    for cid in list(state.tables):  # cells whose every chunk a previous run finished
        state.finish_ready(cid)
    shared = SharedEpisodes.of(run.test, x0, goal, preds)
    labels = [
        "cell δ={delta}, H={H}, {mode}".format(**state.tables[t[0]][0].to_dict()) for t in tasks
    ]
    for i, r in iter_chunks(executor, shared, [(t[2], t[3]) for t in tasks], labels):
        cid, j, _, rng = tasks[i]
        files.chunk(cid, rng).parent.mkdir(parents=True, exist_ok=True)
        r.save_npz(files.chunk(cid, rng))
        chunk_row = {"cell_id": cid, "start": rng.start, "stop": rng.stop, "run": fields}
        append_jsonl(files.chunks, chunk_row)
        state.parts[cid][j] = r
        state.finish_ready(cid)
    if state.bar is not None:
        state.bar.close()
    return [done[c] for c in cells]


def _plan_cells(
    state: _Cells,
    todo: list[Cell],
    logged: list[Any],
    tables: Mapping[Cell, RegionTable],
) -> list[tuple[str, int, ChunkSpec, range]]:
    """Each cell's id and table (from ``tables``, the study's calibration), the chunks
    a previous run finished (read back into ``state.parts``), and the (cell id, chunk
    index, spec, range) tasks left to run."""
    run = state.run
    # the chunks a previous run finished (a chunk's line is written after its file)
    have = {(r["cell_id"], r["start"], r["stop"]) for r in logged if isinstance(r, dict)}
    tasks = []
    for c in todo:
        cid = cell_id(c, state.fields)
        table = tables[c]
        state.tables[cid] = (c, table)
        state.parts[cid] = {}
        spec = ChunkSpec(run.cfg, table, c.mode, c.H, run.workers, run.solver)
        for j, rng in enumerate(state.ranges):
            path = run.files.chunk(cid, rng)
            if (cid, rng.start, rng.stop) in have and path.exists():
                try:
                    state.parts[cid][j] = BatchResult.load_npz(path)
                    continue
                except Exception as e:  # a damaged file (truncated, not a zip): redo it
                    log.warning("chunk file %s is unreadable (%s); recomputing it", path, e)
            tasks.append((cid, j, spec, rng))
    return tasks
