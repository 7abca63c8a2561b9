"""A committed screenshot shows its page's current numbers (issue #29): `cpjax report DIR
--screenshot PNG` stamps the SHA-256 of DIR's metrics.json into the PNG, and a screenshot
whose stamp is missing or differs from the metrics is refused (each made to fail too)."""

import shutil
import struct
import zlib
from pathlib import Path

import pytest

from cpjax.report.stamp import (
    PNG_SIGNATURE,
    metrics_digest,
    screenshot_stamp,
    stale_screenshot,
    stamp_screenshot,
)

ROOT = Path(__file__).resolve().parents[1]
#: the committed screenshots and the results folder each one shows
SCREENSHOTS = {"results/scenario1_report.png": "results/scenario1"}


def _tiny_png(path: Path) -> Path:
    def chunk(kind, body):
        crc = struct.pack(">I", zlib.crc32(kind + body))
        return struct.pack(">I", len(body)) + kind + body + crc

    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00\x00")
    body = chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    path.write_bytes(PNG_SIGNATURE + body)
    return path


@pytest.mark.parametrize("png, folder", sorted(SCREENSHOTS.items()))
def test_every_committed_screenshot_shows_its_pages_current_metrics(png, folder):
    assert stale_screenshot(ROOT / png, ROOT / folder) is None


def test_a_screenshot_older_than_its_metrics_or_unstamped_is_refused(tmp_path):
    folder = tmp_path / "study"
    folder.mkdir()
    (folder / "metrics.json").write_text('{"cells": []}')
    png = _tiny_png(tmp_path / "shot.png")
    assert "no metrics stamp" in stale_screenshot(png, folder)
    stamp_screenshot(png, metrics_digest(folder))
    assert stale_screenshot(png, folder) is None  # stamped now: passes
    stamp_screenshot(png, metrics_digest(folder))  # a second stamp replaces the first
    assert png.read_bytes().count(b"cpjax-metrics-sha256") == 1
    (folder / "metrics.json").write_text('{"cells": [1]}')  # the numbers change
    assert "older numbers" in stale_screenshot(png, folder)


def test_the_stamp_keeps_the_png_valid_and_reads_back(tmp_path):
    png = _tiny_png(tmp_path / "a.png")
    before = png.read_bytes()
    stamp_screenshot(png, "ab" * 32)
    assert screenshot_stamp(png) == "ab" * 32
    after = png.read_bytes()
    assert after.startswith(before[:33])  # signature + IHDR untouched
    assert after.endswith(before[-12:])  # IEND last
    copy = tmp_path / "b.png"
    shutil.copy(png, copy)
    copy.write_bytes(copy.read_bytes()[:-5])
    with pytest.raises(ValueError, match="truncated"):
        screenshot_stamp(copy)
    (tmp_path / "c.png").write_text("not a png")
    with pytest.raises(ValueError, match="not a PNG"):
        screenshot_stamp(tmp_path / "c.png")
