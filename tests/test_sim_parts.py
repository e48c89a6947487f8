"""The drive's parts without a bus: object dictionary, DBC, CiA 402 table, velocity loop."""

from __future__ import annotations

import re

import canopen
import cantools
import numpy as np
import pytest
from canopen import objectdictionary as odm
from canopen.profiles.p402 import State402
from scipy import signal

from dbc import DBC_PATH, DuplicateFrameIdError, load_database
from sim import EDS_PATH
from sim.cia402 import DeviceState, decode_command, next_state, statusword
from sim.loop import BiquadFilter, VelocityLoop, biquad_is_stable
from sim.objects import PDO_SIGNALS, build_object_dictionary

SIGNED = {odm.INTEGER8, odm.INTEGER16, odm.INTEGER32}


def _variables(od):
    out = {}
    for entry in od.values():
        members = [entry] if isinstance(entry, odm.ODVariable) else entry.values()
        for v in members:
            out[(v.index, v.subindex)] = (v.name, v.data_type, v.access_type, v.default)
    return out


# --- object dictionary and DBC -----------------------------------------------------------

def test_committed_eds_is_the_table():
    """sim/data/drive.eds was regenerated after the last change of sim/objects.py."""
    assert _variables(canopen.import_od(str(EDS_PATH), 1)) == _variables(build_object_dictionary())


def test_eds_offsets_pdo_cob_ids_by_node_id():
    od = canopen.import_od(str(EDS_PATH), 5)
    assert [od[i][1].default for i in (0x1400, 0x1401, 0x1800, 0x1801)] == [0x205, 0x305, 0x185, 0x285]


def test_eds_has_every_object_of_the_contract():
    od = canopen.import_od(str(EDS_PATH), 1)
    contract = [0x1000, 0x1001, 0x1005, 0x1006, 0x1008, 0x1010, 0x1011, 0x1017, 0x1018, 0x1400,
                0x1401, 0x1600, 0x1601, 0x1800, 0x1801, 0x1A00, 0x1A01, 0x603F, 0x6040, 0x6041,
                0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077, 0x607D, 0x6080,
                0x60FF, 0x6502, 0x2010, 0x2011, 0x2100, 0x2101, 0x2102, 0x2103, 0x2104]
    assert [hex(i) for i in contract if i not in od] == []
    for index in range(0x2101, 0x2105):
        assert [od[index][s].default for s in range(1, 6)] == [1.0, 0.0, 0.0, 0.0, 0.0]
        assert all(od[index][s].data_type == odm.REAL64 for s in range(1, 6))


def test_dbc_frames_match_the_eds_pdo_mapping():
    db = cantools.database.load_file(DBC_PATH, strict=True)
    od = canopen.import_od(str(EDS_PATH), 1)
    for com, mapping in [(0x1400, 0x1600), (0x1401, 0x1601), (0x1800, 0x1A00), (0x1801, 0x1A01)]:
        message = db.get_message_by_frame_id(od[com][1].default)
        offset = 0
        expected = []
        for sub in range(1, od[mapping][0].default + 1):
            word = od[mapping][sub].default
            index, subindex, bits = word >> 16, (word >> 8) & 0xFF, word & 0xFF
            if index >= 0x1000:  # 0x0006 is the pad (dummy) entry, no signal
                var = od[index] if subindex == 0 else od[index][subindex]
                expected.append(((index, subindex), offset, bits, var.data_type in SIGNED))
            offset += bits
        # the drive codes its PDOs with the DBC and sim.objects.PDO_SIGNALS: same objects
        got = [(PDO_SIGNALS[s.name], s.start, s.length, s.is_signed)
               for s in sorted(message.signals, key=lambda s: s.start)]
        assert got == expected, message.name
        assert message.length * 8 == offset, message.name
        assert all(s.byte_order == "little_endian" for s in message.signals)


