"""Atomic writes, strict JSON, JSON lines and output locks (cpjax.io)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cpjax.io import (
    OutputLock,
    OutputLocked,
    append_jsonl,
    atomic_path,
    atomic_save_npz,
    atomic_write_json,
    atomic_write_text,
    dumps_strict,
    from_strict_float,
    loads_strict,
    read_jsonl,
    to_strict_json,
)


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "old")
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.txt"]


def test_failed_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "a.npz"
    atomic_write_text(p, "good")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert p.read_text() == "good"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.npz"]


def test_temporary_keeps_the_suffix(tmp_path):
    with atomic_path(tmp_path / "fig.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"x")


def test_directory_target_fails_before_writing(tmp_path):
    with pytest.raises(IsADirectoryError, match=str(tmp_path)):
        atomic_write_text(tmp_path, "x")
    assert list(tmp_path.iterdir()) == []


def test_npz_is_byte_reproducible_and_loads_without_pickle(tmp_path):
    a = {"pos": np.arange(12, dtype=np.float32).reshape(3, 4), "name": np.array("x")}
    atomic_save_npz(tmp_path / "1.npz", **a)
    atomic_save_npz(tmp_path / "2.npz", **a)
    assert (tmp_path / "1.npz").read_bytes() == (tmp_path / "2.npz").read_bytes()
    with np.load(tmp_path / "1.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["pos"], a["pos"])
        assert str(z["name"]) == "x"
    with pytest.raises(ValueError):
        atomic_save_npz(tmp_path / "3.npz", obj=np.array([{}], dtype=object))


def test_strict_json_convention():
    obj = {"a": float("nan"), "b": [np.inf, -np.inf, np.float32(1.5)], "c": np.arange(2)}
    text = dumps_strict(obj)
    assert "NaN" not in text and "Infinity" not in text
    assert loads_strict(text) == {"a": None, "b": ["inf", "-inf", 1.5], "c": [0, 1]}
    assert math.isnan(from_strict_float(None)) and from_strict_float("-inf") == -math.inf
    assert to_strict_json((np.bool_(True), np.int64(3))) == [True, 3]
    with pytest.raises(ValueError, match="NaN"):
        loads_strict('{"a": NaN}')
    with pytest.raises(TypeError, match="set"):
        dumps_strict({"a": {1, 2}})


def test_json_writer_is_strict(tmp_path):
    atomic_write_json(tmp_path / "m.json", {"x": float("inf")})
    assert json.loads((tmp_path / "m.json").read_text()) == {"x": "inf"}


def test_jsonl_torn_last_line_is_repaired(tmp_path):
    p = tmp_path / "s.jsonl"
    append_jsonl(p, {"i": 1})
    append_jsonl(p, {"i": 2})
    with open(p, "ab") as f:
        f.write(b'{"i": 3, "x"')
    assert read_jsonl(p) == [{"i": 1}, {"i": 2}]
    append_jsonl(p, {"i": 3})
    assert read_jsonl(p) == [{"i": 1}, {"i": 2}, {"i": 3}]


def test_jsonl_corrupt_middle_line_is_refused(tmp_path):
    p = tmp_path / "s.jsonl"
    p.write_text('{"i": 1}\n{"i": \n{"i": 3}\n')
    before = p.read_bytes()
    with pytest.raises(ValueError, match=r"s\.jsonl:2"):
        read_jsonl(p)
    assert p.read_bytes() == before  # nothing truncated


def test_jsonl_nan_token_is_corrupt(tmp_path):
    p = tmp_path / "s.jsonl"
    p.write_text('{"i": NaN}\n')
    with pytest.raises(ValueError, match=r"s\.jsonl:1"):
        read_jsonl(p)


def test_output_lock_is_exclusive_and_names_the_holder(tmp_path):
    import os

    out = tmp_path / "run"
    with OutputLock(out):
        with pytest.raises(OutputLocked, match=rf"{out}.*pid {os.getpid()}"):
            OutputLock(out).acquire()
    with OutputLock(out):  # released: free again
        pass
    f = tmp_path / "d.npz"
    with OutputLock(f, kind="file"):
        with pytest.raises(OutputLocked, match="d.npz"):
            OutputLock(f, kind="file").acquire()


# --- issue #30: stale temporaries, byte-identical checkpoints --------------------------
def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path):
    import fcntl
    import os
    import subprocess
    import sys
    import time

    # a writer killed between its temporary file and the rename (SIGKILL: no cleanup)
    code = (
        "import os, sys, time\nfrom cpjax.io import atomic_path\n"
        "with atomic_path(sys.argv[1]) as tmp:\n"
        "    tmp.write_bytes(b'half'); print(tmp, flush=True); time.sleep(60)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "d.npz")],
                            stdout=subprocess.PIPE, text=True, env=env)  # fmt: skip
    stale = Path(proc.stdout.readline().strip())
    proc.kill()
    proc.wait()
    assert stale.exists() and stale.name.startswith(".d.npz.") and stale.name.endswith(".tmp.npz")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    # a live writer's temporary (locked) and a fresh one (just made) are kept
    live, fresh = tmp_path / ".e.npz.abcd1234.tmp.npz", tmp_path / ".f.npz.abcd1234.tmp.npz"
    live.write_bytes(b"")
    fresh.write_bytes(b"")
    os.utime(live, (old, old))
    fd = os.open(live, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        atomic_write_text(tmp_path / "other.txt", "x")  # the process's first write here
    finally:
        os.close(fd)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == [live.name, fresh.name, "other.txt"], names


def test_two_identical_trainings_give_byte_identical_checkpoints(tmp_path):
    from cpjax.cli import main
    from cpjax.sim.synthetic import WalkerConfig, random_walkers

    random_walkers(24, 0, WalkerConfig(num_steps=12, t0=4)).save(tmp_path / "d.npz")
    for name in ("a", "b"):
        argv = ["train", "--data", str(tmp_path / "d.npz"), "--epochs", "1", "--batch-size",
                "8", "--quiet", "--out", str(tmp_path / name)]  # fmt: skip
        assert main(argv) == 0
    for f in ("params.msgpack", "predictor.json"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    meta = json.loads((tmp_path / "a" / "predictor.json").read_text())
    assert "wall_time_s" not in meta["extra"]["train_log"]
    run = json.loads((tmp_path / "a" / "run.json").read_text())  # the timing, beside
    assert run["provenance"]["wall_time_s"] > 0
