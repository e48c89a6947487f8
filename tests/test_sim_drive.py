"""The simulated drive over python-can's virtual bus, from a master's side (no mocks).

A lockstep master (RPDOs, SYNC, wait for TPDO1 and TPDO2) built from python-can and the DBC;
SDO and NMT with canopen's master classes. Results are compared with the plant's physics and
the velocity loop stepped directly with the same seed: the bus must not change a bit.
"""

from __future__ import annotations

import itertools
import math
import signal as os_signal
import subprocess
import sys
import time

import can
import canopen
import cantools
import numpy as np
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError
from scipy import signal

from dbc import DBC_PATH
from sim import EDS_PATH
from sim.cia402 import DeviceState
from sim.drive import SimulatedDrive
from sim.loop import BiquadFilter, VelocityLoop, simulate_loop
from sim.physics import PlantSimulator
from sim.plant import load_plant

DB = cantools.database.load_file(DBC_PATH, strict=True)
RECV_TIMEOUT_S = 2.0  # only bounds a wait for a frame that must come; never asserted on
SILENCE_S = 0.05  # how long "no frame came" is watched for
SDO_TIMEOUT_S = 3.0  # canopen's 0.3 s is short on a shared, loaded machine; bounds a wait only
_channels = itertools.count()
SW_FAULT = (0x4F, 0x08)
SW_ENABLED = (0x6F, 0x27)


def is_state(word: int, pattern: tuple[int, int]) -> bool:
    return word & pattern[0] == pattern[1]


class Master:
    """A minimal lockstep master for node ``node_id`` on its own virtual bus."""

    def __init__(self, channel: str, node_id: int = 1):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.off = node_id - 1
        self.other: list[can.Message] = []  # frames that were not TPDOs (EMCY, heartbeat)

    def send(self, name: str, **signals) -> None:
        msg = DB.get_message_by_name(name)
        self.bus.send(can.Message(arbitration_id=msg.frame_id + self.off,
                                  data=msg.encode(signals), is_extended_id=False))

    def nmt(self, command: int, node: int = 0) -> None:
        self.bus.send(can.Message(arbitration_id=0, data=[command, node], is_extended_id=False))

    def sync(self) -> tuple[dict, dict]:
        """SYNC, then the TPDO1 and TPDO2 of this cycle, decoded (SI units)."""
        self.bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        got = []
        while len(got) < 2:
            m = self.bus.recv(RECV_TIMEOUT_S)
            assert m is not None, "the drive did not answer the SYNC"
            if m.arbitration_id in (0x181 + self.off, 0x281 + self.off):
                got.append(m)
            else:
                self.other.append(m)
        assert [m.arbitration_id - self.off for m in got] == [0x181, 0x281]  # TPDO1 then TPDO2
        return (DB.decode_message(0x181, got[0].data, decode_choices=False),
                DB.decode_message(0x281, got[1].data))

    def cycle(self, controlword: int = 0x0F, mode: int = 10, torque_fine_nm: float = 0.0,
              target_velocity: float = 0.0, target_torque_permille: int = 0):
        self.send("RPDO1", Controlword=controlword, ModesOfOperation=mode,
                  TorqueSetpointFine=torque_fine_nm)
        self.send("RPDO2", TargetVelocity=target_velocity, TargetTorque=target_torque_permille)
        return self.sync()

    def enable(self, mode: int = 10) -> dict:
        for word in (0x06, 0x07, 0x0F):
            status, _ = self.cycle(word, mode)
        assert is_state(status["Statusword"], SW_ENABLED)
        return status

    def silent(self, ids: set[int]) -> bool:
        """True when no frame with one of ``ids`` comes within SILENCE_S."""
        end = time.monotonic() + SILENCE_S
        while (left := end - time.monotonic()) > 0:
            m = self.bus.recv(left)
            if m is not None and m.arbitration_id in ids:
                return False
        return True

    def wait_for(self, can_id: int, data: bytes | None = None) -> can.Message:
        """The first frame ``can_id`` (with ``data``, if given), seen already or to come."""
        def wanted(m):
            return m.arbitration_id == can_id and (data is None or bytes(m.data) == data)
        for m in self.other:
            if wanted(m):
                self.other.remove(m)
                return m
        while True:
            m = self.bus.recv(RECV_TIMEOUT_S)
            assert m is not None, f"no frame 0x{can_id:X}"
            if wanted(m):
                return m


