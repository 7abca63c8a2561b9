"""The layering the code promises: data flow one way, no import circle, no private name
crosses a module.

Parsed from the source (ast), so it costs nothing to run and fails on the import line
that breaks a rule.
"""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "cpjax"

# a layer may not import the layers that consume it (studies/ are the top layer, below
# only the command line; plots/ draws for the studies and the report)
TOP = ("cpjax.studies", "cpjax.cli")
FORBIDDEN = {
    "cpjax.planning": ("cpjax.episodes", *TOP, "cpjax.predictors"),
    "cpjax.conformal": ("cpjax.episodes", "cpjax.planning", *TOP),
    "cpjax.episodes": TOP,
    "cpjax.predictors": ("cpjax.conformal", "cpjax.episodes", "cpjax.planning", *TOP),
    "cpjax.data": ("cpjax.episodes", "cpjax.planning", *TOP),
    "cpjax.sim": ("cpjax.episodes", "cpjax.planning", *TOP),
    "cpjax.studies": ("cpjax.cli",),
    "cpjax.plots": (*TOP, "cpjax.report"),
    # the metrics.json schema: read by the report and the studies, above the metrics
    "cpjax.results": (*TOP, "cpjax.plots", "cpjax.report.study", "cpjax.report.html"),
}


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


def _imports(path):
    """(module imported, names imported from it, line) for every import in the file."""
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], node.lineno


MODULES = list(_modules())


def _import_graph() -> dict[str, set[str]]:
    """module → the cpjax modules it imports anywhere in its file (at the top or inside a
    function: a deferred import hides a circle, it does not remove it). ``from pkg import
    name`` counts as an import of the module pkg.name where that is a module, else pkg."""
    names = {m for m, _ in MODULES}

    def owner(mod: str) -> str | None:
        while mod and mod not in names:
            mod = mod.rpartition(".")[0]
        return mod or None

    graph = {}
    for name, path in MODULES:
        edges = set()
        for mod, imported, _ in _imports(path):
            if not mod.startswith("cpjax"):
                continue
            for target in [f"{mod}.{n}" if f"{mod}.{n}" in names else mod for n in imported] or [
                mod
            ]:
                o = owner(target)
                if o is not None and o != name:
                    edges.add(o)
        graph[name] = edges
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circle_in_cpjax():
    circles = _circles(_import_graph())
    assert not circles, "import circles (each a set of modules that import one another): " + (
        "; ".join(" <-> ".join(c) for c in circles)
    )


def test_plots_have_one_home():
    assert not (PKG / "reproduce").exists(), "cpjax/reproduce/ is gone: figures live in plots/"
    for name, path in MODULES:  # no study draws its own figure
        if name.startswith("cpjax.studies"):
            assert "matplotlib" not in path.read_text(), f"{path.name} draws: move it to plots/"


def test_the_report_has_no_per_study_parser():
    """cpjax/report/ reads the one metrics schema (cpjax.results.schema): no study's name
    appears in it, so no branch reads one study's file its own way."""
    studies = {"scenario1", "scenario2", "shift", "adaptive", "crowds", "planners", "sweep"}
    for name, path in MODULES:
        if name.startswith("cpjax.report"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Constant) and node.value in studies:
                    pytest.fail(f"{path.name}:{node.lineno} names the study {node.value!r}")


def test_the_circle_finder_finds_a_circle_and_passes_a_chain():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    g = _import_graph()  # a deferred import is an edge: policies reads the table module
    assert "cpjax.conformal.table" in g["cpjax.episodes.policies"]


@pytest.mark.parametrize("name, path", MODULES, ids=[m for m, _ in MODULES])
def test_layers_do_not_import_their_consumers(name, path):
    for layer, banned in FORBIDDEN.items():
        if name == layer or name.startswith(layer + "."):
            for mod, _, line in _imports(path):
                bad = [b for b in banned if mod == b or mod.startswith(b + ".")]
                assert not bad, f"{path.name}:{line} imports {mod} ({layer} must not)"


