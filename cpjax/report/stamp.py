"""A committed screenshot knows which results it shows: ``cpjax report DIR --screenshot
PNG`` writes the SHA-256 of DIR's metrics.json into the PNG (a ``tEXt`` chunk,
``cpjax-metrics-sha256``), and :func:`stale_screenshot` tells whether the metrics have
changed since, so a test can refuse a screenshot older than its page's numbers.

Pure standard library: a PNG is an 8-byte signature and chunks (length, type, data,
CRC-32 of type and data); the stamp goes right after the IHDR chunk.
"""

from __future__ import annotations

import hashlib
import struct
import zlib
from pathlib import Path

from cpjax.io import atomic_write_bytes

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: the tEXt keyword of the stamp
KEY = b"cpjax-metrics-sha256"


def metrics_digest(results_dir: str | Path) -> str:
    """The SHA-256 (hex) of ``results_dir``'s metrics.json bytes."""
    return hashlib.sha256((Path(results_dir) / "metrics.json").read_bytes()).hexdigest()


def _chunks(data: bytes, where: Path) -> list[tuple[bytes, bytes]]:
    if not data.startswith(PNG_SIGNATURE):
        raise ValueError(f"{where} is not a PNG file (no PNG signature).")
    out, i = [], len(PNG_SIGNATURE)
    while i < len(data):
        if i + 8 > len(data):
            raise ValueError(f"{where}: a truncated PNG chunk at byte {i}.")
        (n,) = struct.unpack(">I", data[i : i + 4])
        kind, body = data[i + 4 : i + 8], data[i + 8 : i + 8 + n]
        if len(body) != n:
            raise ValueError(f"{where}: a truncated PNG chunk at byte {i}.")
        out.append((kind, body))
        i += 12 + n
    return out


def _chunk(kind: bytes, body: bytes) -> bytes:
    crc = zlib.crc32(kind + body) & 0xFFFFFFFF
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)


def stamp_screenshot(png: str | Path, digest: str) -> None:
    """Write ``digest`` into the PNG ``png`` (replacing an earlier stamp)."""
    path = Path(png)
    chunks = [
        (k, b)
        for k, b in _chunks(path.read_bytes(), path)
        if not (k == b"tEXt" and b.split(b"\0", 1)[0] == KEY)
    ]
    if not chunks or chunks[0][0] != b"IHDR":
        raise ValueError(f"{path}: its first chunk is not IHDR.")
    text = (b"tEXt", KEY + b"\0" + digest.encode("ascii"))
    chunks.insert(1, text)
    atomic_write_bytes(path, PNG_SIGNATURE + b"".join(_chunk(k, b) for k, b in chunks))


def screenshot_stamp(png: str | Path) -> str | None:
    """The digest stamped into the PNG ``png``, or None where it carries none."""
    path = Path(png)
    for k, b in _chunks(path.read_bytes(), path):
        if k == b"tEXt":
            key, _, value = b.partition(b"\0")
            if key == KEY:
                return value.decode("ascii")
    return None


def stale_screenshot(png: str | Path, results_dir: str | Path) -> str | None:
    """Why the screenshot ``png`` does not show ``results_dir``'s current metrics (None:
    it does): no stamp, or a stamp of other metrics."""
    stamp = screenshot_stamp(png)
    if stamp is None:
        return (
            f"{png} carries no metrics stamp: regenerate it with cpjax report {results_dir} "
            f"--screenshot {png}."
        )
    if stamp != metrics_digest(results_dir):
        return (
            f"{png} shows older numbers than {Path(results_dir) / 'metrics.json'} (the "
            f"stamps differ): regenerate it with cpjax report {results_dir} --screenshot {png}."
        )
    return None
