"""The fault campaign through `commission` itself (click's test runner, in-process).

The simulated drive runs in the test process behind a drive-side FaultyBus (conftest.Rig);
`commission --interface virtual --channel <its channel>` talks to it like to a real drive. Each
case asserts the exit code and the one-line reason; the drive's state afterwards, read by a
separate SDO client (disabled, zero torque); that no tuning object was written or stored
unless the run succeeded and was approved; that the partial trace is on disk and readable;
and, from the trace, that no limit was exceeded.
"""

from __future__ import annotations

import json
import math

import pytest
from campaign import assert_trace_within, read_partial_trace
from tests.support.cli import one_line_error

from tests.support.canopen_faults import (
    ABORT_CANNOT_STORE,
    ABORT_HARDWARE,
    ABORT_VALUE_RANGE,
    SYNC_ID,
    CorruptUploads,
    RefuseTransitions,
    SdoAborts,
    TripDrive,
    frames_from_node,
)
from tests.support.faultybus import FaultRates, Trigger

TPDOS = {0x181, 0x281}
DRIVE_LIMITS = dict(torque_nm=10.0, speed_rad_s=3000 * 2 * math.pi / 60, position_rad=500.0)
MID_EXPERIMENT = Trigger(after_frames=3000, frame_id=SYNC_ID)  # in phase (ii), the torque steps


@pytest.fixture(autouse=True)
def _patient(patient_session):
    """Every case runs the tool with the patient session (conftest.py)."""


def _mid():
    return Trigger(after_frames=MID_EXPERIMENT.after_frames, frame_id=SYNC_ID)


def assert_failed_safely(rig, result, code, *fragments, moved=True):
    """The common checks of a failed run; return the one-line reason."""
    line = one_line_error(result, code)
    for fragment in fragments:
        assert fragment in line, line
    if moved:
        trace = read_partial_trace(rig.out)
        assert_trace_within(trace, **DRIVE_LIMITS)
        assert str(rig.out) in line  # the reason says where the data went
    report = rig.assert_safe()
    rig.assert_untouched(report)
    return line


# --- the reference runs -----------------------------------------------------------------
@pytest.mark.slow
def test_approved_success_writes_and_stores(rig_factory):
    rig = rig_factory("rigid")
    result = rig.commission("--yes")
    assert result.exit_code == 0, result.output
    data = json.loads((rig.out / "result.json").read_text())
    report = rig.assert_safe()
    assert report.stored
    assert report.tuning[(0x2100, 1)] == data["pi"]["kp"]
    assert report.tuning[(0x2100, 2)] == data["pi"]["ti"]
    assert_trace_within(read_partial_trace(rig.out), **DRIVE_LIMITS)


@pytest.mark.slow
@pytest.mark.parametrize("approval", [["--dry-run"], []])  # no --yes and no terminal: not written
def test_success_without_approval_writes_nothing(rig_factory, approval):
    rig = rig_factory("rigid")
    result = rig.commission(*approval)
    assert result.exit_code == 0, result.output
    assert "nothing written" in result.output.lower() or "not written" in result.output.lower()
    assert (rig.out / "result.json").is_file()
    rig.assert_untouched(rig.assert_safe())


# --- frames -------------------------------------------------------------------------------
def test_lost_tpdo(rig_factory):
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(loss=0.0005, ids=TPDOS), seed=21))
    assert_failed_safely(rig, rig.commission("--yes"), 5, "missing", "node 1")


def test_tpdo_later_than_the_timeout(rig_factory):
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(delay=0.0005, delay_s=3.0, ids=TPDOS), seed=22))
    assert_failed_safely(rig, rig.commission("--yes"), 5, "missing")


def test_corrupted_statusword(rig_factory):
    """A flipped statusword bit reads as the drive leaving OPERATION ENABLED: stop, say so."""
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(corrupt=0.002, ids={0x181}), seed=23))
    result = rig.commission("--yes")
    if result.exit_code != 0:
        assert_failed_safely(rig, result, 6, "the drive was stopped")
    else:  # the flips all fell in bytes the tool does not act on (torque actual): still safe
        rig.assert_safe()
        assert_trace_within(read_partial_trace(rig.out), **DRIVE_LIMITS)


def test_drive_silent_mid_experiment(rig_factory):
    rig = rig_factory("rigid", faults=dict(silent_ids=frames_from_node(1), silent_at=_mid()))
    result = rig.commission("--yes")
    assert result.exit_code in (3, 5), result.output
    assert_failed_safely(rig, result, result.exit_code, "node 1")


