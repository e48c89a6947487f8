"""The drive's discrete velocity loop (docs/drive-interface.md): set-point filter, PI, four biquads,
clip, anti-windup.

This is what ``commissioning`` designs for: the PI of eq. 11 discretised with a backward-Euler
integral, followed by up to four filters (the tool's notch or pole-shift biquads, or the
notch/peak of eqs. 6 and 9 in paper mode) as discrete biquads in direct form II transposed, at
the cycle time Ts. Before the loop, the speed set-point passes two biquads of its own (the
velocity command filter, 0x2105 and 0x2106), pass-through unless the tool writes its set-point
filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from commissioning.method.resonance import PASS_THROUGH


def biquad_is_stable(a1: float, a2: float) -> bool:
    """True iff both roots of ``z**2 + a1 z + a2`` lie strictly inside the unit circle.

    The stability triangle of a second-order denominator: ``|a2| < 1`` and ``|a1| < 1 + a2``.
    """
    return abs(a2) < 1.0 and abs(a1) < 1.0 + a2


@dataclass
class BiquadFilter:
    """One discrete biquad ``(b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)``, DF-II transposed."""

    b0: float = 1.0
    b1: float = 0.0
    b2: float = 0.0
    a1: float = 0.0
    a2: float = 0.0
    s1: float = 0.0
    s2: float = 0.0

    def step(self, x: float) -> float:
        y = self.b0 * x + self.s1
        self.s1 = self.b1 * x - self.a1 * y + self.s2
        self.s2 = self.b2 * x - self.a2 * y
        return y

    def reset(self) -> None:
        self.s1 = self.s2 = 0.0

    @property
    def coefficients(self) -> tuple[float, float, float, float, float]:
        return (self.b0, self.b1, self.b2, self.a1, self.a2)


@dataclass
class VelocityLoop:
    """PI velocity controller with four biquads in series and a clipped, anti-windup output.

    Attributes
    ----------
    kp : float
        Proportional gain Kp, Nm/(rad/s) (object 0x2100:1).
    ti : float
        Integral time Ti, s; 0 disables the integral action (0x2100:2).
    sample_time_s : float
        Cycle time Ts, s (0x1006).
    biquads : list of BiquadFilter
        Filters 0x2101..0x2104, applied in that order on the PI output.
    setpoint_biquads : list of BiquadFilter
        The speed set-point filter 0x2105, 0x2106, applied in that order on the set-point.
    """

    kp: float = 0.0
    ti: float = 0.0
    sample_time_s: float = 1e-3
    biquads: list[BiquadFilter] = field(default_factory=lambda: [BiquadFilter() for _ in range(4)])
    integral_nm: float = 0.0
    setpoint_biquads: list[BiquadFilter] = field(default_factory=lambda: [BiquadFilter() for _ in range(2)])

    def reset(self) -> None:
        """Zero the integral and the filter states (on enabling, on a mode change)."""
        self.integral_nm = 0.0
        for bq in self.biquads + self.setpoint_biquads:
            bq.reset()

    def step(self, w_ref_rad_s: float, w_meas_rad_s: float, t_max_nm: float,
             offset_nm: float = 0.0) -> tuple[float, bool]:
        """One cycle of the loop; return ``(tau, clipped)`` with the torque demand tau in Nm.
        ``offset_nm`` (the torque offset of CSV) joins the filters' output before the clip."""
        for bq in self.setpoint_biquads:
            w_ref_rad_s = bq.step(w_ref_rad_s)
        e = w_ref_rad_s - w_meas_rad_s
        increment = self.kp * self.sample_time_s / self.ti * e if self.ti > 0.0 else 0.0
        self.integral_nm += increment
        u = self.kp * e + self.integral_nm
        y = u
        for bq in self.biquads:
            y = bq.step(y)
        y += offset_nm
        tau = min(max(y, -t_max_nm), t_max_nm)
        clipped = tau != y
        if clipped and math.copysign(1.0, e) == math.copysign(1.0, y):
            self.integral_nm -= increment  # anti-windup: undo this cycle's integration
        return tau, clipped


def simulate_loop(loop: VelocityLoop, w_ref_rad_s: np.ndarray, plant_step, t_max_nm: float,
                  w_meas0_rad_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Run ``loop`` against ``plant_step(tau) -> measured velocity``; return (tau, velocity).

    The drive's timing: the loop at cycle k uses the velocity measured at the end of cycle
    k - 1 (``w_meas0_rad_s`` for k = 0), the torque is then held over cycle k. Arrays of
    shape (n,), Nm and rad/s; ``t_max_nm`` is the clip Tmax.
    """
    n = len(w_ref_rad_s)
    tau = np.empty(n)
    vel = np.empty(n)
    w_meas = float(w_meas0_rad_s)
    for k in range(n):
        tau[k], _ = loop.step(float(w_ref_rad_s[k]), w_meas, t_max_nm)
        w_meas = float(plant_step(tau[k]))
        vel[k] = w_meas
    return tau, vel
