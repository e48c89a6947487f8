"""Real time as a real drive sees it: the simulated drive on its own clock, the master's timing
figures, the late and lost cycles flagged in the trace and accounted for by the analysis."""

from __future__ import annotations

import contextlib
import itertools
import time

import pytest

from commissioning.axis import CYCLE_LATE, CYCLE_LOST, AxisSample, Trace
from commissioning.bus import DriveSession, open_bus
from commissioning.bus.cia402 import Command, Mode
from commissioning.errors import IdentificationError
from commissioning.method.trace_flags import MAX_LOST_SHARE, flagged_cycles
from sim.cia402 import DeviceState
from sim.drive import SimulatedDrive
from sim.plant import load_plant

_channels = itertools.count()


@pytest.fixture
def channel(request):
    return f"test_rt_{request.node.name}_{next(_channels)}"


def _drive(channel, **kw):
    return SimulatedDrive(load_plant("rigid"), channel, interface="virtual", seed=3, clock="realtime", **kw)


@contextlib.contextmanager
def _connected(channel, periodic_sync=False, **drive_kw):
    """A simulated drive on its own clock and a realtime session connected to it over a virtual
    bus: yields (drive, session, torque axis)."""
    with _drive(channel, **drive_kw) as drive:
        bus = open_bus(interface="virtual", channel=channel)
        try:
            with DriveSession(bus, pacing="realtime", periodic_sync=periodic_sync) as s:
                s.connect()
                yield drive, s, s.torque_axis()
        finally:
            bus.shutdown()


def _wait_tpdo(cyclic, timeout_s=0.5):
    assert cyclic._rx_done.acquire(True, timeout_s), "no TPDO"


def test_own_clock_ticks_without_sync_and_the_watchdog_counts_syncs(channel):
    """The drive's physics run on its timer; no SYNC for longer than the watchdog faults it
    although it keeps ticking (EMCY 0x8130, zero torque)."""
    with _connected(channel, sync_watchdog_s=0.3) as (drive, _, axis):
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


def test_a_late_rpdo_holds_the_old_torque_another_cycle(channel):
    """An RPDO sent after its SYNC takes effect one SYNC later; the TPDO reports the torque held."""
    with _connected(channel, sync_watchdog_s=None) as (drive, s, axis):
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


@pytest.mark.parametrize("periodic_sync", [False, True])
def test_realtime_records_timing_and_flags_late_syncs(channel, periodic_sync):
    """Against the drive on its own clock: the SYNC dates and counters are recorded; the trace
    flags as late exactly the cycles whose SYNC was late (the drive ticked once more with the old
    torque, unrecorded) or whose RPDO missed its SYNC (recorded: the torque the drive held)."""
    with _connected(channel, periodic_sync, sync_watchdog_s=None) as (_, s, axis):
        commands = [0.2 * (k % 7) for k in range(300)]
        late, held, rows = [], [], []
        for k, tau in enumerate(commands):
            if k == 150:
                time.sleep(0.005)  # the master stalls: this SYNC goes out late
            axis.apply(tau)
            late.append(s.cyclic.sync_late or s.cyclic.rpdo_late)
            held.append(s.cyclic.rpdo_late)
            rows.append(len(axis.trace))  # this command's row is the last
        timing = s.timing
    t = axis.trace
    assert timing["pacing"] == "realtime" and timing["cycles"] >= 300
    assert set(timing["sync_period_ms"]) == {"p50", "p99", "max"}
    assert timing["sync_period_ms"]["p50"] >= 0.9  # never faster than the grid
    assert timing["sync_period_ms"]["max"] >= 5.0  # the stall
    assert late[150]
    assert len(t) == rows[-1] >= 300
    flags = t.cycle_flags()
    previous = 0.0  # the axis is enabled at zero torque
    for k, tau in enumerate(commands):
        first, own = rows[k - 1] if k else 0, rows[k] - 1
        # SYNCs the drive answered unseen (the periodic SYNC ran on through a stall): a row each,
        # holding the old torque or, from the SYNC the RPDO belonged to, this one; late with the
        # measurement the drive sent when it came while we were not waiting, else a hole
        for r in range(first, own):
            assert flags[r] in (CYCLE_LATE, CYCLE_LOST) and t.torque_nm[r] in (previous, tau)
        if periodic_sync and k == 150:
            # the 5 ms stall: rows for the SYNCs it missed, the time axis whole, and their sets
            # (which came while the master slept) used: measurements between their neighbours'
            assert own > first
            assert all(flags[r] == CYCLE_LATE for r in range(first, own))
            pos = t.position_rad[first - 1:own + 1]
            assert pos == sorted(pos)  # the torques are >= 0: the axis never runs back
        if flags[own] != CYCLE_LOST:
            assert (flags[own] == CYCLE_LATE) == late[k]
            assert t.torque_nm[own] == (previous if held[k] else tau)
        previous = t.torque_nm[own]
    assert t.time_s == pytest.approx([(r + 1) * 1e-3 for r in range(len(t))])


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