@pytest.fixture
def channel(request):
    return f"sim-drive-{request.node.name}-{next(_channels)}"


@pytest.fixture
def sdo_node(channel):
    """canopen master with a RemoteNode for node 1 on the test's channel."""
    network = canopen.Network(can.Bus(interface="virtual", channel=channel))
    network.NOTIFIER_CYCLE = 0.05  # a short poll, so that disconnect() returns soon
    network.connect()
    node = canopen.RemoteNode(1, str(EDS_PATH))
    node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
    network.add_node(node)
    yield node
    network.disconnect()


def make_drive(channel, plant="rigid", **kwargs):
    kwargs.setdefault("seed", 7)
    return SimulatedDrive(load_plant(plant) if isinstance(plant, str) else plant, channel,
                          interface="virtual", **kwargs)


@pytest.fixture
def rig(channel):
    """(master, drive) with the master listening before the drive boots; drive OPERATIONAL."""
    master = Master(channel)
    drive = make_drive(channel)
    master.nmt(0x01)
    yield master, drive
    drive.close()
    master.bus.shutdown()


# --- boot, NMT, SDO ----------------------------------------------------------------------

def test_boots_with_boot_up_then_heartbeat_in_pre_operational(channel):
    master = Master(channel)
    with make_drive(channel) as drive:
        first = master.bus.recv(RECV_TIMEOUT_S)
        assert (first.arbitration_id, bytes(first.data)) == (0x701, b"\x00")
        beat = master.wait_for(0x701)
        assert bytes(beat.data) == bytes([127])
        assert drive.state is DeviceState.SWITCH_ON_DISABLED
    master.bus.shutdown()


def test_no_process_data_outside_operational(channel):
    master = Master(channel)
    with make_drive(channel) as drive:
        # pre-operational: an RPDO is not taken, a SYNC gets no TPDO
        master.send("RPDO1", Controlword=0x06, ModesOfOperation=10, TorqueSetpointFine=0.0)
        master.bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        assert master.silent({0x181, 0x281})
        master.nmt(0x01, 1)
        status, _ = master.sync()
        assert is_state(status["Statusword"], (0x4F, 0x40))  # still SWITCH ON DISABLED
        master.enable()
        master.nmt(0x80, 1)  # back to pre-operational: the drive stops applying torque
        master.bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        assert master.silent({0x181, 0x281})
        assert drive.state is DeviceState.SWITCH_ON_DISABLED and drive.torque_demand_nm == 0.0
    master.bus.shutdown()


def test_sdo_identity_and_units(channel, sdo_node):
    with make_drive(channel):
        assert sdo_node.sdo[0x1018][1].raw == 0x0CAF
        assert sdo_node.sdo[0x1008].raw == "sim-drive"
        assert sdo_node.sdo[0x6502].raw == (1 << 8) | (1 << 9)  # CSV and CST
        assert sdo_node.sdo[0x6076].raw == 10000  # mNm
        sdo_node.sdo[0x2100][1].raw = 0.05
        assert sdo_node.sdo[0x2100][1].raw == 0.05


TUNING_OBJECTS = [(0x2100, 1), (0x2100, 2)] + [(i, s) for i in range(0x2101, 0x2105) for s in range(1, 6)]


