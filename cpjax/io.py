"""Every file cpjax writes goes through here: atomic, exclusive, strict JSON.

* **Atomic writes.** :func:`atomic_path` yields a unique temporary name in the target's
  own directory (same file system, same suffix so writers that infer the format from it,
  such as ``savefig``, still work); on success the file is fsynced and moved over the
  target with ``os.replace``, and the directory entry is fsynced; on any exception
  (including ``KeyboardInterrupt``) the temporary file is removed and the target is left
  as it was. A reader therefore sees either the old file or the new one, never a torn
  one, and two concurrent writers cannot interleave their bytes (the last rename wins).
  :func:`atomic_write_bytes`, :func:`atomic_write_text`, :func:`atomic_write_json` and
  :func:`atomic_save_npz` are built on it.
* **Deterministic npz.** :func:`atomic_save_npz` writes the zip members with a fixed
  timestamp (numpy's ``savez`` stamps the wall clock), so equal arrays give equal bytes.
* **Strict JSON.** :func:`to_strict_json` maps non-finite floats to JSON values (NaN →
  ``null``, +∞ → ``"inf"``, −∞ → ``"-inf"``), numpy scalars and arrays to Python numbers
  and lists; :func:`dumps_strict` then calls ``json.dumps(allow_nan=False)``, so a NaN or
  Infinity token can never reach a file. :func:`loads_strict` is the matching reader that
  refuses those tokens. Fields that may be null because a value is undefined say why
  beside them where it matters (e.g. the table's undefined cells).
* **Output locks.** :class:`OutputLock` holds an ``fcntl`` lock for the length of a run:
  for an output folder on ``FOLDER/.cpjax.lock``, for a single output file on
  ``.NAME.cpjax.lock`` beside it. A second run on the same output stops at once with
  :class:`OutputLocked`, naming the output and the holder's pid. The lock file is
  removed on release (a run that locks a file another run has just removed notices the
  inode change and retries); one left by a killed run is harmless (the kernel dropped
  its lock) and git-ignored.
* **JSON lines.** :func:`read_jsonl` refuses a corrupt line in the middle of a file
  (naming file and line) and repairs only a torn last line (one without its newline,
  left by a kill during an append), truncating the file to its complete lines;
  :func:`append_jsonl` appends one strict line with a single ``write`` and fsyncs.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import re
import tempfile
import time
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

LOCK_NAME = ".cpjax.lock"
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # the earliest zip timestamp: fixed, so bytes repeat


def array_digest(*arrays: Any, extra: str = "") -> str:
    """A short stable hash (12 hex digits) of arrays (their dtype, shape and bytes, in
    order) and an optional text: the one content hash of cache keys and sweep rows."""
    import hashlib

    h = hashlib.sha1()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    h.update(extra.encode())
    return h.hexdigest()[:12]


def _file_mode() -> int:
    """0o666 less the umask: the mode ``open`` would give (``mkstemp`` uses 0o600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


# --- atomic writes ---------------------------------------------------------------------
def check_file_target(path: str | Path, what: str = "output file") -> Path:
    """Fail early (before any work) if ``path`` cannot be written as a file."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{what} {path} is an existing directory; name a file instead.")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise NotADirectoryError(f"{what} {path}: {parent} is a file, not a directory.")
    for anc in parent.parents:
        if anc.exists() and not anc.is_dir():
            raise NotADirectoryError(f"{what} {path}: {anc} is a file, not a directory.")
    return path


def check_dir_target(path: str | Path, what: str = "output folder") -> Path:
    """Fail early if ``path`` cannot be used as an output directory."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{what} {path} is an existing file; name a directory instead.")
    for anc in path.parents:
        if anc.exists() and not anc.is_dir():
            raise NotADirectoryError(f"{what} {path}: {anc} is a file, not a directory.")
    return path


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


#: the temporary names of :func:`atomic_path`: ``.NAME.XXXXXXXX.tmp[.SUFFIX]``
_TEMP_NAME = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp(\.[^./]*)?$")
#: a temporary file unlocked for this long is a killed writer's (a live one holds a lock)
STALE_TEMP_S = 60.0
_SWEPT: set[str] = set()  # folders this process has cleaned of stale temporary files


