"""The session (commissioning.bus.DriveSession) against frames as a real drive answers them.

The peer (tests/support/scripted_drive.py) is written from CiA 301 (NMT, heartbeat, EMCY, SDO
expedited and segmented transfers), CiA 402 (the power state machine on the controlword) and
the frame layouts of docs/drive-interface.md, packed with struct: it shares no code with the
simulator (no canopen LocalNode, no EDS, no DBC), so a misunderstanding the simulator and the
session share cannot hide here. The frames are the standards'; the drive's frames of a candump
of the VM run are replayed to the session in tests/test_bus_candump_replay.py.
"""

from __future__ import annotations

import math
import struct
import time
import uuid

import can
import pytest

from commissioning.bus import DriveSession
from commissioning.errors import DriveFaultError, UsageError
from tests.support.cli import one_line_error
from tests.support.scripted_drive import ScriptedDrive


@pytest.fixture
def channel():
    return f"scripted-{uuid.uuid4().hex[:10]}"


@pytest.fixture
def peer(channel):
    with ScriptedDrive(channel) as drive:
        yield drive


@pytest.fixture
def session(channel, peer):
    bus = can.Bus(interface="virtual", channel=channel)
    s = DriveSession(bus, tpdo_timeout_s=1.0, sdo_timeout_s=1.0, profile="sim")  # the contract it plays
    try:
        yield s
    finally:
        s.close()
        bus.shutdown()


def test_connect_reads_the_drive_as_it_answers(session, peer):
    info = session.connect()
    # 0x1008 is longer than 4 bytes: a segmented upload, seven bytes a segment, toggled
    assert info.device_name == "Scripted CiA 402 servo, rev. B"
    assert info.identity == dict(vendor_id=0xABCD, product_code=0x402, revision=0x00020001,
                                 serial=12345678)
    assert info.nmt_state == "PRE-OPERATIONAL"  # from the heartbeat 0x701 = 0x7F
    assert info.state == "SWITCH ON DISABLED"
    assert info.sample_time_s == pytest.approx(1e-3)
    assert info.limits.torque_nm == pytest.approx(10.0)  # 1000 per mille of 10000 mNm
    assert info.limits.speed_rad_s == pytest.approx(3000 * 2 * math.pi / 60)
    assert info.limits.position_min_rad is None and info.limits.position_max_rad is None
    # connecting writes only the PDO set-up (CiA 301 communication and mapping objects)
    assert peer.sdo_writes and all(0x1400 <= i <= 0x1BFF for i, _, _ in peer.sdo_writes)


def test_the_session_maps_its_pdos_into_a_drive_shipped_otherwise(session, peer):
    """The peer ships event-driven TPDOs with another mapping; the session maps its own, every
    SYNC, by CiA 301's procedure (COB-ID not valid, count 0, entries, count, type, COB-ID)."""
    session.connect()
    entries = lambda index: [peer.value(index, sub) for sub in range(1, peer.value(index, 0, "<B") + 1)]
    assert entries(0x1600) == [0x60400010, 0x60600008, 0x20100020]  # RPDO1: cw, mode, fine torque
    assert entries(0x1A00) == [0x60410010, 0x60610008, 0x20110020]  # TPDO1
    assert entries(0x1A01) == [0x606C0020, 0x60640020]  # TPDO2: velocity, position
    assert peer.value(0x1800, 2, "<B") == peer.value(0x1801, 2, "<B") == 1  # every SYNC
    assert not peer.value(0x1800, 1) & 0x80000000 and peer.value(0x1800, 1) & 0x7FF == 0x181
    first = [(i, sub) for i, sub, _ in peer.sdo_writes if i in (0x1800, 0x1A00)][:3]
    assert first == [(0x1800, 1), (0x1A00, 0), (0x1A00, 1)]  # invalid first, then emptied


