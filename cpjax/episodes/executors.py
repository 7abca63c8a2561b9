"""Where episodes run: any ``concurrent.futures.Executor``.

The runner and the sweep split their episodes into chunks and submit one task per chunk
to an executor, then gather the results with ``as_completed`` in the driver (the only
process that writes files). Three kinds are supported:

* :class:`LocalPool`, the default for ``processes=n``: n spawned worker processes on
  this machine. When a worker dies (killed for memory, say) the pool is rebuilt and the
  lost tasks are resubmitted, up to ``retries`` times per task; it never stays broken.
  ``local_pool(n)`` keeps one per n so that later calls reuse the workers' compiled
  code; :func:`shutdown_local_pools` ends them (also at exit).
* Dask distributed (``pip install cpjax[dask]``), the engine for more than one machine:
  :func:`dask_executor` opens a ``LocalCluster`` of n workers or joins a running
  scheduler and yields ``Client.get_executor(retries=...)``: a worker lost mid-task is
  replaced and its task rerun. Large inputs shared by every chunk (the predictions) are
  scattered to the workers once (:func:`share`).
* Anything else with ``submit`` returning ``concurrent.futures.Future`` objects, e.g. a
  ``ThreadPoolExecutor`` (tests) or Ray through ``ObjectRef.future()`` (docs/scaling.md).

Workers are configured by :func:`configure_worker`, run once per process before the
first chunk: each claims ``threads`` cores of its machine (a lock file per slot, so N
workers on one machine take disjoint cores) and pins itself to them, so that N workers
do not oversubscribe the cores (XLA's CPU thread pool and PIQP then use those cores
only; the XLA_FLAGS thread options are ignored by current jaxlib); and it turns on JAX's
persistent compilation cache in ``compile_cache`` when that folder is writable, so a cold
worker reads compiled programs instead of compiling them again.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import logging
import math
import os
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: the default folder of JAX's persistent compilation cache (set CPJAX_COMPILE_CACHE to
#: another folder, or to an empty string to turn it off)
DEFAULT_COMPILE_CACHE = Path(tempfile.gettempdir()) / "cpjax-jax-cache"


@dataclasses.dataclass(frozen=True)
class WorkerSettings:
    """How a worker process sets itself up (:func:`configure_worker`).

    Attributes:
      threads: cores each worker pins itself to (None: leave the affinity alone).
      compile_cache: folder of JAX's persistent compilation cache ("" or None: off).
    """

    threads: int | None = 1
    compile_cache: str | None = None

    @classmethod
    def default(cls, workers: int) -> WorkerSettings:
        """One core share per worker and the default compile cache."""
        cores = len(os.sched_getaffinity(0))
        cache = os.environ.get("CPJAX_COMPILE_CACHE", str(DEFAULT_COMPILE_CACHE))
        return cls(threads=max(1, cores // max(1, workers)), compile_cache=cache or None)


@dataclasses.dataclass(frozen=True)
class WorkerInfo:
    """What :func:`configure_worker` did in a worker: its pid, the cores it runs on and
    the compile cache folder it uses (None: off, with ``cache_note`` saying why)."""

    pid: int
    cores: tuple[int, ...]
    compile_cache: str | None
    cache_note: str = ""


_CONFIGURED: dict[int, WorkerInfo] = {}  # pid -> what this process did (one entry)
_SLOT_FDS: list[int] = []  # lock files held for the life of the process


def configure_worker(settings: WorkerSettings | None) -> WorkerInfo:
    """Set up this process as a worker (once; later calls return the first result).

    Pins the process to ``settings.threads`` cores it claims on this machine and turns
    on the persistent compilation cache. Call it before the process's first JAX
    computation: XLA sizes its thread pool from the cores the process may use then."""
    pid = os.getpid()
    if pid in _CONFIGURED:
        return _CONFIGURED[pid]
    settings = settings or WorkerSettings(threads=None)
    cores = tuple(sorted(os.sched_getaffinity(0)))
    if settings.threads is not None and settings.threads < len(cores):
        cores = _claim_cores(cores, settings.threads)
        for tid in os.listdir("/proc/self/task"):  # every thread, not just the calling one
            with contextlib.suppress(OSError):
                os.sched_setaffinity(int(tid), cores)
    cache, note = _compile_cache(settings.compile_cache)
    info = WorkerInfo(pid, cores, cache, note)
    _CONFIGURED[pid] = info
    log.info("worker %d: cores %s, compile cache %s", pid, cores, cache or f"off ({note})")
    return info


def _claim_cores(cores: tuple[int, ...], threads: int) -> tuple[int, ...]:
    """The first free slot of ``threads`` consecutive cores among ``cores``, held by a
    lock file until this process exits; all of them when every slot is taken."""
    import fcntl

    slots = max(1, len(cores) // threads)
    folder = Path(tempfile.gettempdir()) / f"cpjax-cores-{os.getuid()}"
    folder.mkdir(exist_ok=True)
    for s in range(slots):
        fd = os.open(folder / f"slot-{s}-of-{slots}.lock", os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        _SLOT_FDS.append(fd)
        return cores[s * threads : (s + 1) * threads]
    return cores


def _compile_cache(folder: str | None) -> tuple[str | None, str]:
    """Turn on JAX's persistent compilation cache in ``folder`` if it is writable."""
    if not folder:
        return None, "not requested"
    path = Path(folder).expanduser()
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path):
            pass
    except OSError as e:
        return None, f"{path} is not writable ({e.strerror})"
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    # cpjax's programs compile in 0.05-1 s each: cache them all
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return str(path), ""