def test_every_tuning_object_reads_back_what_was_written(channel, sdo_node):
    b, a = signal.iirpeak(30.0, 4.0, fs=1000.0)
    written = {}
    with make_drive(channel) as drive:
        assert [sdo_node.sdo[i][s].raw for i, s in TUNING_OBJECTS] == [0.0, 0.0] + [1.0, 0, 0, 0, 0] * 4
        for n, (index, sub) in enumerate(TUNING_OBJECTS):
            value = [0.05 + n, 0.0175 * n][sub - 1] if index == 0x2100 else \
                float([b[0], b[1], b[2], a[1], a[2]][sub - 1] * (1 + 0.01 * (index - 0x2101)))
            if sub == 4:  # a1 after a2 (docs/drive-interface.md): write a2 first
                continue
            sdo_node.sdo[index][sub].raw = value
            written[(index, sub)] = value
        for index in range(0x2101, 0x2105):
            value = float(a[1] * (1 + 0.01 * (index - 0x2101)))
            sdo_node.sdo[index][4].raw = value
            written[(index, 4)] = value
        assert {key: sdo_node.sdo[key[0]][key[1]].raw for key in TUNING_OBJECTS} == written
        assert drive.loop.kp == written[(0x2100, 1)] and drive.loop.ti == written[(0x2100, 2)]
        assert [bq.coefficients for bq in drive.loop.biquads] == [
            tuple(written[(i, s)] for s in range(1, 6)) for i in range(0x2101, 0x2105)]


@pytest.mark.parametrize("index,sub,value", [
    (0x2100, 1, math.nan), (0x2100, 1, -0.01), (0x2100, 2, -1e-3), (0x2100, 2, math.inf),
    (0x2101, 5, 1.0), (0x2102, 4, 1.5), (0x2103, 1, math.nan), (0x1006, 0, 1500),
    (0x6060, 0, 3),
])
def test_sdo_refuses_values_the_drive_cannot_run(channel, sdo_node, index, sub, value):
    with make_drive(channel) as drive:
        before = drive.value(index, sub)
        var = sdo_node.sdo[index] if sub == 0 else sdo_node.sdo[index][sub]
        with pytest.raises(SdoAbortedError) as err:
            var.raw = value
        assert err.value.code == 0x06090030
        assert drive.value(index, sub) == before


def test_a_notch_written_a1_zero_then_a2_then_a1_always_passes(channel, sdo_node):
    b, a = signal.iirnotch(20.0, 2.0, fs=1000.0)
    with make_drive(channel) as drive:
        for first in (b, a):  # write it twice: from pass-through, then from itself
            for sub, value in [(4, 0.0), (5, a[2]), (4, a[1]), (1, b[0]), (2, b[1]), (3, b[2])]:
                sdo_node.sdo[0x2101][sub].raw = float(value)
        assert drive.loop.biquads[0].coefficients == pytest.approx((*b, a[1], a[2]), abs=0)


def test_canopen_402_master_enables_the_drive(channel):
    network = canopen.Network(can.Bus(interface="virtual", channel=channel))
    network.NOTIFIER_CYCLE = 0.05
    network.connect()
    with make_drive(channel) as drive:
        node = BaseNode402(1, str(EDS_PATH))
        node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
        network.add_node(node)
        node.nmt.wait_for_heartbeat(RECV_TIMEOUT_S)
        node.setup_402_state_machine()
        node.nmt.state = "OPERATIONAL"
        network.sync.start(0.002)
        node.rpdo[1].start(0.002)
        try:
            node.state = "OPERATION ENABLED"
            assert node.state == "OPERATION ENABLED" and drive.state is DeviceState.OPERATION_ENABLED
            for mode, code in [("CYCLIC SYNCHRONOUS VELOCITY", 9), ("CYCLIC SYNCHRONOUS TORQUE", 10)]:
                node.op_mode = mode  # canopen only logs a failure here: check it ourselves
                assert node.op_mode == mode and drive.value(0x6061) == code
            node.state = "SWITCH ON DISABLED"
            assert drive.state is DeviceState.SWITCH_ON_DISABLED
        finally:
            node.rpdo[1].stop()
            network.sync.stop()
    network.disconnect()


