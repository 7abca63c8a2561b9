"""What a result file records beside its numbers: versions, machine, config, time."""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

_PACKAGES = ("cpjax", "jax", "jaxlib", "flax", "optax", "numpy", "scipy", "osqp", "qpsolvers")


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }
    try:
        import jax

        info["jax_backend"] = jax.default_backend()
        info["jax_devices"] = [str(d) for d in jax.devices()]
    except Exception as e:  # pragma: no cover - reported, not raised
        info["jax_backend"] = f"unavailable: {e}"
    return info


def git_commit(where: str | Path | None = None) -> dict[str, Any] | None:
    """The git commit of the checkout cpjax runs from (``where``: default the package's
    folder) and whether the tracked files below ``where`` differ from it (the package's
    code, not the results a run is writing); None outside a git checkout."""
    cwd = Path(where) if where is not None else Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            r = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return r.stdout.strip() if r.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if not commit:
        return None
    status = git("status", "--porcelain", "--untracked-files=no", "--", ".")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def provenance(config: dict[str, Any], seed: int | None, wall_time_s: float | None) -> dict:
    return {
        "config": config,
        "seed": seed,
        "wall_time_s": wall_time_s,
        "git": git_commit(),
        "versions": package_versions(),
        "machine": machine(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    """Write ``obj`` as strict JSON, atomically (:func:`cpjax.io.atomic_write_json`):
    NaN becomes null, ±∞ the strings "inf" / "-inf"; see docs/reliability.md.
    ``indent=None`` writes it on one line (the studies' metrics.json, half the bytes)."""
    from cpjax.io import atomic_write_json

    return atomic_write_json(path, obj, indent=indent)
