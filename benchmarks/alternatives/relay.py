"""Relay-feedback autotuning (Astrom and Hagglund 1984) with the Ziegler-Nichols PI rule.

K. J. Astrom, T. Hagglund, "Automatic tuning of simple regulators with specifications on phase
and amplitude margins", Automatica 20(5), 1984: a relay with hysteresis in the velocity loop
(set-point zero, the axis at rest) makes a limit cycle at the phase crossover; its period is the
ultimate period Tu and, by the describing function, Ku = 4 d / (pi a) with d the relay amplitude
and a the amplitude of the speed oscillation. PI by Ziegler and Nichols (1942, frequency-response
method): Kp = 0.45 Ku, Ti = Tu / 1.2. No filters: the relay gives one point of the FRF, not a
resonance. Settings: d = ``RELAY_FRACTION`` of the torque limit; hysteresis twice the peak
standstill noise (measured over ``NOISE_S`` first); ``SETTLE_PERIODS`` periods to settle, then
``MEASURE_PERIODS`` periods averaged.
"""

from __future__ import annotations

import math
import time

import numpy as np

from sim.axis import SimulatedAxis

from ..common import LIMITS, BenchLimits, Outcome, Tuning, trace_peaks

RELAY_FRACTION = 0.1
NOISE_S = 0.2
SETTLE_PERIODS = 10
MEASURE_PERIODS = 10
MAX_S = 3.0


def ultimate_point(velocity_rad_s: np.ndarray, relay_nm: np.ndarray, sample_time_s: float,
                   d_nm: float) -> tuple[float, float]:
    """(Ku Nm/(rad/s), Tu s) from the last ``MEASURE_PERIODS`` periods of the relay record."""
    ups = np.nonzero((relay_nm[1:] > 0) & (relay_nm[:-1] <= 0))[0] + 1
    if len(ups) < SETTLE_PERIODS + MEASURE_PERIODS + 1:
        raise RuntimeError(f"no steady limit cycle: {len(ups)} relay switchings")
    last = ups[-(MEASURE_PERIODS + 1):]
    tu = float(np.mean(np.diff(last))) * sample_time_s
    v = velocity_rad_s[last[0]:last[-1]]
    a = (float(np.max(v)) - float(np.min(v))) / 2
    return 4 * d_nm / (math.pi * a), tu


def run(bp, limits: BenchLimits = LIMITS, seed: int = 0) -> Outcome:
    ts = bp.sample_time_s
    axis = SimulatedAxis(bp.plant, ts, seed=seed)
    noise = [abs(axis.apply(0.0).velocity_rad_s) for _ in range(int(NOISE_S / ts))]
    eps = 2.0 * max(noise)
    d = RELAY_FRACTION * limits.torque_nm
    u, w, switches = d, 0.0, 0
    relay = []
    for _ in range(int(MAX_S / ts)):
        e = 0.0 - w
        if e > eps and u < 0:
            u, switches = d, switches + 1
        elif e < -eps and u > 0:
            u, switches = -d, switches + 1
        w = axis.apply(u).velocity_rad_s
        relay.append(u)
        if switches >= 2 * (SETTLE_PERIODS + MEASURE_PERIODS + 1) + 1:
            break
    for _ in range(int(0.1 / ts)):  # let it coast to rest, as a tuner would before closing the loop
        axis.apply(0.0)
    duration, pt, ps, pp = trace_peaks(axis.trace, limits)
    a = axis.trace.arrays()
    n0 = len(noise)
    t0 = time.perf_counter()
    ku, tu = ultimate_point(a["velocity_rad_s"][n0:n0 + len(relay)], np.asarray(relay), ts, d)
    tuning = Tuning(kp=0.45 * ku, ti_s=tu / 1.2, note=f"Ku {ku:.4g} Nm s/rad, Tu {tu * 1e3:.3g} ms")
    return Outcome("relay + Ziegler-Nichols", tuning, duration, time.perf_counter() - t0, pt, ps, pp)