def test_dbc_loads_strictly_with_the_service_frames():
    db = load_database()
    assert {(m.frame_id, m.length) for m in db.messages} >= {(0x80, 0), (0x81, 8), (0x701, 1)}
    assert len(db.messages) == len(re.findall(r"^BO_ ", DBC_PATH.read_text(), re.MULTILINE))


def test_load_database_refuses_a_duplicate_frame_id(tmp_path):
    text = DBC_PATH.read_text()
    bad = tmp_path / "dup.dbc"
    bad.write_text(text.replace("BO_ 641 TPDO2:", "BO_ 385 TPDO2:").replace("BO_ 641", "BO_ 385"))
    quiet = cantools.database.load_file(str(bad), strict=True)  # cantools only logs a warning
    assert quiet.get_message_by_frame_id(0x181).name == "TPDO2"  # and TPDO1 is shadowed
    with pytest.raises(DuplicateFrameIdError, match="0x181"):
        load_database(bad)


def test_dbc_scales_to_si_units():
    db = cantools.database.load_file(DBC_PATH, strict=True)
    raw = (1_500_000).to_bytes(4, "little", signed=True) + (-123_456).to_bytes(4, "little", signed=True)
    assert db.decode_message(0x281, raw) == {"VelocityActual": pytest.approx(1.5),
                                             "PositionActual": pytest.approx(-1.23456)}
    data = db.encode_message("RPDO1", {"Controlword": 15, "ModesOfOperation": 10,
                                        "TorqueSetpointFine": 0.0005})
    assert data == bytes([15, 0, 10]) + (500).to_bytes(4, "little", signed=True)


# --- CiA 402 -----------------------------------------------------------------------------

S = DeviceState
# Controlword -> state after it, for every state (CiA 402 "device control commands").
# Absent: the state stays. Every word is given after a 0 word, so bit 7 set is a rising
# edge: fault reset, which takes precedence over the other bits (and is a no-op but in FAULT).
EXPECTED = {
    S.SWITCH_ON_DISABLED: {0x06: S.READY_TO_SWITCH_ON},
    S.READY_TO_SWITCH_ON: {0x00: S.SWITCH_ON_DISABLED, 0x02: S.SWITCH_ON_DISABLED,
                           0x07: S.SWITCHED_ON, 0x0F: S.OPERATION_ENABLED},
    S.SWITCHED_ON: {0x00: S.SWITCH_ON_DISABLED, 0x02: S.SWITCH_ON_DISABLED,
                    0x06: S.READY_TO_SWITCH_ON, 0x0F: S.OPERATION_ENABLED},
    S.OPERATION_ENABLED: {0x00: S.SWITCH_ON_DISABLED, 0x02: S.QUICK_STOP_ACTIVE,
                          0x06: S.READY_TO_SWITCH_ON, 0x07: S.SWITCHED_ON},
    S.QUICK_STOP_ACTIVE: {0x00: S.SWITCH_ON_DISABLED, 0x0F: S.OPERATION_ENABLED},
    S.FAULT: {0x80: S.SWITCH_ON_DISABLED, 0x86: S.SWITCH_ON_DISABLED, 0x8F: S.SWITCH_ON_DISABLED},
    S.FAULT_REACTION_ACTIVE: {},
    S.NOT_READY_TO_SWITCH_ON: {},
}


@pytest.mark.parametrize("state", list(DeviceState))
@pytest.mark.parametrize("word", [0x00, 0x02, 0x06, 0x07, 0x0F, 0x80, 0x86, 0x8F])
def test_every_state_and_command(state, word):
    expected = EXPECTED[state].get(word, state)
    assert next_state(state, decode_command(word, 0x00, state)) is expected


def test_fault_reset_needs_a_rising_edge():
    assert next_state(S.FAULT, decode_command(0x80, 0x80, S.FAULT)) is S.FAULT
    assert next_state(S.FAULT, decode_command(0x0F, 0x00, S.FAULT)) is S.FAULT