def test_a_sync_the_drive_gets_round_to_late_runs_its_cycle_at_its_date(channel):
    """The simulated drive's own lateness (its process busy: here its lock held 20 ms) is not
    the bus's: the SYNC's cycle runs by the SYNC's date and its TPDOs carry that date, as a real
    drive's would, although they went out 20 ms later."""
    import can

    with _connected(channel, sync_watchdog_s=None) as (drive, s, axis):
        for _ in range(5):
            axis.apply(0.5)
        cyclic = s.cyclic
        s.cyclic.unsubscribe(s.network)  # read the TPDOs ourselves, with their stamps
        late = can.Bus(interface="virtual", channel=channel)
        try:
            before = drive.cycles
            with drive._lock:  # the drive's process is busy when the SYNC comes
                sent = time.time()
                late.send(cyclic.sync)
                time.sleep(0.02)
            tpdo = None
            while tpdo is None or tpdo.arbitration_id not in {c.cob_id for c in s.pd.tpdos}:
                tpdo = late.recv(0.5)
                assert tpdo is not None, "no TPDO"
            got = time.time()
        finally:
            late.shutdown()
            s.cyclic.subscribe(s.network)
        assert got - sent >= 0.02
        assert 0 <= tpdo.timestamp - sent < 0.5e-3  # dated by the drive's timer: 0.1 Ts on
        assert drive.cycles - before == 1  # no cycle of its own: the SYNC was on time


def _until(date_s: float) -> None:
    while time.perf_counter() < date_s:
        pass


def test_a_sync_more_than_half_a_cycle_late_lets_the_drive_run_a_cycle_without_it(channel):
    """By the SYNC's date: late by more than half a cycle, the drive ran that cycle on its own
    (the old command, no TPDO) before the SYNC's; a little late, it did not."""
    with _connected(channel, sync_watchdog_s=None) as (drive, s, axis):
        for _ in range(5):
            axis.apply(0.5)
        cyclic = s.cyclic
        ticks = drive.clock.ticks
        free = drive.clock.free_ticks
        _until(cyclic._next_sync + 0.3e-3)  # the master 0.3 of a cycle late: within the window
        axis.apply(0.5)
        assert not cyclic.sync_late and drive.clock.free_ticks == free
        for _ in range(3):
            axis.apply(0.5)
        assert drive.clock.free_ticks == free and drive.clock.ticks == ticks + 4
        _until(cyclic._next_sync + 0.8e-3)  # 0.8 of a cycle late: the drive ran one without it
        axis.apply(0.5)
        assert cyclic.sync_late and axis.trace.cycle_flags()[-1] == CYCLE_LATE
        assert drive.clock.free_ticks == free + 1
        assert drive.clock.ticks == ticks + 6


