"""A sweep rerun that changes what determines its cells (goal, calibration data, T,
predictor, package version) into the same file is refused, naming the field, and is
never resumed from the stale cells or the stale chunks of an interrupted cell
(test_eval covers x0, planner and test data; test_scaling the solver).

One small sweep (the crossing scene of tests/scaling_case.py, B = 5 in chunks of 2)
is interrupted at its second cell: its first cell is written, the second's three chunks
are saved and logged. Every test reruns it on a copy."""

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
import scaling_case
from scaling_case import CFG, GOAL, X0, T

import cpjax
from cpjax.episodes.sweep import SweepFiles, load_cell, read_cells
from cpjax.io import dumps_strict, read_jsonl
from cpjax.predictors import ConstantVelocity
from cpjax.studies.cells import run_sweep

B = 5


class _Stop(Exception):
    pass


def _cal():
    return scaling_case.episodes(60, seed=3)


def _test():
    return scaling_case.episodes(B, seed=4)


def _sweep(out, cfg=CFG, predictor=None, cal=None, goal=GOAL, T=T, **kw):
    return run_sweep(
        cfg,
        ConstantVelocity() if predictor is None else predictor,
        _cal() if cal is None else cal,
        _test(),
        X0,
        goal,
        T=T,
        deltas=[0.5, 0.9],
        horizons=[4],
        out=out,
        solver="osqp",
        workers=1,
        chunk=2,
        progress=False,
        **kw,
    )


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """The folder of a sweep stopped as its second cell completes (before its row)."""
    root = tmp_path_factory.mktemp("interrupted")
    seen = []

    def stop_at_second(cell, result, table, preds):
        seen.append(cell)
        if len(seen) == 2:
            raise _Stop

    with pytest.raises(_Stop):
        _sweep(root / "sweep.jsonl", on_cell=stop_at_second)
    return root


@pytest.fixture
def sweep(interrupted, tmp_path):
    shutil.copytree(interrupted, tmp_path / "run")
    return SweepFiles(tmp_path / "run" / "sweep.jsonl")


def test_the_interrupted_sweep_resumes_from_its_logged_chunks(sweep):
    (row,) = read_cells(sweep.cells)
    assert row["delta"] == 0.5
    logged = read_jsonl(sweep.chunks)
    assert [(r["start"], r["stop"]) for r in logged] == [(0, 2), (2, 4), (4, 5)] * 2
    assert len(list((sweep.episodes / "chunks").glob("*.npz"))) == 3  # the second cell's
    rows = _sweep(sweep.cells)
    assert [r["delta"] for r in rows] == [0.5, 0.9]
    assert len(read_jsonl(sweep.chunks)) == 6  # no chunk recomputed
    for r in rows:  # every episode of both cells, the last chunk's one included
        result, episode, _ = load_cell(sweep.cell(r["cell_id"]))
        assert result.B == B and list(episode) == list(range(B))
        assert r["metrics"]["episodes"] == B


def _another_version(monkeypatch):
    monkeypatch.setattr(cpjax, "__version__", cpjax.__version__ + ".post1")
    return {}


class _OtherPredictor(ConstantVelocity):
    name = "other"


class _Weighted(ConstantVelocity):
    """Constant velocity with (unused) parameters: a trained predictor's stand-in."""

    def __init__(self, w: float):
        self._params = {"w": np.full(3, w, np.float32)}

    @property
    def params(self):
        return self._params


RERUNS = {
    "goal": lambda mp: dict(goal=GOAL + np.array([0.0, 0.5])),
    "calibration_data": lambda mp: dict(cal=scaling_case.episodes(60, seed=5)),
    "T": lambda mp: dict(T=T - 1),
    "predictor": lambda mp: dict(predictor=_OtherPredictor()),
    "version": _another_version,
}


@pytest.mark.parametrize("field", list(RERUNS))
@pytest.mark.parametrize("left", ["cells", "chunks only"])
def test_a_changed_rerun_is_refused_naming_the_field(sweep, monkeypatch, field, left):
    """Into the interrupted sweep (a written cell and a cell's logged chunks), or into
    its chunk log alone (a sweep killed before any cell was written)."""
    if left == "chunks only":
        sweep.cells.unlink()
        sweep.cell(read_jsonl(sweep.chunks)[0]["cell_id"]).unlink()
    before = sweep.cells.read_text() if sweep.cells.exists() else None
    chunks_before = sweep.chunks.read_text()
    kw = RERUNS[field](monkeypatch)
    with pytest.raises(ValueError, match=rf"another sweep run \(they differ in {field}\)"):
        _sweep(sweep.cells, **kw)
    # nothing written, nothing resumed
    assert (sweep.cells.read_text() if sweep.cells.exists() else None) == before
    assert sweep.chunks.read_text() == chunks_before