def remove_stale_temps(folder: str | Path, min_age_s: float = STALE_TEMP_S) -> list[Path]:
    """Remove the temporary files a killed :func:`atomic_path` left in ``folder``.

    A writer holds an ``flock`` on its temporary file until the rename, so a file of
    that name pattern that nobody holds locked, and that is older than ``min_age_s``
    (a writer takes the lock right after creating it), is a killed writer's. Returns
    the paths removed."""
    import fcntl

    removed: list[Path] = []
    now = time.time()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for e in entries:
        if not _TEMP_NAME.match(e.name):
            continue
        try:
            if not e.is_file(follow_symlinks=False) or now - e.stat().st_mtime < min_age_s:
                continue
            fd = os.open(e.path, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.unlink(e.path)
            removed.append(Path(e.path))
        except OSError:  # a live writer holds it, or it is gone already
            pass
        finally:
            os.close(fd)
    if removed:
        log.info("removed %d stale temporary file(s) in %s", len(removed), folder)
    return removed


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a unique temporary path beside ``path``; move it over ``path`` on success.

    Write the file at the yielded path by any means (``savefig``, a writer that wants a
    file name); it is fsynced and renamed when the block exits normally, and removed
    when it raises. The temporary file is ``flock``-ed for the length of the block, so
    that the first write of a process into a folder can remove the ones killed writers
    left there (:func:`remove_stale_temps`) without touching a live one.
    """
    import fcntl

    path = check_file_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(path.parent)
    if key not in _SWEPT:
        _SWEPT.add(key)
        remove_stale_temps(path.parent)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    tmp = Path(tmp_name)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # held until the rename: this writer is alive
        os.chmod(tmp, _file_mode())
        yield tmp
        with open(tmp, "rb+") as f:
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    finally:
        os.close(fd)
    _fsync_dir(path.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see the module docstring)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    """Write ``obj`` as strict JSON (see :func:`to_strict_json`) atomically."""
    return atomic_write_text(path, dumps_strict(obj, indent=indent) + "\n")


def save_figure(fig: Any, path: str | Path, **kwargs: Any) -> Path:
    """``fig.savefig(path, **kwargs)`` through :func:`atomic_path` (the format follows
    the suffix of ``path``, which the temporary name keeps)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)
    return Path(path)


def npz_bytes(arrays: Mapping[str, Any], compressed: bool = True) -> bytes:
    """An ``.npz`` archive of ``arrays`` as bytes, reproducible: fixed member timestamps,
    no pickle (object arrays are refused)."""
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=method) as zf:
        for name, value in arrays.items():
            arr = np.asanyarray(value)
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = method
            info.external_attr = 0o600 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def atomic_save_npz(path: str | Path, compressed: bool = True, **arrays: Any) -> Path:
    """``numpy.savez_compressed`` (or ``savez``), atomic and byte-reproducible."""
    return atomic_write_bytes(path, npz_bytes(arrays, compressed))


# --- checked readers -------------------------------------------------------------------
#: the member of an .npz that holds the digest of the others (:func:`npz_digest`)
DIGEST_KEY = "digest"


def npz_digest(arrays: Mapping[str, Any]) -> str:
    """The digest of an .npz's arrays: :func:`array_digest` of every member but
    ``digest``, in name order, names included. The same arrays give the same digest
    whatever the zip bytes; a row that holds it binds the file to the row."""
    names = sorted(k for k in arrays if k != DIGEST_KEY)
    return array_digest(*(np.asarray(arrays[k]) for k in names), extra="\n".join(names))


def read_npz(
    path: str | Path, required: tuple[str, ...] | list[str] = (), what: str = "a cpjax .npz file"
) -> dict[str, np.ndarray]:
    """Every array of an .npz file, read without pickle; errors name the file.

    A missing file raises ``FileNotFoundError``; one that is not a readable zip of
    arrays (truncated by a killed copy, another format, pickled objects) or that lacks a
    ``required`` member raises ``ValueError`` naming the file and what is wrong."""
    import zlib

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing (expected {what}).")
    try:
        z = np.load(path, allow_pickle=False)
        if not hasattr(z, "files"):
            raise ValueError("a single .npy array, not an .npz archive")
        with z:
            out = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, ValueError, KeyError) as e:
        raise ValueError(
            f"{path} is not a readable .npz file ({type(e).__name__}: {e}); it may be "
            f"truncated or damaged. Expected {what}: regenerate it or restore a copy."
        ) from None
    missing = [k for k in required if k not in out]
    if missing:
        raise ValueError(
            f"{path} is not {what}: it lacks {', '.join(missing)} (it has "
            f"{', '.join(sorted(out)) or 'no arrays'})."
        )
    return out