def worker_info(settings: WorkerSettings | None = None) -> WorkerInfo:
    """A task that reports a worker's setup (submit it to see where chunks run)."""
    return configure_worker(settings)


# --- the local pool ---------------------------------------------------------------------
def _init_local_worker(parent: int, settings: WorkerSettings | None) -> None:
    """In a spawned worker: configure it, and exit as soon as the parent is gone (a
    killed driver must not leave workers computing an orphaned chunk)."""
    configure_worker(settings)

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


class LocalPool(Executor):
    """n spawned worker processes that survive the death of a worker.

    A ``ProcessPoolExecutor`` breaks for good when one of its workers dies: every
    pending and later task fails with ``BrokenProcessPool``. Here a task lost that way is
    resubmitted to a fresh pool, up to ``retries`` times; after that its future raises
    :class:`WorkerLost`, which names the usual causes. (fork is unsafe under JAX's
    threads, so workers are spawned: a script needs an ``if __name__ == "__main__":``
    guard.)
    """

    def __init__(self, n: int, retries: int = 2, settings: WorkerSettings | None = None):
        if int(n) != n or n < 1:
            raise ValueError(f"a LocalPool needs n >= 1 workers; got {n}.")
        self.n, self.retries = int(n), int(retries)
        self.settings = settings if settings is not None else WorkerSettings.default(self.n)
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self.rebuilds = 0  # how many times a broken pool was replaced

    def _current(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                import multiprocessing

                self._pool = ProcessPoolExecutor(
                    self.n,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_local_worker,
                    initargs=(os.getpid(), self.settings),
                )
            return self._pool

    def _replace(self, broken: ProcessPoolExecutor) -> None:
        with self._lock:
            if self._pool is broken:
                self._pool = None
                self.rebuilds += 1
        broken.shutdown(wait=False, cancel_futures=True)

    def submit(self, fn, /, *args, **kwargs) -> Future:
        outer: Future = Future()
        outer.set_running_or_notify_cancel()
        self._attempt(outer, fn, args, kwargs, 0)
        return outer

    def _attempt(self, outer: Future, fn, args, kwargs, tries: int) -> None:
        pool = self._current()
        try:
            inner = pool.submit(fn, *args, **kwargs)
        except BrokenProcessPool as e:  # broke between _current and submit
            self._lost(outer, pool, fn, args, kwargs, tries, e)
            return

        def done(f: Future) -> None:
            e = f.exception()
            if isinstance(e, BrokenProcessPool):
                self._lost(outer, pool, fn, args, kwargs, tries, e)
            elif e is not None:
                outer.set_exception(e)
            else:
                outer.set_result(f.result())

        inner.add_done_callback(done)

    def _lost(self, outer, pool, fn, args, kwargs, tries, e) -> None:
        self._replace(pool)
        if tries < self.retries:
            log.warning("a worker process died (%s); resubmitting its task", e)
            # not from the dying pool's manager thread
            threading.Thread(
                target=self._attempt, args=(outer, fn, args, kwargs, tries + 1), daemon=True
            ).start()
        else:
            outer.set_exception(
                WorkerLost(
                    f"a worker process died {tries + 1} times running one task ({e}). The "
                    'usual cause is a script without an `if __name__ == "__main__":` guard: '
                    "worker processes are spawned and re-import the main module. Add the "
                    "guard, or pass processes=1. A worker killed for memory gives the same "
                    "error: use smaller chunks."
                )
            )

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=wait, cancel_futures=cancel_futures)