def test_position_limits_in_the_drives_units(session, peer):
    peer.objects[(0x607D, 1)] = struct.pack("<i", -5_000_000)  # 1e-5 rad
    peer.objects[(0x607D, 2)] = struct.pack("<i", 12_345_678)
    limits = session.connect().limits
    assert limits.position_min_rad == pytest.approx(-50.0)
    assert limits.position_max_rad == pytest.approx(123.45678)


def test_torque_cycles_as_the_drive_sees_them(session, peer):
    session.connect()
    axis = session.torque_axis()
    assert peer.nmt == "operational" and peer.state == "OPERATION ENABLED"
    # the enable went through the standard's transitions 2, 3, 4 by RPDO1 controlwords
    assert [cw for cw, _, _ in peer.rpdo1][-3:] == [0x06, 0x07, 0x0F]
    assert all(mode == 10 for _, mode, _ in peer.rpdo1)
    n0 = len(peer.rpdo1)
    samples = [axis.apply(0.25) for _ in range(20)]
    velocities = [s.velocity_rad_s for s in samples]
    # RPDO1: controlword enable operation, mode 10, 0x2010 = 0.25 Nm in uNm, once per cycle
    assert peer.rpdo1[n0:] == [(0x0F, 10, 250_000)] * 20
    # TPDO2 decoded in SI: the peer's speed rises 0.25 Nm * 2000 rad/s^2/Nm * 1 ms a cycle
    assert velocities == pytest.approx([0.5 * (k + 1) for k in range(20)], abs=1e-6)
    # TPDO2's position (1e-5 rad) integrated by the peer, in rad
    assert samples[-1].position_rad == pytest.approx(peer.position_rad, abs=1e-5)
    assert samples[-1].position_rad == pytest.approx(sum(0.5 * (k + 0.5) * 1e-3 for k in range(20)), abs=1e-4)
    session.safe_stop()
    assert peer.state == "SWITCH ON DISABLED"
    assert peer.torque_nm == 0.0
    assert peer.rpdo1[-1][2] == 0  # the last torque asked is zero
    assert (0x6040, 0, struct.pack("<H", 0)) in peer.sdo_writes  # and disable voltage by SDO


def test_tuning_written_as_real64_by_segmented_download(session, peer):
    session.connect()
    biquads = [(0.9, -1.7, 0.85, -1.7, 0.75)]
    session.write_tuning(0.031, 0.0125, biquads)
    assert peer.value(0x2100, 1, "<d") == 0.031 and peer.value(0x2100, 2, "<d") == 0.0125
    assert [peer.value(0x2101, s, "<d") for s in range(1, 6)] == list(biquads[0])
    assert [peer.value(0x2102, s, "<d") for s in range(1, 6)] == [1.0, 0.0, 0.0, 0.0, 0.0]
    # every REAL64 went as 8 bytes (two segments), and was read back the same way
    real64 = [w for w in peer.sdo_writes if 0x2100 <= w[0] <= 0x2104]
    assert real64 and all(len(raw) == 8 for _, _, raw in real64)
    assert session.read_tuning()["kp"] == 0.031


def test_an_object_the_drive_lacks_is_an_abort_not_a_hang(session, peer):
    del peer.objects[(0x1008, 0)]  # a drive without a device name
    del peer.objects[(0x1018, 4)]  # nor a serial number
    info = session.connect()
    assert info.device_name == ""
    assert "serial" not in info.identity and info.identity["vendor_id"] == 0xABCD


@pytest.mark.parametrize("byte3,name", [(1, "over-speed"), (2, "software position limit"),
                                        (3, "SYNC watchdog")])
def test_an_emcy_mid_experiment_stops_with_the_trip_named(session, peer, byte3, name):
    code = {1: 0x8400, 2: 0x8612, 3: 0x8130}[byte3]
    session.connect()
    axis = session.torque_axis()
    peer.trip(at_sync=peer.syncs + 5, emcy_code=code, byte3=byte3)
    with pytest.raises(DriveFaultError) as info:
        for _ in range(50):
            axis.apply(0.1)
    text = str(info.value)
    assert f"EMCY 0x{code:04X}" in text and f"{name} trip" in text, text
    assert info.value.emcy_code == code
    assert peer.state == "FAULT" and peer.torque_nm == 0.0
    with pytest.raises(UsageError):
        axis.apply(0.1)  # the axis is no longer enabled