# --- the cycle -----------------------------------------------------------------------------

def _torque_nm(k: int) -> float:
    """A move: up, coast, reverse; fine torque in uNm steps."""
    return 0.3 if k < 150 else (0.0 if k < 250 else -0.35)


def test_torque_mode_over_the_bus_is_the_physics_bit_for_bit(rig):
    master, drive = rig
    plant = drive.plant
    master.enable()
    ref = PlantSimulator(plant, 1e-3, seed=7)
    for _ in range(drive.cycles):  # the enabling cycles ran at zero torque
        ref.step(0.0)
    for k in range(400):
        # 0x6071 gives 20 per mille of 10 Nm = 0.2 Nm, 0x2010 the rest
        status, meas = master.cycle(0x0F, 10, _torque_nm(k) - 0.2, target_torque_permille=20)
        m = ref.step(0.2 + round((_torque_nm(k) - 0.2) * 1e6) * 1e-6)
        assert round(meas["VelocityActual"] * 1e6) == round(m.velocity_rad_s * 1e6)
        assert round(meas["PositionActual"] * 1e5) == round(m.position_rad * 1e5)
        assert round(status["TorqueActualFine"] * 1e6) == round(m.torque_nm * 1e6)
        assert status["ModesOfOperationDisplay"] == 10
    assert ref.state[1] < -1.0  # it moved and reversed
    assert master.silent({0x181, 0x281})  # no TPDO without a SYNC


def test_an_unsupported_mode_by_rpdo_is_ignored(rig):
    master, drive = rig
    master.enable()
    status, _ = master.cycle(0x0F, 3, 0.1)  # profile velocity: not supported
    assert status["ModesOfOperationDisplay"] == 10 and drive.torque_demand_nm == pytest.approx(0.1)
    status, _ = master.cycle(0x0F, 0, 0.1)  # no mode: zero torque
    assert status["ModesOfOperationDisplay"] == 0 and drive.torque_demand_nm == 0.0


def test_a_short_rpdo_is_not_taken_and_says_so_by_emcy(rig):
    master, _ = rig
    master.enable()
    master.bus.send(can.Message(arbitration_id=0x201, data=b"\x06\x00", is_extended_id=False))
    status, _ = master.sync()
    assert is_state(status["Statusword"], SW_ENABLED)  # the 0x06 in it was not taken
    emcy = _emcy(master.wait_for(0x81))
    assert (emcy["ErrorCode"], emcy["ErrorRegister"]) == (0x8210, 0x10)


def test_torque_is_clipped_at_max_torque_with_internal_limit_bit(rig, sdo_node):
    master, _ = rig
    sdo_node.sdo[0x6072].raw = 50  # 5 % of 10 Nm = 0.5 Nm
    master.enable()
    for _ in range(20):
        status, _ = master.cycle(0x0F, 10, 3.0)
    assert status["TorqueActualFine"] == pytest.approx(0.5, abs=1e-6)
    assert status["Statusword"] & (1 << 11)
    status, _ = master.cycle(0x0F, 10, 0.1)
    assert not status["Statusword"] & (1 << 11)


