"""Docstrings of the method stay honest: every public function and class has one, the package
exports exactly the API others call, and no module of the method imports the bus."""

import ast
import importlib
import inspect
import pkgutil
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


def test_no_bus_imports_in_the_method():
    for path in METHOD_DIR.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [("." * node.level) + (node.module or "")]
            for n in names:
                assert not any(b in n for b in ("can", "canopen", "cantools", "bus")), (path.name, n)


def test_run_experiment_returns_only_its_own_samples():
    from commissioning.axis import SimulatedAxis
    from sim.plant import load_plant

    ax = SimulatedAxis(load_plant("rigid"), 1e-3, seed=0)
    for _ in range(7):
        ax.apply(0.0)
    trace, info = method.run_experiment(ax, method.Limits(10.0, 300.0, 500.0, 200.0, 2.8e-4))
    assert info["first_sample"] == 7 and len(trace) == len(ax.trace) - 7 == info["n_samples"]
    assert trace.phase[0] == "noise"