def test_a_heartbeat_that_stops_mid_experiment(session, peer):
    session.connect()
    axis = session.torque_axis()
    axis.apply(0.0)
    peer.stop_heartbeat()
    with pytest.raises(Exception, match="heartbeat") as info:
        # bounded in time, not in cycles (5000 lockstep cycles can take less than the 0.5 s
        # after which the supervision fires): it must fire well within 3 s
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            axis.apply(0.0)
    assert "node 1" in str(info.value)
    assert peer.state == "SWITCH ON DISABLED"  # stopped by the session on the way out



def test_an_answer_shorter_than_the_eds_says_is_a_drive_fault_of_one_line(session, peer):
    """The drive holds 0x6076 in 16 bits where the EDS says UNSIGNED32: canopen's
    ObjectDictionaryError becomes the tool's drive fault, naming the object and both sizes."""
    from commissioning.bus.sdo import SdoSizeMismatchError

    peer.objects[(0x6076, 0)] = struct.pack("<H", 10000)
    with pytest.raises(SdoSizeMismatchError) as e:
        session.connect()
    assert isinstance(e.value, DriveFaultError) and e.value.exit_code == 6
    message = str(e.value)
    assert "\n" not in message
    assert message.startswith("node 1 answered 0x6076 (") and "with 2 bytes" in message
    assert "says UNSIGNED32 (4 bytes)" in message


def test_commission_exits_as_for_a_drive_fault_when_an_answer_does_not_fit_the_eds(channel, peer, tmp_path):
    from click.testing import CliRunner

    from commissioning.cli import main

    peer.objects[(0x6072, 0)] = b"\xe8"  # one byte of an UNSIGNED16
    r = CliRunner().invoke(main, ["run", "--interface", "virtual", "--channel", channel, "--profile", "sim",
                                  "--dry-run", "--motor-inertia", "2.8e-4", "--out", str(tmp_path / "out")])
    assert r.exit_code == 6, r.output
    errors = [line for line in r.output.splitlines() if line.startswith("commission: error:")]
    assert len(errors) == 1 and "answered 0x6072" in errors[0] and "UNSIGNED16 (2 bytes)" in errors[0], r.output
    assert "Traceback" not in r.output


def test_a_drive_whose_0x6502_names_no_cyclic_synchronous_torque_is_refused_before_it_moves(channel, peer, tmp_path):
    """CiA 402 0x6502: bit 7 CSP, bit 8 CSV, bit 9 CST. 0x65 (profile position and velocity,
    homing, interpolated position: an older drive) has none of the cyclic synchronous modes."""
    from click.testing import CliRunner

    from commissioning.cli import main

    peer.objects[(0x6502, 0)] = struct.pack("<I", 0x65)
    r = CliRunner().invoke(main, ["run", "--interface", "virtual", "--channel", channel, "--profile", "sim",
                                  "--dry-run", "--motor-inertia", "2.8e-4", "--out", str(tmp_path / "out")])
    assert one_line_error(r, 2) == ("commission: error: 0x6502 = 0x00000065: the drive names no cyclic synchronous "
                                    "torque (bit 9), the mode the experiment runs in; it cannot be commissioned "
                                    "with this tool")
    controlwords = [struct.unpack("<H", v)[0] for i, _, v in peer.sdo_writes if i == 0x6040]
    assert all(cw & 0x0F != 0x0F for cw in controlwords), controlwords  # at most "disable voltage"
    assert all(cw & 0x0F != 0x0F for cw, _mode, _torque in peer.rpdo1)  # never enabled
