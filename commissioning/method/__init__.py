"""The autotuning method of Giacomelli et al. (IFAC 2018), phases (i)-(iv), knowing nothing of CAN.

Public API::

    from commissioning.method import Limits, TuningOptions, run_experiment, analyze_trace, run_procedure, Result

The numerics live in pure modules (``friction``, ``excitation``, ``frf``, ``resonance``,
``model``, ``pi``, ``margins``, ``response``); ``supervisor`` guards the experiment and
``experiment``/``procedure`` drive an axis (``commissioning.axis.Axis``) and analyse a trace.

The names are imported when first used (PEP 562): a module that needs one numeric module
(the drive profiles need ``resonance``'s biquads) does not load the whole method and scipy
with it (seconds of a process's start; a minute under emulation, tests/vcan).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_MODULE_OF = {"run_experiment": ".experiment", "Limits": ".limits", "TuningOptions": ".limits",
              "analyze_trace": ".procedure", "run_procedure": ".procedure", "Result": ".result"}

__all__ = ["Limits", "Result", "TuningOptions", "analyze_trace", "run_experiment", "run_procedure"]

if TYPE_CHECKING:
    from .experiment import run_experiment
    from .limits import Limits, TuningOptions
    from .procedure import analyze_trace, run_procedure
    from .result import Result


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value