def test_the_cycle_threads_run_at_real_time_priority_and_the_collector_waits(channel):
    """While the realtime grid runs the process's threads are at SCHED_FIFO (where the process
    may) and the garbage collector is paused; the safe stop puts both back, and result.json's
    timing says what the cycle ran at."""
    import gc
    import os
    import threading

    from commissioning.bus.timing import REALTIME_PRIORITY

    me = threading.get_native_id()
    policy = os.sched_getscheduler(me)
    assert policy != os.SCHED_FIFO and gc.isenabled()
    with _connected(channel, True, sync_watchdog_s=None) as (_, s, axis):
        for _ in range(20):
            axis.apply(0.1)
        state = s.cyclic.priority.state
        assert not gc.isenabled()
        if state.startswith("SCHED_FIFO"):
            assert os.sched_getscheduler(me) == os.SCHED_FIFO
            assert os.sched_getparam(me).sched_priority == REALTIME_PRIORITY
            sync_thread = s.cyclic._sync_task.thread
            assert os.sched_getscheduler(sync_thread.native_id) == os.SCHED_FIFO
        else:  # not permitted here: said so, nothing changed
            assert state.startswith("normal (") and os.sched_getscheduler(me) == policy
        s.safe_stop()
        assert os.sched_getscheduler(me) == policy and gc.isenabled()
        assert s.timing["priority"] == state


def test_the_real_time_priority_can_be_turned_off_and_a_bad_value_is_refused(channel, monkeypatch):
    """COMMISSION_REALTIME_PRIORITY=off (an emulated machine, where SCHED_FIFO starves the rest)
    leaves the cycle's threads at their policy, and result.json's timing says why; a value that
    is neither off nor 1-99 is a usage error before anything is sent."""
    import os
    import threading

    from commissioning.bus.timing import PRIORITY_ENV
    from commissioning.errors import UsageError

    me = threading.get_native_id()
    policy = os.sched_getscheduler(me)
    monkeypatch.setenv(PRIORITY_ENV, "off")
    with _connected(channel, True, sync_watchdog_s=None) as (_, s, axis):
        for _ in range(20):
            axis.apply(0.1)
            assert os.sched_getscheduler(me) == policy
        s.safe_stop()
        assert s.timing["priority"] == f"normal ({PRIORITY_ENV}=off)"
    monkeypatch.setenv(PRIORITY_ENV, "high")
    with pytest.raises(UsageError, match=f"{PRIORITY_ENV}='high': give off or a SCHED_FIFO priority 1-99"):
        SimulatedDrive(load_plant("rigid"), channel, interface="virtual")


def test_a_cycle_the_master_does_not_keep_is_refused_early_and_the_drive_left_disabled(channel):
    """More than half of the first cycles late (each SYNC 0.8 of a cycle after its date, as an
    overloaded master sends it): the session stops after HOPELESS_AFTER_CYCLES cycles with the
    timing refusal (exit 8) naming the counts, rather than record an experiment the
    identification refuses at its end; the drive is at zero torque and disabled. Cycles a little
    late (0.3 of a cycle) are not flagged and do not stop it."""
    from commissioning.bus.cyclic import HOPELESS_AFTER_CYCLES

    with _connected(channel, sync_watchdog_s=None) as (drive, s, axis):
        cyclic = s.cyclic
        for _ in range(HOPELESS_AFTER_CYCLES + 10):
            _until(cyclic._next_sync + 0.3e-3)
            axis.apply(0.1)
        assert cyclic.flagged < HOPELESS_AFTER_CYCLES // 10
        judged = cyclic.judged
        with pytest.raises(IdentificationError) as err:
            for _ in range(2 * HOPELESS_AFTER_CYCLES):
                _until(cyclic._next_sync + 0.8e-3)
                axis.apply(0.1)
        assert cyclic.judged - judged > HOPELESS_AFTER_CYCLES // 2  # not before half were late
        assert cyclic.flagged > cyclic.judged / 2
        assert err.value.exit_code == 8
        assert f"{cyclic.flagged} of the first {cyclic.judged} cycles late or lost" in str(err.value)
        assert "the bus timing does not keep the cycle of 1 ms" in str(err.value)
        time.sleep(0.05)
        assert drive.state is not DeviceState.OPERATION_ENABLED and drive.torque_demand_nm == 0.0