def test_velocity_mode_runs_the_documented_loop(rig, sdo_node):
    master, drive = rig
    kp, ti = 0.05, 0.0175
    b, a = signal.iirnotch(200.0 / (2 * np.pi), 1.5, fs=1000.0)
    sdo_node.sdo[0x2100][1].raw = kp
    sdo_node.sdo[0x2100][2].raw = ti
    for sub, value in [(5, a[2]), (4, a[1]), (1, b[0]), (2, b[1]), (3, b[2])]:
        sdo_node.sdo[0x2102][sub].raw = float(value)
    for word in (0x06, 0x07):  # the run below starts with the cycle that enables
        master.cycle(word, 9)
    ref_plant = PlantSimulator(drive.plant, 1e-3, seed=7)
    # the cycles at zero torque so far; the loop's first input is their last measurement
    last = [ref_plant.step(0.0) for _ in range(drive.cycles)][-1]
    w_ref = np.full(300, 10.0)
    loop = VelocityLoop(kp, ti, 1e-3, [BiquadFilter(), BiquadFilter(*b, *a[1:]), BiquadFilter(), BiquadFilter()])
    got = np.array([master.cycle(0x0F, 9, target_velocity=w)[1]["VelocityActual"] for w in w_ref])
    _, want = simulate_loop(loop, w_ref, lambda tau: ref_plant.step(tau).velocity_rad_s, 10.0,
                            w_meas0_rad_s=last.velocity_rad_s)
    np.testing.assert_array_equal(np.round(got * 1e6), np.round(want * 1e6))
    assert np.mean(got[-100:]) == pytest.approx(10.0, abs=0.05)  # it tracks the set-point


# --- limits, faults -------------------------------------------------------------------------

def _emcy(message: can.Message) -> dict:
    return DB.decode_message(message.arbitration_id, message.data, decode_choices=False)


def test_over_speed_trips_to_fault_with_emcy_then_fault_reset(rig, sdo_node):
    master, drive = rig
    sdo_node.sdo[0x6080].raw = 100  # rpm: 10.47 rad/s
    master.enable()
    for k in range(300):
        status, meas = master.cycle(0x0F, 10, 0.5)
        if is_state(status["Statusword"], SW_FAULT):
            break
    else:
        pytest.fail("no over-speed trip")
    assert abs(meas["VelocityActual"]) > 100 * 2 * math.pi / 60
    emcy = _emcy(master.wait_for(0x81))
    assert (emcy["ErrorCode"], emcy["ErrorRegister"], emcy["LimitTrip"]) == (0x8400, 0x01, 1)
    assert sdo_node.sdo[0x603F].raw == 0x8400 and sdo_node.sdo[0x1001].raw == 0x01
    # the fault reaction is zero torque: the applied torque decays, the axis coasts down
    for _ in range(20):
        status, _ = master.cycle(0x0F, 10, 0.5)
    assert drive.torque_demand_nm == 0.0 and abs(status["TorqueActualFine"]) < 1e-6
    assert is_state(status["Statusword"], SW_FAULT)  # 0x0F alone does not leave FAULT
    status, _ = master.cycle(0x80, 10, 0.0)
    assert is_state(status["Statusword"], (0x4F, 0x40))
    assert _emcy(master.wait_for(0x81))["ErrorCode"] == 0  # error reset
    assert sdo_node.sdo[0x603F].raw == 0


def test_software_position_limit_trips(rig, sdo_node):
    master, _ = rig
    sdo_node.sdo[0x607D][1].raw = -50_000  # -0.5 rad
    sdo_node.sdo[0x607D][2].raw = 50_000
    master.enable()
    for _ in range(500):
        status, meas = master.cycle(0x0F, 10, -0.2)
        if is_state(status["Statusword"], SW_FAULT):
            break
    assert is_state(status["Statusword"], SW_FAULT)
    assert meas["PositionActual"] < -0.5
    emcy = _emcy(master.wait_for(0x81))
    assert (emcy["ErrorCode"], emcy["LimitTrip"]) == (0x8612, 2)