class WorkerLost(RuntimeError):
    """A task's worker died more often than the executor retries."""


_LOCAL_POOLS: dict[int, LocalPool] = {}


def local_pool(n: int) -> LocalPool:
    """The kept :class:`LocalPool` of n workers (created on first use)."""
    if n not in _LOCAL_POOLS:
        _LOCAL_POOLS[n] = LocalPool(n)
    return _LOCAL_POOLS[n]


def shutdown_local_pools() -> None:
    """End every kept local pool (their workers exit; the next call starts new ones)."""
    while _LOCAL_POOLS:
        _, pool = _LOCAL_POOLS.popitem()
        pool.shutdown(wait=True, cancel_futures=True)


atexit.register(shutdown_local_pools)


# --- Dask --------------------------------------------------------------------------------
@contextlib.contextmanager
def dask_executor(
    workers: int | None = None,
    scheduler: str | None = None,
    *,
    retries: int = 2,
    settings: WorkerSettings | None = None,
    dashboard: bool = False,
) -> Iterator[Executor]:
    """An executor on Dask distributed, closed on exit.

    Args:
      workers: start a ``LocalCluster`` of this many single-threaded worker processes.
      scheduler: or join a running cluster at this address (``tcp://HOST:8786``).
      retries: how often a task whose worker died is rerun on another worker.
      settings: how each worker sets itself up (default: cores / workers threads each
        and the default compile cache); applied by the first chunk a worker runs.
      dashboard: serve the local cluster's dashboard on Dask's usual port 8787 (else
        on a free port, where Dask serves anything).
    """
    if (workers is None) == (scheduler is None):
        raise ValueError("give exactly one of workers=N (a local cluster) or scheduler=ADDRESS.")
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:
        raise ImportError("Dask distributed is not installed: pip install 'cpjax[dask]'.") from e
    cluster = None
    if workers is not None:
        if int(workers) != workers or workers < 1:
            raise ValueError(f"workers must be a positive integer; got {workers}.")
        import dask

        # Dask's statistical profiler samples the worker's threads every 10 ms and holds
        # the GIL to do it: it slowed GIL-bound chunks (the SQP's Python, PIQP) by 25 %
        # (experiments/bench_scaling.py). The workers get the config the cluster is
        # made under.
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(
                n_workers=int(workers),
                threads_per_worker=1,
                processes=True,
                # a free port either way: two clusters (or another program) must not
                # fight over Dask's default 8787
                dashboard_address=":8787" if dashboard else ":0",
                silence_logs=logging.WARNING,
            )
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout=30)
    try:
        n = workers or max(1, len(client.scheduler_info().get("workers", {})))
        ex = client.get_executor(retries=int(retries), pure=False)
        ex.cpjax_width = int(n)
        ex.cpjax_settings = settings if settings is not None else WorkerSettings.default(int(n))
        yield ex
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def dask_client(executor: Executor):
    """The Dask client behind an executor of :func:`dask_executor` (None for others)."""
    client = getattr(executor, "_client", None)
    return client if type(executor).__name__ == "ClientExecutor" else None


def width(executor: Executor) -> int:
    """How many tasks the executor runs at once (1 when it does not say)."""
    for attr in ("cpjax_width", "n", "_max_workers"):
        v = getattr(executor, attr, None)
        if isinstance(v, int) and v >= 1:
            return v
    return 1


def worker_settings(executor: Executor) -> WorkerSettings | None:
    """The settings a chunk applies in its worker (None: leave the worker alone; a
    LocalPool configures its workers when they start)."""
    return getattr(executor, "cpjax_settings", None)


def share(executor: Executor, value: Any) -> Any:
    """``value`` placed on every Dask worker once (a future the tasks resolve), or the
    value itself for other executors (which then get only their chunk's slice)."""
    client = dask_client(executor)
    if client is None:
        return value
    return client.scatter(value, broadcast=True, hash=False)


def chunks(B: int, size: int | None, executor: Executor | None) -> list[range]:
    """Episode index ranges of at most ``size`` (default: B / the executor's width)."""
    if size is None:
        size = math.ceil(B / (width(executor) if executor is not None else 1))
    if int(size) != size or size < 1:
        raise ValueError(f"chunk must be a positive integer; got {size}.")
    return [range(i, min(B, i + int(size))) for i in range(0, B, int(size))]