def test_canopen_master_table_drives_our_state_machine():
    """Every commanded transition of canopen's BaseNode402 lands where its table says."""
    names = {s.name.replace("_", " "): s for s in DeviceState}
    for (src, dst), word in State402.TRANSITIONTABLE.items():
        if src not in names or word == 0x00 and dst == "SWITCH ON DISABLED" and src == "NOT READY TO SWITCH ON":
            continue  # automatic transitions, no command
        if (src, dst) == ("FAULT REACTION ACTIVE", "FAULT"):
            continue
        state = names[src]
        assert next_state(state, decode_command(word, 0x00, state)) is names[dst], (src, dst)


@pytest.mark.parametrize("state", list(DeviceState))
def test_statusword_matches_canopen_masks(state):
    mask, value = State402.SW_MASK[state.name.replace("_", " ")]
    word = statusword(state, internal_limit=True)
    assert word & mask == value
    assert word & (1 << 11)
    others = [s for s in DeviceState if s is not state]
    assert all(word & State402.SW_MASK[s.name.replace("_", " ")][0]
               != State402.SW_MASK[s.name.replace("_", " ")][1] for s in others)


# --- velocity loop -----------------------------------------------------------------------

def test_stability_triangle_against_polynomial_roots():
    rng = np.random.default_rng(0)
    for a1, a2 in rng.uniform(-2.5, 2.5, size=(4000, 2)):
        inside = bool(np.all(np.abs(np.roots([1.0, a1, a2])) < 1.0))
        assert biquad_is_stable(a1, a2) == inside


def test_biquad_chain_is_the_lfilter_of_the_transfer_function():
    ts = 1e-3
    b_notch, a_notch = signal.iirnotch(150.0 / (2 * np.pi), 2.0, fs=1 / ts)
    b_peak, a_peak = signal.iirpeak(100.0 / (2 * np.pi), 3.0, fs=1 / ts)
    loop = VelocityLoop(kp=0.05, ti=0.0175, sample_time_s=ts,
                        biquads=[BiquadFilter(*b_notch, *a_notch[1:]), BiquadFilter(*b_peak, *a_peak[1:]),
                                 BiquadFilter(), BiquadFilter()])
    e = np.random.default_rng(1).standard_normal(2000)
    got = np.array([loop.step(float(ek), 0.0, 1e9)[0] for ek in e])
    # PI, eq. 11 with a backward-Euler integral: Kp (1 + Ts/Ti - z^-1) / (1 - z^-1)
    kp, ti = 0.05, 0.0175
    u = signal.lfilter([kp * (1 + ts / ti), -kp], [1.0, -1.0], e)
    want = signal.lfilter(b_peak, a_peak, signal.lfilter(b_notch, a_notch, u))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_proportional_only_when_ti_is_zero():
    loop = VelocityLoop(kp=0.2, ti=0.0)
    assert [loop.step(10.0, w, 100.0)[0] for w in (0.0, 5.0, 10.0)] == pytest.approx([2.0, 1.0, 0.0])


def test_clip_and_anti_windup():
    loop = VelocityLoop(kp=0.05, ti=0.01, sample_time_s=1e-3)
    for _ in range(1000):
        tau, clipped = loop.step(300.0, 0.0, 1.0)  # demands 15 Nm, clipped at 1 Nm
        assert tau == 1.0 and clipped
    assert loop.integral_nm == 0.0  # nothing wound up while saturated
    tau, clipped = loop.step(0.0, 1.0, 1.0)  # the error reverses: out of saturation at once
    assert not clipped and tau < 0.0
    # without saturation the integral does act
    loop.reset()
    loop.step(1.0, 0.0, 1.0)
    assert loop.integral_nm == pytest.approx(0.05 * 1e-3 / 0.01)