@pytest.mark.parametrize("name, path", MODULES, ids=[m for m, _ in MODULES])
def test_no_private_name_is_imported_across_modules(name, path):
    for mod, names, line in _imports(path):
        if not mod.startswith("cpjax") or mod == name:
            continue
        private = [n for n in names if n.startswith("_") and not n.startswith("__")]
        assert not private, f"{path.name}:{line} imports private {private} from {mod}"
        assert not any(p.startswith("_") and p != "_version" for p in mod.split(".")), (
            f"{path.name}:{line} imports the private module {mod}"
        )


def test_the_command_line_reads_its_defaults_without_the_heavy_layers():
    """build_parser reads its defaults from the config dataclasses: neither training
    (flax, optax), the episodes, the solvers nor the simulators get imported for it."""
    import subprocess
    import sys

    heavy = ("flax", "optax", "osqp", "piqp", "cpjax.episodes", "cpjax.sim", "matplotlib")
    code = (
        "import sys, cpjax.cli; cpjax.cli.build_parser(); "
        f"print([m for m in {heavy!r} if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


MODE_WORDS = {"open", "closed"}


def _mode_string_compares(tree) -> list[int]:
    """Lines comparing with the literal "open" or "closed" (==, !=, in a literal tuple)."""
    lines = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Compare):
            continue
        for side in [node.left, *node.comparators]:
            elts = side.elts if isinstance(side, ast.Tuple | ast.List | ast.Set) else [side]
            if any(isinstance(e, ast.Constant) and e.value in MODE_WORDS for e in elts):
                lines.append(node.lineno)
    return lines


@pytest.mark.parametrize("name, path", MODULES, ids=[m for m, _ in MODULES])
def test_no_mode_is_compared_as_a_string(name, path):
    bad = _mode_string_compares(ast.parse(path.read_text()))
    assert not bad, f"{path.name}:{bad} compare a mode with a string: use cpjax.types.Mode"


def test_the_mode_check_finds_a_string_comparison_and_passes_the_enum():
    assert _mode_string_compares(ast.parse('if mode == "open": pass')) == [1]
    assert _mode_string_compares(ast.parse('x = m in ("closed", "open")')) == [1]
    assert _mode_string_compares(ast.parse("if mode == Mode.OPEN: pass")) == []


def test_a_mode_is_its_value_in_files_and_refuses_a_wrong_one():
    import json

    from cpjax.types import Mode

    assert Mode.of("open") is Mode.OPEN and Mode.of(Mode.CLOSED) is Mode.CLOSED
    assert json.dumps({"mode": Mode.OPEN}) == '{"mode": "open"}'
    assert f"{Mode.CLOSED}_samples" == "closed_samples" and str(Mode.OPEN) == "open"
    assert {"open": 1}[Mode.OPEN] == 1  # a key in files' dicts
    with pytest.raises(ValueError, match=r"mode must be one of \['open', 'closed'\]; got 'opn'"):
        Mode.of("opn")


EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def test_experiments_import_cpjax_as_installed():
    """No script edits sys.path (the package is installed; a helper lives in cpjax)."""
    for path in sorted(EXPERIMENTS.glob("*.py")):
        text = path.read_text()
        assert "sys.path" not in text, f"{path.name} edits sys.path"
        assert "noqa: E402" not in text, f"{path.name} imports below code"


def test_the_study_scripts_are_the_command_line():
    from cpjax.cli import BASED_STUDIES

    for name in BASED_STUDIES:
        text = (EXPERIMENTS / f"{name}.py").read_text()
        assert f'main(["reproduce", "{name}", *sys.argv[1:]])' in text


#: study scripts still written outside the Study skeleton (issue #29: none left)
NOT_YET_STUDIES: tuple[str, ...] = ()


def _is_cli_call(source: str) -> bool:
    """A script that only calls the command line: its docstring, ``from __future__``,
    ``import sys``, ``from cpjax.cli import main`` and ``if __name__ == "__main__":
    sys.exit(main([...]))``, nothing else."""
    body = ast.parse(source).body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    allowed = {"from __future__ import annotations", "import sys", "from cpjax.cli import main"}
    *imports, last = body or [ast.Pass()]
    if not all(ast.unparse(node) in allowed for node in imports):
        return False
    if not (isinstance(last, ast.If) and ast.unparse(last.test) == "__name__ == '__main__'"):
        return False
    if len(last.body) != 1 or last.orelse:
        return False
    call = ast.unparse(last.body[0])
    return call.startswith("sys.exit(main([") and call.endswith("]))")


