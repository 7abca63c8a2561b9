"""Bad inputs and faults, as a new user meets them (issue #17): one table of cases.

Each case runs the CLI in-process (``cpjax.cli.main``) or calls the library, and checks
the exit code or exception class and that the message names the offending thing (a
path, a parameter, a line, a value). Subprocesses are used only for SIGINT and for a
second process holding a lock. Categories: data files, parameters, checkpoints, solver
faults, interruption, concurrency, output paths.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from cpjax.cli import main

ROOT = Path(__file__).resolve().parents[1]


# --- fixtures shared by the cases ----------------------------------------------------
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Small valid inputs, made once: recordings, a checkpoint, a CSV, ETH files."""
    d = tmp_path_factory.mktemp("inputs")
    from cpjax.sim.synthetic import WalkerConfig, random_walkers

    cal = random_walkers(120, 0, WalkerConfig(num_steps=12, t0=4))
    cal.save(d / "cal.npz")
    random_walkers(30, 1, WalkerConfig(num_steps=12, t0=4)).save(d / "small.npz")
    (d / "records.csv").write_text("episode,agent_id,time,x,y\n0,0,0.0,0.0,0.0\n0,0,0.5,0.5,0.0\n")
    (d / "eth").mkdir()
    (d / "eth" / "a.txt").write_text("0 1 0.0 0.0\n10 1 0.4 0.0\n")
    (d / "eth" / "splits.json").write_text(
        json.dumps({"benchmarks": {"zara1": {"train": ["a.txt"], "val": [], "test": ["a.txt"]}}})
    )
    import jax

    from cpjax.predictors import checkpoint
    from cpjax.predictors.lstm import LSTMConfig, LSTMPredictor

    cfg = LSTMConfig(model="lstm", hidden=8)
    pred = LSTMPredictor(cfg, LSTMPredictor.init_params(cfg, jax.random.key(0), 3))
    checkpoint.save(pred, d / "ckpt")
    return d