def test_the_drives_virtual_bus_delivers_what_python_cans_does():
    """sim's DatedVirtualBus (no deepcopy per receiver, a frame's own timestamp kept): the frames a
    plain python-can virtual bus receives are those python-can's own VirtualBus would deliver."""
    import time

    import can

    from sim.process_data import DatedVirtualBus

    ours = DatedVirtualBus(channel="dated-bus-test")
    theirs = can.Bus(interface="virtual", channel="dated-bus-test")
    reference = can.Bus(interface="virtual", channel="dated-bus-test")
    try:
        sent = [can.Message(arbitration_id=0x181, data=[1, 2, 3, 4, 5, 6, 7], is_extended_id=False),
                can.Message(arbitration_id=0x1ABCDEF, data=b"", is_extended_id=True),
                can.Message(arbitration_id=0x281, data=bytes(8), is_extended_id=False, timestamp=12345.5)]
        before = time.time()
        for msg in sent:
            ours.send(msg)
        ours.send_frame(0x381, b"\x01\x02", 777.25)
        got = [theirs.recv(1.0) for _ in range(4)]
        assert reference.recv(1.0) is not None  # every other bus of the channel gets it
        for msg, rx in zip(sent, got):
            assert rx.equals(msg, timestamp_delta=None, check_channel=False)
            assert rx.is_rx and rx.channel == "dated-bus-test"
        assert before <= got[0].timestamp <= time.time()  # no timestamp given: now
        assert got[2].timestamp == 12345.5  # its own date kept
        assert (got[3].arbitration_id, bytes(got[3].data), got[3].timestamp) == (0x381, b"\x01\x02", 777.25)
        assert ours.recv(0.01) is None  # not its own frames
    finally:
        for bus in (ours, theirs, reference):
            bus.shutdown()


def test_the_lockstep_drive_answers_in_the_senders_thread():
    """On the virtual bus in lockstep the simulated drive handles a frame inside the sender's
    ``send`` (no hand-over to its Notifier thread): its SDO answer is queued for the master when
    ``send`` returns, so a non-blocking receive gets it at once."""
    import can

    from sim.drive import SimulatedDrive
    from sim.plant import load_plant

    channel = "sender-thread-test"
    with SimulatedDrive(load_plant("rigid"), channel, interface="virtual", node_id=1):
        master = can.Bus(interface="virtual", channel=channel)
        try:
            while master.recv(0.05) is not None:  # the boot-up frame and heartbeats so far
                pass
            request = can.Message(arbitration_id=0x601, data=[0x40, 0x00, 0x10, 0, 0, 0, 0, 0],
                                  is_extended_id=False)  # SDO upload 0x1000 (device type)
            master.send(request)
            answers = []
            while (msg := master.recv(0)) is not None:
                answers.append(msg)
            sdo = [m for m in answers if m.arbitration_id == 0x581]
            assert sdo, [hex(m.arbitration_id) for m in answers]
            assert sdo[0].data[:4] == bytes([0x43, 0x00, 0x10, 0x00])  # expedited, 4 bytes
        finally:
            master.shutdown()


def test_sender_thread_delivery_is_one_frame_at_a_time_in_order():
    """A frame put while a frame is being delivered (here by a listener, from inside the
    delivery) waits and follows it: the listener is never re-entered, the order is kept."""
    import can

    from sim.process_data import SenderThreadDelivery

    seen = []

    def listener(msg):
        seen.append(("in", msg.arbitration_id))
        if msg.arbitration_id == 1:
            delivery.put(can.Message(arbitration_id=2, is_extended_id=False))
            delivery.put(can.Message(arbitration_id=3, is_extended_id=False))
        seen.append(("out", msg.arbitration_id))

    delivery = SenderThreadDelivery([listener])
    delivery.put(can.Message(arbitration_id=1, is_extended_id=False))
    assert seen == [("in", 1), ("out", 1), ("in", 2), ("out", 2), ("in", 3), ("out", 3)]
