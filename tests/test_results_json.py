"""Every committed JSON / JSON-lines file under results/ is strict JSON (no NaN or
Infinity tokens; cpjax writes NaN as null and ±∞ as "inf" / "-inf", see
docs/reliability.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cpjax.io import loads_strict

RESULTS = Path(__file__).resolve().parents[1] / "results"
FILES = sorted(p for p in RESULTS.rglob("*") if p.suffix in (".json", ".jsonl"))


def test_there_are_results_to_check():
    assert FILES, f"no JSON files found under {RESULTS}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(RESULTS)))
def test_committed_results_are_strict_json(path):
    if not path.exists():  # removed since collection (a study rewriting its results)
        pytest.skip(f"{path} is gone")
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".jsonl":
        assert text == "" or text.endswith("\n"), f"{path}: torn last line"
        for i, line in enumerate(text.splitlines(), start=1):
            try:
                loads_strict(line)
            except ValueError as e:
                pytest.fail(f"{path}:{i}: {e}")
    else:
        try:
            loads_strict(text)
        except ValueError as e:
            pytest.fail(f"{path}: {e}")
