"""Atomic writes, strict JSON, JSON lines and output locks (cpjax.io)."""

from __future__ import annotations

import json
import math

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
