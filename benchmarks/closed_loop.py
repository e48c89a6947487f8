"""The drive's discrete velocity loop (docs/drive-interface.md) on the plant, and its step response.

Every method's tuning is judged the same way: the simulated drive's own loop
(:class:`sim.loop.VelocityLoop`: PI with backward-Euler integral, four biquads in series in
direct form II transposed, the torque clip and the anti-windup), run cycle by cycle on
:class:`sim.physics.PlantSimulator` with its friction, lag and measurement noise, with the
drive's timing (the loop at cycle k uses the speed measured at the end of cycle k - 1).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from commissioning.method.margins import Margins, loop_gain, margins
from commissioning.method.pi import pi_response
from commissioning.method.resonance import cascade_response
from commissioning.method.response import residual_oscillation
from commissioning.verification import SETTLING_BAND
from sim.loop import PASS_THROUGH, BiquadFilter, VelocityLoop, simulate_loop
from sim.physics import PlantSimulator
from sim.plant import PlantParameters, frf_extrema, linear_model

from .common import LIMITS, BenchLimits, Tuning, method_grid


def drive_loop(kp: float, ti_s: float, biquads, sample_time_s: float, setpoint_biquads=()) -> VelocityLoop:
    """The simulated drive's own loop object (sim/loop.py) loaded with a tuning.

    ``kp`` Nm/(rad/s), ``ti_s`` s (0 = no integral), ``biquads`` up to four discrete
    (b0, b1, b2, a1, a2), ``setpoint_biquads`` up to two; the unused slots pass through.
    """
    quads = [tuple(map(float, q)) for q in biquads]
    if len(quads) > 4:
        raise ValueError(f"the drive has four biquad slots, got {len(quads)} biquads")
    quads += [PASS_THROUGH] * (4 - len(quads))
    sp = [tuple(map(float, q)) for q in setpoint_biquads]
    if len(sp) > 2:
        raise ValueError(f"the drive has two set-point biquad slots, got {len(sp)}")
    sp += [PASS_THROUGH] * (2 - len(sp))
    return VelocityLoop(kp=float(kp), ti=float(ti_s), sample_time_s=sample_time_s,
                        biquads=[BiquadFilter(*q) for q in quads], setpoint_biquads=[BiquadFilter(*q) for q in sp])


def sampled_frf(plant: PlantParameters, omega_rad_s: np.ndarray, sample_time_s: float) -> np.ndarray:
    """Exact response of the sampled axis: torque held over cycle k -> speed measured at its end.

    The measured speed is the angle difference over the cycle divided by Ts (the simulator's
    encoder speed, without quantisation and noise). With x[k+1] = Phi x[k] + Gamma u[k] (zero-
    order hold of the frictionless model) and y[k] = (theta[k+1] - theta[k]) / Ts:
    G(z) = (c (Phi - I) (zI - Phi)^-1 Gamma + c Gamma) / Ts, c selecting theta. Shape (m,).
    """
    A, B, _, n = linear_model(plant)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * sample_time_s
    M[:n, n] = B * sample_time_s
    E = expm(M)
    phi, gamma = E[:n, :n], E[:n, n]
    c = np.zeros(n)
    c[0] = 1.0
    row = c @ (phi - np.eye(n))
    out = np.empty(len(omega_rad_s), complex)
    for i, w in enumerate(np.asarray(omega_rad_s, float)):
        z = np.exp(1j * w * sample_time_s)
        out[i] = (row @ np.linalg.solve(z * np.eye(n) - phi, gamma) + c @ gamma) / sample_time_s
    return out


def true_margins(plant: PlantParameters, tuning: Tuning, sample_time_s: float) -> Margins:
    """Gain and phase margins of the drive's loop with ``tuning`` on the true sampled plant.

    The method's own margin computation (:mod:`commissioning.method.margins`, PI by
    :func:`commissioning.method.pi.pi_response`, one cycle of delay) on :func:`sampled_frf`
    instead of a measured FRF, from 0.1 rad/s to 0.98 of the Nyquist frequency.
    """
    w = np.geomspace(0.1, 0.98 * math.pi / sample_time_s, 2000)
    quads = [tuple(map(float, q)) for q in tuning.biquads]  # (b0, b1, b2, a1, a2)
    loop = loop_gain(w, sampled_frf(plant, w, sample_time_s),
                     pi_response(tuning.kp, tuning.ti_s, w, sample_time_s),
                     cascade_response(quads, w, sample_time_s), sample_time_s)
    return margins(w, loop, sample_time_s)


@dataclass
class StepMetrics:
    """The closed-loop step response of one tuning on one plant (units in the names).

    ``iae_rad`` is the integral of |w_ref - w| over the window (rad/s * s = rad); ``overshoot``
    and ``peak_torque`` are fractions (of the step and of the torque limit); ``settling_s`` the
    time after the step until |error| stays inside 2 % of the step (inf if never);
    ``residual_rad_s`` the RMS of the true motor speed about its mean over the last
    ``RESIDUAL_WINDOW_S`` of the record (a resonance or limit cycle left in the loop),
    ``torque_ripple_nm`` the RMS of the torque about its mean there (noise and oscillation the
    loop puts into the motor); ``tripped`` is True when the speed passed the drive's over-speed trip (the limit).
    """

    iae_rad: float
    overshoot: float
    settling_s: float
    peak_torque: float
    residual_rad_s: float
    torque_ripple_nm: float
    tripped: bool
    # the load's residual ringing after the step (load speed x gear, motor side, rad/s;
    # :func:`commissioning.method.response.residual_oscillation` from 60 ms after the step
    # between 0.7 x the lowest true dip and 1.5 x the highest true peak); NaN on a rigid plant
    load_ringing_rad_s: float = math.nan


RESIDUAL_WINDOW_S = 0.2


@functools.cache
def ringing_band(plant: PlantParameters, sample_time_s: float) -> tuple[float, float] | None:
    """(0.7 x the lowest dip, 1.5 x the highest peak) of the true FRF inside the method's
    grid, rad/s; None for a rigid plant."""
    grid = method_grid(sample_time_s)
    pairs = frf_extrema(plant, grid[0], grid[-1])
    if not pairs:
        return None
    return 0.7 * min(a for a, _ in pairs), min(1.5 * max(r for _, r in pairs), 0.9 * math.pi / sample_time_s)


@dataclass
class DisturbanceMetrics:
    """A load-torque step at constant speed: the drive's loop holding ``DISTURBANCE_SPEED_RAD_S``
    when a torque of ``-DISTURBANCE_NM`` joins the motor's (as a torque offset would).
    ``peak_drop_rad_s`` the largest speed error after it (true motor speed), ``iae_rad`` the
    integral of |error| over ``DISTURBANCE_WINDOW_S``."""

    peak_drop_rad_s: float
    iae_rad: float


DISTURBANCE_NM = 1.0
DISTURBANCE_SPEED_RAD_S = 100.0
DISTURBANCE_WINDOW_S = 0.5


def disturbance_response(plant: PlantParameters, tuning: Tuning, sample_time_s: float,
                         limits: BenchLimits = LIMITS, seed: int = 7) -> DisturbanceMetrics:
    """Run the loop up to ``DISTURBANCE_SPEED_RAD_S`` (through a ramp, so no method saturates),
    settle 0.4 s, then the torque step; see :class:`DisturbanceMetrics`."""
    sim = PlantSimulator(plant, sample_time_s, seed=seed)
    loop = drive_loop(tuning.kp, tuning.ti_s, tuning.biquads, sample_time_s, tuning.setpoint_biquads)
    n_ramp, n_settle = round(0.2 / sample_time_s), round(0.4 / sample_time_s)
    n_after = round(DISTURBANCE_WINDOW_S / sample_time_s)
    n = n_ramp + n_settle + n_after
    ref = DISTURBANCE_SPEED_RAD_S * np.minimum(1.0, np.arange(n) / n_ramp)
    w_meas, w_true = 0.0, np.empty(n)
    for k in range(n):
        tau, _ = loop.step(float(ref[k]), w_meas, limits.torque_nm)
        if k >= n_ramp + n_settle:
            tau = min(max(tau - DISTURBANCE_NM, -limits.torque_nm), limits.torque_nm)
        w_meas = sim.step(tau).velocity_rad_s
        w_true[k] = sim.motor_speed_rad_s
    err = (ref - w_true)[n_ramp + n_settle:]
    return DisturbanceMetrics(float(np.max(err)), float(np.sum(np.abs(err)) * sample_time_s))


def step_response(plant: PlantParameters, tuning: Tuning, sample_time_s: float,
                  limits: BenchLimits = LIMITS, step_rad_s: float | None = None,
                  duration_s: float = 0.8, lead_s: float = 0.02, seed: int = 7,
                  record: bool = False):
    """Run the drive's loop with ``tuning`` on ``plant``: a set-point step from rest.

    The step is ``limits.max_step_rad_s`` unless given (the largest step of the application,
    what eq. 13 sizes Kp for), applied ``lead_s`` after the start, held for ``duration_s``.
    Returns :class:`StepMetrics`, and with ``record`` also (time s, w_ref, w_true, torque) arrays.
    """
    step = limits.max_step_rad_s if step_rad_s is None else float(step_rad_s)
    sim = PlantSimulator(plant, sample_time_s, seed=seed)
    loop = drive_loop(tuning.kp, tuning.ti_s, tuning.biquads, sample_time_s, tuning.setpoint_biquads)
    n_lead = round(lead_s / sample_time_s)
    n = n_lead + round(duration_s / sample_time_s)
    ref = np.where(np.arange(n) >= n_lead, step, 0.0)
    true_speed = []
    load_speed = []
    load_index = (5 if plant.three_mass else 3) if plant.elastic else 1

    def plant_step(tau_nm: float) -> float:
        m = sim.step(tau_nm)
        true_speed.append(sim.motor_speed_rad_s)
        load_speed.append(sim.state[load_index] * (plant.i if plant.elastic else 1.0))
        return m.velocity_rad_s

    torque, _ = simulate_loop(loop, ref, plant_step, limits.torque_nm)  # the drive's own timing
    w_true = np.asarray(true_speed)
    over = np.flatnonzero(~(np.abs(w_true) <= limits.speed_rad_s))  # also catches NaN
    tripped = over.size > 0
    if tripped:  # the drive trips on over-speed there and stops: nothing after it counts
        w_true[over[0] + 1:] = np.nan
        torque[over[0] + 1:] = 0.0
    t = np.arange(1, n + 1) * sample_time_s
    metrics = _metrics(ref, w_true, torque, n_lead, step, sample_time_s, limits, tripped)
    band = ringing_band(plant, sample_time_s)
    if band is not None and not tripped:
        metrics.load_ringing_rad_s = residual_oscillation(t[n_lead:] - t[n_lead], np.asarray(load_speed)[n_lead:],
                                                          0.06, *band)
    if record:
        return metrics, (t, ref, w_true, torque)
    return metrics


def _metrics(ref, w, torque, n_lead, step, ts, limits, tripped) -> StepMetrics:
    if tripped:
        return StepMetrics(math.inf, math.inf, math.inf,
                           float(np.max(np.abs(torque))) / limits.torque_nm, math.inf, math.inf, True)
    after = slice(n_lead, None)
    err = ref[after] - w[after]
    iae = float(np.sum(np.abs(err)) * ts)
    overshoot = max(0.0, float(np.max(w[after]) - step) / step)
    outside = np.nonzero(np.abs(err) > SETTLING_BAND * step)[0]
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == len(err) - 1:
        settling = math.inf
    else:
        settling = float((outside[-1] + 1) * ts)
    tail = slice(-round(RESIDUAL_WINDOW_S / ts), None)
    return StepMetrics(iae, overshoot, settling, float(np.max(np.abs(torque))) / limits.torque_nm,
                       float(np.std(w[tail])), float(np.std(torque[tail])), False)