def test_bus_closed_under_us(rig_factory):
    """`--interface faulty`: the tool's own bus is a FaultyBus (options from CAN_CONFIG) that closes."""
    from tests.support.faultybus import register_interface

    register_interface("faulty")
    rig = rig_factory("rigid")
    args = [a if a != "virtual" else "faulty" for a in rig.bus_args()]
    from click.testing import CliRunner

    from commissioning.cli import main

    config = json.dumps({"close_at": {"after_frames": 3000, "frame_id": SYNC_ID}})
    result = CliRunner().invoke(main, args + ["--pacing", "lockstep", "--yes"], env={"CAN_CONFIG": config})
    line = one_line_error(result, 4)
    assert "CAN" in line and str(rig.out) in line
    assert_trace_within(read_partial_trace(rig.out), **DRIVE_LIMITS)
    rig.assert_untouched(rig.check())  # safe state: the SYNC watchdog, test_faults_session.py


# --- the drive ----------------------------------------------------------------------------
def test_drive_faults_mid_experiment(rig_factory):
    rig = rig_factory("rigid", faults=dict(hooks=[TripDrive(_mid(), node_id=1)]))
    line = assert_failed_safely(rig, rig.commission("--yes"), 6, "drive fault")
    assert "8400" in line or "over-speed" in line.lower()


def test_drive_refuses_enable_operation(rig_factory):
    rig = rig_factory("rigid", faults=dict(hooks=[RefuseTransitions({"enable_operation"})]))
    assert_failed_safely(rig, rig.commission("--yes"), 6, "OPERATION ENABLED", moved=False)
    assert not (rig.out / "trace.csv").exists() or len(read_partial_trace(rig.out)) == 0


@pytest.mark.slow
@pytest.mark.parametrize("faults,fragment", [
    (dict(hooks=[SdoAborts({(0x2100, 1): (ABORT_VALUE_RANGE, {1})})]), "0x2100:1"),
    (dict(hooks=[SdoAborts({(0x2101, 4): (ABORT_VALUE_RANGE, {1})})]), "0x2101"),
    (dict(hooks=[SdoAborts({(0x1010, 1): ABORT_HARDWARE})]), "0x1010"),
    (dict(hooks=[SdoAborts({(0x1010, 1): ABORT_CANNOT_STORE})]), "0x1010"),
    (dict(hooks=[CorruptUploads({(0x2100, 1): {2}})]), "read-back"),
], ids=["abort-kp", "abort-biquad", "store-hw", "store-refused", "read-back"])
def test_parameter_write_fails(rig_factory, faults, fragment):
    """Approved, but the write fails: exit 10, the old parameters back, nothing stored.

    The elastic plant, so the biquads are written too.
    """
    rig = rig_factory("elastic", faults=faults)
    result = rig.commission("--yes")
    line = one_line_error(result, 10)
    assert fragment in line and "written back" in line, line
    rig.assert_untouched(rig.assert_safe())
    assert str(rig.out) in line
    assert_trace_within(read_partial_trace(rig.out), **DRIVE_LIMITS)


# --- bad input that needs the drive ----------------------------------------------------------
def test_unknown_node_id(rig_factory):
    rig = rig_factory("rigid")
    args = rig.bus_args()
    args[args.index("--node-id") + 1] = "7"
    from click.testing import CliRunner

    from commissioning.cli import main

    result = CliRunner().invoke(main, args + ["--yes"])
    assert "no drive at node 7" in one_line_error(result, 3)
    rig.assert_untouched(rig.assert_safe())


@pytest.mark.parametrize("ts", ["0.0003", "0.0015"])
def test_sample_time_the_drive_does_not_support(rig_factory, ts):
    rig = rig_factory("rigid")
    line = one_line_error(rig.commission("--sample-time", ts, "--yes"), 2)
    assert "sample time" in line
    rig.assert_untouched(rig.assert_safe())


@pytest.mark.parametrize("option,value", [("--torque-limit", "20"), ("--speed-limit", "400")])
def test_limits_looser_than_the_drive_reports(rig_factory, option, value):
    rig = rig_factory("rigid")
    line = one_line_error(rig.commission(option, value, "--yes"), 2)
    assert option in line
    assert not (rig.out / "trace.csv").exists()
    rig.assert_untouched(rig.assert_safe())
