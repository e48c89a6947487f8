"""The fault campaign at the bus bridge: DriveSession against a simulated drive behind faults.

Each case drives the axis through :class:`commissioning.bus.DriveSession` with a small torque
experiment of its own (the method is not needed here), injects one fault, and checks that

- the failure reaches the caller as the tool's error class (the CLI's exit code) with a clear
  message,
- the drive, read afterwards by a separate SDO client, is disabled and at zero torque,
- no tuning object changed and nothing was stored unless a write was meant to succeed,
- the samples recorded so far are kept (``axis.trace``) and none is beyond the limits.

The same faults through ``commission`` itself: test_faults_cli.py.
"""

from __future__ import annotations

import time

import can
import pytest
from campaign import assert_trace_within

from commissioning.errors import (
    BusError,
    CommissioningError,
    CommunicationTimeoutError,
    DriveFaultError,
    DriveNotFoundError,
    ParameterWriteError,
    UsageError,
)
from sim.cia402 import DeviceState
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
from tests.support.faultybus import FaultRates, FaultyBus, Trigger

TPDOS = {0x181, 0x281}
TORQUE_NM = 0.5
CYCLES = 1200  # a square wave of +-TORQUE_NM, 200 cycles a half period
LIMITS = dict(torque_nm=10.0, speed_rad_s=300.0, position_rad=500.0)
NEW_TUNING = dict(kp=0.05, ti=0.0175, biquads=[(0.9, -1.7, 0.85, -1.7, 0.75)])


class Session:
    """A DriveSession on its own bus (plain virtual, or a master-side FaultyBus)."""

    def __init__(self, rig, node_id=None, master_faults=None, **kw):
        from commissioning.bus import DriveSession

        self.bus = (FaultyBus(rig.channel, **master_faults) if master_faults
                    else can.Bus(interface="virtual", channel=rig.channel))
        # Timeouts well above a loaded CI machine's scheduling hiccups: the cases below are
        # about faults, not about the session's default timing.
        kw.setdefault("tpdo_timeout_s", 1.0)
        kw.setdefault("sdo_timeout_s", 1.0)
        self.session = DriveSession(self.bus, node_id=node_id or rig.node_id, pacing="lockstep", **kw)
        self.session.heartbeat_timeout_min_s = 1.0
        self.axis = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.session.close()
        self.bus.shutdown()

    def experiment(self, cycles=CYCLES):
        """Connect, enable CST, run the square wave; the axis (with its trace) stays in self.axis."""
        s = self.session
        s.connect()
        self.axis = s.torque_axis()
        self.axis.phase = "square"
        for k in range(cycles):
            self.axis.apply(TORQUE_NM if (k // 200) % 2 == 0 else -TORQUE_NM)
        s.safe_stop()


def run_expecting(rig, error, match, **kw):
    """Run the experiment, expect ``error`` matching ``match``; return (exception, session)."""
    with Session(rig, **kw) as s, pytest.raises(error, match=match) as info:
        s.experiment()
    return info.value, s


def assert_kept_within_limits(s, at_least=1):
    assert s.axis is not None and len(s.axis.trace) >= at_least
    assert_trace_within(s.axis.trace, **LIMITS)


# --- reference ----------------------------------------------------------------------------
def test_clean_run(rig_factory):
    rig = rig_factory("rigid")
    with Session(rig) as s:
        s.experiment()
    assert len(s.axis.trace) == CYCLES
    assert_kept_within_limits(s, CYCLES)
    report = rig.assert_safe()
    rig.assert_untouched(report)


# --- frames lost, late, duplicated, corrupted ------------------------------------------------
def test_lost_tpdo_stops_the_axis(rig_factory):
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(loss=0.002, ids=TPDOS), seed=11))
    exc, s = run_expecting(rig, CommunicationTimeoutError, r"TPDO\d? .*node 1 missing .*stopped")
    assert exc.exit_code == 5
    assert rig.faulty.stats["tx_lost"] >= 1
    assert_kept_within_limits(s)
    rig.assert_untouched(rig.assert_safe())


def test_lost_rpdo_and_sync_stop_the_axis(rig_factory):
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(loss=0.002, ids={0x201, SYNC_ID}), seed=12))
    exc, s = run_expecting(rig, CommunicationTimeoutError, "missing")
    assert rig.faulty.stats["rx_lost"] >= 1
    assert_kept_within_limits(s)
    rig.assert_untouched(rig.assert_safe())


def test_tpdo_later_than_the_timeout_stops_the_axis(rig_factory):
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(delay=0.002, delay_s=2.0, ids=TPDOS), seed=13))
    exc, s = run_expecting(rig, CommunicationTimeoutError, "missing")
    assert rig.faulty.stats["tx_delayed"] >= 1
    assert_kept_within_limits(s)
    rig.assert_untouched(rig.assert_safe())


