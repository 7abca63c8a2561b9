"""Scale-out: sweeps and batches on executors (a Dask LocalCluster of 2 workers, the
self-healing local pool), killed workers and drivers, resumption, refused reruns."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import scaling_case as case

from cpjax.episodes import run_episodes
from cpjax.episodes.executors import LocalPool, chunks, configure_worker
from cpjax.episodes.metrics import without_timings
from cpjax.episodes.sweep import SweepFiles, load_cell, read_cells
from cpjax.io import OutputLock, OutputLocked, read_jsonl
from cpjax.predictors import ConstantVelocity

distributed = pytest.importorskip("distributed")

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The reference: the sweep in this process, one chunk at a time."""
    out = tmp_path_factory.mktemp("serial") / "sweep.jsonl"
    rows = case.sweep(out)
    return out, rows


@pytest.fixture(scope="module")
def cluster():
    from cpjax.episodes.executors import dask_executor, shutdown_local_pools

    shutdown_local_pools()  # earlier tests' kept workers would hold the cores
    with dask_executor(workers=2) as ex:
        yield ex


def _same_cells(a: Path, b: Path) -> None:
    """Two sweep files hold the same cells, and their episodes are the same."""
    ra, rb = read_cells(a), read_cells(b)
    assert sorted(r["cell_id"] for r in ra) == sorted(r["cell_id"] for r in rb)
    by_id = {r["cell_id"]: r for r in rb}
    for r in ra:
        assert without_timings(r["metrics"]) == without_timings(by_id[r["cell_id"]]["metrics"])
        ea, ia, Ca = load_cell(SweepFiles(a).cell(r["cell_id"]))
        eb, ib, Cb = load_cell(SweepFiles(b).cell(r["cell_id"]))
        np.testing.assert_array_equal(ia, ib)
        np.testing.assert_array_equal(Ca.C, Cb.C)
        assert (Ca.delta, Ca.p, Ca.K) == (Cb.delta, Cb.p, Cb.K) == (r["delta"], Ca.p, 60)
        np.testing.assert_allclose(ea.x, eb.x, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(ea.status, eb.status)
        np.testing.assert_array_equal(ea.margin_cont, eb.margin_cont)
        np.testing.assert_array_equal(ea.covered, eb.covered)


def test_the_sweep_on_a_cluster_equals_the_sweep_in_one_process(serial, cluster, tmp_path):
    out = tmp_path / "sweep.jsonl"
    rows = case.sweep(out, executor=cluster)
    assert len(rows) == 4 and all(r["metrics"]["episodes"] == 8 for r in rows)
    _same_cells(serial[0], out)
    # every chunk logged exactly once; none left behind once its cell is written
    logged = read_jsonl(SweepFiles(out).chunks)
    keys = [(r["cell_id"], r["start"], r["stop"]) for r in logged]
    assert len(keys) == len(set(keys)) == 4 * len(chunks(8, 2, None))
    assert not list((SweepFiles(out).episodes / "chunks").glob("*.npz"))


def test_a_worker_killed_mid_task_is_retried_and_the_results_are_unchanged(
    serial, cluster, tmp_path
):
    client = cluster._client
    pids = client.run(os.getpid)  # worker address -> pid
    killed = []

    def kill_first_busy_worker():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            busy = [w for w, keys in client.processing().items() if keys]
            if busy:
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed.append(busy[0])
            time.sleep(0.05)

    t = threading.Thread(target=kill_first_busy_worker)
    t.start()
    out = tmp_path / "sweep.jsonl"
    case.sweep(out, executor=cluster)
    t.join()
    assert killed, "no task was seen running, so no worker was killed"
    assert pids[killed[0]] not in client.run(os.getpid).values()  # it really died
    _same_cells(serial[0], out)


def test_the_local_pool_survives_a_killed_worker(tmp_path):
    """A ProcessPoolExecutor breaks for good when a worker dies; LocalPool rebuilds
    itself and resubmits the lost task, and the episodes come out the same."""
    ep = case.episodes(6, seed=5)
    table = _table()
    one = run_episodes(case.CFG, ConstantVelocity(), table, ep, case.X0, case.GOAL)
    pool = LocalPool(2, retries=2)
    try:
        # the task's first attempt kills its worker: the pool breaks, is rebuilt and the
        # task is run again
        assert pool.submit(case.die_once, str(tmp_path / "marker"), 7).result() == 7
        assert pool.rebuilds == 1
        got = run_episodes(
            case.CFG, ConstantVelocity(), table, ep, case.X0, case.GOAL, executor=pool, chunk=3
        )
        np.testing.assert_allclose(got.x, one.x, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got.status, one.status)
    finally:
        pool.shutdown()


def test_tasks_queued_behind_a_worker_killer_are_not_charged_for_it():
    """Only the task that was running when its worker died uses up a retry; the ones
    queued behind it (which a broken ProcessPoolExecutor fails too) run normally."""
    pool = LocalPool(1, retries=0)
    try:
        poison = pool.submit(os._exit, 3)
        queued = [pool.submit(abs, -i) for i in range(3)]
        with pytest.raises(RuntimeError, match="died 1 times"):
            poison.result(timeout=120)
        assert [f.result(timeout=120) for f in queued] == [0, 1, 2]
    finally:
        pool.shutdown()


def test_cancelled_and_shut_down_tasks_resolve_instead_of_hanging():
    pool = LocalPool(1)
    slow = pool.submit(time.sleep, 2.0)
    waiting = pool.submit(abs, -5)
    assert waiting.cancel()  # not started: it can be cancelled
    pool.shutdown(wait=True, cancel_futures=True)
    assert slow.done() and waiting.cancelled()
    late = pool.submit(abs, -1)  # a shut-down pool starts afresh
    assert late.result(timeout=120) == 1
    pool.shutdown()


def test_a_task_that_keeps_killing_its_worker_fails_with_a_message():
    pool = LocalPool(1, retries=1)
    try:
        f = pool.submit(os._exit, 3)
        with pytest.raises(RuntimeError, match="died 2 times"):
            f.result(timeout=120)
    finally:
        pool.shutdown()


def test_a_killed_driver_resumes_without_lost_or_duplicated_chunks(serial, tmp_path):
    out = tmp_path / "sweep.jsonl"
    files = SweepFiles(out)
    env = {**os.environ, "PYTHONPATH": str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.Popen([sys.executable, str(HERE / "scaling_case.py"), str(out)], env=env)
    k = 5
    try:
        deadline = time.time() + 300
        while time.time() < deadline and p.poll() is None:
            if files.chunks.exists() and len(files.chunks.read_text().splitlines()) >= k:
                p.send_signal(signal.SIGKILL)
                break
            time.sleep(0.02)
    finally:
        p.wait()
    assert p.returncode == -signal.SIGKILL, "the driver finished before it could be killed"
    before = [(r["cell_id"], r["start"], r["stop"]) for r in read_jsonl(files.chunks)]
    assert k <= len(before) < 16
    case.sweep(out)  # the rerun resumes
    after = [(r["cell_id"], r["start"], r["stop"]) for r in read_jsonl(files.chunks)]
    assert after[: len(before)] == before  # the logged chunks were kept, not redone
    assert len(after) == len(set(after)) == 16  # every chunk once: none lost or repeated
    assert len(read_cells(out)) == 4
    _same_cells(serial[0], out)


def test_a_changed_rerun_is_refused_and_a_concurrent_run_stops_at_once(serial, tmp_path):
    out = tmp_path / "sweep.jsonl"
    case.sweep(out, deltas=(0.5,), horizons=(4,))
    before = out.read_text()
    with pytest.raises(ValueError, match="differ in test_data"):
        case.sweep(out, deltas=(0.5,), horizons=(4,), B=6)
    assert out.read_text() == before
    # a chunk log of another run is refused too (a run killed before its first cell)
    other = tmp_path / "other.jsonl"
    SweepFiles(other).chunks.write_text(
        SweepFiles(out).chunks.read_text().replace('"solver": "osqp"', '"solver": "piqp"')
    )
    with pytest.raises(ValueError, match="differ in solver"):
        case.sweep(other, deltas=(0.5,), horizons=(4,))
    with OutputLock(out, kind="file"), pytest.raises(OutputLocked, match="in use"):
        case.sweep(out, deltas=(0.5, 0.9), horizons=(4,))
    assert out.read_text() == before


def test_workers_pin_themselves_to_disjoint_cores(cluster):
    infos = list(cluster.map(configure_worker, [cluster.cpjax_settings] * 2))
    cores = os.sched_getaffinity(0)
    if len(cores) >= 2:
        per = {i.pid: i.cores for i in infos}
        assert all(len(c) == cluster.cpjax_settings.threads for c in per.values())
        if len(per) == 2:
            a, b = per.values()
            assert not set(a) & set(b)


def test_an_unwritable_compile_cache_is_turned_off_with_a_reason(tmp_path):
    from cpjax.episodes import executors

    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    cache, note = executors._compile_cache(str(blocked / "cache"))
    assert cache is None and "not writable" in note
    assert configure_worker(None).pid == os.getpid()


def test_a_sweep_study_on_the_cluster_replays_any_episode(cluster, tmp_path):
    """cpjax replay: one episode of a cell drawn from its per-episode file, and, where
    that file is missing (committed results leave it out), from the cell recomputed,
    which must give the row's metrics again."""
    import dataclasses

    from cpjax.studies.config import SweepConfig
    from cpjax.studies.replay import replay
    from cpjax.studies.sweep import JSONL, SweepStudy

    base = case.tiny_scenario1()
    cfg = SweepConfig(scenario=base, deltas=(0.2,), horizons=(4,))
    out, cache = tmp_path / "sweep", tmp_path / "cache"
    SweepStudy(cfg).run(out, cache, progress=False, executor=cluster)
    rows = read_cells(out / JSONL)
    assert {(r["mode"], r["H"]) for r in rows} == {("closed", 4), ("open", 8)}
    r = replay(out, "delta=0.2,H=4", 2, gif=tmp_path / "e2.gif", cache_dir=cache)
    assert not r.recomputed and r.row["mode"] == "closed"
    assert [f.stat().st_size > 1000 for f in r.files] == [True, True]
    # the cell id's prefix names it too; a missing file is recomputed (with a warning
    # only if the metrics differ, which the episodes' determinism rules out)
    cell = SweepFiles(out / JSONL).cell(r.row["cell_id"])
    before = load_cell(cell)[0]
    cell.unlink()
    again = replay(out, r.row["cell_id"][:6], 2, cache_dir=cache)
    assert again.recomputed
    np.testing.assert_array_equal(load_cell(cell)[0].x, before.x)
    with pytest.raises(ValueError, match="outside 0..3"):
        replay(out, "delta=0.2,H=4", 4, cache_dir=cache)
    with pytest.raises(ValueError, match="matches no cell"):
        replay(out, "delta=0.1,H=4", 0, cache_dir=cache)
    # another cache (other recordings) is refused, not drawn against the wrong agents
    other = dataclasses.replace(cfg, scenario=dataclasses.replace(base, seed=1))
    from cpjax import configfile

    (out / "config.toml").write_text(configfile.dumps(other))
    with pytest.raises(ValueError, match="differs from the run"):
        replay(out, "delta=0.2,H=4", 0, cache_dir=cache)


def test_a_study_runs_its_episodes_on_the_executor_it_is_given(tmp_path, monkeypatch):
    """Study.run(executor=) (cpjax reproduce --workers N): every controller's episodes go
    through the executor, and the metrics equal those of the run without one.

    The figures stage is skipped in both runs: it draws from the episodes after they ran
    and took two thirds of this test's time (3 GIFs a run); the scenario-1 study test
    (tests/test_studies.py) draws and checks them."""
    import json
    from concurrent.futures import ThreadPoolExecutor

    from cpjax.studies import Scenario1Study

    monkeypatch.setattr(Scenario1Study, "figures", lambda self, prep, runs, ctx: None)

    class Counting(ThreadPoolExecutor):
        submits = 0

        def submit(self, fn, /, *args, **kwargs):
            Counting.submits += 1
            return super().submit(fn, *args, **kwargs)

    cfg = case.tiny_scenario1(paper_eps0=False)
    cache = tmp_path / "cache"
    Scenario1Study(cfg).run(tmp_path / "a", cache, progress=False)
    with Counting(1) as ex:
        Scenario1Study(cfg).run(tmp_path / "b", cache, progress=False, executor=ex)
    # the open and the closed loop and their sample-time ablations, one chunk each
    assert Counting.submits == 4

    def metrics(d):
        doc = json.loads((tmp_path / d / "metrics.json").read_text())
        return without_timings([c["metrics"] for c in doc["cells"]])

    assert metrics("a") == metrics("b")


def _table(C=0.3):
    from cpjax.conformal import table_from_scores

    return table_from_scores(np.full((50, case.T, case.T), C), 0.5, case.T)


def test_cpjax_sweep_workers_runs_on_a_local_cluster_and_replays(
    cluster, tmp_path, capsys, monkeypatch
):
    """The command line end to end: cpjax sweep --workers 2, then cpjax replay.

    ``--workers 2`` asks ``dask_executor(workers=2)`` for a local cluster; the module's
    cluster is that one (made by the same call), so the sweep runs on it instead of a
    second cluster started and stopped for this test alone (20-40 s of spawned workers
    importing cpjax and compiling again)."""
    import contextlib

    from cpjax import configfile
    from cpjax.cli import main
    from cpjax.episodes import executors
    from cpjax.studies.config import SweepConfig

    asked, submits = [], []

    @contextlib.contextmanager
    def the_module_cluster(workers=None, scheduler=None, **kw):
        asked.append((workers, scheduler, kw))
        yield cluster

    def counted(fn, *args, submit=cluster.submit, **kwargs):
        submits.append(fn)
        return submit(fn, *args, **kwargs)

    monkeypatch.setattr(executors, "dask_executor", the_module_cluster)
    monkeypatch.setattr(cluster, "submit", counted)

    base = case.tiny_scenario1()
    conf = tmp_path / "sweep.toml"
    conf.write_text(configfile.dumps(SweepConfig(scenario=base, deltas=(0.2,), horizons=(4,))))
    out, cache = tmp_path / "out", tmp_path / "cache"
    args = ["--config", str(conf), "--out", str(out), "--cache", str(cache), "--quiet"]
    assert main(["sweep", *args, "--workers", "2", "--no-report"]) == 0
    assert asked == [(2, None, {})] and submits  # the chunks went to the Dask workers
    rows = read_cells(out / "scenario1_delta_H.jsonl")
    assert len(rows) == 2 and all(SweepFiles(out / "scenario1_delta_H.jsonl").cell(
        r["cell_id"]).exists() for r in rows)  # fmt: skip
    capsys.readouterr()
    gif = tmp_path / "e1.gif"
    code = main(
        ["replay", str(out), "--cell", "delta=0.2,H=8,mode=open", "--episode", "1",
         "--gif", str(gif), "--cache", str(cache), "--quiet"]
    )  # fmt: skip
    assert code == 0 and gif.stat().st_size > 1000
    assert "mode=open" in capsys.readouterr().out


def _hold_machine_claims(cores) -> subprocess.Popen:
    """Another cpjax run on this machine: a process holding every machine-wide core claim
    (the lock files of executors._try_lock, flock-ed by the standard library alone: the
    process starts in a fraction of a second instead of importing cpjax and JAX)."""
    from cpjax.episodes import executors

    code = (
        "import fcntl, os, sys, time\n"
        "folder, cores = sys.argv[1], sys.argv[2:]\n"
        "fds = []\n"
        "for c in cores:  # those not held already by other runs\n"
        "    fd = os.open(os.path.join(folder, f'core-{c}.lock'), os.O_RDWR | os.O_CREAT, 0o600)\n"
        "    try:\n"
        "        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)\n"
        "        fds.append(fd)\n"
        "    except BlockingIOError:\n"
        "        os.close(fd)\n"
        "print('held', flush=True)\n"
        "time.sleep(120)\n"
    )
    args = [sys.executable, "-c", code, str(executors._machine_claims()), *map(str, cores)]
    return subprocess.Popen(args, stdout=subprocess.PIPE, text=True)


def _held_by_another(executors, cores) -> bool:
    """The helper's claims are the ones this cpjax sees (no core is free machine-wide)."""
    return not any(_free_machine_wide(executors, c) for c in cores)


def _free_machine_wide(executors, core: int) -> bool:
    fd = executors._try_lock(executors._machine_claims(), core)
    if fd is not None:
        os.close(fd)
    return fd is not None


def test_core_claims_of_another_run_do_not_unpin_this_ones_workers(tmp_path):
    """Issue #30: core claims were machine-wide, so a second study on the workstation
    (or a test beside a running study) got unpinned workers. A run's claims folder keeps
    its own workers disjoint; other runs' claims are only a preference."""
    from cpjax.episodes import executors

    cores = tuple(sorted(os.sched_getaffinity(0)))
    if len(cores) < 2:
        pytest.skip("needs two cores")
    other = _hold_machine_claims(cores)
    before = len(executors._SLOT_FDS)
    try:
        assert other.stdout.readline().strip() == "held"
        assert _held_by_another(executors, cores)
        a = executors._claim_cores(cores, 1, tmp_path / "run")
        b = executors._claim_cores(cores, 1, tmp_path / "run")  # the run's second worker
        assert len(a) == len(b) == 1 and not set(a) & set(b), (a, b)
        # without a run folder the machine-wide claim binds: unpinned, as before
        assert executors._claim_cores(cores, 1, None) == cores
    finally:
        other.kill()
        other.wait()
        while len(executors._SLOT_FDS) > before:
            os.close(executors._SLOT_FDS.pop())
    # with the other run gone, cores nobody claims are taken first (machine-wide too)
    free = [c for c in cores if _free_machine_wide(executors, c)]
    try:
        c = executors._claim_cores(cores, 1, tmp_path / "run2")
        if free:  # (other cpjax runs on this machine may hold every core)
            assert c[0] in free and not _free_machine_wide(executors, c[0])
    finally:
        while len(executors._SLOT_FDS) > before:
            os.close(executors._SLOT_FDS.pop())


def _cores_of_this_worker(wait_s: float):
    time.sleep(wait_s)  # keep this worker busy, so the next task goes to the other
    return configure_worker(None)


def test_a_local_pool_pins_its_workers_while_another_run_holds_cores():
    from cpjax.episodes import executors
    from cpjax.episodes.executors import WorkerSettings

    cores = tuple(sorted(os.sched_getaffinity(0)))
    if len(cores) < 2:
        pytest.skip("needs two cores")
    other = _hold_machine_claims(cores)
    pool = LocalPool(2, settings=None)
    try:
        assert other.stdout.readline().strip() == "held"
        assert _held_by_another(executors, cores)
        assert isinstance(pool.settings, WorkerSettings) and pool.settings.claims
        infos = [f.result() for f in [pool.submit(_cores_of_this_worker, 2.0) for _ in range(2)]]
        per = {i.pid: i.cores for i in infos}
        assert all(len(c) == pool.settings.threads for c in per.values()), per
        if len(per) == 2:
            x, y = per.values()
            assert not set(x) & set(y), per
    finally:
        other.kill()
        other.wait()
        claims = pool.settings.claims
        pool.shutdown()
    assert not Path(claims).exists()  # the run's claims folder goes with it
