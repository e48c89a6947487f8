"""The bus bridge against the simulated drive over python-can's virtual bus (no mocks).

Each test has its own virtual channel; the drive is ``sim.drive.SimulatedDrive``; what the
drive holds afterwards is read by a separate SDO client on its own bus object.
"""

from __future__ import annotations

import itertools
import math
import re
import struct
import subprocess
import sys

import can
import canopen
import cantools
import numpy as np
import pytest

from commissioning.axis import Axis
from commissioning.bus import DriveInfo, DriveLimits, DriveSession, State, open_bus
from commissioning.errors import (
    BusError,
    CommunicationTimeoutError,
    DriveFaultError,
    DriveNotFoundError,
    ParameterWriteError,
    UsageError,
)
from dbc import DBC_PATH
from sim import EDS_PATH
from sim.drive import SimulatedDrive
from sim.plant import load_plant

_channels = itertools.count()
ABORT_VALUE_RANGE = 0x06090030
PASS_THROUGH = (1.0, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture
def channel(request):
    return f"test_bus_{request.node.name}_{next(_channels)}"


@pytest.fixture
def drive(channel, tmp_path):
    d = SimulatedDrive(load_plant("rigid"), channel, interface="virtual", seed=3,
                       store_path=tmp_path / "store.json")
    yield d
    d.close()


@pytest.fixture
def bus(channel, drive):
    b = open_bus(interface="virtual", channel=channel)
    yield b
    b.shutdown()


@pytest.fixture
def session(bus):
    with DriveSession(bus, node_id=1) as s:
        yield s


class SdoClient:
    """A separate master (own bus object, own canopen Network) that only reads by SDO."""

    def __init__(self, channel: str, node_id: int = 1):
        self.network = canopen.Network(can.Bus(interface="virtual", channel=channel))
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect()
        self.node = canopen.RemoteNode(node_id, str(EDS_PATH))
        self.network.add_node(self.node)

    def read(self, index: int, sub: int | None = None):
        # Both masters use the default SDO channel (0x601/0x581): this client's queue also gets
        # the answers to the session's requests, some still in flight in its Notifier thread.
        # canopen then sees an unexpected answer (or an abort meant for the session); ask again.
        for attempt in range(5):
            try:
                return (self.node.sdo[index] if sub is None else self.node.sdo[index][sub]).raw
            except (canopen.sdo.SdoCommunicationError, canopen.sdo.SdoAbortedError):
                if attempt == 4:
                    raise

    def write(self, index: int, sub: int, value: int) -> None:
        """Write, then read until two reads agree on ``value``: a write may be confirmed by an
        answer to the session's traffic (canopen checks only the command byte) and be taken for
        done before the drive has it; written again if the drive does not hold it."""
        for _ in range(5):
            try:
                self.node.sdo[index][sub].raw = value
            except (canopen.sdo.SdoCommunicationError, canopen.sdo.SdoAbortedError):
                continue
            if _settled(self, index, sub) == value:
                return
        raise AssertionError(f"0x{index:04X}:{sub} = {value} was not taken by the drive")

    def close(self):
        self.network.disconnect()


@pytest.fixture
def sdo(channel, drive):
    c = SdoClient(channel)
    yield c
    c.close()


def assert_safe(sdo: SdoClient) -> None:
    """Disabled (not OPERATION ENABLED: SWITCH ON DISABLED or FAULT) and zero torque commanded."""
    sw = sdo.read(0x6041)
    assert sw & 0x6F != 0x27
    assert sw & 0x4F in (0x40, 0x08), hex(sw)
    assert sdo.read(0x2010) == 0
    assert sdo.read(0x6071) == 0


# ---------------------------------------------------------------------- connect
def test_connect_identity_limits(session, drive):
    info = session.connect()
    assert isinstance(info, DriveInfo)
    assert info.identity == {"vendor_id": 3247, "product_code": 1026, "revision": 65536, "serial": 1}
    assert info.device_name == "sim-drive"
    assert info.nmt_state == "PRE-OPERATIONAL"
    assert info.state == State.SWITCH_ON_DISABLED.value
    pmin, pmax = drive.value(0x607D, 1), drive.value(0x607D, 2)
    assert info.limits == DriveLimits(
        torque_nm=drive.value(0x6072) / 1000 * drive.value(0x6076) * 1e-3,
        speed_rad_s=drive.value(0x6080) * 2 * math.pi / 60,
        position_min_rad=pmin * 1e-5 if pmin < pmax else None,
        position_max_rad=pmax * 1e-5 if pmin < pmax else None,
        untrusted={} if pmin < pmax else {"position_rad": f"0x607D is off (min {pmin} >= max {pmax})"})
    assert info.limits.torque_nm == pytest.approx(10.0)
    assert info.profile == "sim"  # chosen by the identity 0x1018
    assert info.resolutions == {"torque_nm": 1e-6, "velocity_rad_s": 1e-6, "position_rad": 1e-5}
    assert info.sample_time_s == pytest.approx(1e-3)
    assert session.pacing == "lockstep"  # default on the virtual bus


def test_connect_reports_software_position_limits(session, sdo):
    session.connect()  # the object dictionary is the profile's, chosen on connecting
    session.node.sdo[0x607D][1].raw = -5_000_000
    session.node.sdo[0x607D][2].raw = 7_000_000
    limits = session.connect().limits
    assert limits.position_min_rad == pytest.approx(-50.0)
    assert limits.position_max_rad == pytest.approx(70.0)


def test_no_drive_at_node_id(bus):
    with DriveSession(bus, node_id=9, sdo_timeout_s=0.05) as s:
        with pytest.raises(DriveNotFoundError, match="node 9"):
            s.connect(timeout_s=0.1)


def test_open_bus_wraps_errors():
    with pytest.raises(BusError, match="cannot open the CAN bus"):
        open_bus(interface="no-such-interface", channel="x")


def test_bad_arguments(bus):
    with pytest.raises(UsageError):
        DriveSession(bus, node_id=0)
    with pytest.raises(UsageError):
        DriveSession(bus, pacing="fast")
    with pytest.raises(UsageError):
        DriveSession(bus, tpdo_timeout_s=0)


def test_one_notifier_per_bus(bus):
    with DriveSession(bus), pytest.raises(BusError, match="cannot listen"):
        DriveSession(bus)


# ---------------------------------------------------------------------- sample time
def test_set_sample_time(session, sdo):
    session.connect()
    session.set_sample_time(500e-6)
    assert sdo.read(0x1006) == 500
    assert session.sample_time_s == pytest.approx(5e-4)
    with pytest.raises(UsageError, match=r"refuses a sample time of 0.3 ms .*0x06090030"):
        session.set_sample_time(300e-6)
    with pytest.raises(UsageError, match="whole number of microseconds"):
        session.set_sample_time(1.0000005e-3)
    assert sdo.read(0x1006) == 500


# ---------------------------------------------------------------------- torque axis
def test_torque_axis_one_tpdo_pair_per_cycle(session, drive, sdo):
    session.connect()
    axis = session.torque_axis()
    assert isinstance(axis, Axis)
    assert session.read_state() is State.OPERATION_ENABLED
    before = dict(session.stats)
    n = 400
    samples = [axis.apply(1.0 if k < n // 2 else -1.0) for k in range(n)]
    stats = {k: session.stats[k] - before[k] for k in before}
    assert stats == {"sync": n, "tpdo1": n, "tpdo2": n, "unexpected_tpdo": 0, "bad_tpdo": 0}
    assert drive.cycles >= n
    assert len(axis.trace) == n
    assert max(s.velocity_rad_s for s in samples) > 1.0  # 1 Nm beats the rigid plant's friction
    assert samples[-1].time_s == pytest.approx(n * 1e-3)
    # the drive got exactly the fine torque asked (µNm), by PDO
    assert drive.value(0x2010) == -1_000_000
    axis.safe_stop()
    axis.safe_stop()  # twice is fine
    assert_safe(sdo)


def test_torque_axis_measurement_matches_drive(session, drive):
    session.connect()
    axis = session.torque_axis()
    s = axis.apply(2.0)
    assert s.velocity_rad_s == drive.value(0x606C) * 1e-6
    assert s.position_rad == drive.value(0x6064) * 1e-5
    session.safe_stop()


def test_enable_from_fault(session, drive, sdo):
    session.connect()
    drive.fault(0x8400, 1)
    assert session.read_state() is State.FAULT
    session.torque_axis()  # fault reset, then up to OPERATION ENABLED
    assert session.read_state() is State.OPERATION_ENABLED
    session.safe_stop()
    assert_safe(sdo)


def test_realtime_pacing_runs(bus, drive):
    with DriveSession(bus, pacing="realtime", periodic_sync=False) as s:
        s.connect()
        axis = s.torque_axis()
        for _ in range(20):
            axis.apply(0.0)
        assert s.stats["tpdo2"] == s.stats["sync"]


def test_close_stops_an_enabled_drive(bus, sdo):
    with DriveSession(bus) as s:
        s.connect()
        s.torque_axis().apply(0.5)
    assert_safe(sdo)


# ---------------------------------------------------------------------- failures mid-run
def test_tpdo_timeout_when_drive_stops(session, drive):
    session.connect()
    axis = session.torque_axis()
    for _ in range(50):
        axis.apply(0.5)
    drive.close()  # the drive dies mid-run
    session.lockstep_min_timeout_s = 0.1  # a test may shrink it (default 1 s against host stalls)
    with pytest.raises(CommunicationTimeoutError, match="TPDO1 and TPDO2 of node 1 missing 100 ms") as err:
        for _ in range(10):
            axis.apply(0.5)
    assert len(axis.trace) == 50  # the samples so far are kept
    assert "did not confirm the safe stop" in str(err.value)
    axis.safe_stop()  # never raises on a silent drive


def test_emcy_fault_mid_run(session, drive, sdo):
    session.connect()
    axis = session.torque_axis()
    for _ in range(20):
        axis.apply(0.2)
    drive.fault(0x8612, 2)
    with pytest.raises(DriveFaultError) as err:
        for _ in range(10):
            axis.apply(0.2)
    assert err.value.emcy_code == 0x8612
    assert "software position limit" in str(err.value)
    assert "the drive was stopped (zero torque, disabled)" in str(err.value)
    assert len(axis.trace) >= 20
    assert_safe(sdo)


def test_over_speed_trip_of_the_drive(session, sdo):
    session.connect()
    session.node.sdo[0x6080].raw = 10  # rpm: about 1 rad/s
    axis = session.torque_axis()
    with pytest.raises(DriveFaultError) as err:
        for _ in range(5000):
            axis.apply(3.0)
    assert err.value.emcy_code == 0x8400
    assert "over-speed" in str(err.value)
    assert sdo.read(0x603F) == 0x8400
    assert_safe(sdo)


def test_bus_closed_under_us(session, bus):
    session.connect()
    axis = session.torque_axis()
    axis.apply(0.0)
    bus.shutdown()
    with pytest.raises((BusError, CommunicationTimeoutError)):
        axis.apply(0.0)
    session.safe_stop()  # logs, does not raise


# ---------------------------------------------------------------------- tuning
BIQUADS = [(0.9, -1.7, 0.85, -1.7, 0.75), (1.1, -1.6, 0.7, -1.6, 0.7)]


def test_write_read_back_store(session, drive, sdo, channel, tmp_path):
    session.connect()
    before = session.read_tuning()
    previous = session.write_tuning(0.031, 0.0125, BIQUADS)  # what the drive held: to write back
    expected = [tuple(b) for b in BIQUADS] + [PASS_THROUGH] * 2
    assert session.read_tuning() == {"kp": 0.031, "ti": 0.0125, "biquads": expected}
    session.restore_tuning(previous)
    assert session.read_tuning() == before
    assert session.write_tuning(0.031, 0.0125, BIQUADS) == previous
    assert sdo.read(0x2100, 1) == 0.031
    assert sdo.read(0x2100, 2) == 0.0125
    assert [tuple(sdo.read(i, s) for s in range(1, 6)) for i in range(0x2101, 0x2105)] == expected
    assert not (tmp_path / "store.json").exists()  # written, not stored: that waits for the check
    session.store_tuning(previous)
    assert (tmp_path / "store.json").exists()
    # a restarted drive comes back tuned (it read what 0x1010 stored)
    drive.close()
    with SimulatedDrive(load_plant("rigid"), channel + "_2", interface="virtual",
                        store_path=tmp_path / "store.json") as again:
        assert again.value(0x2100, 1) == 0.031
        assert again.value(0x2102, 4) == -1.6


def test_rewrite_from_any_stable_biquad_to_any_other(session):
    """The write order never passes through an unstable denominator (the drive checks each write)."""
    session.connect()
    session.write_tuning(0.02, 0.01, [(1.0, 0.0, 0.0, -1.9, 0.95)])
    session.write_tuning(0.02, 0.01, [(1.0, 0.0, 0.0, 0.0, -0.9)])
    session.write_tuning(0.02, 0.01, [(1.0, 0.0, 0.0, 1.9, 0.95)])
    assert session.read_tuning()["biquads"][0] == (1.0, 0.0, 0.0, 1.9, 0.95)


def test_invalid_biquad_aborts_and_rolls_back(session, sdo):
    session.connect()
    session.write_tuning(0.02, 0.01, BIQUADS[:1])
    with pytest.raises(ParameterWriteError) as err:
        session.write_tuning(0.05, 0.02, [BIQUADS[0], (1.0, 0.0, 0.0, -2.5, 1.2)])  # unstable
    assert err.value.abort_code == ABORT_VALUE_RANGE
    assert "0x2102" in str(err.value) and "written back" in str(err.value)
    assert session.read_tuning()["kp"] == 0.02  # nothing of the failed set stays
    assert sdo.read(0x2102, 4) == 0.0


@pytest.mark.parametrize("kp,ti", [(-1.0, 0.01), (float("nan"), 0.01), (0.01, float("inf"))])
def test_invalid_gains_are_refused_before_anything_is_written(session, sdo, kp, ti):
    session.connect()
    with pytest.raises(UsageError, match="finite and >= 0"):
        session.write_tuning(kp, ti, [])
    assert (sdo.read(0x2100, 1), sdo.read(0x2100, 2)) == (0.0, 0.0)


def test_malformed_tuning_is_usage_error(session, sdo):
    session.connect()
    with pytest.raises(UsageError):
        session.write_tuning(0.01, 0.01, [(1.0, 0.0)])
    with pytest.raises(UsageError):
        session.write_tuning(0.01, 0.01, [PASS_THROUGH] * 5)
    assert sdo.read(0x2100, 1) == 0.0


# ---------------------------------------------------------------------- velocity step
def test_velocity_step(session, sdo):
    session.connect()
    session.write_tuning(0.02, 0.02, [])
    rec = session.velocity_step(20.0, 0.3, 1e-3, hold_s=0.02)
    n = len(rec["time_s"])
    assert n == 620  # hold, step, and as long again back at zero
    assert set(rec) == {"time_s", "velocity_rad_s", "torque_nm", "setpoint_rad_s", "position_rad"}
    assert all(len(v) == n for v in rec.values())
    assert np.all(rec["setpoint_rad_s"][:20] == 0) and np.all(rec["setpoint_rad_s"][20:320] == 20.0)
    assert np.all(rec["setpoint_rad_s"][320:] == 0)
    assert rec["time_s"][0] == pytest.approx(1e-3)
    assert abs(np.mean(rec["velocity_rad_s"][270:320]) - 20.0) < 2.0  # the drive's PI got there
    assert abs(np.mean(rec["velocity_rad_s"][-50:])) < 2.0  # and brought the axis back to rest
    travel = rec["position_rad"][-1] - rec["position_rad"][0]
    assert 0.5 * 20.0 * 0.3 < travel < 1.5 * 20.0 * 0.3
    assert np.max(np.abs(rec["torque_nm"])) > 0
    assert_safe(sdo)


def _settled(sdo: SdoClient, index: int, sub: int | None = None):
    """A read the session's own traffic cannot have answered: both masters share the default SDO
    channel, so an answer to the session still in flight may land in this client's queue; two
    reads that agree are the drive's."""
    last = sdo.read(index, sub)
    for _ in range(5):
        again = sdo.read(index, sub)
        if again == last:
            return again
        last = again
    return last


def test_limit_torque_for_the_session(session, sdo):
    """0x6072 lowered to the operator's limit (whole per mille, rounded down), never raised,
    written back by restore_limits and by close."""
    session.connect()
    assert _settled(sdo, 0x6072) == 1000
    assert session.limit_torque(20.0) == pytest.approx(10.0)  # never above the drive's own
    assert _settled(sdo, 0x6072) == 1000
    assert session.limit_torque(4.2567) == pytest.approx(4.25)  # 0.1 % of the rated 10 Nm
    assert _settled(sdo, 0x6072) == 425
    assert session.limit_torque(3.0) == pytest.approx(3.0)
    assert _settled(sdo, 0x6072) == 300
    # the drive's loop clips there: a large step asks for more than 3 Nm
    session.write_tuning(0.5, 0.0, [])
    rec = session.velocity_step(50.0, 0.05, 1e-3)
    assert np.max(np.abs(rec["torque_nm"])) <= 3.0 + 1e-9
    assert np.max(np.abs(rec["torque_nm"])) > 2.9
    session.restore_limits()
    assert _settled(sdo, 0x6072) == 1000  # its own value, not the first lowered one
    session.limit_torque(5.0)
    session.close()
    assert _settled(sdo, 0x6072) == 1000


def test_limit_travel_for_the_session(session, drive, sdo):
    """0x607D set around the position now, the travel either way, inside the drive's own window;
    written back by restore_limits and by close; the drive trips outside it."""
    session.connect()
    here = _settled(sdo, 0x6064)
    assert session.limit_travel(2.0) == pytest.approx(((here - 200000) * 1e-5, (here + 200000) * 1e-5))
    assert (_settled(sdo, 0x607D, 1), _settled(sdo, 0x607D, 2)) == (here - 200000, here + 200000)
    session.restore_limits()
    assert (_settled(sdo, 0x607D, 1), _settled(sdo, 0x607D, 2)) == (0, 0)  # off again, as it was
    sdo.write(0x607D, 1, here - 50000)
    sdo.write(0x607D, 2, here + 300000)
    session.limit_travel(2.0)  # never wider than the drive's own
    assert (_settled(sdo, 0x607D, 1), _settled(sdo, 0x607D, 2)) == (here - 50000, here + 200000)
    axis = session.torque_axis()  # pushed past 0.5 rad the wrong way, the drive itself trips
    with pytest.raises(DriveFaultError, match="8612|position"):
        for _ in range(2000):
            axis.apply(-0.5)
    session.close()
    assert (_settled(sdo, 0x607D, 1), _settled(sdo, 0x607D, 2)) == (here - 50000, here + 300000)


# ---------------------------------------------------------------------- log, DCF
def test_bus_log_decodes_with_cantools(bus, tmp_path):
    log = tmp_path / "bus.log"
    with DriveSession(bus, log_file=log) as s:
        s.connect()
        axis = s.torque_axis()
        for _ in range(30):
            axis.apply(0.3)
        s.safe_stop()
    text = log.read_text().splitlines()
    assert any(line.endswith(" T") for line in text) and any(line.endswith(" R") for line in text)
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
                             stdin=log.open(), capture_output=True, text=True, timeout=120, check=False)
    assert decoded.returncode == 0, decoded.stderr
    seen = set(re.findall(r"^(\w+)\($", decoded.stdout, re.MULTILINE))  # cantools: "<frame> ::\nNAME("
    assert {"SYNC", "RPDO1", "RPDO2", "TPDO1", "TPDO2", "Heartbeat"} <= seen
    # every cycle is in the log: our SYNCs and the drive's TPDO pairs
    ids = [int(line.split()[2].split("#")[0], 16) for line in text]
    assert ids.count(0x080) == s.stats["sync"]
    assert ids.count(0x181) == ids.count(0x281) == s.stats["tpdo1"]


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_bus_log_other_formats(bus, tmp_path, suffix):
    log = tmp_path / f"bus{suffix}"
    with DriveSession(bus, log_file=log) as s:
        s.connect()
        s.torque_axis().apply(0.0)
    frames = list(can.LogReader(str(log)))
    assert {0x080, 0x181, 0x201, 0x281} <= {f.arbitration_id for f in frames}


def test_export_dcf(session, tmp_path):
    session.connect()
    session.write_tuning(0.031, 0.0125, BIQUADS)
    rows = session.export_dcf(tmp_path / "drive.dcf")
    od = canopen.import_od(str(tmp_path / "drive.dcf"), 1)
    assert od[0x2100][1].value == 0.031
    assert od[0x2102][4].value == -1.6
    assert od[0x1008].value == "sim-drive"
    assert {"index": 0x2100, "subindex": 1, "name": "Velocity loop.Kp", "value": 0.031} in rows


def test_pdo_frames_are_the_dbc_frames(session):
    """The frames the tool maps for the sim profile are those of the simulator's dbc/drive.dbc."""
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    session.connect()
    session.cyclic.set_command(0x000F, 10, -1234567)
    decoded = db.get_message_by_frame_id(0x201).decode(bytes(session.cyclic.rpdo1.data))
    assert decoded["Controlword"] == 0x000F
    assert decoded["TorqueSetpointFine"] == pytest.approx(-1.234567)
    assert struct.unpack("<Hbi", bytes(session.cyclic.rpdo1.data)) == (0x000F, 10, -1234567)


def test_heartbeat_lost_mid_run(channel, drive, sdo):
    """TPDOs still flow, the heartbeat stops (a master-side FaultyBus drops 0x701 from then on)."""
    from tests.support.faultybus import FaultyBus, Trigger

    with FaultyBus(channel, silent_ids={0x701},
                   silent_at=Trigger(after_frames=100, frame_id=0x080)) as faulty:
        with DriveSession(faulty) as s:
            s.connect()
            s.heartbeat_timeout_min_s = 0.2
            axis = s.torque_axis()
            with pytest.raises(DriveNotFoundError, match="heartbeat of node 1 lost"):
                for _ in range(10_000_000):  # ends by the heartbeat timeout (wall clock), not a count
                    axis.apply(0.0)
            assert len(axis.trace) >= 100
    assert_safe(sdo)


def test_no_tuning_write_while_enabled(session, sdo):
    session.connect()
    session.torque_axis().apply(0.0)
    with pytest.raises(UsageError, match="safe_stop"):
        session.write_tuning(0.05, 0.01, [])
    session.safe_stop()
    assert sdo.read(0x2100, 1) == 0.0


def test_pacing_default_sees_through_a_wrapper(channel, drive):
    from tests.support.faultybus import FaultyBus

    with FaultyBus(channel) as faulty, DriveSession(faulty) as s:
        assert s.pacing == "lockstep"