def test_every_experiment_is_a_benchmark_or_a_call_of_the_command_line():
    """experiments/ keeps the benchmarks and scripts that only call the command line
    (issue #29: one front door); a study lives in cpjax/studies/."""
    scripts = sorted(EXPERIMENTS.glob("*.py"))
    assert scripts
    for path in scripts:
        if path.name.startswith("bench_") or path.name in NOT_YET_STUDIES:
            continue
        assert _is_cli_call(path.read_text()), (
            f"{path.name} is neither a benchmark (bench_*.py) nor a call of the command "
            "line: move its study into cpjax/studies/ and call it as cpjax reproduce NAME"
        )
    for name in NOT_YET_STUDIES:  # the list shrinks as they move
        assert (EXPERIMENTS / name).exists(), f"{name} is gone: take it off NOT_YET_STUDIES"


def test_the_cli_call_check_passes_a_call_and_fails_a_study_script():
    call = (EXPERIMENTS / "scenario1.py").read_text()
    assert _is_cli_call(call)
    assert not _is_cli_call(call + "\nprint(1)\n")  # code after the call
    assert not _is_cli_call(call.replace("import sys", "import sys\nimport numpy"))
    assert not _is_cli_call("import sys\n\ndef main():\n    return 0\n")
    assert not _is_cli_call((EXPERIMENTS / "bench_mpc.py").read_text())


# the god functions of issue #29: each at most this many lines, def line to last line of
# the body (docstring included); split a longer one into named helpers
MAX_LINES = 80
BOUNDED = {
    "cpjax/episodes/runner.py": ("run_episodes",),
    "cpjax/cli.py": ("build_parser",),
    "cpjax/planning/sqp/core.py": ("sqp",),
    "cpjax/planning/sqp/batch.py": ("_sqp_group",),
    "cpjax/episodes/sweep.py": ("_run_cells",),
}


def _function_lines(tree) -> dict[str, int]:
    """{name: lines from its def to its last line} of the module's top-level functions."""
    return {
        node.name: node.end_lineno - node.lineno + 1
        for node in tree.body
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
    }


@pytest.mark.parametrize("rel", sorted(BOUNDED))
def test_the_god_functions_stay_split(rel):
    lines = _function_lines(ast.parse((PKG.parent / rel).read_text()))
    for name in BOUNDED[rel]:
        assert name in lines, f"{rel} has no top-level {name}: update BOUNDED"
        assert lines[name] <= MAX_LINES, (
            f"{rel}: {name} has {lines[name]} lines (at most {MAX_LINES}): split it"
        )


def test_the_line_counter_counts_from_def_to_the_last_line():
    src = "@decorator\ndef f(a,\n      b):\n    '''doc.'''\n    x = 1\n\n    return x\n"
    src += "class C:\n    def m(self):\n        pass\n"
    assert _function_lines(ast.parse(src)) == {"f": 6}  # a method is not top-level
    long = "def g():\n" + "    x = 1\n" * MAX_LINES
    assert _function_lines(ast.parse(long))["g"] == MAX_LINES + 1  # would fail the test


def _public_module(path: Path) -> bool:
    """A module whose dotted name has no private part (``__init__`` counts as public)."""
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return not any(p.startswith("_") and p != "__init__" for p in parts)