def _copy_ckpt(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


@dataclass
class Case:
    """``run(files, tmp) -> argv list`` (CLI) or a callable raising (library)."""

    id: str
    category: str
    argv: Callable | None = None  # (files, tmp) -> list[str]
    call: Callable | None = None  # (files, tmp) -> None, expected to raise
    code: int | None = None  # expected exit code (CLI)
    exc: type | tuple | None = None  # expected exception class (library)
    match: str = ""  # regex the message must contain (the offending thing)


def _w(path: Path, data: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    (path.write_bytes if isinstance(data, bytes) else path.write_text)(data)
    return path


def _csv(tmp: Path, body: str | bytes) -> str:
    return str(_w(tmp / "r.csv", body))


def _calibrate(f: Path, data: str | Path, *extra: str) -> list[str]:
    return ["calibrate", "--data", str(data), "--T", "4", "--delta", "0.5", *extra]


def _npz_without_meta(tmp: Path) -> str:
    p = tmp / "nometa.npz"
    np.savez(p, pos=np.zeros((2, 5, 1, 2), np.float32))
    return str(p)


def _npz_with_nan(tmp: Path) -> str:
    p = tmp / "nan.npz"
    pos = np.zeros((2, 5, 1, 2), np.float32)
    pos[1, 3, 0, 0] = np.nan
    np.savez(
        p,
        pos=pos,
        valid=np.ones((2, 5, 1), bool),
        dt=np.float64(0.5),
        t0=np.int64(1),
        meta=np.array("{}"),
        format_version=np.int64(1),
    )
    return str(p)


def _truncated(f: Path, tmp: Path) -> str:
    b = (f / "cal.npz").read_bytes()
    return str(_w(tmp / "trunc.npz", b[: len(b) // 2]))


def _corrupt_jsonl(f, tmp):
    from cpjax.episodes.sweep import read_cells

    p = _w(tmp / "s.jsonl", '{"delta": 0.1, "H": 5, "mode": "closed"}\n{"delta": 0.1,\n{}\n')
    read_cells(p)


def _ckpt_bad_json(f, tmp):
    d = _copy_ckpt(f / "ckpt", tmp / "ck")
    (d / "predictor.json").write_text("{not json")
    return _calibrate(f, f / "cal.npz", "--predictor", str(d))


def _ckpt_bad_params(f, tmp):
    d = _copy_ckpt(f / "ckpt", tmp / "ck")
    (d / "params.msgpack").write_bytes(b"\x00garbage")
    return _calibrate(f, f / "cal.npz", "--predictor", str(d))


def _ckpt_wrong_format(f, tmp):
    d = _copy_ckpt(f / "ckpt", tmp / "ck")
    meta = json.loads((d / "predictor.json").read_text())
    meta["format"] = "something-else"
    (d / "predictor.json").write_text(json.dumps(meta))
    return _calibrate(f, f / "cal.npz", "--predictor", str(d))


def _ckpt_wrong_shape(f, tmp):
    d = _copy_ckpt(f / "ckpt", tmp / "ck")
    meta = json.loads((d / "predictor.json").read_text())
    meta["model_config"]["hidden"] = 16
    del meta["params_sha256"]
    (d / "predictor.json").write_text(json.dumps(meta))
    return _calibrate(f, f / "cal.npz", "--predictor", str(d))


def _save_nan_params(f, tmp):
    import jax

    from cpjax.predictors import checkpoint
    from cpjax.predictors.lstm import LSTMConfig, LSTMPredictor

    cfg = LSTMConfig(model="lstm", hidden=8)
    params = LSTMPredictor.init_params(cfg, jax.random.key(0), 3)
    params = jax.tree.map(lambda x: x * np.nan, params)
    try:
        checkpoint.save(LSTMPredictor(cfg, params), tmp / "nanck")
    finally:
        assert not (tmp / "nanck").exists()


# --- solver faults -------------------------------------------------------------------
def _mpc_problem(T=8):
    from cpjax.planning import MPCConfig

    cfg = MPCConfig(max_iter=15, dt=0.25)
    Y = np.tile(np.array([[[0.0, 0.1]]]), (T, 1, 1))
    return cfg, np.array([-2.0, 0.0, 0.0, 0.0]), Y, np.ones((T, 1), bool), np.array([2.0, 0.0])


def _solver_status(backend_cls, C_value=0.4):
    from cpjax.planning import solve_mpc

    cfg, x0, Y, present, goal = _mpc_problem()
    backend = backend_cls() if backend_cls is not None else None
    return solve_mpc(cfg, x0, Y, present, np.full(len(Y), C_value), goal, backend=backend)


class _ErrorBackend:
    """A QP backend that always reports a solver error."""

    def __new__(cls):
        from cpjax.planning.backends import OSQPBackend, QPResult
        from cpjax.types import QPStatus

        class B(OSQPBackend):
            def solve(self, st, data, warm_x=None, warm_y=None):
                return QPResult(QPStatus.ERROR, None, None, 0, 0.0, "injected fault")

        return B()


class _CrashBackend:
    def __new__(cls):
        from cpjax.planning.backends import OSQPBackend

        class B(OSQPBackend):
            def solve(self, *a, **k):
                raise RuntimeError("injected QP crash")

        return B()


def _raise_reported(fn):
    """Turn a reported (not raised) status into an exception the table can check."""

    def call(f, tmp):
        raise LookupError(fn())

    return call


def _status_of_error_backend():
    return f"status {_solver_status(_ErrorBackend).status.value}"


def _status_of_infinite_region():
    return f"status {_solver_status(None, np.inf).status.value}"


def _runner_bad_solver(f, tmp):
    from cpjax.conformal import table_from_scores
    from cpjax.data import Trajectories
    from cpjax.episodes import run_episodes
    from cpjax.planning import MPCConfig
    from cpjax.predictors import ConstantVelocity

    test = Trajectories.load(f / "small.npz")
    table = table_from_scores(np.full((50, 4, 4), 0.3), 0.5, 4)
    cfg = MPCConfig(dt=test.dt)
    run_episodes(
        cfg, ConstantVelocity(), table, test.subset(slice(0, 1)), np.array([-2.0, 0, 0, 0]),
        np.array([2.0, 0]), solver="cplex",
    )  # fmt: skip


# --- library-level parameter and API cases ------------------------------------------
def _lib(expr):
    def call(f, tmp):
        expr()

    return call


def _cc(**kw):
    from cpjax.sim.circle_crossing import CircleCrossingConfig

    return lambda: CircleCrossingConfig(**kw)


def _walker(**kw):
    from cpjax.sim.synthetic import WalkerConfig

    return lambda: WalkerConfig(**kw)


def _train_cfg(**kw):
    from cpjax.predictors.train import TrainConfig

    return lambda: TrainConfig(**kw)


def _table_no_T():
    from cpjax.conformal import table_from_scores

    table_from_scores(np.ones((10, 1, 3)), 0.1)


def _radius_out_of_range():
    from cpjax.conformal import table_from_scores

    table_from_scores(np.random.default_rng(0).random((40, 3, 4)), 0.5, 3).radius(0, 0)


def _coverage_nan():
    from cpjax.conformal import coverage_from_scores, table_from_scores

    table = table_from_scores(np.random.default_rng(0).random((40, 2, 2)), 0.5, 2)
    R = np.zeros((3, 2, 2))
    R[2, 1, 0] = np.nan
    coverage_from_scores(table, R)


def _quantile_negative():
    from cpjax.conformal import conformal_quantile

    conformal_quantile(np.array([[0.1], [-0.2], [0.3]]), 0.5)


def _too_few_for_T():
    from cpjax.conformal import table_from_scores

    table_from_scores(np.random.default_rng(0).random((50, 20, 5)), 0.05, 20)


def _split_too_large():
    from cpjax.data import Trajectories

    Trajectories(np.zeros((5, 3, 1, 2), np.float32), dt=0.1).split([3, 3], seed=0)


def _traj_bad_dt():
    from cpjax.data import Trajectories

    Trajectories(np.zeros((1, 3, 1, 2), np.float32), dt=float("nan"))


def _aci_nan():
    from cpjax.conformal import aci

    aci(np.array([[0.1], [np.nan], [0.2]]), 0.1)


def _config(tmp: Path, text: str, cmd: str = "reproduce") -> list[str]:
    """A --config file of ``text`` for ``cpjax reproduce scenario1`` (or sweep)."""
    path = _w(tmp / "c.toml", text)
    head = ["reproduce", "scenario1"] if cmd == "reproduce" else ["sweep"]
    return [*head, "--config", str(path), "--out", str(tmp / "res"), "--quiet"]


def _table_other_T():
    from cpjax.conformal import table_from_scores

    table_from_scores(np.random.default_rng(0).random((40, 3, 3)), 0.5, 12)


def _table_of_strings():
    from cpjax.conformal import table_from_scores

    table_from_scores(np.full((40, 3, 3), "0.2"), 0.5, 3)


def _runner_H_beyond_T(f, tmp):
    from cpjax.conformal import table_from_scores
    from cpjax.data import Trajectories
    from cpjax.episodes import run_episodes
    from cpjax.planning import MPCConfig
    from cpjax.predictors import ConstantVelocity

    table = table_from_scores(np.full((50, 4, 4), 0.3), 0.5, 4)
    wide = dataclasses.replace(table, C=np.full((4, 6), 0.3))  # H = 6 > T = 4
    test = Trajectories.load(f / "small.npz")
    run_episodes(MPCConfig(dt=test.dt), ConstantVelocity(), wide, test, np.array([-5.0, 0, 0, 0]),
                 np.array([5.0, 0]), mode="closed", progress=False)  # fmt: skip


def _interrupted_write(f, tmp):
    from cpjax.io import atomic_path

    p = _w(tmp / "keep.json", '{"ok": true}')
    try:
        with atomic_path(p) as t:
            t.write_text("{half")
            raise KeyboardInterrupt("simulated Ctrl-C during a write")
    finally:
        assert p.read_text() == '{"ok": true}'
        assert [x.name for x in tmp.iterdir()] == ["keep.json"]


def _locked_by_self(argv_fn, target_fn, kind):
    """Hold the output lock in this process (a second open file description conflicts
    like another process would), then run the CLI on the same output."""

    def argv(f, tmp):
        from cpjax.io import OutputLock

        lock = OutputLock(target_fn(tmp), kind)
        lock.acquire()
        _HELD.append(lock)
        return argv_fn(f, tmp)

    return argv


_HELD: list = []


@pytest.fixture(autouse=True)
def _release_locks():
    yield
    while _HELD:
        _HELD.pop().release()


CASES = [
    # --- data files ------------------------------------------------------------------
    Case(
        "npz-missing",
        "data",
        lambda f, t: _calibrate(f, t / "nope.npz"),
        code=2,
        match=r"no trajectory file at .*nope\.npz",
    ),
    Case(
        "npz-not-a-zip",
        "data",
        lambda f, t: _calibrate(f, _w(t / "x.npz", b"hello")),
        code=2,
        match=r"x\.npz is not a readable \.npz",
    ),
    Case(
        "npz-truncated",
        "data",
        lambda f, t: _calibrate(f, _truncated(f, t)),
        code=2,
        match=r"trunc\.npz",
    ),
    Case(
        "npz-missing-fields",
        "data",
        lambda f, t: _calibrate(f, _npz_without_meta(t)),
        code=2,
        match=r"nometa\.npz is not a cpjax trajectory file: missing",
    ),
    Case(
        "npz-nan-position",
        "data",
        lambda f, t: _calibrate(f, _npz_with_nan(t)),
        code=2,
        match=r"non-finite.*recording 1, step 3, agent 0",
    ),
    Case(
        "csv-extra-field",
        "data",
        lambda f, t: [
            "data",
            "import",
            _csv(t, "agent_id,time,x,y\n0,0,0,0\n0,1,1,1,9\n"),
            "--dt",
            "0.5",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"r\.csv: line 3 has 5 fields; the header has 4",
    ),
    Case(
        "csv-missing-column",
        "data",
        lambda f, t: [
            "data",
            "import",
            _csv(t, "agent_id,time,x\n0,0,0\n"),
            "--dt",
            "0.5",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"r\.csv: header .* lacks \['y'\]",
    ),
    Case(
        "csv-not-a-number",
        "data",
        lambda f, t: [
            "data",
            "import",
            _csv(t, "agent_id,time,x,y\n0,0,abc,0\n"),
            "--dt",
            "0.5",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"line 2: x='abc' is not a number",
    ),
    Case(
        "csv-not-utf8",
        "data",
        lambda f, t: [
            "data",
            "import",
            _csv(t, b"agent_id,time,x,y\n0,0,\xff\xfe,0\n"),
            "--dt",
            "0.5",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"r\.csv: line 2: not UTF-8",
    ),
    Case(
        "csv-duplicate-sample",
        "data",
        lambda f, t: [
            "data",
            "import",
            _csv(t, "agent_id,time,x,y\n0,0,0,0\n0,0,1,1\n"),
            "--dt",
            "0.5",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"duplicate sample: episode 0, agent 0, time 0\.0",
    ),
    Case(
        "csv-nan",
        "data",
        lambda f, t: [
            "data",
            "import",
            _csv(t, "agent_id,time,x,y\n0,0,nan,0\n"),
            "--dt",
            "0.5",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"x is nan at row 2",
    ),
    Case(
        "csv-empty",
        "data",
        lambda f, t: ["data", "import", _csv(t, ""), "--dt", "0.5", "--out", str(t / "o.npz")],
        code=2,
        match=r"r\.csv: empty file",
    ),
    Case(
        "eth-not-utf8",
        "data",
        lambda f, t: [
            "data",
            "ethucy",
            str(_w(t / "s.txt", b"0 1 0 0\n1 1 \xe9 0\n")),
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"s\.txt:2: not UTF-8",
    ),
    Case(
        "eth-three-columns",
        "data",
        lambda f, t: [
            "data",
            "ethucy",
            str(_w(t / "s.txt", "0 1 0.0\n")),
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"s\.txt:1: expected 4 columns",
    ),
    Case(
        "eth-splits-not-json",
        "data",
        lambda f, t: [
            "data",
            "ethucy",
            str(_w(t / "e" / "splits.json", "{oops").parent),
            "--benchmark",
            "zara1",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"splits\.json is not valid JSON",
    ),
    Case(
        "eth-splits-no-benchmarks",
        "data",
        lambda f, t: [
            "data",
            "ethucy",
            str(_w(t / "e" / "splits.json", "[1, 2]").parent),
            "--benchmark",
            "zara1",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"splits\.json must hold .*benchmarks",
    ),
    Case(
        "eth-splits-bad-list",
        "data",
        lambda f, t: [
            "data",
            "ethucy",
            str(_w(t / "e" / "splits.json", '{"benchmarks": {"zara1": {"test": "a.txt"}}}').parent),
            "--benchmark",
            "zara1",
            "--out",
            str(t / "o.npz"),
        ],
        code=2,
        match=r"benchmarks\.zara1\.test must be a non-empty list",
    ),
    Case(
        "jsonl-corrupt-middle-line",
        "data",
        call=_corrupt_jsonl,
        exc=ValueError,
        match=r"s\.jsonl:2: corrupt line",
    ),
    # --- parameters -----------------------------------------------------------------
    Case(
        "dt-nan",
        "parameters",
        lambda f, t: ["data", "synthetic", "--dt", "nan", "--out", str(t / "o.npz")],
        code=2,
        match=r"argument --dt: must be a finite number, got nan",
    ),
    Case(
        "horizons-zero",
        "parameters",
        lambda f, t: ["sweep", "--horizons", "0"],
        code=2,
        match=r"argument --horizons: each horizon H must be >= 1",
    ),
    Case(
        "sweep-delta-out-of-range",
        "parameters",
        lambda f, t: ["sweep", "--deltas", "0.05,1.5"],
        code=2,
        match=r"argument --deltas: .*1\.5",
    ),
    Case(
        "calibrate-delta",
        "parameters",
        lambda f, t: ["calibrate", "--data", str(f / "cal.npz"), "--delta", "1.5"],
        code=2,
        match=r"argument --delta: delta must lie strictly between 0 and 1.*1\.5",
    ),
    Case(
        "seed-negative",
        "parameters",
        lambda f, t: ["data", "synthetic", "--seed", "-1", "--out", str(t / "o.npz")],
        code=2,
        match=r"argument --seed: must be an integer >= 0, got -1",
    ),
    Case(
        "T-zero",
        "parameters",
        lambda f, t: ["calibrate", "--data", str(f / "cal.npz"), "--T", "0"],
        code=2,
        match=r"argument --T",
    ),
    Case(
        "lr-nan",
        "parameters",
        lambda f, t: ["train", "--data", str(f / "cal.npz"), "--lr", "nan", "--out", str(t / "ck")],
        code=2,
        match=r"TrainConfig\.lr must be a finite number in \(0, inf\); got nan",
    ),
    Case(
        "num-zero",
        "parameters",
        lambda f, t: ["data", "orca", "--num", "0", "--out", str(t / "o.npz")],
        code=2,
        match=r"argument --num",
    ),
    Case(
        "K-too-small",
        "parameters",
        lambda f, t: ["calibrate", "--data", str(f / "small.npz"), "--T", "5", "--delta", "0.05"],
        code=2,
        match=r"K=30 .*too few.*at least K=99",
    ),
    Case(
        "T-longer-than-recordings",
        "parameters",
        lambda f, t: ["calibrate", "--data", str(f / "cal.npz"), "--T", "50"],
        code=2,
        match=r"T=50 mission steps need recordings",
    ),
    Case(
        "unknown-command",
        "parameters",
        lambda f, t: ["fly"],
        code=2,
        match=r"invalid choice: 'fly'",
    ),
    Case(
        "eps-nan",
        "parameters",
        lambda f, t: [
            "evaluate",
            "--cal",
            str(f / "cal.npz"),
            "--test",
            str(f / "small.npz"),
            "--T",
            "4",
            "--delta",
            "0.5",
            "--x0=-5,0,0,0",
            "--goal",
            "5,0",
            "--eps",
            "nan",
            "--quiet",
        ],
        code=2,
        match=r"eps",
    ),
    Case(
        "x0-outside-box",
        "parameters",
        lambda f, t: [
            "evaluate",
            "--cal",
            str(f / "cal.npz"),
            "--test",
            str(f / "small.npz"),
            "--T",
            "4",
            "--delta",
            "0.5",
            "--x0=-500,0,0,0",
            "--goal",
            "5,0",
            "--quiet",
        ],
        code=2,
        match=r"x0.*outside",
    ),
    Case(
        "circle-crossing-config",
        "parameters",
        call=_lib(_cc(sample_dt=float("nan"))),
        exc=ValueError,
        match=r"CircleCrossingConfig\.sample_dt .* got nan",
    ),
    Case(
        "walker-config",
        "parameters",
        call=_lib(_walker(num_steps=10, t0=12)),
        exc=ValueError,
        match=r"WalkerConfig\.t0 must be an integer in \[0, 9\]; got 12",
    ),
    Case(
        "train-config",
        "parameters",
        call=_lib(_train_cfg(epochs=0)),
        exc=ValueError,
        match=r"TrainConfig\.epochs .* got 0",
    ),
    Case(
        "trajectories-dt",
        "parameters",
        call=_lib(_traj_bad_dt),
        exc=ValueError,
        match=r"dt must be a positive number",
    ),
    Case(
        "split-too-large",
        "parameters",
        call=_lib(_split_too_large),
        exc=ValueError,
        match=r"split counts \[3, 3\] \(sum 6\)",
    ),
    Case("table-needs-T", "parameters", call=_lib(_table_no_T), exc=TypeError, match=r"'T'"),
    Case(
        "radius-bounds",
        "parameters",
        call=_lib(_radius_out_of_range),
        exc=IndexError,
        match=r"kappa=0 is outside the table's \[1, 4\]",
    ),
    Case(
        "test-scores-nan",
        "parameters",
        call=_lib(_coverage_nan),
        exc=ValueError,
        match=r"test scores\[2, 1, 0\] = nan",
    ),
    Case(
        "scores-negative",
        "parameters",
        call=_lib(_quantile_negative),
        exc=ValueError,
        match=r"scores\[1, 0\] = -0\.2",
    ),
    Case(
        "all-infinite-regions",
        "parameters",
        call=_lib(_too_few_for_T),
        exc=ValueError,
        match=r"K=50 .*δ=0\.05 over T=20.*at least K=399",
    ),
    Case(
        "aci-nan",
        "parameters",
        call=_lib(_aci_nan),
        exc=ValueError,
        match=r"ACI scores\[1, 0\] = nan",
    ),
    # --- config files (issue #30: typed at the boundary) -----------------------------
    Case(
        "config-bool-as-string",
        "parameters",
        lambda f, t: _config(t, '[mpc]\nslack = "false"\n'),
        code=2,
        match=r'c\.toml: mpc\.slack = "false" is a string; MPCConfig\.slack must be true or '
        r"false .*Write false, without quotes",
    ),
    Case(
        "config-bool-as-yes",
        "parameters",
        lambda f, t: _config(t, '[mpc]\nslack = "yes"\n'),
        code=2,
        match=r'c\.toml: mpc\.slack = "yes" is a string',
    ),
    Case(
        "config-number-as-word",
        "parameters",
        lambda f, t: _config(t, '[mpc]\nrho = "big"\n'),
        code=2,
        match=r'c\.toml: mpc\.rho = "big" is a string; MPCConfig\.rho must be a finite number',
    ),
    Case(
        "config-fractional-processes",
        "parameters",
        lambda f, t: _config(t, "processes = 2.5\n"),
        code=2,
        match=r"c\.toml: processes = 2\.5 is a float; Scenario1Config\.processes must be an "
        "integer",
    ),
    Case(
        "config-nan-in-x0",
        "parameters",
        lambda f, t: _config(t, "x0 = [-5.0, nan, 0.0, 0.0]\n"),
        code=2,
        match=r"c\.toml: x0\[1\] = nan is not finite",
    ),
    Case(
        "config-sweep-nested",
        "parameters",
        lambda f, t: _config(t, "[scenario.mpc]\nmax_iter = 1.5\n", "sweep"),
        code=2,
        match=r"c\.toml: scenario\.mpc\.max_iter = 1\.5 is a float",
    ),
    Case(
        "config-sweep-H-beyond-T",
        "parameters",
        lambda f, t: _config(t, "horizons = [5, 30]\n", "sweep"),
        code=2,
        match=r"c\.toml: SweepConfig\.horizons: every H must be an integer in 1\.\.T=20 .*got 30",
    ),
    # --- horizons (issue #30: H > T was cut to T without a word) --------------------
    Case(
        "evaluate-H-beyond-T",
        "parameters",
        lambda f, t: [
            "evaluate",
            "--cal",
            str(f / "cal.npz"),
            "--test",
            str(f / "small.npz"),
            "--T",
            "4",
            "--H",
            "6",
            "--x0=-5,0,0,0",
            "--goal",
            "5,0",
            "--out",
            str(t / "m.json"),
        ],  # fmt: skip
        code=2,
        match=r"--H 6 exceeds --T 4",
    ),
    Case(
        "calibrate-H-beyond-T",
        "parameters",
        lambda f, t: _calibrate(f, f / "cal.npz", "--H", "5", "--out", str(t / "c.json")),
        code=2,
        match=r"--H 5 exceeds --T 4",
    ),
    Case(
        "sweep-H-beyond-T",
        "parameters",
        lambda f, t: ["sweep", "--quick", "--horizons", "5,30", "--out", str(t / "sw")],
        code=2,
        match=r"SweepConfig\.horizons: every H must be an integer in 1\.\.T=20 .*got 30",
    ),
    Case(
        "runner-table-H-beyond-T",
        "parameters",
        call=_runner_H_beyond_T,
        exc=ValueError,
        match=r"the table's H must be an integer in 1\.\.T=4; got 6\. The planner looks",
    ),
    Case(
        "table-T-other-than-scores",
        "parameters",
        call=_lib(_table_other_T),
        exc=ValueError,
        match=r"T=12 differs from the scores' mission steps T_s=3",
    ),
    Case(
        "table-scores-are-strings",
        "parameters",
        call=_lib(_table_of_strings),
        exc=ValueError,
        match=r"calibration scores must be an array of real numbers .*dtype <U3",
    ),
    # --- checkpoints ----------------------------------------------------------------
    Case(
        "ckpt-missing",
        "checkpoints",
        lambda f, t: _calibrate(f, f / "cal.npz", "--predictor", str(t / "none")),
        code=2,
        match=r"none is not a cpjax predictor checkpoint: predictor\.json is missing",
    ),
    Case(
        "ckpt-bad-json",
        "checkpoints",
        _ckpt_bad_json,
        code=2,
        match=r"predictor\.json is not valid JSON",
    ),
    Case(
        "ckpt-bad-params",
        "checkpoints",
        _ckpt_bad_params,
        code=2,
        match=r"params\.msgpack does not match predictor\.json .*SHA-256",
    ),
    Case(
        "ckpt-wrong-format",
        "checkpoints",
        _ckpt_wrong_format,
        code=2,
        match=r"predictor\.json is not a cpjax predictor checkpoint",
    ),
    Case(
        "ckpt-wrong-shape",
        "checkpoints",
        _ckpt_wrong_shape,
        code=2,
        match=r"params\.msgpack does not match the model .*hidden=16",
    ),
    Case(
        "ckpt-nan-params",
        "checkpoints",
        call=_save_nan_params,
        exc=ValueError,
        match=r"refusing to write checkpoint .*nanck.*NaN",
    ),
    # --- solver faults --------------------------------------------------------------
    Case(
        "qp-error-reported",
        "solver",
        call=_raise_reported(_status_of_error_backend),
        exc=LookupError,
        match=r"status solver_error",
    ),
    Case(
        "infinite-region-reported",
        "solver",
        call=_raise_reported(_status_of_infinite_region),
        exc=LookupError,
        match=r"status infeasible",
    ),
    Case(
        "qp-crash-propagates",
        "solver",
        call=lambda f, t: _solver_status(_CrashBackend),
        exc=RuntimeError,
        match=r"injected QP crash",
    ),
    Case(
        "unknown-solver", "solver", call=_runner_bad_solver, exc=ValueError, match=r"solver.*cplex"
    ),
    Case(
        "cli-unknown-solver",
        "solver",
        lambda f, t: [
            "evaluate",
            "--cal",
            str(f / "cal.npz"),
            "--test",
            str(f / "small.npz"),
            "--T",
            "4",
            "--x0=-5,0,0,0",
            "--goal",
            "5,0",
            "--solver",
            "cplex",
        ],
        code=2,
        match=r"argument --solver: invalid choice: 'cplex'",
    ),
    # --- interruption (in-process; the SIGINT subprocess case is below) --------------
    Case(
        "ctrl-c-during-write",
        "interruption",
        call=_interrupted_write,
        exc=KeyboardInterrupt,
        match=r"simulated Ctrl-C",
    ),
    # --- concurrency ----------------------------------------------------------------
    Case(
        "file-output-locked",
        "concurrency",
        _locked_by_self(
            lambda f, t: ["data", "synthetic", "--num", "5", "--out", str(t / "d.npz")],
            lambda t: t / "d.npz",
            "file",
        ),
        code=1,
        match=rf"output file .*d\.npz is in use by another cpjax run \(pid {os.getpid()}",
    ),
    Case(
        "folder-output-locked",
        "concurrency",
        _locked_by_self(
            lambda f, t: ["sweep", "--out", str(t / "sw"), "--quiet"], lambda t: t / "sw", "dir"
        ),
        code=1,
        match=r"output folder .*sw is in use by another cpjax run \(pid \d+\)",
    ),
    # --- output paths ---------------------------------------------------------------
    Case(
        "out-is-a-directory",
        "output",
        lambda f, t: ["data", "synthetic", "--num", "5", "--out", str(t)],
        code=2,
        match=r"output file .* is an existing directory",
    ),
    Case(
        "train-out-is-a-file",
        "output",
        lambda f, t: ["train", "--data", str(t / "missing.npz"), "--out", str(_w(t / "ck", "x"))],
        code=2,
        match=r"output folder .*ck is an existing file",
    ),
    Case(
        "reproduce-out-is-a-file",
        "output",
        lambda f, t: ["reproduce", "scenario1", "--quick", "--out", str(_w(t / "res", "x"))],
        code=2,
        match=r"output folder .*res is an existing file",
    ),
    Case(
        "out-parent-is-a-file",
        "output",
        lambda f, t: ["data", "synthetic", "--num", "5", "--out", str(_w(t / "f", "x") / "d.npz")],
        code=2,
        match=r"f is a file, not a directory",
    ),
    Case(
        "calibrate-out-is-a-directory",
        "output",
        lambda f, t: _calibrate(f, f / "cal.npz", "--out", str(t)),
        code=2,
        match=r"is an existing directory",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, files, tmp_path, capsys):
    tmp = tmp_path / "w"
    tmp.mkdir()
    if case.argv is not None:
        argv = case.argv(files, tmp)
        code = main(argv)
        err = capsys.readouterr().err.strip()
        assert code == case.code, f"exit {code}, stderr: {err}"
        lines = err.splitlines()
        assert lines and lines[-1].startswith("cpjax: error: "), err
        assert "Traceback" not in err, err
        assert re.search(case.match, lines[-1]), lines[-1]
    else:
        with pytest.raises(case.exc) as e:
            case.call(files, tmp)
        assert re.search(case.match, str(e.value)), str(e.value)
    while _HELD:  # the locks a concurrency case held for the other "run"
        _HELD.pop().release()
    # nothing half-written is left behind: no temporary or lock files
    leftovers = [p.name for p in tmp.rglob(".*") if ".tmp" in p.name or "lock" in p.name]
    assert not leftovers, leftovers


_WRITES_NOTHING = [c for c in CASES if c.argv is not None and ("config-" in c.id or "-H-" in c.id)]


@pytest.mark.parametrize("case", _WRITES_NOTHING, ids=[c.id for c in _WRITES_NOTHING])
def test_a_refused_config_or_horizon_writes_nothing(case: Case, files, tmp_path, capsys):
    """Exit 2 and no output at all: no results folder, no metrics, no config.toml (the
    config.toml beside the results used to say slack = "false" of a run with slack on)."""
    tmp = tmp_path / "w"
    tmp.mkdir()
    argv = case.argv(files, tmp)
    before = {p.name for p in tmp.iterdir()}  # the case's own inputs (c.toml)
    assert main(argv) == 2, capsys.readouterr().err
    assert {p.name for p in tmp.iterdir()} == before


def test_there_are_enough_cases_in_every_category():
    cats = {c.category for c in CASES}
    assert cats == {"data", "parameters", "checkpoints", "solver", "interruption",
                    "concurrency", "output"}  # fmt: skip
    assert len(CASES) + 3 >= 40  # + the SIGINT, cross-process lock and --debug tests


def test_x0_of_two_numbers_is_named(files, tmp_path, capsys):
    code = main(["evaluate", "--cal", str(files / "cal.npz"), "--test",
                 str(files / "small.npz"), "--T", "4", "--delta", "0.5", "--x0", "1,2",
                 "--goal", "5,0", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "--x0" in err


def test_debug_shows_the_traceback(files, tmp_path):
    with pytest.raises(FileNotFoundError, match="nope"):
        main(["--debug", *_calibrate(files, tmp_path / "nope.npz")])


def test_training_divergence_stops_without_a_checkpoint(files, tmp_path, capsys):
    out = tmp_path / "ck"
    code = main(["train", "--data", str(files / "small.npz"), "--lr", "1e30", "--epochs", "1",
                 "--batch-size", "8", "--quiet", "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 1, err
    assert re.search(r"cpjax: error: training diverged: the loss is (nan|inf)", err), err
    assert not out.exists()
    assert not list(tmp_path.glob(".*lock"))


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


# a child of a shell job may inherit an ignored SIGINT: restore Python's handler first
_CLI_WITH_SIGINT = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "sys.argv[0] = 'cpjax'; runpy.run_module('cpjax.cli', run_name='__main__')"
)


def test_sigint_gives_one_line_and_exit_130(tmp_path):
    out, err_path = tmp_path / "d.npz", tmp_path / "err.txt"
    good = b"valid earlier output"
    out.write_bytes(good)
    with open(err_path, "wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-c", _CLI_WITH_SIGINT, "data", "orca", "--num", "20000", "--out",
             str(out)],
            stdout=subprocess.DEVNULL, stderr=err, env=_env(),
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while b"ORCA scenes" not in err_path.read_bytes():
            assert proc.poll() is None and time.monotonic() < deadline, err_path.read_text()
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=60)
    text = err_path.read_text().replace("\r", "\n").strip().splitlines()
    assert code == 130, text
    assert text[-1].startswith("cpjax: interrupted"), text
    assert not any("Traceback" in line for line in text), text
    assert out.read_bytes() == good  # the earlier file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz", "err.txt"]


def test_lock_held_by_another_process_is_named(tmp_path, capsys):
    out = tmp_path / "d.npz"
    code = (
        "import sys, time; from cpjax.io import OutputLock\n"
        "with OutputLock(sys.argv[1], 'file'):\n"
        "    print('locked', flush=True); time.sleep(60)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True, env=_env()
    )
    try:
        assert proc.stdout.readline().strip() == "locked"
        rc = main(["data", "synthetic", "--num", "5", "--out", str(out)])
        err = capsys.readouterr().err.strip()
        assert rc == 1
        assert f"d.npz is in use by another cpjax run (pid {proc.pid})" in err, err
        assert not out.exists()
    finally:
        proc.kill()
        proc.wait()
    assert main(["data", "synthetic", "--num", "5", "--out", str(out)]) == 0  # free again


# --- issue #30: a quiet library -------------------------------------------------------
def test_piqp_prints_nothing_for_rows_without_bounds(capfd):
    """An absent agent's region row has both bounds infinite; PIQP printed three lines
    ("... Consider removing the corresponding constraints ...") on every solve."""
    from cpjax.planning import solve_mpc
    from cpjax.planning.backends.piqp import PIQPBackend

    cfg, x0, Y, present, goal = _mpc_problem()
    present = present.copy()
    present[3:, 0] = False  # the agent leaves: its later region rows are free
    cfg = dataclasses.replace(cfg, slack=True)
    r = solve_mpc(cfg, x0, Y, present, np.full(len(Y), 0.4), goal, backend=PIQPBackend())
    assert r.status.value in ("solved", "max_iter"), r.status
    out, err = capfd.readouterr()
    assert out == "" and err == "", (out, err)


_POOL_SCRIPT = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)


def nap(s):
    time.sleep(s)
    return s


if __name__ == "__main__":
    from cpjax.episodes.executors import local_pool, shutdown_local_pools

    pool = local_pool(3)
    try:
        futures = [pool.submit(nap, 300) for _ in range(2)]  # two busy workers, one idle
        print("started", flush=True)
        for f in futures:
            f.result()
    except KeyboardInterrupt:
        shutdown_local_pools(kill=True)  # what cpjax.cli.main does on Ctrl-C
        print("interrupted", file=sys.stderr, flush=True)
        sys.exit(130)
"""


@pytest.mark.parametrize("wait_s", [0.3, 5.0])  # while the workers start; once they run
def test_ctrl_c_stops_local_workers_quietly(tmp_path, wait_s):
    """Ctrl-C reaches every process of the group: the workers used to print a
    KeyboardInterrupt traceback each, and the driver waited for their chunks."""
    script = tmp_path / "pool.py"
    script.write_text(_POOL_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env(),
                            start_new_session=True)  # fmt: skip
    assert proc.stdout.readline().strip() == "started"
    time.sleep(wait_s)
    start = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)  # as the terminal does: the whole group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip() == "interrupted", err
    assert time.monotonic() - start < 60  # not after the 300 s chunks


# --- issue #30: per-episode files bound to their rows ---------------------------------
@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    """A finished tiny sweep study (its results folder and its cache), made once."""
    import scaling_case as case

    from cpjax.studies.config import SweepConfig
    from cpjax.studies.sweep import SweepStudy

    d = tmp_path_factory.mktemp("sweep")
    cfg = SweepConfig(scenario=case.tiny_scenario1(), deltas=(0.2,), horizons=(4,))
    SweepStudy(cfg).run(d / "out", d / "cache", progress=False)
    return d / "out", d / "cache"


def _copy_results(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _rows(out: Path) -> list[dict]:
    from cpjax.episodes.sweep import read_cells
    from cpjax.studies.sweep import JSONL

    return read_cells(out / JSONL)


def _closed_cell_file(out: Path) -> Path:
    from cpjax.episodes.sweep import SweepFiles
    from cpjax.studies.sweep import JSONL

    row = next(r for r in _rows(out) if r["mode"] == "closed")
    return SweepFiles(out / JSONL).cell(row["cell_id"])


def _tamper(path: Path, **change) -> None:
    """Edit arrays of an .npz the way a user would (numpy), leaving the rest as it was."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, f in change.items():
        arrays[k] = f(arrays[k])
    np.savez(path, **arrays)


def _replay(out: Path, cache: Path, tmp: Path) -> list[str]:
    return ["replay", str(out), "--cell", "delta=0.2,H=4", "--episode", "0", "--cache",
            str(cache), "--out", str(tmp / "e.png"), "--quiet"]  # fmt: skip


def _moved_3m(x):
    x = x.copy()
    x[..., 0] += 3.0
    return x


def test_replay_and_report_refuse_a_tampered_episodes_file(tiny_sweep, tmp_path, capsys):
    """Observed: an episodes file edited to move the robot 3 m and set its margins to 5 m
    was drawn by cpjax replay and in the report as the truth, exit 0."""
    src, cache = tiny_sweep
    out = _copy_results(src, tmp_path / "out")
    assert main(_replay(out, cache, tmp_path)) == 0  # untouched: drawn
    capsys.readouterr()
    (tmp_path / "e.png").unlink()
    cell = _closed_cell_file(out)
    _tamper(cell, x=_moved_3m, margin_cont=lambda m: np.full_like(m, 5.0))
    assert main(_replay(out, cache, tmp_path)) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    want = (rf"{re.escape(str(cell))} does not match its row .*its digest \w+ is not the "
            r"row's \w+; x0: episode 0 starts at .*min_margin\.continuous 5")  # fmt: skip
    assert re.search(want, err), err
    assert not (tmp_path / "e.png").exists()
    # the report's record of that cell, edited the same way, is refused by name
    from cpjax.report.record import RECORDS_DIR

    rec = next(p for p in sorted((out / RECORDS_DIR).glob("*.npz")) if "closed" in p.name)
    _tamper(rec, margin=lambda m: np.full_like(m, 5.0))
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    want = (rf"{re.escape(str(rec))} does not belong to the results beside it: its arrays "
            r"no longer match the digest it carries .*; min_margin\.continuous 5")  # fmt: skip
    assert re.search(want, err), err
    assert not (out / "report.html").exists()


def test_a_record_with_a_consistent_digest_but_other_numbers_is_refused(tiny_sweep, tmp_path):
    """Digests recomputed by the tamperer still leave the numbers, which must recount
    to the row's metrics; and a row's digest that another file's contents do not give."""
    from cpjax.io import npz_digest
    from cpjax.report.study import load

    src, _ = tiny_sweep
    out = _copy_results(src, tmp_path / "out")
    from cpjax.report.record import RECORDS_DIR

    rec = next(p for p in sorted((out / RECORDS_DIR).glob("*.npz")) if "closed" in p.name)
    with np.load(rec, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["violated"] = ~arrays["violated"]
    arrays["digest"] = np.array(npz_digest(arrays))
    np.savez(rec, **arrays)
    with pytest.raises(ValueError, match=r"its digest \w+ is not the \w+ that .*metrics\.json "
                                         r"holds for it; violations\.count"):  # fmt: skip
        load(out)


def test_older_results_without_digests_still_render(tiny_sweep, tmp_path, caplog):
    """Results written before digests (the committed results/*): their rows and records
    hold none; the report and replay check them against the metrics only, and warn."""
    import logging

    from cpjax.report.record import RECORDS_DIR
    from cpjax.studies.sweep import JSONL

    src, cache = tiny_sweep
    out = _copy_results(src, tmp_path / "out")
    rows = _rows(out)
    for r in rows:
        r.pop("episodes_digest")
        r.pop("record")
    (out / JSONL).write_text("".join(json.dumps(r) + "\n" for r in rows))
    (out / "metrics.json").unlink()  # a sweep's folder before the schema: its rows alone
    for p in (out / RECORDS_DIR).glob("*.npz"):
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k != "digest"}
        np.savez(p, **arrays)
    with caplog.at_level(logging.WARNING, logger="cpjax"):
        assert main(["report", str(out)]) == 0
        assert main(_replay(out, cache, tmp_path)) == 0
    text = caplog.text
    assert "hold no digest" in text and "holds no digest" in text, text


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda p: p.write_bytes(p.read_bytes()[:200]), r"is not a readable \.npz file"),
        (lambda p: _drop(p, "x"), r"is not an episodes file of cpjax .*it lacks x"),
    ],
    ids=["truncated", "missing-key"],
)
def test_a_damaged_episodes_file_is_named(tiny_sweep, tmp_path, capsys, damage, match):
    """Observed: "internal error (BadZipFile)" / "(TypeError) ... missing 1 required
    positional argument: 'x'", without the file's name."""
    src, cache = tiny_sweep
    out = _copy_results(src, tmp_path / "out")
    cell = _closed_cell_file(out)
    damage(cell)
    assert main(_replay(out, cache, tmp_path)) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("cpjax: error: ") and "internal error" not in err, err
    assert re.search(re.escape(str(cell)) + ".*" + match, err), err


def _drop(path: Path, key: str) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != key}
    np.savez(path, **arrays)


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("metrics.json", '{"scenario": "scenario1", ', r"metrics\.json:1: not valid JSON"),
        ("metrics.json", '{"scenario": NaN}', r"metrics\.json: non-standard JSON token NaN"),
    ],
)
def test_the_reports_json_errors_name_the_file(tmp_path, capsys, name, text, match):
    (tmp_path / name).write_text(text)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert re.search(re.escape(str(tmp_path)) + "/" + match, err), err
    assert not (tmp_path / "report.html").exists()


_SWALLOWED = (
    "import signal, sys, time; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
    "from cpjax.cli import redeliver_swallowed_interrupts\n"
    "if sys.argv[1] == 'hook': redeliver_swallowed_interrupts()\n"
    "class Callback:\n"
    "    def __del__(self): raise KeyboardInterrupt  # as a GC callback that meets Ctrl-C\n"
    "try:\n"
    "    c = Callback(); del c\n"
    "    for _ in range(100): time.sleep(0.01)\n"
    "    print('lost')\n"
    "except KeyboardInterrupt:\n"
    "    print('interrupted')\n"
)


@pytest.mark.parametrize("hooked, expect", [("hook", "interrupted"), ("none", "lost")])
def test_a_ctrl_c_swallowed_by_a_callback_is_delivered_again(hooked, expect):
    # without the hook the interrupt is lost (the run would go on and exit 0)
    r = subprocess.run(
        [sys.executable, "-c", _SWALLOWED, hooked], capture_output=True, text=True,
        env=_env(), timeout=60,
    )  # fmt: skip
    assert r.stdout.strip() == expect, r.stderr
