"""The layering the code promises: data flow one way, no private name crosses a module.

Parsed from the source (ast), so it costs nothing to run and fails on the import line
that breaks a rule.
"""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "cpjax"

# a layer may not import the layers that consume it (studies/ and reproduce/ are the top
# layer, below only the command line)
TOP = ("cpjax.studies", "cpjax.reproduce", "cpjax.cli")
FORBIDDEN = {
    "cpjax.planning": ("cpjax.episodes", *TOP, "cpjax.predictors"),
    "cpjax.conformal": ("cpjax.episodes", "cpjax.planning", *TOP),
    "cpjax.episodes": TOP,
    "cpjax.predictors": ("cpjax.conformal", "cpjax.episodes", "cpjax.planning", *TOP),
    "cpjax.data": ("cpjax.episodes", "cpjax.planning", *TOP),
    "cpjax.sim": ("cpjax.episodes", "cpjax.planning", *TOP),
    "cpjax.studies": ("cpjax.cli",),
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
