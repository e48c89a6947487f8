"""Oracle: the drive's velocity loop (sim/loop.py, what the simulated drive runs) against the
method's model of it (commissioning/method/response.py, what the prediction runs).

The two are written apart on purpose (the tool must not import the simulator, and the drive's
loop is the drive's), so they are held to each other here, sample by sample: a PI with four
biquads over 10,000 cycles, with the torque clipped and the anti-windup acting.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from commissioning.method import resonance, response
from sim import load_plant
from sim.loop import BiquadFilter, VelocityLoop, simulate_loop
from sim.plant import frf, frf_extrema, linear_model

TS = 1e-3
N = 10_000
KP, TI = 0.05, 0.0175
TMAX = 2.0  # low enough for the steps to clip
TOL = 1e-9


def _four_biquads():
    """Eqs. 6-9 as the method designs them: the notch/peak pair of the elastic plant's
    resonance, and a second, weak pair above it; four stable biquads."""
    plant = load_plant("elastic")
    (wa, wr), = frf_extrema(plant)
    mag_a, mag_r = np.abs(frf(plant, np.array([wa, wr])))
    pairs = (resonance.Pair(wa, wr, float(mag_a), float(mag_r), 6.5),
             resonance.Pair(700.0, 900.0, 0.02, 0.03, 3.5))
    quads = [bq for p in pairs for bq in resonance.pair_biquads(p, TS)]
    assert len(quads) == 4 and all(resonance.biquad_stable(q) for q in quads)
    return [(q.b0, q.b1, q.b2, q.a1, q.a2) for q in quads]


def _drive_loop(quads) -> VelocityLoop:
    return VelocityLoop(kp=KP, ti=TI, sample_time_s=TS, biquads=[BiquadFilter(*q) for q in quads])


def _plant_tf():
    """Torque -> motor speed of the paper's elastic plant (the simulator's own linear model)."""
    a, b, _bf, n = linear_model(load_plant("elastic"))
    c = np.zeros((1, n))
    c[0, 1] = 1.0
    num, den = signal.ss2tf(a, b[:, None], c, np.zeros((1, 1)))
    return np.trim_zeros(num[0], "f"), den


def test_same_torque_for_the_same_inputs():
    """Open loop: both loops fed one random set-point and measurement sequence."""
    quads = _four_biquads()
    rng = np.random.default_rng(14)
    w_ref = np.repeat(rng.uniform(-60.0, 60.0, N // 250), 250)
    w_meas = w_ref + rng.normal(0.0, 20.0, N)
    sim_loop = _drive_loop(quads)
    tool_loop = response.DriveLoop(KP, TI, quads, TMAX, TS)
    sim_tau = np.empty(N)
    tool_tau = np.empty(N)
    clipped = 0
    for k in range(N):
        sim_tau[k], c = sim_loop.step(float(w_ref[k]), float(w_meas[k]), TMAX)
        tool_tau[k] = tool_loop.step(float(w_ref[k]), float(w_meas[k]))
        clipped += c
    assert 0.05 * N < clipped < 0.95 * N  # the clip and the anti-windup are exercised
    assert np.max(np.abs(sim_tau - tool_tau)) <= TOL
    assert sim_loop.integral_nm == pytest.approx(tool_loop.integral, abs=TOL)


def test_the_prediction_is_the_drives_loop_on_the_model():
    """Closed loop: predict_step_on_model against the drive's loop on the same discretised
    plant, 10,000 samples of a step that clips at the start."""
    quads = _four_biquads()
    num, den = _plant_tf()
    step = 40.0
    pred = response.predict_step_on_model(num, den, KP, TI, quads, TMAX, TS, step,
                                          duration_s=N * TS)
    assert pred.velocity_rad_s.size == N
    plant = response.StateSpacePlant(num, den, TS)
    tau, vel = simulate_loop(_drive_loop(quads), np.full(N, step), plant.step, TMAX)
    assert np.max(np.abs(pred.torque_nm)) == pytest.approx(TMAX)  # clipped at the start
    assert abs(vel[-1] - step) < 0.01 * step  # and settled: a loop that works, not a divergence
    assert np.max(np.abs(tau - pred.torque_nm)) <= TOL
    assert np.max(np.abs(vel - pred.velocity_rad_s)) <= TOL


def test_same_torque_with_the_setpoint_filter_and_a_torque_offset():
    """The set-point filter (a lag on the PI zero and a notch, as the stiff design makes them)
    and the CSV torque offset, open loop: both loops sample by sample."""
    from commissioning.method import setpoint

    quads = _four_biquads()
    z = np.exp(complex(-0.07 * 110.0, 110.0 * np.sqrt(1 - 0.07 ** 2)) * TS)
    sp_bq = [setpoint.lag_biquad(TI, 0.004, TS), setpoint.notch_biquad(z, TS)]
    sp = setpoint.coefficients(sp_bq)
    rng = np.random.default_rng(15)
    w_ref = np.repeat(rng.uniform(-200.0, 200.0, N // 250), 250)
    w_meas = w_ref + rng.normal(0.0, 20.0, N)
    offset = np.repeat(rng.uniform(-1.5, 1.5, N // 100), 100)
    sim_loop = VelocityLoop(kp=4 * KP, ti=TI / 4, sample_time_s=TS, biquads=[BiquadFilter(*q) for q in quads],
                            setpoint_biquads=[BiquadFilter(*q) for q in sp])
    tool_loop = response.DriveLoop(4 * KP, TI / 4, quads, TMAX, TS, sp)
    sim_tau, tool_tau = np.empty(N), np.empty(N)
    clipped = 0
    for k in range(N):
        sim_tau[k], c = sim_loop.step(float(w_ref[k]), float(w_meas[k]), TMAX, float(offset[k]))
        tool_tau[k] = tool_loop.step(float(w_ref[k]), float(w_meas[k]), float(offset[k]))
        clipped += c
    assert 0.05 * N < clipped < 0.95 * N
    assert np.max(np.abs(sim_tau - tool_tau)) <= TOL


def _setpoint_biquads():
    """Two set-point biquads: a second-order low-pass at 60 rad/s and a notch at 150 rad/s."""
    out = []
    for num, den, w in (((0.0, 0.0, 60.0**2), (1.0, 2 * 0.8 * 60.0, 60.0**2), 60.0),
                        ((1.0, 2 * 0.05 * 150.0, 150.0**2), (1.0, 2 * 0.7 * 150.0, 150.0**2), 150.0)):
        b, a = resonance.bilinear_prewarped(num, den, w, TS)
        out.append((float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2])))
    return out


def test_the_prediction_with_the_set_point_filter():
    """The same, with both set-point biquads of the drive in use (0x2105, 0x2106)."""
    quads, sp = _four_biquads(), _setpoint_biquads()
    num, den = _plant_tf()
    step = 40.0
    pred = response.predict_step_on_model(num, den, KP, TI, quads, TMAX, TS, step,
                                          duration_s=N * TS, setpoint_biquads=sp)
    loop = _drive_loop(quads)
    loop.setpoint_biquads = [BiquadFilter(*q) for q in sp]
    tau, vel = simulate_loop(loop, np.full(N, step), response.StateSpacePlant(num, den, TS).step, TMAX)
    assert abs(vel[-1] - step) < 0.01 * step
    assert np.max(np.abs(tau - pred.torque_nm)) <= TOL
    assert np.max(np.abs(vel - pred.velocity_rad_s)) <= TOL
