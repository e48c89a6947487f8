"""What every benchmarked method shares: the operator's limits, the frequency grid, the records.

Units in names or docstrings: torque Nm, speed rad/s, travel rad, time s, inertia kg m^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from commissioning.axis import Trace


@dataclass(frozen=True)
class BenchLimits:
    """The operator inputs of Table 1 of the paper, the same for every method."""

    torque_nm: float = 10.0
    speed_rad_s: float = 300.0
    position_rad: float = 500.0
    max_step_rad_s: float = 200.0
    motor_inertia_kg_m2: float = 2.8e-4


LIMITS = BenchLimits()


def method_grid(sample_time_s: float, n: int = 200, omega_min_rad_s: float = 0.1) -> np.ndarray:
    """The paper's logarithmic grid, eqs. 3-5, omega_max = pi / (5 Ts); shape (n + 1,), rad/s."""
    omega_max = math.pi / (5.0 * sample_time_s)
    return np.logspace(math.log10(omega_min_rad_s), math.log10(omega_max), n + 1)


@dataclass
class Tuning:
    """A velocity-loop tuning in the drive's terms plus what the design saw on the way.

    ``kp`` Nm/(rad/s), ``ti_s`` s (0 = no integral), ``biquads`` discrete (b0, b1, b2, a1, a2)
    at the loop's Ts; ``k`` (rad/s)/Nm and ``tp_s`` s of the first-order model (None where
    the method has none, e.g. relay); ``resonances`` list of (omega_a, omega_r) rad/s.
    """

    kp: float
    ti_s: float
    biquads: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    k: float | None = None
    tp_s: float | None = None
    resonances: list[tuple[float, float]] = field(default_factory=list)
    looked_for_pairs: bool = True  # False: a design that never places filters (no dip/peak error)
    note: str = ""
    # the speed set-point filter, discrete (b0, b1, b2, a1, a2), up to two (none: pass-through)
    setpoint_biquads: list[tuple[float, float, float, float, float]] = field(default_factory=list)


@dataclass
class Outcome:
    """One method on one plant: the experiment, the identification and the tuning."""

    method: str
    tuning: Tuning | None
    experiment_s: float  # duration of the experiment on the axis, s
    analysis_s: float  # wall time from the recorded data to the gains, s
    peak_torque: float  # fraction of the torque limit
    peak_speed: float  # fraction of the speed limit
    peak_travel: float  # fraction of the travel limit
    frf: tuple[np.ndarray, np.ndarray] | None = None  # (omega rad/s, H (rad/s)/Nm) as estimated
    error: str | None = None  # why the method gave no tuning


def trace_peaks(trace: Trace, limits: BenchLimits = LIMITS) -> tuple[float, float, float, float]:
    """(duration s, peak |torque|, peak |speed|, peak |travel|), the last three as fractions."""
    if len(trace) == 0:
        return 0.0, 0.0, 0.0, 0.0
    a = trace.arrays()
    duration = float(a["time_s"][-1])
    torque = float(np.max(np.abs(a["torque_nm"]))) / limits.torque_nm
    speed = float(np.max(np.abs(a["velocity_rad_s"]))) / limits.speed_rad_s
    travel = float(np.max(np.abs(a["position_rad"]))) / limits.position_rad
    return duration, torque, speed, travel
