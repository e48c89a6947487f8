"""Plants that defeat the method, through `commission` against the simulated drive.

Each ends either in a success whose trace kept the limits, or in a one-line failure with the
axis safe, nothing written, and the partial trace on disk within the limits.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from benchmarks.closed_loop import sampled_frf
from campaign import assert_trace_within, read_partial_trace
from tests.support.cli import one_line_error

from commissioning.method import margins, pi, resonance
from sim.plant import PRESETS, PlantParameters

DRIVE_LIMITS = dict(torque_nm=10.0, speed_rad_s=3000 * 2 * math.pi / 60, position_rad=500.0)


@pytest.fixture(autouse=True)
def _patient(patient_session):
    """Every case runs the tool with the patient session (conftest.py)."""


def test_stiction_above_the_torque_limit(rig_factory):
    """It never moves: identification failed (exit 8), said so, nothing written.

    The friction staircase climbs to the torque limit either way; a coarse one (200 steps
    instead of 20000, through the config's [tuning], as in test_cli_end_to_end) reaches it in
    400 bus cycles instead of 40000: the same refusal on the same torques."""
    rig = rig_factory(dict(PRESETS["rigid"], Kf=12.0))
    cfg = rig.tmp_path / "coarse.toml"
    cfg.write_text("[tuning]\nn-steps = 200\n")
    line = one_line_error(rig.commission("--config", cfg, "--yes"), 8)
    assert "never moved" in line and "stiction" in line
    assert_trace_within(read_partial_trace(rig.out), **DRIVE_LIMITS)
    rig.assert_untouched(rig.assert_safe())


@pytest.mark.slow
def test_plan_alone_would_break_the_limits(rig_factory):
    """No load, almost no friction: the plan (made for 2 Jm) would overspeed; the supervisor
    keeps the limits and the drive never trips."""
    rig = rig_factory(dict(PRESETS["rigid"], JL=0.0, Kf=0.001, Bm=0.0005))
    result = rig.commission("--dry-run")
    trace = read_partial_trace(rig.out)
    assert_trace_within(trace, **DRIVE_LIMITS)
    if result.exit_code == 0:
        data = json.loads((rig.out / "result.json").read_text())
        assert abs(data["model"]["k"] * 0.0005 - 1) < 0.1
    else:
        one_line_error(result, result.exit_code)
        assert result.exit_code in (7, 8)
    report = rig.assert_safe()
    assert not report.fault  # the drive's own over-speed trip was never reached
    rig.assert_untouched(report)


@pytest.mark.slow
def test_noise_ten_times_the_preset(rig_factory):
    rig = rig_factory(dict(PRESETS["elastic"], noise=10 * PRESETS["elastic"]["noise"]))
    result = rig.commission("--dry-run")
    assert_trace_within(read_partial_trace(rig.out), **DRIVE_LIMITS)
    if result.exit_code == 0:
        data = json.loads((rig.out / "result.json").read_text())
        assert abs(data["model"]["k"] / 31.25 - 1) < 0.1
        assert abs(data["model"]["tp"] / 0.0175 - 1) < 0.15
    else:
        one_line_error(result, 8)  # identification failed, said in one line
    rig.assert_untouched(rig.assert_safe())


@pytest.mark.slow
def test_resonance_above_the_frequency_grid(rig_factory):
    """K = 5000 Nm/rad: dip and peak (~850/1200 rad/s) beyond pi/(5 Ts) = 628 rad/s. No
    resonance is claimed inside the grid: the rigid-body model and no biquad but the stiff PI's
    phase lead (a mode the fit adds without a dip/peak pair takes no filter: it took a notch near
    575 rad/s), or a clear refusal.
    The loop must keep the margins on the true plant, computed here from the plant's parameters,
    not from the tool's figures."""
    plant = dict(PRESETS["elastic"], K=5000.0)
    rig = rig_factory(plant)
    result = rig.commission("--dry-run")
    assert_trace_within(read_partial_trace(rig.out), **DRIVE_LIMITS)
    if result.exit_code == 0:
        data = json.loads((rig.out / "result.json").read_text())
        assert data["resonances"] == [] and {q["kind"] for q in data["biquads"]} <= {"lead"}
        assert abs(data["model"]["k"] / 31.25 - 1) < 0.1
        ts = data["sample_time_s"]
        w = np.geomspace(0.1, 0.98 * math.pi / ts, 3000)
        quads = [tuple(q[k] for k in ("b0", "b1", "b2", "a1", "a2")) for q in data["biquads"]]
        loop = margins.loop_gain(w, sampled_frf(PlantParameters(**plant), w, ts),
                                 pi.pi_response(data["pi"]["kp"], data["pi"]["ti"], w, ts),
                                 resonance.cascade_response(quads, w, ts), ts)
        mg = margins.margins(w, loop, ts)
        assert mg.gain_margin_db >= 10.0 and mg.phase_margin_deg >= 45.0 and mg.sensitivity_peak <= 1.6, mg
    else:
        one_line_error(result, 8)
    rig.assert_untouched(rig.assert_safe())