@pytest.mark.parametrize(
    "a, b",
    [
        (_Weighted(0.0), _Weighted(1.0)),  # the same class, other parameters
        (ConstantVelocity(), _OtherPredictor()),  # another class
    ],
)
def test_a_predictor_is_told_apart_by_its_class_parameters_and_name(a, b):
    from cpjax.studies.cells import run_fields

    def fields(predictor, extra=None):
        return run_fields(CFG, predictor, _cal(), _test(), X0, GOAL, T, "osqp", extra)

    def differ(f, g):
        return {k for k in f if f[k] != g[k]}

    fa = fields(a)
    assert fields(a) == fa  # the same predictor, the same fields
    assert differ(fa, fields(b)) == {"predictor"}
    # the predictor's name in the row's extra (e.g. which checkpoint) counts too
    assert differ(fa, fields(a, {"predictor": "lstm-small"})) == {"predictor"}


def test_an_unchanged_rerun_with_another_planner_copy_still_resumes(sweep):
    """An equal config object (not the same one) is the same planner: resumed."""
    rows = _sweep(sweep.cells, cfg=dataclasses.replace(CFG))
    assert [r["delta"] for r in rows] == [0.5, 0.9]
    assert len(read_jsonl(sweep.chunks)) == 6


ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["scenario1_delta_H.jsonl", "scenario1_delta_H_samples.jsonl"])
def test_the_committed_sweep_rows_keep_their_cell_ids(name):
    """The typed Cell hashes to the ids results/sweeps holds: a resumed sweep finds its
    committed cells (an id computed otherwise would redo them all)."""
    from cpjax.episodes.sweep import Cell, cell_id

    path = ROOT / "results" / "sweeps" / name
    rows = read_cells(path)
    assert rows
    for row, line in zip(rows, path.read_text().splitlines(), strict=True):
        cell = Cell.of(row)
        assert cell_id(cell, row["run"]) == row["cell_id"]
        # the row's first fields, as a fresh row writes them (Cell.to_dict, then its id)
        head = dumps_strict({**cell.to_dict(), "cell_id": row["cell_id"]})[:-1]
        assert line.startswith(head + ", ")


def test_a_row_with_an_unknown_mode_is_refused_naming_the_line(tmp_path):
    from cpjax.io import append_jsonl

    path = tmp_path / "sweep.jsonl"
    append_jsonl(path, {"delta": 0.1, "H": 3, "mode": "closed"})
    append_jsonl(path, {"delta": 0.1, "H": 3, "mode": "sideways"})
    with pytest.raises(
        ValueError, match=r"sweep.jsonl:2: mode must be one of \['open', 'closed'\]; got 'sideways'"
    ):
        read_cells(path)


def test_every_cells_table_is_its_own_delta_and_horizons_calibration():
    """The per-δ tables of one sorted score sweep (studies.cells.delta_tables) are the
    conformal API's calibration of each (δ, H) on its own."""
    from cpjax.conformal import calibrate
    from cpjax.studies.cells import delta_tables, sweep_cells

    cells = sweep_cells([0.5, 0.9, 0.5], [2, 4, 2], ["closed", "open"], T)
    assert [(c.delta, c.H, c.mode.value) for c in cells] == [
        (0.5, 2, "closed"), (0.5, 4, "closed"), (0.9, 2, "closed"), (0.9, 4, "closed"),
        (0.5, T, "open"), (0.9, T, "open"),
    ]  # fmt: skip
    tables = delta_tables(ConstantVelocity(), _cal(), T, max(c.H for c in cells), cells)
    for c in cells:
        alone = calibrate(ConstantVelocity(), _cal(), c.delta, T, c.H)
        np.testing.assert_array_equal(tables[c].C, alone.C)
        assert (tables[c].delta, tables[c].K, tables[c].p) == (alone.delta, alone.K, alone.p)


def test_the_study_calibrates_only_the_cells_left_to_run(sweep):
    """run_cells asks the study's calibration for the cells it still has to run (the
    interrupted sweep's second), and not at all once every cell is in."""
    from cpjax.episodes.sweep import Cell, run_cells
    from cpjax.studies.cells import delta_tables, run_fields

    asked = []

    def calibrate(todo):
        asked.append(list(todo))
        return delta_tables(ConstantVelocity(), _cal(), T, 4, todo)

    cells = [Cell(0.5, 4, cpjax.types.Mode.CLOSED), Cell(0.9, 4, cpjax.types.Mode.CLOSED)]
    fields = run_fields(CFG, ConstantVelocity(), _cal(), _test(), X0, GOAL, T, "osqp", None)
    kw = dict(T=T, cells=cells, calibrate=calibrate, fields=fields, out=sweep.cells)
    kw.update(solver="osqp", workers=1, chunk=2, progress=False)
    rows = run_cells(CFG, ConstantVelocity(), _test(), X0, GOAL, **kw)
    assert asked == [[cells[1]]] and [r["delta"] for r in rows] == [0.5, 0.9]
    assert run_cells(CFG, ConstantVelocity(), _test(), X0, GOAL, **kw) == rows
    assert asked == [[cells[1]]]
