"""Coarse drive units: a fine velocity from the position, and the friction staircase in whole
torque counts (pure functions on traces; no bus)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from commissioning.method import excitation
from commissioning.method.fine_velocity import finer_velocity, velocity_from_position

RPM = 2 * math.pi / 60


def _quantised_motion(increments_per_rev: int, ts: float = 1e-3, n: int = 4000):
    """A smooth motion (two sines), its exact cycle-mean velocity, and both as a drive gives
    them: 0x606C in whole rpm, 0x6064 in whole increments."""
    t = np.arange(n + 1) * ts
    x = 3.0 * np.sin(2 * np.pi * 2.0 * t) + 0.2 * np.sin(2 * np.pi * 30.0 * t)  # rad
    v_true = np.diff(x) / ts  # the mean over each cycle
    x = x[1:]
    per = 2 * math.pi / increments_per_rev
    return v_true, np.round(v_true / RPM) * RPM, np.round(x / per) * per, per, ts


def test_velocity_from_position_is_the_cycle_mean():
    ts = 1e-3
    x = 0.5 * (np.arange(6) * ts) ** 2 * 100.0  # constant acceleration 100 rad/s^2
    v = velocity_from_position(x, ts)
    assert v[1:] == pytest.approx(100.0 * (np.arange(1, 6) - 0.5) * ts)
    assert v[0] == v[1]


def test_the_finer_signal_wins_at_2_to_the_20_increments():
    v_true, v_rpm, x, per, ts = _quantised_motion(2**20)
    v, note = finer_velocity(v_rpm, x, ts, {"velocity_rad_s": RPM, "position_rad": per})
    assert note is not None and "from the position" in note
    err_fine = np.sqrt(np.mean((v - v_true)[1:] ** 2))  # sample 0 has no earlier position
    err_rpm = np.sqrt(np.mean((v_rpm - v_true)[1:] ** 2))
    assert err_fine < err_rpm / 5, (err_fine, err_rpm)


@pytest.mark.parametrize("increments", [2**12, 2**16])
def test_the_drives_velocity_is_kept_where_the_position_is_not_finer(increments):
    _, v_rpm, x, per, ts = _quantised_motion(increments)
    v, note = finer_velocity(v_rpm, x, ts, {"velocity_rad_s": RPM, "position_rad": per})
    assert note is None and v is not None and np.array_equal(v, v_rpm)


def test_no_resolutions_keeps_the_recorded_velocity():
    v = np.array([1.0, 2.0])
    out, note = finer_velocity(v, np.array([0.0, 0.002]), 1e-3, None)
    assert note is None and np.array_equal(out, v)


def test_staircase_steps_are_whole_torque_counts():
    # 10 Nm over 2000 steps is 5 mNm: finer than the 10 mNm a per-mille drive commands
    stairs = excitation.staircase(10.0, 2000, 3, 1.0, resolution_nm=0.01)
    levels = np.unique(stairs)
    assert np.diff(levels).min() >= 0.01 - 1e-12
    assert np.allclose(levels / 0.01, np.round(levels / 0.01))
    assert levels.max() <= 10.0 + 1e-12 and levels[0] == pytest.approx(0.01)
    # without a resolution the staircase is the paper's
    assert np.unique(excitation.staircase(10.0, 2000, 3)).size == 2000


class _CoarseDrive:
    """The rigid plant behind a drive's units: velocity in whole rpm, position in whole
    increments (2^20 a revolution), torque in 10 mNm counts; ``resolutions`` as a CanTorqueAxis
    states them."""

    def __new__(cls, increments: int):
        from sim.axis import SimulatedAxis
        from sim.plant import load_plant

        per = 2 * math.pi / increments

        class Axis(SimulatedAxis):
            resolutions = {"torque_nm": 0.01, "velocity_rad_s": RPM, "position_rad": per}

            def _apply(self, torque_nm):
                v, x = super()._apply(round(torque_nm / 0.01) * 0.01)
                return round(v / RPM) * RPM, round(x / per) * per

        return Axis(load_plant("rigid"), 1e-3, seed=2)


def test_phase_one_reads_the_fine_velocity_behind_rpm_units():
    """Behind rpm the onset of motion shows a whole rpm late; from 2^20 increments phase (i)
    sees it earlier and Kf comes out as from fine units (fails on the rpm velocity: 0.0587)."""
    from commissioning.method import Limits, TuningOptions
    from commissioning.method.experiment import run_experiment

    limits = Limits(torque_nm=10.0, speed_rad_s=300.0, position_rad=500.0, max_step_rad_s=200.0,
                    motor_inertia_kg_m2=2.8e-4)
    _, info = run_experiment(_CoarseDrive(2**20), limits, TuningOptions())
    # the rigid plant's Kf = 0.05 Nm: 0.0509 from the position; 0.0587 from the rpm (0x606C)
    assert info["kf_online_nm"] == pytest.approx(0.05, abs=0.004)
