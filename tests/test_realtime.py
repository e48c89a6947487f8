"""Real time as a real drive sees it: the simulated drive on its own clock, the master's timing
figures, the late and lost cycles flagged in the trace and accounted for by the analysis."""

from __future__ import annotations

import itertools
import time

import pytest

from commissioning.axis import CYCLE_LATE, CYCLE_LOST, AxisSample, Trace
from commissioning.bus import DriveSession, open_bus
from commissioning.bus.cia402 import Command, Mode
from commissioning.errors import IdentificationError
from commissioning.method.procedure import MAX_LOST_SHARE, flagged_cycles
from sim.cia402 import DeviceState
from sim.drive import SimulatedDrive
from sim.plant import load_plant

_channels = itertools.count()


@pytest.fixture
def channel(request):
    return f"test_rt_{request.node.name}_{next(_channels)}"


def _drive(channel, **kw):
    return SimulatedDrive(load_plant("rigid"), channel, interface="virtual", seed=3, clock="realtime", **kw)


def _wait_tpdo(cyclic, timeout_s=0.5):
    assert cyclic._rx_done.acquire(True, timeout_s), "no TPDO"


def test_own_clock_ticks_without_sync_and_the_watchdog_counts_syncs(channel):
    """The drive's physics run on its timer; no SYNC for longer than the watchdog faults it
    although it keeps ticking (EMCY 0x8130, zero torque)."""
    with _drive(channel, sync_watchdog_s=0.3) as drive:
        bus = open_bus(interface="virtual", channel=channel)
        try:
            with DriveSession(bus, pacing="realtime", periodic_sync=False) as s:
                s.connect()
                axis = s.torque_axis()
                for _ in range(20):
                    axis.apply(0.5)
                before = drive.cycles
                time.sleep(0.1)  # no SYNC: the drive ticks by itself, the old torque held
                assert drive.cycles - before >= 20
                assert drive.state is DeviceState.OPERATION_ENABLED
                assert drive.torque_demand_nm == pytest.approx(0.5, abs=1e-3)
                time.sleep(0.5)
                assert drive.state is DeviceState.FAULT
                assert drive.value(0x603F) == 0x8130
                assert drive.torque_demand_nm == 0.0
        finally:
            bus.shutdown()


def test_a_late_rpdo_holds_the_old_torque_another_cycle(channel):
    """An RPDO sent after its SYNC takes effect one SYNC later; the TPDO reports the torque held."""
    with _drive(channel, sync_watchdog_s=None) as drive:
        bus = open_bus(interface="virtual", channel=channel)
        try:
            with DriveSession(bus, pacing="realtime", periodic_sync=False) as s:
                s.connect()
                axis = s.torque_axis()
                for _ in range(5):
                    axis.apply(1.0)
                cyclic = s.cyclic
                cyclic.set_command(Command.ENABLE_OPERATION, Mode.CYCLIC_SYNCHRONOUS_TORQUE,
                                   cyclic.torque_counts(2.0))
                cyclic._rx_done.acquire(False)
                cyclic._want = cyclic._all
                cyclic.send(cyclic.sync)  # SYNC first ...
                _wait_tpdo(cyclic)
                for msg, _, _ in cyclic._rx_every:  # ... its RPDO after it: late
                    cyclic.send(msg)
                assert cyclic.torque_actual_nm == pytest.approx(1.0, abs=1e-3)
                time.sleep(0.01)
                assert drive.torque_demand_nm == pytest.approx(1.0, abs=1e-3)  # still held
                cyclic._want = cyclic._all
                cyclic.send(cyclic.sync)  # the next SYNC latches it
                _wait_tpdo(cyclic)
                assert drive.torque_demand_nm == pytest.approx(2.0, abs=1e-3)
                assert cyclic.torque_actual_nm > 1.5  # after the drive's electrical lag
        finally:
            bus.shutdown()


@pytest.mark.parametrize("periodic_sync", [False, True])
def test_realtime_records_timing_and_flags_late_syncs(channel, periodic_sync):
    """Against the drive on its own clock: the SYNC dates and counters are recorded; the trace
    flags as late exactly the cycles whose SYNC was late (the drive ticked once more with the old
    torque, unrecorded) or whose RPDO missed its SYNC (recorded: the torque the drive held)."""
    with _drive(channel, sync_watchdog_s=None):
        bus = open_bus(interface="virtual", channel=channel)
        try:
            with DriveSession(bus, pacing="realtime", periodic_sync=periodic_sync) as s:
                s.connect()
                axis = s.torque_axis()
                commands = [0.2 * (k % 7) for k in range(300)]
                late, held = [], []
                for k, tau in enumerate(commands):
                    if k == 150:
                        time.sleep(0.005)  # the master stalls: this SYNC goes out late
                    axis.apply(tau)
                    late.append(s.cyclic.sync_late or s.cyclic.rpdo_late)
                    held.append(s.cyclic.rpdo_late)
                timing = s.timing
        finally:
            bus.shutdown()
    t = axis.trace
    assert timing["pacing"] == "realtime" and timing["cycles"] >= 300
    assert set(timing["sync_period_ms"]) == {"p50", "p99", "max"}
    assert timing["sync_period_ms"]["p50"] >= 0.9  # never faster than the grid
    assert timing["sync_period_ms"]["max"] >= 5.0  # the stall
    assert late[150]
    assert len(t) == 300
    flags = t.cycle_flags()
    torque = [0.0] + t.torque_nm  # the axis is enabled at zero torque
    for k, tau in enumerate(commands):
        if flags[k] == CYCLE_LOST:
            continue
        assert (flags[k] == CYCLE_LATE) == late[k]
        assert torque[k + 1] == (torque[k] if held[k] else tau)


def _trace(n, flags):
    tr = Trace()
    for k in range(n):
        tr.append(AxisSample((k + 1) * 1e-3, 1.0, float(k), float(k) * 1e-3), "x", flags.get(k, ""))
    return tr


def test_the_analysis_fills_lost_cycles_and_refuses_too_many():
    n = 2000
    tr = _trace(n, {10: CYCLE_LOST})
    tr.velocity_rad_s[10] = 999.0  # the stale value of a hole
    warnings = []
    out = flagged_cycles(tr, warnings)
    assert out.velocity_rad_s[10] == pytest.approx(10.0) and tr.velocity_rad_s[10] == 999.0
    assert len(warnings) == 1 and "1 lost" in warnings[0]
    assert flagged_cycles(_trace(n, {}), []).velocity_rad_s == _trace(n, {}).velocity_rad_s
    too_many = {k: CYCLE_LOST for k in range(0, n, int(1 / MAX_LOST_SHARE) // 2)}
    with pytest.raises(IdentificationError, match="bus timing spoiled"):
        flagged_cycles(_trace(n, too_many), [])


def test_sim_drive_refuses_an_unknown_clock(channel):
    with pytest.raises(ValueError, match="clock"):
        SimulatedDrive(load_plant("rigid"), channel, interface="virtual", clock="wall")