def test_sync_watchdog_faults_an_enabled_drive_but_not_a_disabled_one(channel, sdo_node):
    """No SYNC for longer than sync_watchdog_s: FAULT with EMCY 0x8130, only in OPERATION ENABLED."""
    watchdog_s = 0.3
    master = Master(channel)
    drive = make_drive(channel, sync_watchdog_s=watchdog_s)
    try:
        master.nmt(0x01)
        master.sync()  # SWITCH ON DISABLED, then silence: the watchdog does not count there
        time.sleep(3 * watchdog_s)
        assert drive.state is DeviceState.SWITCH_ON_DISABLED and sdo_node.sdo[0x603F].raw == 0
        assert all(m.arbitration_id != 0x81 for m in master.other)
        master.enable()
        emcy = master.wait_for(0x81)  # the master is gone quiet: no SYNC from here on
        assert (_emcy(emcy)["ErrorCode"], _emcy(emcy)["ErrorRegister"], _emcy(emcy)["LimitTrip"]) \
            == (0x8130, 0x01, 3)
        assert drive.state is DeviceState.FAULT and drive.torque_demand_nm == 0.0
        assert sdo_node.sdo[0x603F].raw == 0x8130 and sdo_node.sdo[0x1001].raw == 0x01
        status, _ = master.sync()
        assert is_state(status["Statusword"], SW_FAULT)
    finally:
        drive.close()
        master.bus.shutdown()
    assert not drive._watchdog.is_alive()  # close() stopped the watchdog thread


def test_no_position_trip_when_the_limits_are_equal(rig, sdo_node):
    master, _ = rig
    master.enable()
    for _ in range(300):  # 0x607D min == max (0, 0): no software position limit
        status, meas = master.cycle(0x0F, 10, 0.3)
    assert abs(meas["PositionActual"]) > 1.0 and not is_state(status["Statusword"], SW_FAULT)


def test_quick_stop_is_zero_torque_then_switch_on_disabled_at_rest(rig):
    master, drive = rig
    master.enable()
    for _ in range(100):
        master.cycle(0x0F, 10, 0.3)
    status, _ = master.cycle(0x02, 10, 0.3)  # quick stop (transition 11)
    assert is_state(status["Statusword"], (0x6F, 0x07)) and drive.torque_demand_nm == 0.0
    for _ in range(2000):
        status, meas = master.cycle(0x02, 10, 0.3)
        if not is_state(status["Statusword"], (0x6F, 0x07)):
            break
    assert is_state(status["Statusword"], (0x4F, 0x40))  # SWITCH ON DISABLED, at rest
    assert drive.simulator.motor_speed_rad_s == 0.0 and abs(meas["VelocityActual"]) < 0.02


# --- parameters: store, restore, cycle time, node id ----------------------------------------

def test_store_survives_reset_node_and_restore_defaults_applies_at_the_next(channel, sdo_node, tmp_path):
    master = Master(channel)
    store = tmp_path / "store.json"
    with make_drive(channel, store_path=store) as drive:
        master.nmt(0x01, 1)
        master.enable()
        for _ in range(50):
            master.cycle(0x0F, 10, 0.3)
        moved = drive.simulator.motor_angle_rad
        assert moved > 0.1
        sdo_node.sdo[0x2100][1].raw = 0.05
        sdo_node.sdo[0x2103][5].raw = 0.5
        with pytest.raises(SdoAbortedError) as err:
            sdo_node.sdo[0x1010][1].raw = 0x12345678  # not "save"
        assert err.value.code == 0x08000020
        sdo_node.sdo[0x1010][1].raw = 0x65766173  # "save"
        sdo_node.sdo[0x2100][1].raw = 0.07  # not saved
        master.nmt(0x81, 1)
        master.wait_for(0x701, b"\x00")  # boot-up after the reset
        assert sdo_node.sdo[0x2100][1].raw == 0.05 and sdo_node.sdo[0x2103][5].raw == 0.5
        assert drive.simulator.motor_angle_rad == moved  # the mechanics did not reset
    with make_drive(channel, store_path=store):  # a new process: the file kept it
        assert sdo_node.sdo[0x2100][1].raw == 0.05
        sdo_node.sdo[0x1011][1].raw = 0x64616F6C  # "load"
        assert sdo_node.sdo[0x2100][1].raw == 0.05  # CiA 301: only after the reset
        master.nmt(0x81, 1)
        master.wait_for(0x701, b"\x00")
        assert sdo_node.sdo[0x2100][1].raw == 0.0 and sdo_node.sdo[0x2103][5].raw == 0.0
    assert not store.exists()
    master.bus.shutdown()


