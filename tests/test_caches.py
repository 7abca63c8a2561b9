"""The explicit caches of issue #29 (cpjax.compile): no hidden lru_cache, dict of jitted
functions or module-level pool in cpjax/, every cache in the registry, and the counters
telling the truth about builds, evictions and traces."""

import ast
import gc
import importlib
import threading
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.compile import Cache, ThreadPool, cached, caches, clear_all, jit_cached

PKG = Path(__file__).resolve().parents[1] / "cpjax"

# module-level dicts that are not caches of built values, or were made explicit before
# #29 and are left as they are: Ipopt's solvers of #27 (planners.ipopt.SOLVERS), a worker
# process's record of its own setup (one entry, its pid) and the record of the drawings
# a run wrote into a results folder (state, emptied when read)
KEPT_DICTS = {
    ("episodes/planners/ipopt.py", "SOLVERS"),
    ("episodes/executors.py", "_CONFIGURED"),
    ("report/record.py", "_WRITTEN"),
}
POOLS = ("ThreadPoolExecutor", "ProcessPoolExecutor")
MEMOS = ("lru_cache", "cache")


def _name(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def hidden_caches(root: Path) -> list[str]:
    """Every lru_cache, module-level pool and module-level dict filled from a function
    in the package at ``root`` (but its compile.py), as 'file:line what'."""
    found = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel == "compile.py":
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            memo = None
            if isinstance(node, ast.ImportFrom) and node.module == "functools":
                memo = next((a.name for a in node.names if a.name in MEMOS), None)
            elif isinstance(node, ast.Attribute) and _name(node.value) == "functools":
                memo = node.attr if node.attr in MEMOS else None
            elif isinstance(node, ast.Name) and node.id == "lru_cache":
                memo = node.id
            if memo:
                found.append(f"{rel}:{node.lineno} functools.{memo}")
        # a pool made at import, or by a function that stores it in a global
        scopes = [tree.body] + [
            f.body
            for f in ast.walk(tree)
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
            and any(isinstance(s, ast.Global) for s in ast.walk(f))
        ]
        for body in scopes:
            for stmt in body:
                if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    continue
                for node in ast.walk(stmt):
                    if isinstance(node, ast.Call) and _name(node.func) in POOLS:
                        found.append(f"{rel}:{node.lineno} module-level {_name(node.func)}")
        # a module-level dict that functions fill (a cache without a bound or a name)
        dicts = {}
        for stmt in tree.body:
            target, value = None, None
            if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
                target, value = stmt.targets[0], stmt.value
            elif isinstance(stmt, ast.AnnAssign):
                target, value = stmt.target, stmt.value
            empty = isinstance(value, ast.Dict) and not value.keys
            empty |= isinstance(value, ast.Call) and _name(value.func) == "dict"
            if isinstance(target, ast.Name) and empty:
                dicts[target.id] = stmt.lineno
        for f in ast.walk(tree):
            if not isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(f):
                filled = None
                if isinstance(node, (ast.Assign, ast.AugAssign)):
                    for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                        if isinstance(t, ast.Subscript) and isinstance(t.value, ast.Name):
                            filled = t.value.id
                elif (
                    isinstance(node, ast.Call)
                    and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ("setdefault", "update")
                    and isinstance(node.func.value, ast.Name)
                ):
                    filled = node.func.value.id
                if filled in dicts and (rel, filled) not in KEPT_DICTS:
                    found.append(f"{rel}:{dicts[filled]} module-level dict {filled}")
    return sorted(set(found))


def test_no_hidden_cache_or_pool_in_cpjax():
    assert hidden_caches(PKG) == []


def test_the_source_check_finds_each_kind(tmp_path):
    # the check above would pass on an empty list: it must see every kind it forbids
    (tmp_path / "a.py").write_text(
        "import functools\nfrom functools import lru_cache\n"
        "@functools.lru_cache(maxsize=8)\ndef f(x):\n    return x\n"
        "@lru_cache\ndef g(x):\n    return x\n"
        "@functools.cache\ndef h(x):\n    return x\n"
    )
    (tmp_path / "b.py").write_text(
        "from concurrent.futures import ThreadPoolExecutor\n"
        "POOL = ThreadPoolExecutor(2)\n"
        "_P = None\ndef pool():\n    global _P\n    if _P is None:\n"
        "        _P = ThreadPoolExecutor(2)\n    return _P\n"
        "def local():\n    return ThreadPoolExecutor(2)  # owned by its caller: allowed\n"
    )
    (tmp_path / "c.py").write_text(
        "_FNS: dict = {}\n_OK = {}\ndef get(k):\n    if k not in _FNS:\n        _FNS[k] = k\n"
        "    return _FNS[k], _OK.get(k)\n"
    )
    (tmp_path / "compile.py").write_text("import functools\nf = functools.lru_cache(g)\n")
    assert hidden_caches(tmp_path) == [
        "a.py:2 functools.lru_cache",
        "a.py:3 functools.lru_cache",
        "a.py:6 functools.lru_cache",
        "a.py:9 functools.cache",
        "b.py:2 module-level ThreadPoolExecutor",
        "b.py:7 module-level ThreadPoolExecutor",
        "c.py:1 module-level dict _FNS",
    ]


def _cache_modules():
    for path in sorted(PKG.rglob("*.py")):
        if "cpjax.compile import" in path.read_text():
            rel = path.relative_to(PKG.parent).with_suffix("")
            yield ".".join(p for p in rel.parts if p != "__init__")


def test_registry_lists_every_cache_once():
    kept = []  # every cache held by a module-level object of cpjax
    for name in _cache_modules():
        for obj in vars(importlib.import_module(name)).values():
            # a Cache, or what holds one: a cached builder, a ThreadPool, MODELS, PLANTS
            cache = obj if isinstance(obj, Cache) else getattr(obj, "cache", None)
            if isinstance(cache, Cache):
                kept.append(cache)
    listed = [c.name for c in caches()]
    assert len(listed) == len(set(listed)), "two caches share a name"
    assert {c.name for c in kept} <= set(listed)
    # the builders issue #29 found, by name (a renamed one is a changed public listing)
    assert {
        "conformal.quantile.select",
        "planning.sqp.core.elastic_view",
        "planning.sqp.core.hard",
        "planning.backends.piqp.row_split",
        "planning.qp.condense.index_of",
        "planning.qp.shift.shift_index",
        "planning.qp.assemble.goal_polygon",
        "planning.qp.layout.qp_structure",
        "planning.sqp.model.models",
        "sim.reactive.history_fn",
        "sim.reactive.period_fn",
        "sim.circle_crossing.episode_simulator",
        "sim.circle_crossing.batch_simulator",
        "sim.circle_crossing.slot_fns",
        "predictors.lstm.branch_schedule",
        "episodes.interactive.score_fn",
        "episodes.planners.sqp.converged",
        "episodes.plant.plants",
        "episodes.executors.local_pools",
    } <= {c.name for c in kept}


def _info(cache: Cache) -> tuple:
    i = cache.info()
    return i.size, i.hits, i.misses, i.evictions


def test_cache_evicts_the_least_recently_used_beyond_maxsize_and_counts():
    c: Cache[str] = Cache("test.lru", 2, register=False)
    built = []

    def get(k):
        return c.get(k, lambda: built.append(k) or k.upper())

    assert get("a") == "A" and get("b") == "B"
    assert get("a") == "A"  # a hit: b is now the least recently used
    assert _info(c) == (2, 1, 2, 0)
    get("c")  # evicts b
    assert "b" not in c and "a" in c and "c" in c
    assert _info(c) == (2, 1, 3, 1)
    get("b")  # rebuilt, evicting a
    assert built == ["a", "b", "c", "b"] and "a" not in c
    assert _info(c) == (2, 1, 4, 2)


def test_clear_empties_and_a_rebuild_counts_again():
    calls = []

    @cached("test.clear", maxsize=4)
    def square(x: int, scale: int = 1) -> int:
        calls.append(x)
        return x * x * scale

    assert square(3) == 9 and square(3) == 9 and square(3, scale=2) == 18
    assert _info(square.cache) == (2, 1, 2, 0) and calls == [3, 3]
    square.cache.clear()
    assert len(square.cache) == 0
    assert square(3) == 9 and calls == [3, 3, 3]
    assert _info(square.cache) == (1, 1, 3, 0)
    assert square.__name__ == "square"  # the builder's name and docstring are kept


def test_evicted_and_cleared_values_reach_on_evict():
    gone = []
    c: Cache[int] = Cache("test.evict", 1, on_evict=gone.append, register=False)
    c.get(1, lambda: 10)
    c.get(2, lambda: 20)
    c.clear()
    assert gone == [10, 20]


def test_jit_cache_traces_once_per_new_shape_and_not_for_a_repeat():
    @jit_cached("test.jit", maxsize=2)
    def scaled(k: float):
        return lambda x: k * x

    f = scaled(2.0)
    assert scaled(2.0) is f and scaled.cache.traces == 0  # built, not traced yet
    np.testing.assert_array_equal(f(jnp.ones(3)), 2 * np.ones(3))
    assert scaled.cache.traces == 1
    f(jnp.zeros(3))  # same shape: the compiled program is reused
    assert scaled.cache.traces == 1
    f(jnp.ones((2, 3)))  # a new shape: one more program
    assert scaled.cache.traces == 2
    scaled(3.0)(jnp.ones(3))  # another key: its own function, traced once
    assert scaled.cache.traces == 3 and scaled.cache.info().misses == 2


def test_model_cache_counts_the_traces_of_its_jitted_pairs():
    from cpjax.planning.config import MPCConfig
    from cpjax.planning.sqp.model import ModelCache

    models = ModelCache(name="test.models", maxsize=1)
    rollout, _ = models.get(MPCConfig())
    x0, us = np.zeros((2, 4), np.float32), np.zeros((2, 5, 2), np.float32)
    rollout(x0, us)
    rollout(x0 + 1, us)
    assert models.cache.traces == 1 == models.compiles
    rollout(x0, np.zeros((2, 6, 2), np.float32))
    assert models.cache.traces == 2 == models.compiles
    assert models.get(MPCConfig())[0] is rollout and models.cache.info().hits == 1


def test_a_build_is_shared_by_threads_asking_at_once():
    c: Cache[int] = Cache("test.threads", 4, register=False)
    start = threading.Barrier(8)
    out = []

    def slow():
        time.sleep(0.05)
        return 7

    def ask():
        start.wait()
        out.append(c.get("k", slow))

    threads = [threading.Thread(target=ask) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert out == [7] * 8 and _info(c) == (1, 7, 1, 0)


def test_registry_lists_live_caches_and_clear_all_clears_them():
    c: Cache[int] = Cache("test.registry", 3)
    c.get(1, lambda: 1)
    info = {i.name: i for i in caches()}["test.registry"]
    assert (info.kind, info.size, info.maxsize, info.misses, info.traces) == (
        "value",
        1,
        3,
        1,
        None,
    )
    clear_all()
    assert len(c) == 0 and c.info().misses == 1
    del c, info
    gc.collect()
    assert "test.registry" not in {i.name for i in caches()}


def test_a_pool_starts_on_use_and_stops_on_clear_all():
    pool = ThreadPool("test.pool", workers=2)
    assert pool.cache.info().size == 0  # nothing started at import
    assert list(pool.map(lambda x: x + 1, [1, 2])) == [2, 3]
    ex = pool.executor()
    assert _info(pool.cache) == (1, 1, 1, 0)  # one executor, started once, reused once
    clear_all()
    assert pool.cache.info().size == 0
    with pytest.raises(RuntimeError):  # the old executor is shut down
        ex.submit(int)
    assert list(pool.map(abs, [-1])) == [1] and pool.cache.info().misses == 2
    pool.shutdown()


def test_the_quantile_pool_is_explicit_and_restarts_after_clear_all():
    from cpjax.conformal.quantile import SELECT_POOL, order_statistic

    rows = np.random.default_rng(0).random((1000, 400))  # large: split over the pool
    clear_all()
    before = SELECT_POOL.cache.info().misses
    np.testing.assert_array_equal(order_statistic(rows, 5, axis=1), np.sort(rows, 1)[:, 4])
    assert SELECT_POOL.cache.info().misses == before + 1


@pytest.mark.parametrize("bad", [0, -1, 2.5, None, True])
def test_a_cache_needs_a_bound(bad):
    with pytest.raises(ValueError, match=f"maxsize must be an int >= 1.*got {bad!r}"):
        Cache("test.bad", bad, register=False)


class _Spy:
    """Stands in for a LocalPool's methods: records how it was stopped."""

    def __init__(self, pool, calls):
        pool.shutdown = lambda **kw: calls.append((pool.n, "shutdown", kw))
        pool.terminate = lambda: calls.append((pool.n, "terminate", {}))


def test_kept_local_pools_are_bounded_and_an_evicted_pool_is_shut_down():
    from cpjax.episodes.executors import LocalPool, LocalPools

    pools = LocalPools("test.local_pools", maxsize=2, register=False)
    calls = []  # no worker is spawned: a pool starts its processes on its first task
    a = pools.get(1)
    _Spy(a, calls)
    assert isinstance(a, LocalPool) and a.n == 1 and pools.get(1) is a
    _Spy(pools.get(2), calls)
    assert calls == [] and _info(pools.cache) == (2, 1, 2, 0)
    pools.get(2)
    _Spy(pools.get(3), calls)  # the least recently used (n = 1) goes, shut down
    assert calls == [(1, "shutdown", {"wait": True, "cancel_futures": True})]
    assert 1 not in pools.cache and _info(pools.cache) == (2, 2, 3, 1)
    calls.clear()
    pools.shutdown(kill=True)  # the Ctrl-C path: terminated first, then shut down
    assert sorted(calls) == [
        (2, "shutdown", {"wait": True, "cancel_futures": True}),
        (2, "terminate", {}),
        (3, "shutdown", {"wait": True, "cancel_futures": True}),
        (3, "terminate", {}),
    ]
    assert len(pools.cache) == 0
    with pytest.raises(ValueError, match="n >= 1 workers; got 0"):
        pools.get(0)


def test_the_kept_local_pools_are_listed_and_cleared_by_clear_all(monkeypatch):
    from cpjax.episodes import executors

    monkeypatch.setattr(executors, "LOCAL_POOLS", executors.LocalPools("test.kept", 4))
    calls = []
    pool = executors.local_pool(2)
    _Spy(pool, calls)
    assert executors.local_pool(2) is pool
    info = {i.name: i for i in caches()}["test.kept"]
    assert (info.kind, info.size, info.maxsize) == ("pool", 1, 4)
    clear_all()
    assert calls == [(2, "shutdown", {"wait": True, "cancel_futures": True})]
    assert executors.local_pool(2) is not pool  # a new pool for the next run
    executors.shutdown_local_pools()
    assert len(executors.LOCAL_POOLS.cache) == 0


def test_a_predictors_jitted_functions_are_a_registered_cache():
    import pickle

    from cpjax.predictors import ConstantVelocity

    cv = ConstantVelocity()
    assert cv.compiles == 0
    f = cv.jitted(("double",), lambda: lambda params, x: 2 * x)
    assert cv.jitted(("double",), lambda: pytest.fail("rebuilt")) is f
    f((), jnp.ones(3))
    f((), jnp.zeros(3))  # the same shape: no new program
    name = cv.jit_cache.name
    assert name.startswith("predictors.jitted.constant_velocity#")
    info = {i.name: i for i in caches()}[name]
    assert (info.kind, info.size, info.maxsize, info.hits, info.misses, info.traces) == (
        "jit",
        1,
        ConstantVelocity.JIT_MAXSIZE,
        1,
        1,
        1,
    )
    assert cv.compiles == 1
    assert ConstantVelocity().jit_cache.name != name  # each predictor its own cache
    copy = pickle.loads(pickle.dumps(cv))  # sent to a worker: without its functions
    assert copy.compiles == 0 and copy.jit_cache.name != name
    clear_all()
    assert len(cv.jit_cache) == 0 and cv.compiles == 0
    g = cv.jitted(("double",), lambda: lambda params, x: 2 * x)
    assert g is not f and cv.jit_cache.info().misses == 2
    del cv, f, g, copy
    gc.collect()
    assert name not in {i.name for i in caches()}  # gone with its predictor