def test_tpdo_late_within_the_timeout_is_tolerated(rig_factory):
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(delay=0.01, delay_s=0.005, ids=TPDOS), seed=14))
    with Session(rig) as s:
        s.experiment()
    assert rig.faulty.stats["tx_delayed"] >= 1
    assert len(s.axis.trace) == CYCLES
    assert_kept_within_limits(s, CYCLES)
    rig.assert_untouched(rig.assert_safe())


def test_duplicated_tpdos_are_not_taken_for_the_next_cycle(rig_factory):
    """A duplicate must not pass for the next cycle's answer: the run completes or fails clearly."""
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(duplicate=0.01, ids=TPDOS), seed=15))
    with Session(rig) as s:
        try:
            s.experiment()
        except CommissioningError as exc:
            assert exc.exit_code in (5, 6), exc
        else:
            assert len(s.axis.trace) == CYCLES
    assert rig.faulty.stats["tx_duplicated"] >= 1
    assert_kept_within_limits(s)
    rig.assert_untouched(rig.assert_safe())


def test_corrupted_statusword_stops_the_axis(rig_factory):
    """A flipped bit in TPDO1 (statusword, mode display or torque) must not go unnoticed when it
    changes the state; the axis is stopped either way."""
    rig = rig_factory("rigid", faults=dict(rates=FaultRates(corrupt=0.01, ids={0x181}), seed=16))
    with Session(rig) as s:
        try:
            s.experiment()
        except DriveFaultError as exc:
            assert "the drive was stopped" in str(exc)
    assert rig.faulty.stats["tx_corrupted"] >= 1
    assert_kept_within_limits(s)
    rig.assert_untouched(rig.assert_safe())


# --- the drive going silent, the bus closing --------------------------------------------------
def test_drive_silent_mid_experiment(rig_factory):
    rig = rig_factory("rigid", faults=dict(silent_ids=frames_from_node(1), silent_at=Trigger(after_frames=500, frame_id=SYNC_ID)))
    exc, s = run_expecting(rig, (CommunicationTimeoutError, DriveNotFoundError), "node 1")
    assert exc.exit_code in (3, 5)
    assert rig.faulty.stats["silenced"] >= 1
    assert 400 <= len(s.axis.trace) < CYCLES
    assert_kept_within_limits(s)
    rig.assert_untouched(rig.assert_safe())


@pytest.mark.slow
def test_heartbeat_lost_mid_experiment(rig_factory):
    """Process data still flow, the heartbeat stops: the session notices within its timeout."""
    rig = rig_factory("rigid", faults=dict(silent_ids={0x701},
                                           silent_at=Trigger(after_frames=200, frame_id=SYNC_ID)))
    with Session(rig) as s:
        s.session.connect()
        s.axis = s.session.torque_axis()
        with pytest.raises(DriveNotFoundError, match="heartbeat of node 1 lost"):
            for _ in range(10_000_000):  # ends by the heartbeat timeout (wall clock), not a count
                s.axis.apply(0.0)
    assert_kept_within_limits(s)
    rig.assert_untouched(rig.assert_safe())


def test_bus_closed_under_the_session(rig_factory):
    rig = rig_factory("rigid")
    exc, s = run_expecting(rig, BusError, "CAN bus failed|CAN reception stopped",
                           master_faults=dict(close_at=Trigger(after_frames=500, frame_id=SYNC_ID)))
    assert exc.exit_code == 4
    assert_kept_within_limits(s, 400)


def test_bus_closed_under_the_session_leaves_the_drive_safe(rig_factory):
    """With the master's bus gone nobody can tell the drive to stop: its SYNC watchdog does.

    The check's own SYNCs would feed the watchdog, so wait for the trip first (the drive's
    default watchdog is 1 s; the bound only stops a hang).
    """
    rig = rig_factory("rigid")
    run_expecting(rig, BusError, "CAN", master_faults=dict(close_at=Trigger(after_frames=500, frame_id=SYNC_ID)))
    deadline = time.monotonic() + 15.0
    while rig.drive.state is not DeviceState.FAULT and time.monotonic() < deadline:
        time.sleep(0.05)
    report = rig.assert_safe()
    assert report.fault and report.error_code == 0x8130  # EMCY: life guard / heartbeat error


# --- the drive faulting, refusing -------------------------------------------------------------
def test_drive_faults_mid_experiment(rig_factory):
    rig = rig_factory("rigid", faults=dict(hooks=[TripDrive(Trigger(after_frames=500, frame_id=SYNC_ID), node_id=1)]))
    exc, s = run_expecting(rig, DriveFaultError, "drive fault: .*8400|over-speed")
    assert exc.exit_code == 6 and exc.emcy_code == 0x8400
    assert_kept_within_limits(s, 400)
    report = rig.assert_safe()
    assert report.fault and report.error_code == 0x8400  # a drive in FAULT stays there
    rig.assert_untouched(report)


