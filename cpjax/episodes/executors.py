"""Where episodes run: any ``concurrent.futures.Executor``.

The runner and the sweep split their episodes into chunks and submit one task per chunk
to an executor, then gather the results with ``as_completed`` in the driver (the only
process that writes files). Three kinds are supported:

* :class:`LocalPool`, the default for ``processes=n``: n spawned worker processes on
  this machine. When a worker dies (killed for memory, say) the pool is rebuilt and the
  lost tasks are resubmitted, up to ``retries`` times per task; it never stays broken.
  ``local_pool(n)`` keeps one per n so that later calls reuse the workers' compiled
  code, in :data:`LOCAL_POOLS` (a named, bounded pool cache of :mod:`cpjax.compile`:
  listed by ``caches()``, an evicted pool shut down); :func:`shutdown_local_pools`,
  ``clear_all()`` and the exit end them.
* Dask distributed (``pip install cpjax[dask]``), the engine for more than one machine:
  :func:`dask_executor` opens a ``LocalCluster`` of n workers or joins a running
  scheduler and yields ``Client.get_executor()``: a worker lost mid-task is replaced and
  its task rerun elsewhere (up to the scheduler's ``allowed-failures``). Large inputs
  shared by every chunk (the predictions) are scattered to the workers once
  (:func:`share`).
* Anything else with ``submit`` returning ``concurrent.futures.Future`` objects, e.g. a
  ``ThreadPoolExecutor`` (tests) or Ray through ``ObjectRef.future()`` (docs/scaling.md).

Workers are configured by :func:`configure_worker`, run once per process before the
first chunk: each claims ``threads`` cores (a lock file per core in its run's claims
folder, so the N workers of one executor take disjoint cores, preferring cores no other
cpjax run on the machine claims; two independent runs never stop each other's workers
from pinning) and pins itself to them, so that N workers do not oversubscribe the
cores (XLA's CPU thread pool and PIQP then use those cores only; the XLA_FLAGS thread
options are ignored by current jaxlib); and it turns on JAX's persistent compilation
cache in ``compile_cache`` when that folder is writable, so a cold worker reads
compiled programs instead of compiling them again.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import itertools
import logging
import math
import os
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from cpjax.compile import Cache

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
      claims: the folder of this run's core claims (one lock file per core): the
        workers of one executor take disjoint cores there, whatever other runs on the
        machine hold; they prefer cores no other run claims (:func:`_claim_cores`).
        None: the machine-wide folder only (claims of every run count, so a worker
        whose cores another run holds runs unpinned).
    """

    threads: int | None = 1
    compile_cache: str | None = None
    claims: str | None = None

    @classmethod
    def default(cls, workers: int) -> WorkerSettings:
        """One core share per worker, the default compile cache and a claims folder of
        its own (remove it with :func:`release_claims` when the workers are done)."""
        cores = len(os.sched_getaffinity(0))
        claims = tempfile.mkdtemp(prefix=f"cpjax-claims-{os.getpid()}-")
        return cls(
            threads=max(1, cores // max(1, workers)),
            compile_cache=default_compile_cache(),
            claims=claims,
        )


def default_compile_cache() -> str | None:
    """CPJAX_COMPILE_CACHE, else :data:`DEFAULT_COMPILE_CACHE` (an empty value: off)."""
    return os.environ.get("CPJAX_COMPILE_CACHE", str(DEFAULT_COMPILE_CACHE)) or None


def release_claims(settings: WorkerSettings | None) -> None:
    """Remove a run's claims folder (:meth:`WorkerSettings.default`); workers still
    alive keep their cores until they exit."""
    if settings is not None and settings.claims:
        shutil.rmtree(settings.claims, ignore_errors=True)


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
        cores = _claim_cores(cores, settings.threads, settings.claims)
        for tid in os.listdir("/proc/self/task"):  # every thread, not just the calling one
            with contextlib.suppress(OSError):
                os.sched_setaffinity(int(tid), cores)
    cache, note = _compile_cache(settings.compile_cache)
    info = WorkerInfo(pid, cores, cache, note)
    _CONFIGURED[pid] = info
    log.info("worker %d: cores %s, compile cache %s", pid, cores, cache or f"off ({note})")
    return info


def _machine_claims() -> Path:
    """The machine-wide folder of core claims (every cpjax run of this user)."""
    folder = Path(tempfile.gettempdir()) / f"cpjax-cores-{os.getuid()}"
    folder.mkdir(exist_ok=True)
    return folder


def _try_lock(folder: Path, core: int) -> int | None:
    """An fd holding the lock file of ``core`` in ``folder``, or None if another holds it."""
    import fcntl

    fd = os.open(folder / f"core-{core}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _claim_cores(
    cores: tuple[int, ...], threads: int, claims: str | Path | None = None
) -> tuple[int, ...]:
    """``threads`` of ``cores`` claimed for this process until it exits.

    With a run's ``claims`` folder the claim there is binding (the run's workers take
    disjoint cores) and the machine-wide one a preference: cores no other run claims
    first, then cores another run holds (the two runs then share those; each keeps
    its own workers apart). Without, the machine-wide claim is binding. When fewer than
    ``threads`` are free (more workers than cores) the process keeps every core and
    says so: it then shares them."""
    machine = _machine_claims()
    run = Path(claims) if claims else machine
    run.mkdir(parents=True, exist_ok=True)
    got: list[int] = []  # held fds
    picked: list[int] = []
    second: list[int] = []  # free in this run, claimed by another
    for c in cores:
        if len(picked) == threads:
            break
        fd = _try_lock(run, c)
        if fd is None:
            continue
        if run == machine:
            got.append(fd)
            picked.append(c)
            continue
        glob = _try_lock(machine, c)
        if glob is None:  # another run holds it: only if nothing better is left
            os.close(fd)
            second.append(c)
            continue
        got += [fd, glob]
        picked.append(c)
    for c in second:
        if len(picked) == threads:
            break
        fd = _try_lock(run, c)
        if fd is not None:
            got.append(fd)
            picked.append(c)
    if len(picked) == threads:
        _SLOT_FDS.extend(got)
        if set(second) & set(picked):
            log.info(
                "worker %d: cores %s are shared with another cpjax run's workers",
                os.getpid(),
                sorted(set(second) & set(picked)),
            )
        return tuple(picked)
    for fd in got:  # not enough free cores: release the partial claim
        os.close(fd)
    log.warning(
        "worker %d: only %d of the %d cores it asked for are free of other workers; it "
        "runs unpinned on all %d (the workers share them)",
        os.getpid(),
        len(picked),
        threads,
        len(cores),
    )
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


# --- the local pool ---------------------------------------------------------------------
def _init_local_worker(parent: int, settings: WorkerSettings | None) -> None:
    """In a spawned worker: configure it, and exit as soon as the parent is gone (a
    killed driver must not leave workers computing an orphaned chunk).

    Ctrl-C sends SIGINT to every process of the terminal's group; a worker ignores it
    and leaves the decision to the driver, which stops its workers
    (:meth:`LocalPool.terminate`, as the CLI does on Ctrl-C) or lets them finish.
    Otherwise every worker printed a KeyboardInterrupt traceback (or an "Exception
    ignored in _xla_gc_callback" one) under the driver's one "interrupted" line."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # the driver spawned this process with SIGINT blocked (_sigint_blocked), so that a
    # Ctrl-C while it started up was held; ignored now, a held one is discarded
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    configure_worker(settings)

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread for the block: a worker process spawned in it
    inherits the mask through exec, so it holds a Ctrl-C that comes while it imports,
    until its initializer ignores SIGINT (a handler cannot be set before Python runs)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class LocalPool(Executor):
    """n spawned worker processes that survive the death of a worker.

    A ``ProcessPoolExecutor`` breaks for good when one of its workers dies: every
    pending and later task fails with ``BrokenProcessPool``. Here the pool is rebuilt and
    the lost tasks resubmitted: a task that had started (its worker marks it) is charged
    one retry, up to ``retries``, after which its future raises :class:`WorkerLost`
    naming the usual causes; tasks still queued behind it are resubmitted free. (When a
    pool breaks all its workers stop, so a task running beside the one that killed its
    worker is charged too.) Cancelling a future cancels its task if it has not started.
    (fork is unsafe under JAX's threads, so workers are spawned: a script needs an
    ``if __name__ == "__main__":`` guard.)
    """

    def __init__(self, n: int, retries: int = 2, settings: WorkerSettings | None = None):
        if int(n) != n or n < 1:
            raise ValueError(f"a LocalPool needs n >= 1 workers; got {n}.")
        self.n, self.retries = int(n), int(retries)
        self._own_settings = settings is None  # its claims folder is removed on shutdown
        self.settings = settings if settings is not None else WorkerSettings.default(self.n)
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._markers: str | None = None  # where started tasks leave a mark
        self._ids = itertools.count()
        self.rebuilds = 0  # how many times a broken pool was replaced
        self._terminated = False

    def _current(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._terminated:
                raise RuntimeError("this LocalPool was terminated; make a new one.")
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

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        outer: Future = Future()  # pending until its result: cancel() reaches the task
        task = _Task(fn, args, kwargs, self._marker_dir(), next(self._ids))
        self._attempt(outer, task, 0)
        return outer

    def _marker_dir(self) -> str:
        with self._lock:
            if self._markers is None:
                self._markers = tempfile.mkdtemp(prefix="cpjax-pool-")
            return self._markers

    def _attempt(self, outer: Future, task: _Task, charged: int) -> None:
        try:
            if outer.cancelled():
                return
            pool = self._current()
            gen = self.rebuilds  # this pool's generation
            try:
                with _sigint_blocked():  # submit spawns the workers it needs
                    inner = pool.submit(_run_task, task, gen)
            except BrokenProcessPool as e:  # broke between _current and submit
                self._lost(outer, pool, task, charged, e, gen)
                return
        except Exception as e:  # e.g. the pool was shut down: never leave outer unresolved
            if not outer.done():
                outer.set_exception(e)
            return

        def forward(f: Future) -> None:
            if outer.done():
                return
            if f.cancelled():
                outer.cancel()
                return
            e = f.exception()
            if isinstance(e, BrokenProcessPool):
                self._lost(outer, pool, task, charged, e, gen)
            elif e is not None:
                outer.set_exception(e)
            else:
                outer.set_result(f.result())

        inner.add_done_callback(forward)
        outer.add_done_callback(lambda o: inner.cancel() if o.cancelled() else None)

    def _lost(self, outer, pool, task: _Task, charged: int, e, gen: int) -> None:
        """A worker died: this task is resubmitted; it is charged a retry if it had
        started, or if no task of that pool ever started (its workers die on start-up,
        e.g. a script without a main guard); a task queued behind one that killed its
        worker is not."""
        self._replace(pool)
        if self._terminated:  # terminate() killed the workers: nothing is resubmitted
            outer.cancel()
            return
        started = task.started() or not task.pool_ran(gen)
        if started:
            charged += 1
        if charged <= self.retries:
            if started:
                log.warning("a worker process died running a task (%s); resubmitting it", e)
            # not from the dying pool's manager thread
            threading.Thread(target=self._attempt, args=(outer, task, charged), daemon=True).start()
        elif not outer.done():
            outer.set_exception(
                WorkerLost(
                    f"a worker process died {charged} times running one task ({e}). The "
                    'usual cause is a script without an `if __name__ == "__main__":` guard: '
                    "worker processes are spawned and re-import the main module. Add the "
                    "guard, or pass processes=1. A worker killed for memory gives the same "
                    "error: use smaller chunks."
                )
            )

    def terminate(self) -> None:
        """Stop at once: kill the workers (SIGTERM; the tasks they run are lost), fail
        every pending task, and refuse new ones. For an interrupted driver: a plain
        shutdown, or the interpreter's exit, waits for the running tasks to finish."""
        with self._lock:
            self._terminated = True
            pool = self._pool
        if pool is not None:
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                with contextlib.suppress(Exception):
                    proc.terminate()
        self.shutdown(wait=True, cancel_futures=True)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
            markers, self._markers = self._markers, None
        if pool is not None:
            pool.shutdown(wait=wait, cancel_futures=cancel_futures)
        if markers is not None:
            shutil.rmtree(markers, ignore_errors=True)
        if self._own_settings:  # a later pool's workers make the folder again
            release_claims(self.settings)


@dataclasses.dataclass(frozen=True)
class _Task:
    """A LocalPool task: the call, and where its worker marks that it started."""

    fn: Any
    args: tuple
    kwargs: dict
    markers: str
    id: int

    def started(self) -> bool:
        return os.path.exists(os.path.join(self.markers, str(self.id)))

    def pool_ran(self, gen: int) -> bool:
        """Whether some task started on the pool of generation ``gen``."""
        return os.path.exists(os.path.join(self.markers, f"pool-{gen}"))


def _run_task(task: _Task, gen: int):
    """In a worker: mark the task (and its pool) started, then run it."""
    with contextlib.suppress(OSError):
        open(os.path.join(task.markers, str(task.id)), "w").close()
        open(os.path.join(task.markers, f"pool-{gen}"), "w").close()
    return task.fn(*task.args, **task.kwargs)


class WorkerLost(RuntimeError):
    """A task's worker died more often than the executor retries."""


class LocalPools:
    """The kept :class:`LocalPool` objects, one per worker count n: a named, bounded
    :class:`~cpjax.compile.Cache` of kind "pool" (``self.cache``), so
    :func:`cpjax.compile.caches` lists them and :func:`cpjax.compile.clear_all` (or the
    interpreter's exit) shuts them down.

    A pool is made on first use of its n (:meth:`get`; its workers spawn on its first
    task) and kept, so later runs reuse the workers' compiled code. Beyond ``maxsize``
    worker counts the least recently used pool is evicted, and an evicted or cleared
    pool is shut down (its running tasks finish, its queued ones are cancelled); whoever
    still holds it starts new workers on its next task. :meth:`shutdown` with ``kill``
    terminates the workers at once instead (the CLI's Ctrl-C path).
    """

    def __init__(self, name: str, maxsize: int, *, register: bool = True):
        self.cache: Cache[LocalPool] = Cache(
            name, maxsize, kind="pool", on_evict=_shutdown_pool, register=register
        )

    def get(self, n: int) -> LocalPool:
        """The kept pool of n workers (made here if there is none)."""
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise ValueError(f"a LocalPool needs n >= 1 workers; got {n}.")
        return self.cache.get(int(n), lambda: LocalPool(int(n)))

    def shutdown(self, kill: bool = False) -> None:
        """End every kept pool (the next :meth:`get` makes new ones); ``kill``: terminate
        their workers at once rather than wait for their running tasks."""
        if kill:
            for pool in self.cache.values():
                pool.terminate()
        self.cache.clear()  # shuts down each (a second shutdown of a terminated one is a no-op)


def _shutdown_pool(pool: LocalPool) -> None:
    pool.shutdown(wait=True, cancel_futures=True)


#: the pools of ``processes=n`` (:func:`local_pool`): at most 4 worker counts kept
LOCAL_POOLS = LocalPools("episodes.executors.local_pools", maxsize=4)


def local_pool(n: int) -> LocalPool:
    """The kept :class:`LocalPool` of n workers (created on first use; :data:`LOCAL_POOLS`)."""
    return LOCAL_POOLS.get(n)


def shutdown_local_pools(kill: bool = False) -> None:
    """End every kept local pool (their workers exit; the next call starts new ones).
    ``kill``: terminate the workers at once instead of waiting for their running tasks
    (what the CLI does on Ctrl-C)."""
    LOCAL_POOLS.shutdown(kill=kill)


atexit.register(shutdown_local_pools)


# --- Dask --------------------------------------------------------------------------------
@contextlib.contextmanager
def dask_executor(
    workers: int | None = None,
    scheduler: str | None = None,
    *,
    lost_worker_retries: int = 3,
    retries: int = 0,
    settings: WorkerSettings | None = None,
    dashboard: bool = False,
    wait_s: float = 120.0,
) -> Iterator[Executor]:
    """An executor on Dask distributed, closed on exit.

    Args:
      workers: start a ``LocalCluster`` of this many single-threaded worker processes.
      scheduler: or join a running cluster at this address (``tcp://HOST:8786``); waits up
        to ``wait_s`` for its first worker.
      lost_worker_retries: how many workers may die running one task before it fails
        (Dask's ``distributed.scheduler.allowed-failures``; for a running cluster it is
        the scheduler's own setting, this argument applies to the local one).
      retries: how often a task that *raises* is rerun (0: a chunk's error surfaces at
        once; the episodes are deterministic, so a rerun fails again).
      settings: how each worker sets itself up (default on a local cluster: cores /
        workers threads each and the default compile cache; on a running cluster the
        compile cache only, pinning left to its deployment); applied by the first chunk
        a worker runs.
      dashboard: serve the local cluster's dashboard on Dask's usual port 8787 (else on
        a free port, where Dask serves anything).
    """
    if (workers is None) == (scheduler is None):
        raise ValueError("give exactly one of workers=N (a local cluster) or scheduler=ADDRESS.")
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as e:
        raise ImportError("Dask distributed is not installed: pip install 'cpjax[dask]'.") from e
    cluster, made = None, None  # made: settings made here, whose claims folder goes at the end
    if workers is not None:
        if int(workers) != workers or workers < 1:
            raise ValueError(f"workers must be a positive integer; got {workers}.")
        # Dask's statistical profiler samples the worker's threads every 10 ms and holds
        # the GIL to do it: it slowed GIL-bound chunks (the SQP's Python, PIQP) by 25 %
        # (experiments/bench_scaling.py). The workers get the config the cluster is
        # made under; the scheduler runs in this process.
        conf = {
            "distributed.worker.profile.enabled": False,
            "distributed.scheduler.allowed-failures": int(lost_worker_retries),
        }
        with dask.config.set(conf):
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
        if workers is None:
            try:
                client.wait_for_workers(1, timeout=wait_s)
            except (TimeoutError, OSError) as e:
                raise RuntimeError(
                    f"the Dask cluster at {scheduler} has no worker after {wait_s:g} s; start "
                    "its workers (e.g. cluster.scale(...)) or check the address."
                ) from e
        # the threads of every worker now connected (a cluster that grows later still
        # gets all its workers used: this only sizes the default chunk)
        width_ = max(1, sum(client.nthreads().values()))
        if settings is None:
            settings = (
                WorkerSettings.default(int(workers))
                if workers is not None
                else WorkerSettings(threads=None, compile_cache=default_compile_cache())
            )
            made = settings
        ex = client.get_executor(retries=int(retries), pure=False)
        ex.cpjax_width = int(width_)
        ex.cpjax_settings = settings
        yield ex
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
        release_claims(made)


def dask_client(executor: Executor) -> Any:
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
