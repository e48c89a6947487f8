"""Docstrings of the method stay honest: every public function and class has one, the package
exports exactly the API others call, and no module of the method imports the bus."""

import ast
import importlib
import inspect
import pkgutil
import subprocess
import sys
from pathlib import Path

from commissioning import method

METHOD_DIR = Path(method.__file__).parent


def modules():
    for info in pkgutil.iter_modules([str(METHOD_DIR)]):
        yield importlib.import_module(f"commissioning.method.{info.name}")


def test_public_api():
    assert set(method.__all__) == {"Limits", "TuningOptions", "run_experiment", "analyze_trace",
                                   "run_procedure", "Result"}
    for name in method.__all__:
        assert getattr(method, name).__doc__


def test_every_public_function_and_class_is_documented():
    missing = []
    for mod in modules():
        assert mod.__doc__, mod.__name__
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if inspect.isfunction(obj) or inspect.isclass(obj):
                if not (obj.__doc__ or "").strip():
                    missing.append(f"{mod.__name__}.{name}")
    assert missing == []


#: What the method must not import (it runs on recorded traces): the bus libraries, the
#: tool's bus bridge, the simulator.
FORBIDDEN = ("can", "canopen", "cantools", "commissioning.bus", "sim")


def _forbidden(module: str) -> bool:
    return any(module == f or module.startswith(f + ".") for f in FORBIDDEN)


def _imported_modules(path: Path) -> list[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved, and for
    ``from X import y`` both X and X.y, since y may be a module)."""
    package = f"commissioning.method.{path.stem}".rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module
            out.append(module)
            out += [f"{module}.{a.name}" for a in node.names]
    return out


def test_the_import_resolver_sees_what_it_must():
    assert _forbidden("canopen.objectdictionary") and _forbidden("can") and _forbidden("sim.plant")
    assert _forbidden("commissioning.bus") and _forbidden("commissioning.bus.session")
    assert not _forbidden("scanner") and not _forbidden("candidates") and not _forbidden("simplejson")
    assert not _forbidden("commissioning.busy")


def test_no_bus_imports_in_the_method():
    offending = [(path.name, m) for path in sorted(METHOD_DIR.glob("*.py"))
                 for m in _imported_modules(path) if _forbidden(m)]
    assert offending == []


def test_importing_the_method_loads_no_bus_nor_simulator():
    """Also what the method imports indirectly: a fresh interpreter imports every module of the
    method (its package imports them lazily, PEP 562), then sys.modules."""
    code = ("import importlib, pkgutil, sys, commissioning.method as m\n"
            "for info in pkgutil.iter_modules(m.__path__):\n"
            "    importlib.import_module(f'commissioning.method.{info.name}')\n"
            "print('\\n'.join(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1]).stdout.split()
    assert "commissioning.method.procedure" in out
    assert [m for m in out if _forbidden(m)] == []


def test_run_experiment_returns_only_its_own_samples():
    from sim.axis import SimulatedAxis
    from sim.plant import load_plant

    ax = SimulatedAxis(load_plant("rigid"), 1e-3, seed=0)
    for _ in range(7):
        ax.apply(0.0)
    trace, info = method.run_experiment(ax, method.Limits(10.0, 300.0, 500.0, 200.0, 2.8e-4))
    assert info["first_sample"] == 7 and len(trace) == len(ax.trace) - 7 == info["n_samples"]
    assert trace.phase[0] == "noise"