def read_json(path: str | Path, what: str = "a cpjax JSON file") -> Any:
    """A strict JSON file (:func:`loads_strict`); errors name the file and the line."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing (expected {what}).")
    try:
        return loads_strict(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e}); expected {what}.") from None
    except json.JSONDecodeError as e:
        raise ValueError(
            f"{path}:{e.lineno}: not valid JSON ({e.msg}, column {e.colno}); expected {what}."
        ) from None
    except ValueError as e:  # a NaN or Infinity token
        raise ValueError(f"{path}: {e}; expected {what}.") from None


# --- strict JSON -----------------------------------------------------------------------
def _float(x: float) -> float | str | None:
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x)


def to_strict_json(obj: Any) -> Any:
    """``obj`` with every value JSON can hold strictly.

    Non-finite floats become ``None`` (NaN: undefined), ``"inf"`` or ``"-inf"``; numpy
    scalars and arrays become Python numbers and (nested) lists; tuples become lists;
    paths become strings. Mapping keys must be strings (or numbers, which JSON turns into
    strings as usual).
    """
    if obj is None or isinstance(obj, (bool, str, int)) and not isinstance(obj, np.generic):
        return obj
    if isinstance(obj, float):
        return _float(obj)
    if isinstance(obj, np.generic):
        return to_strict_json(obj.item())
    if isinstance(obj, np.ndarray):
        return to_strict_json(obj.tolist())
    if isinstance(obj, Mapping):
        return {k: to_strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_strict_json(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(
        f"cannot write a {type(obj).__name__} as JSON ({obj!r:.80}); convert it to numbers, "
        "strings, lists or dicts first."
    )


def dumps_strict(obj: Any, indent: int | None = None) -> str:
    """``json.dumps`` of :func:`to_strict_json`; never emits NaN or Infinity."""
    return json.dumps(to_strict_json(obj), indent=indent, allow_nan=False, ensure_ascii=False)


def _refuse_constant(name: str):
    raise ValueError(f"non-standard JSON token {name} (strict JSON has no NaN or Infinity)")


def loads_strict(text: str | bytes) -> Any:
    """``json.loads`` that refuses NaN, Infinity and -Infinity tokens."""
    return json.loads(text, parse_constant=_refuse_constant)


def from_strict_float(v: float | str | None) -> float:
    """The inverse of the float convention: None → NaN, "inf"/"-inf" → ±∞."""
    if v is None:
        return float("nan")
    if isinstance(v, str):
        if v in ("inf", "-inf"):
            return float(v)
        raise ValueError(f"not a number: {v!r} (expected a number, null, 'inf' or '-inf').")
    return float(v)


# --- JSON lines ------------------------------------------------------------------------
def read_jsonl(path: str | Path, repair: bool = True) -> list[Any]:
    """The rows of a JSON-lines file written by :func:`append_jsonl`.

    A line that does not parse (or holds NaN/Infinity) in the middle of the file raises
    ``ValueError`` naming the file and the line number. A last line without its newline
    is a torn append: it is dropped and, with ``repair``, the file is truncated to the
    complete lines so later appends stay valid. Blank lines are refused as corrupt.
    """
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    lines = data.split(b"\n")
    torn = lines.pop()  # b"" when the file ends with a newline
    rows = []
    for i, raw in enumerate(lines, start=1):
        try:
            rows.append(loads_strict(raw.decode("utf-8")))
        except (ValueError, UnicodeDecodeError) as e:
            raise ValueError(
                f"{path}:{i}: corrupt line in a JSON-lines file ({e}); it is not the last "
                "line, so it is not a torn append. Fix or delete that line (or the file) and "
                "rerun."
            ) from None
    if torn and repair:
        with open(path, "r+b") as f:
            f.truncate(len(data) - len(torn))
            f.flush()
            os.fsync(f.fileno())
    return rows


def append_jsonl(path: str | Path, row: Any) -> None:
    """Append ``row`` as one strict JSON line (written until complete: a short write is
    continued), then fsync."""
    line = memoryview((dumps_strict(row) + "\n").encode("utf-8"))
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        while line:
            line = line[os.write(fd, line) :]
        os.fsync(fd)
    finally:
        os.close(fd)


# --- output locks ----------------------------------------------------------------------
class OutputLocked(RuntimeError):
    """Another process holds the lock on an output folder or file."""


class OutputLock:
    """An exclusive ``fcntl`` lock on an output folder (``kind="dir"``) or file, held for
    the length of a ``with`` block. Non-blocking: a second holder fails at once.

    The lock file records the holder's pid and is removed on release.
    """

    def __init__(self, target: str | Path, kind: str = "dir"):
        if kind not in ("dir", "file"):
            raise ValueError(f"kind must be 'dir' or 'file'; got {kind!r}.")
        self.target = Path(target)
        self.kind = kind
        if kind == "dir":
            self.lock_path = self.target / LOCK_NAME
        else:
            self.lock_path = self.target.parent / f".{self.target.name}{LOCK_NAME}"
        self._fd: int | None = None
        self._made = False  # the lock made the folder: removed on release if still empty

    def acquire(self) -> OutputLock:
        import fcntl

        if self.kind == "dir":
            check_dir_target(self.target)
            self._made = not self.target.exists()
            self.target.mkdir(parents=True, exist_ok=True)
        else:
            check_file_target(self.target)
            self.target.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                try:
                    holder = os.read(fd, 64).decode("ascii", "replace").strip() or "unknown"
                finally:
                    os.close(fd)
                what = "output folder" if self.kind == "dir" else "output file"
                raise OutputLocked(
                    f"{what} {self.target} is in use by another cpjax run (pid {holder}); "
                    "wait for it to finish or choose another output."
                ) from None
            # the holder we raced with may have removed the file before we locked it
            try:
                same = os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        """Remove the lock file (while still holding the lock), then unlock; a folder the
        lock made is removed too if the run left it empty (a refused input writes
        nothing, not even an empty results folder)."""
        import fcntl

        if self._fd is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.lock_path)
            with contextlib.suppress(OSError):
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
            if self._made:
                with contextlib.suppress(OSError):  # not empty: the run wrote there
                    self.target.rmdir()

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
