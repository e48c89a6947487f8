"""An axis held at a constant mean speed by a weak PI, with an excitation added to its torque.

This is how drive identification with broadband signals is done in the literature (e.g.
Villwock and Pacas 2008): a low-bandwidth speed controller keeps the axis turning one way, so
the Coulomb friction is a constant torque (removed with the mean) instead of a nonlinearity
at every speed reversal, and the excitation is added to the torque reference. The FRF is then
estimated from the total torque reference to the measured speed.

Settings (documented in benchmarks/README.md): mean speed ``OPERATING_SPEED_FRACTION`` of the speed
limit; the weak PI designed from the nameplate like the paper's plan, on an assumed inertia of
2 Jm, for a bandwidth ``BANDWIDTH_RAD_S`` and Ti = 5 / bandwidth; a ramp up, a settling time,
the excitation, a ramp down to rest.
"""

from __future__ import annotations

import numpy as np

from sim.axis import SimulatedAxis

from ..closed_loop import drive_loop
from ..common import BenchLimits

OPERATING_SPEED_FRACTION = 40.0 / 300.0
BANDWIDTH_RAD_S = 20.0
RAMP_S = 0.3
SETTLE_S = 0.5


def run_at_speed(bp, excitation_nm: np.ndarray, limits: BenchLimits, seed: int):
    """Ramp to the mean speed, add ``excitation_nm`` (one value per cycle), come back to rest.

    Returns ``(axis, sel)``: the axis with its trace, and the slice of the excitation samples.
    """
    ts = bp.sample_time_s
    axis = SimulatedAxis(bp.plant, ts, seed=seed)
    kp = BANDWIDTH_RAD_S * 2.0 * limits.motor_inertia_kg_m2
    loop = drive_loop(kp, 5.0 / BANDWIDTH_RAD_S, [], ts)
    w0 = OPERATING_SPEED_FRACTION * limits.speed_rad_s
    n_ramp, n_settle = int(RAMP_S / ts), int(SETTLE_S / ts)
    n_exc = len(excitation_nm)
    ref = np.concatenate([np.linspace(0, w0, n_ramp), np.full(n_settle + n_exc, w0),
                          np.linspace(w0, 0, n_ramp), np.zeros(n_settle)])
    extra = np.concatenate([np.zeros(n_ramp + n_settle), excitation_nm, np.zeros(n_ramp + n_settle)])
    w = 0.0
    for r, x in zip(ref, extra):
        tau = loop.step(r, w, limits.torque_nm)[0] + x
        tau = min(max(tau, -limits.torque_nm), limits.torque_nm)
        w = axis.apply(tau).velocity_rad_s
    start = n_ramp + n_settle
    return axis, slice(start, start + n_exc)