def test_cycle_time_sets_the_physics_step(rig, sdo_node):
    master, drive = rig
    sdo_node.sdo[0x1006].raw = 2000
    assert drive.cycles == 0
    master.enable()
    with pytest.raises(SdoAbortedError) as err:  # not while the torque is on
        sdo_node.sdo[0x1006].raw = 1000
    assert err.value.code == 0x08000022
    ref = PlantSimulator(drive.plant, 2e-3)  # the truth at 2 ms a cycle (noise does not move it)
    for _ in range(3):  # the enabling cycles
        ref.step(0.0)
    for _ in range(100):
        _, meas = master.cycle(0x0F, 10, 0.3)
        ref.step(0.3)
    assert meas["PositionActual"] == pytest.approx(ref.motor_angle_rad, abs=2e-5)
    assert ref.motor_angle_rad > 1.0  # at 1 ms a cycle it would have moved a quarter of that
    assert drive.time_s == pytest.approx(103 * 2e-3)


def test_other_node_id_offsets_every_id(channel):
    master = Master(channel, node_id=3)
    with make_drive(channel, node_id=3):
        master.wait_for(0x703, b"\x00")
        master.nmt(0x01, 3)
        status, _ = master.cycle(0x06)
        assert is_state(status["Statusword"], (0x6F, 0x21))
        network = canopen.Network(can.Bus(interface="virtual", channel=channel))
        network.NOTIFIER_CYCLE = 0.05
        network.connect()
        try:
            node = network.add_node(3, str(EDS_PATH))
            node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
            assert node.sdo[0x1800][1].raw == 0x183
        finally:
            network.disconnect()
    master.bus.shutdown()


def test_package_interface_and_power_on_cycle_time(channel, sdo_node, tmp_path):
    from sim import EDS_PATH as eds
    from sim import SimulatedDrive as drive_class
    from sim import load_plant as loader

    assert eds == EDS_PATH and drive_class is SimulatedDrive and loader is load_plant
    store = tmp_path / "s.json"
    with drive_class(interface="virtual", channel=channel, node_id=1, plant=loader("elastic"),
                     store_path=store, sample_time_s=4e-3) as drive:
        assert sdo_node.sdo[0x1006].raw == 4000 and drive.simulator.sample_time_s == 4e-3
        sdo_node.sdo[0x1006].raw = 500
        sdo_node.sdo[0x1010][1].raw = 0x65766173
    with drive_class(interface="virtual", channel=channel, plant=loader("elastic"), store_path=store):
        assert sdo_node.sdo[0x1006].raw == 500  # the stored cycle
    with pytest.raises(ValueError):
        drive_class(interface="virtual", channel=channel, plant=loader("elastic"), sample_time_s=3e-3)


def test_drive_on_a_bus_given_to_it(channel):
    master = Master(channel)
    drive = SimulatedDrive(load_plant("rigid"), bus=can.Bus(interface="virtual", channel=channel))
    with drive:
        master.nmt(0x01)
        master.enable()
    drive.close()  # twice is fine
    master.bus.shutdown()


# --- the sim-drive command ------------------------------------------------------------------

def test_sim_drive_command_serves_until_sigint():
    proc = subprocess.Popen([sys.executable, "-m", "sim.cli", "--interface", "virtual",
                             "--channel", "cli-test", "--plant", "rigid"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    banner = proc.stdout.readline()
    assert "node 1 on virtual:cli-test" in banner
    proc.send_signal(os_signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "stopped after 0 cycles" in out


def test_sim_drive_command_refuses_an_unknown_plant():
    done = subprocess.run([sys.executable, "-m", "sim.cli", "--interface", "virtual",
                           "--channel", "cli-bad", "--plant", "no-such-plant"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2 and "no plant preset or file named 'no-such-plant'" in done.stderr
