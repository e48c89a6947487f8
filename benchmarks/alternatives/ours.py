"""This tool: the procedure of commissioning.method on the simulated axis (default and paper mode).

The experiment runs through :func:`commissioning.method.run_procedure` on a
:class:`commissioning.axis.SimulatedAxis` (the direct physics, no bus); the analysis wall time
is that of :func:`commissioning.method.analyze_trace` re-run on the recorded trace.
"""

from __future__ import annotations

import math
import time

import numpy as np

from commissioning.errors import CommissioningError
from sim.axis import SimulatedAxis

from ..common import LIMITS, BenchLimits, Outcome, Tuning, trace_peaks


def _tuning(d: dict) -> Tuning:
    """The drive's parameters and the model from ``Result.to_dict()``."""
    quads = [(q["b0"], q["b1"], q["b2"], q["a1"], q["a2"]) for q in d.get("biquads") or []]
    res = [(r["omega_a"], r["omega_r"]) for r in d.get("resonances") or []]
    sp = [(q["b0"], q["b1"], q["b2"], q["a1"], q["a2"])
          for q in (d.get("setpoint_filter") or {}).get("biquads") or []]
    return Tuning(kp=d["pi"]["kp"], ti_s=d["pi"]["ti"], biquads=quads,
                  k=d["model"]["k"], tp_s=d["model"]["tp"], resonances=res, setpoint_biquads=sp)


def run(bp, limits: BenchLimits = LIMITS, seed: int = 0, paper_mode: bool = False,
        pi_rule: str = "stiff") -> Outcome:
    from commissioning.method import Limits, TuningOptions, analyze_trace, run_procedure

    name = ("this tool (paper mode)" if paper_mode else
            "this tool (default)" if pi_rule == "stiff" else "this tool (eq. 13 PI)")
    lim = Limits(torque_nm=limits.torque_nm, speed_rad_s=limits.speed_rad_s,
                 position_rad=limits.position_rad, max_step_rad_s=limits.max_step_rad_s,
                 motor_inertia_kg_m2=limits.motor_inertia_kg_m2)
    options = TuningOptions(paper_mode=paper_mode, pi_rule=pi_rule)
    axis = SimulatedAxis(bp.plant, bp.sample_time_s, seed=seed)
    try:
        result = run_procedure(axis, lim, options)
    except CommissioningError as exc:  # the tool refused: a result of the benchmark, with its experiment
        duration, pt, ps, pp = trace_peaks(axis.trace, limits)
        return Outcome(name, None, duration, math.nan, pt, ps, pp,
                       error=f"{type(exc).__name__}: {exc}")
    duration, pt, ps, pp = trace_peaks(axis.trace, limits)
    t0 = time.perf_counter()
    analyze_trace(axis.trace, bp.sample_time_s, lim, options)
    analysis_s = time.perf_counter() - t0
    d = result.to_dict()
    f = d["frf"]
    estimate = (np.asarray(f["omega_rad_s"]), np.asarray(f["hv_re"]) + 1j * np.asarray(f["hv_im"]))
    return Outcome(name, _tuning(d), duration, analysis_s, pt, ps, pp, frf=estimate)


def run_paper(bp, limits: BenchLimits = LIMITS, seed: int = 0) -> Outcome:
    return run(bp, limits, seed, paper_mode=True)


def run_paper_rule(bp, limits: BenchLimits = LIMITS, seed: int = 0) -> Outcome:
    """The default mode with ``--pi-rule paper``: eq. 13's PI and the ringing-based filters."""
    return run(bp, limits, seed, pi_rule="paper")
