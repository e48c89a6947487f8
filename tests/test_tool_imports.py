"""The tool talks to a drive without the simulator: outside the ``--simulate`` wiring, nothing
in commissioning/ imports ``sim`` (or the simulator's ``dbc``), checked from the import graph."""

from __future__ import annotations

import ast
from pathlib import Path

import commissioning

ROOT = Path(commissioning.__file__).parent
SIMULATOR = ("sim", "dbc")
#: Where the tool may build a simulator: (file relative to commissioning/, function).
ALLOWED = {
    ("commands/simulate.py", "start_simulator"),  # --simulate (the API's plant= too)
}


def _simulator_imports(tree: ast.AST):
    """(function name or None, module) of every import of the simulator in a module's tree."""
    def visit(node, func):
        for child in ast.iter_child_nodes(node):
            name = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else func
            if isinstance(child, ast.Import):
                for alias in child.names:
                    if alias.name.split(".")[0] in SIMULATOR:
                        yield func, alias.name
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module \
                    and child.module.split(".")[0] in SIMULATOR:
                yield func, child.module
            yield from visit(child, name)

    yield from visit(tree, None)


def test_the_tool_imports_the_simulator_only_in_the_simulate_wiring():
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        for func, module in _simulator_imports(ast.parse(path.read_text(), str(path))):
            if (rel, func) not in ALLOWED:
                found.append(f"{rel}: {func or 'module level'} imports {module}")
    assert not found, "the tool imports the simulator outside --simulate:\n" + "\n".join(found)


def test_the_check_sees_an_import_inside_a_function():
    """The walk finds nested and module-level imports alike (so the test above can fail)."""
    tree = ast.parse("import os\nfrom sim import EDS_PATH\ndef f():\n    if 1:\n        import sim.drive\n")
    assert list(_simulator_imports(tree)) == [(None, "sim"), ("f", "sim.drive")]


def test_the_bus_layer_loads_without_the_simulator():
    """Importing the tool's bus layer and profiles pulls in no simulator module."""
    import subprocess
    import sys

    code = ("import sys; import commissioning.bus, commissioning.profiles, commissioning.commands.run; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('sim', 'dbc')); print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.strip() == "[]"
