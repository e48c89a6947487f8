"""The closed-loop check (commissioning.verification): pure function, stated tolerances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from commissioning import verification as ver
from commissioning.method.response import StepPrediction
from commissioning.verification import step_figures, verify_step

TS = 1e-3


def _first_order(t, step, tc):
    return step * (1 - np.exp(-np.clip(t, 0, None) / tc))


def _prediction(step=100.0, tc=0.01, peak=5.0, n=200):
    t = np.arange(n) * TS
    return StepPrediction.from_dict({
        "step_rad_s": step, "time_s": t.tolist(), "velocity_rad_s": _first_order(t, step, tc).tolist(),
        "torque_nm": (peak * np.exp(-t / tc)).tolist()})


def _measured(step=100.0, tc=0.01, peak=5.0, onset=0.05, n=300, overshoot=0.0):
    t = (np.arange(n) + 1) * TS  # sample k: end of cycle k (the Axis convention)
    sp = np.where(t > onset + TS / 2, step, 0.0)
    v = _first_order(t - onset, step, tc)
    if overshoot:
        v = v + overshoot * step * np.clip(t - onset, 0, None) / 0.05 * np.exp(1 - np.clip(t - onset, 0, None) / 0.05)
    tau = np.where(t > onset, peak * np.exp(-np.clip(t - onset, 0, None) / tc), 0.0)
    return {"time_s": t, "setpoint_rad_s": sp, "velocity_rad_s": v, "torque_nm": tau}


def test_first_order_figures():
    t = np.arange(0, 0.1, 1e-4)
    f = step_figures(t, _first_order(t, 50.0, 0.02), np.ones_like(t), 50.0)
    assert f.time_constant_s == pytest.approx(0.02, rel=1e-3)
    assert f.overshoot == 0.0 and f.peak_torque_nm == 1.0


def test_negative_step_and_never_reached():
    t = np.arange(0, 0.1, 1e-3)
    f = step_figures(t, -_first_order(t, 50.0, 0.01), np.zeros_like(t), -50.0)
    assert f.time_constant_s == pytest.approx(0.01, rel=0.05)
    g = step_figures(t, 0.1 * _first_order(t, 50.0, 0.01), np.zeros_like(t), 50.0)
    assert math.isnan(g.time_constant_s)


def test_matching_step_passes():
    v = verify_step(_measured(), _prediction(), TS, torque_limit_nm=10.0)
    assert v.passed, v.reason
    assert v.measured.time_constant_s == pytest.approx(0.01, rel=0.02)
    assert v.to_dict()["passed"] is True


def test_slow_response_fails_with_reason():
    v = verify_step(_measured(tc=0.02), _prediction(tc=0.01), TS)
    assert not v.passed and "time constant" in v.reason


def test_within_tolerance_passes():
    v = verify_step(_measured(tc=0.01 * (1 + 0.8 * ver.TIME_CONSTANT_RTOL)), _prediction(), TS)
    assert v.passed, v.reason


def test_overshoot_fails():
    v = verify_step(_measured(overshoot=0.3), _prediction(), TS)
    assert not v.passed and "overshoot" in v.reason


def test_peak_torque_above_prediction_or_limit_fails():
    v = verify_step(_measured(peak=9.0), _prediction(peak=5.0), TS)
    assert not v.passed and "peak torque" in v.reason
    w = verify_step(_measured(peak=5.0), _prediction(peak=5.0), TS, torque_limit_nm=4.0)
    assert not w.passed and "above the torque limit" in w.reason


def test_setpoint_never_stepped_fails_cleanly():
    m = _measured()
    m["setpoint_rad_s"] = np.zeros_like(m["time_s"])
    v = verify_step(m, _prediction(), TS)
    assert not v.passed and "never reaches half the step" in v.reason
    assert v.to_dict()["measured"]["time_constant_s"] is None  # JSON-safe


def test_figures_from_the_arrays_follow_the_methods_convention():
    """A prediction without its stated figures gets the ones the method states for it (one
    63.2 % convention: the response at rest at the step, interpolated), also for a loop fast
    enough to pass 63.2 % within the first cycle."""
    from commissioning.method.response import predict_step

    for kp in (0.05, 2.0):  # a slow loop, and one past 63.2 % at the first sample
        p = predict_step(k=100.0, tp_s=0.05, kp=kp, ti_s=0.02, biquads=[], torque_limit_nm=50.0,
                         sample_time_s=TS, step_rad_s=10.0).to_dict()
        stated = (p["time_constant_s"], p["overshoot"], p["peak_torque_nm"])
        bare = {k: p[k] for k in ("step_rad_s", "time_s", "velocity_rad_s", "torque_nm")}
        f = ver.predicted_figures(StepPrediction.from_dict(bare))
        assert (f.time_constant_s, f.overshoot, f.peak_torque_nm) == pytest.approx(stated, rel=1e-12)
        assert 0.0 < f.time_constant_s