@pytest.mark.parametrize("refused", ["shutdown", "switch_on", "enable_operation"])
def test_drive_refuses_a_transition(rig_factory, refused):
    rig = rig_factory("rigid", faults=dict(hooks=[RefuseTransitions({refused})]))
    exc, s = run_expecting(rig, DriveFaultError, "OPERATION ENABLED|refus|did not")
    assert exc.exit_code == 6
    assert s.axis is None  # never enabled: nothing moved
    assert rig.faulty.stats[f"refused_{refused}"] >= 1
    rig.assert_untouched(rig.assert_safe())


# --- writing the parameters -----------------------------------------------------------------
def write(rig_factory, *hooks):
    """Connect and write NEW_TUNING into a drive behind ``hooks``; return (error, rig)."""
    rig = rig_factory("rigid", faults=dict(hooks=list(hooks)))
    with Session(rig) as s:
        s.session.connect()
        with pytest.raises(ParameterWriteError) as info:
            previous = s.session.write_tuning(**NEW_TUNING)
            s.session.store_tuning(previous)
    return info.value, rig


@pytest.mark.parametrize("index,sub", [(0x2100, 1), (0x2100, 2), (0x2101, 4)])
def test_sdo_abort_on_write(rig_factory, index, sub):
    """The drive refuses the new value (its first write), takes the old one back."""
    exc, rig = write(rig_factory, SdoAborts({(index, sub): (ABORT_VALUE_RANGE, {1})}))
    assert exc.exit_code == 10 and exc.abort_code == ABORT_VALUE_RANGE
    assert f"0x{index:04X}" in str(exc) and "06090030" in str(exc)
    assert "written back" in str(exc)
    rig.assert_untouched(rig.assert_safe())


def test_sdo_abort_on_every_write(rig_factory):
    """A write-protected object: the roll-back is refused too, and the message says so."""
    exc, rig = write(rig_factory, SdoAborts({(0x2100, 2): ABORT_VALUE_RANGE}))
    assert exc.exit_code == 10 and exc.abort_code == ABORT_VALUE_RANGE
    assert "PARTIAL" in str(exc)
    rig.assert_untouched(rig.assert_safe())  # the refused object never changed: nothing did


@pytest.mark.parametrize("code", [ABORT_HARDWARE, ABORT_CANNOT_STORE])
def test_store_fails(rig_factory, code):
    exc, rig = write(rig_factory, SdoAborts({(0x1010, 1): code}))
    assert exc.exit_code == 10 and exc.abort_code == code
    assert "0x1010" in str(exc) and "written back" in str(exc)
    rig.assert_untouched(rig.assert_safe())


def test_read_back_mismatch(rig_factory):
    # read 1 is the old value, read 2 the read-back after writing, read 3 the roll-back's check
    exc, rig = write(rig_factory, CorruptUploads({(0x2100, 1): frozenset({2})}))
    assert exc.exit_code == 10 and "read-back" in str(exc) and "written back" in str(exc)
    assert rig.faulty.stats["upload_corrupted"] == 1
    rig.assert_untouched(rig.assert_safe())


def test_read_back_mismatch_that_persists_is_announced(rig_factory):
    exc, rig = write(rig_factory, CorruptUploads({(0x2100, 1): frozenset(range(2, 10))}))
    assert exc.exit_code == 10 and "PARTIAL" in str(exc)
    assert not rig.check().stored


def test_successful_write_is_stored(rig_factory):
    """The reference for the write cases: without faults the same write lands and is stored."""
    rig = rig_factory("rigid")
    with Session(rig) as s:
        s.session.connect()
        s.session.store_tuning(s.session.write_tuning(**NEW_TUNING))
    report = rig.check()
    assert report.stored
    assert report.tuning[(0x2100, 1)] == NEW_TUNING["kp"]
    assert report.tuning[(0x2101, 1)] == NEW_TUNING["biquads"][0][0]


# --- bad input that needs a drive ------------------------------------------------------------
def test_unknown_node_id(rig_factory):
    rig = rig_factory("rigid")
    with Session(rig, node_id=5) as s:
        with pytest.raises(DriveNotFoundError, match="no drive at node 5") as info:
            s.session.connect(timeout_s=0.5)
    assert info.value.exit_code == 3
    rig.assert_untouched(rig.assert_safe())


@pytest.mark.parametrize("ts", [3e-4, 1.5e-3, 1e-2])
def test_sample_time_the_drive_does_not_support(rig_factory, ts):
    rig = rig_factory("rigid")
    with Session(rig) as s:
        s.session.connect()
        with pytest.raises(UsageError, match="refuses a sample time") as info:
            s.session.set_sample_time(ts)
    assert info.value.exit_code == 2
    assert rig.drive.sample_time_s == 1e-3