def _missing_annotations(tree) -> list[str]:
    """``name: what`` for every public function and public method of a public class
    (top level) lacking an annotation: a parameter (self and cls aside, as the first of
    a method that is not a staticmethod), ``*args``/``**kwargs``, or the return."""
    out = []

    def check(fn, label, method):
        a = fn.args
        params = [*a.posonlyargs, *a.args, *a.kwonlyargs]
        static = any(isinstance(d, ast.Name) and d.id == "staticmethod" for d in fn.decorator_list)
        if method and not static and params and params[0].arg in ("self", "cls"):
            params = params[1:]
        miss = [p.arg for p in params if p.annotation is None]
        miss += ["*" + v.arg for v in (a.vararg, a.kwarg) if v is not None and v.annotation is None]
        miss += ["return"] if fn.returns is None else []
        if miss:
            out.append(f"{label} (line {fn.lineno}): {', '.join(miss)}")

    functions = (ast.FunctionDef, ast.AsyncFunctionDef)
    for node in tree.body:
        if isinstance(node, functions) and not node.name.startswith("_"):
            check(node, node.name, False)
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            for m in node.body:
                if isinstance(m, functions) and not m.name.startswith("_"):
                    check(m, f"{node.name}.{m.name}", True)
    return out


@pytest.mark.parametrize(
    "name,path", [(n, p) for n, p in _modules() if _public_module(p)], ids=lambda v: str(v)
)
def test_public_functions_are_fully_annotated(name, path):
    missing = _missing_annotations(ast.parse(path.read_text()))
    assert not missing, f"{name}: public functions lack annotations: " + "; ".join(missing)


def test_the_annotation_check_finds_what_is_missing():
    src = (
        "def f(a, b: int) -> None: ...\n"
        "def g(x: int, *args, **kw: int): ...\n"
        "def _private(a): ...\n"
        "def ok(a: int, *, b: str = '') -> int: ...\n"
        "class C:\n"
        "    def m(self, v) -> int: ...\n"
        "    @classmethod\n"
        "    def k(cls) -> None: ...\n"
        "    @staticmethod\n"
        "    def s(self) -> None: ...\n"
        "    @property\n"
        "    def p(self): ...\n"
        "    def _hidden(self, v): ...\n"
        "class _Private:\n"
        "    def m(self, v): ...\n"
    )
    assert _missing_annotations(ast.parse(src)) == [
        "f (line 1): a",
        "g (line 2): *args, return",
        "C.m (line 6): v",
        "C.s (line 10): self",
        "C.p (line 12): return",
    ]
    assert _public_module(PKG / "episodes" / "runner.py")
    assert _public_module(PKG / "episodes" / "__init__.py")
    assert not _public_module(PKG / "_version.py")


#: the studies whose modules no other study may import (issue #29: a study does not reach
#: sideways into another; what two share lives in studies.base, cache, config, cells,
#: scenes, or the case studies' own bases, scenario1 and scenario2)
LEAF_STUDIES = {
    "adaptive", "coverage", "crowds", "dense_crowds", "ethucy", "evaluate", "planners",
    "regions", "scenario2_planners", "shift", "sweep",
}  # fmt: skip
#: the one allowed reach: replay re-runs a sweep's cells
SIDEWAYS_ALLOWED = {("replay", "sweep")}


def _sideways(name: str, imports) -> list[str]:
    """The leaf studies a study module ``name`` imports (itself and allowed pairs aside)."""
    out = []
    for module, names, line in imports:
        if module == "cpjax.studies":
            targets = [n for n in names if n in LEAF_STUDIES]
        elif module.startswith("cpjax.studies."):
            targets = [module.split(".")[2]]
        else:
            continue
        for t in targets:
            if t in LEAF_STUDIES and t != name and (name, t) not in SIDEWAYS_ALLOWED:
                out.append(f"{t} (line {line})")
    return out


def test_no_study_reaches_into_another():
    bad = {}
    for path in sorted((PKG / "studies").glob("*.py")):
        if path.stem == "__init__":
            continue
        found = _sideways(path.stem, _imports(path))
        if found:
            bad[path.stem] = found
    assert not bad, f"studies importing other studies (share through studies.scenes etc.): {bad}"


def test_the_sideways_check_finds_a_reach_and_passes_a_shared_module(tmp_path):
    src = tmp_path / "adaptive.py"
    src.write_text("from cpjax.studies.shift import level_data\nfrom cpjax.studies import scenes\n")
    assert _sideways("adaptive", _imports(src)) == ["shift (line 1)"]
    src.write_text("from cpjax.studies.scenes import level_data\n")
    assert _sideways("adaptive", _imports(src)) == []
