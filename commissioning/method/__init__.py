"""The autotuning method of Giacomelli et al. (IFAC 2018), phases (i)-(iv), knowing nothing of CAN.

Public API::

    from commissioning.method import Limits, TuningOptions, run_experiment, analyze_trace, run_procedure, Result

The numerics live in pure modules (``friction``, ``excitation``, ``frf``, ``resonance``,
``model``, ``pi``, ``margins``, ``response``); ``supervisor`` guards the experiment and
``experiment``/``procedure`` drive an axis (``commissioning.axis.Axis``) and analyse a trace.
"""

from .experiment import run_experiment
from .limits import Limits, TuningOptions
from .procedure import analyze_trace, run_procedure
from .result import Result

__all__ = ["Limits", "Result", "TuningOptions", "analyze_trace", "run_experiment", "run_procedure"]
