"""The fault layer by itself (tests/support: FaultyBus and its CANopen hooks), over the virtual
bus: each fault, counted frame by frame."""

import struct
import threading
import uuid

import can
import canopen
import pytest
from canopen.objectdictionary import REAL64, UNSIGNED16, UNSIGNED32, ODVariable

from tests.support.canopen_faults import (
    ABORT_CANNOT_STORE,
    SYNC_ID,
    CorruptUploads,
    RefuseTransitions,
    SdoAborts,
    TripDrive,
    frame_node,
    frames_from_node,
)
from tests.support.faultybus import FaultRates, FaultyBus, Trigger, register_interface

WAIT_S = 5.0  # generous: only bounds a failing test, never measured


def channel() -> str:
    return f"faults-{uuid.uuid4().hex}"


def plain(ch):
    return can.Bus(interface="virtual", channel=ch)


def frame(cob_id, data=b"\x01\x02\x03\x04\x05\x06\x07\x08"):
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


def drain(bus, expected_at_least=0):
    """Every frame waiting on ``bus`` (blocks for the first ``expected_at_least`` ones)."""
    got = []
    while True:
        timeout = WAIT_S if len(got) < expected_at_least else 0.2
        msg = bus.recv(timeout)
        if msg is None:
            return got
        got.append(msg)


def test_no_faults_pass_everything_both_ways():
    ch = channel()
    with FaultyBus(ch) as faulty, plain(ch) as other:
        for k in range(50):
            faulty.send(frame(0x181, bytes([k])))
            other.send(frame(0x201, bytes([k])))
        assert [m.data[0] for m in drain(other, 50)] == list(range(50))
        assert [m.data[0] for m in drain(faulty, 50)] == list(range(50))
        assert faulty.stats["tx_frames"] == faulty.stats["rx_frames"] == 50


@pytest.mark.parametrize("direction", ["tx", "rx"])
def test_loss_rate_is_seeded_and_counted(direction):
    def run(seed):
        ch = channel()
        with FaultyBus(ch, rates=FaultRates(loss=0.2), seed=seed, directions=direction) as faulty, plain(ch) as other:
            sender, receiver = (faulty, other) if direction == "tx" else (other, faulty)
            for k in range(1000):
                sender.send(frame(0x181, struct.pack("<H", k)))
            got = [struct.unpack("<H", m.data[:2])[0] for m in drain(receiver, 1000 - 300)]
            lost = faulty.stats[f"{direction}_lost"]
        assert len(got) == 1000 - lost
        assert 120 < lost < 280  # 200 expected, binomial sd 12.6
        return got

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_duplicates_arrive_twice_in_order():
    ch = channel()
    with FaultyBus(ch, rates=FaultRates(duplicate=0.3), seed=3) as faulty, plain(ch) as other:
        for k in range(300):
            faulty.send(frame(0x281, struct.pack("<H", k)))
        got = [struct.unpack("<H", m.data[:2])[0] for m in drain(other, 300)]
        assert len(got) == 300 + faulty.stats["tx_duplicated"] > 300
        assert sorted(set(got)) == list(range(300))
        assert got == sorted(got)


def test_corruption_flips_exactly_one_bit():
    ch = channel()
    payload = bytes(8)
    with FaultyBus(ch, rates=FaultRates(corrupt=0.5), seed=4) as faulty, plain(ch) as other:
        for _ in range(200):
            faulty.send(frame(0x181, payload))
        got = drain(other, 200)
        assert len(got) == 200
        flipped = [sum(bin(b).count("1") for b in m.data) for m in got]
        assert set(flipped) == {0, 1}
        assert flipped.count(1) == faulty.stats["tx_corrupted"] > 0


@pytest.mark.parametrize("direction", ["tx", "rx"])
def test_delayed_frames_are_all_delivered(direction):
    ch = channel()
    with FaultyBus(ch, rates=FaultRates(delay=0.3, delay_s=0.02), seed=5, directions=direction) as faulty, \
            plain(ch) as other:
        sender, receiver = (faulty, other) if direction == "tx" else (other, faulty)
        for k in range(100):
            sender.send(frame(0x181, bytes([k])))
        got = drain(receiver, 100)
        assert sorted(m.data[0] for m in got) == list(range(100))
        assert faulty.stats[f"{direction}_delayed"] > 0


def test_rates_apply_only_to_selected_ids():
    ch = channel()
    with FaultyBus(ch, rates=FaultRates(loss=1.0, ids={0x181}), seed=6) as faulty, plain(ch) as other:
        for _ in range(20):
            faulty.send(frame(0x181))
            faulty.send(frame(0x281))
        assert {m.arbitration_id for m in drain(other, 20)} == {0x281}
        assert faulty.stats["tx_lost"] == 20


def test_rates_are_validated():
    with pytest.raises(ValueError, match="loss"):
        FaultRates(loss=1.5)
    with pytest.raises(ValueError, match="delay_s"):
        FaultRates(delay_s=float("nan"))


def test_frame_node_follows_the_predefined_connection_set():
    assert [frame_node(c) for c in (0x081, 0x181, 0x281, 0x581, 0x701, 0x705)] == [1, 1, 1, 1, 1, 5]
    assert [frame_node(c) for c in (0x000, 0x080, 0x201, 0x601)] == [None] * 4
    assert frames_from_node(1) == {0x081, 0x181, 0x281, 0x381, 0x481, 0x581, 0x701}
    assert all(frame_node(c) == 5 for c in frames_from_node(5))


def test_node_goes_silent_after_a_number_of_syncs():
    ch = channel()
    trigger = Trigger(after_frames=10, frame_id=SYNC_ID)
    with FaultyBus(ch, silent_ids=frames_from_node(1), silent_at=trigger) as drive, plain(ch) as master:
        for k in range(20):
            master.send(can.Message(arbitration_id=SYNC_ID, data=b"", is_extended_id=False))
            assert drive.recv(WAIT_S).arbitration_id == SYNC_ID
            drive.send(frame(0x181, bytes([k])))
            drive.send(frame(0x702, b"\x05"))  # another node's heartbeat on the same wrapper
        got = drain(master, 20)
        assert [m.data[0] for m in got if m.arbitration_id == 0x181] == list(range(9))
        assert sum(m.arbitration_id == 0x702 for m in got) == 20
        assert drive.stats["silenced"] == 11
        assert trigger.fired and trigger.count == 10  # stops counting once fired


def test_closed_under_the_user():
    ch = channel()
    with FaultyBus(ch, close_at={"after_frames": 5}) as faulty, plain(ch) as other:
        for _ in range(4):
            faulty.send(frame(0x181))
        with pytest.raises(can.CanOperationError, match="closed under"):
            faulty.send(frame(0x181))
        assert faulty.closed
        with pytest.raises(can.CanOperationError):
            faulty.recv(0.01)
        with pytest.raises(can.CanOperationError):
            faulty.send(frame(0x181))
        assert len(drain(other, 4)) == 4
    faulty.shutdown()  # twice is fine


def test_close_under_wakes_a_blocked_receiver():
    ch = channel()
    faulty = FaultyBus(ch)
    errors = []

    def reader():
        try:
            faulty.recv(timeout=None)
        except can.CanOperationError as exc:
            errors.append(exc)

    thread = threading.Thread(target=reader)
    thread.start()
    faulty.close_under()
    thread.join(WAIT_S)
    assert not thread.is_alive() and len(errors) == 1
    faulty.shutdown()


def test_register_interface_opens_a_faulty_bus():
    register_interface("faulty")
    ch = channel()
    with can.Bus(interface="faulty", channel=ch, rates={"loss": 1.0}) as bus, plain(ch) as other:
        assert isinstance(bus, FaultyBus)
        bus.send(frame(0x181))
        assert other.recv(0.1) is None


# --- protocol-level faults against a canopen SDO server --------------------------------
def dictionary():
    od = canopen.ObjectDictionary()
    for index, sub, dtype in ((0x6040, 0, UNSIGNED16), (0x6080, 0, UNSIGNED32),
                              (0x1010, 1, UNSIGNED32), (0x2100, 1, REAL64)):
        var = ODVariable(f"obj_{index:04X}", index, sub)
        var.data_type = dtype
        var.access_type = "rw"
        var.default = 0 if dtype != REAL64 else 0.0
        od.add_object(var) if sub == 0 else _add_record(od, index, var)
    return od


def _add_record(od, index, var):
    rec = canopen.objectdictionary.ODRecord(f"rec_{index:04X}", index)
    count = ODVariable("count", index, 0)
    count.data_type = canopen.objectdictionary.UNSIGNED8
    count.access_type = "ro"
    count.default = 1
    rec.add_member(count)
    rec.add_member(var)
    od.add_object(rec)


class Pair:
    """A canopen LocalNode (the "drive") and a RemoteNode client, one of them on a FaultyBus."""

    def __init__(self, faulty_side, *hooks):
        ch = channel()
        self.faulty = FaultyBus(ch, hooks=hooks)
        plain_bus = plain(ch)
        drive_bus, master_bus = ((self.faulty, plain_bus) if faulty_side == "drive"
                                 else (plain_bus, self.faulty))
        self.drive_net = canopen.Network(drive_bus)
        self.drive_net.NOTIFIER_CYCLE = 0.05  # so disconnect does not wait a second
        self.drive_net.connect()
        self.drive = canopen.LocalNode(1, dictionary())
        self.drive_net.add_node(self.drive)
        self.writes = []
        self.written = threading.Event()
        self.drive.add_write_callback(self._on_write)
        self.master_net = canopen.Network(master_bus)
        self.master_net.NOTIFIER_CYCLE = 0.05
        self.master_net.connect()
        self.client = canopen.RemoteNode(1, dictionary())
        self.master_net.add_node(self.client)
        self.client.sdo.RESPONSE_TIMEOUT = 1.0

    def _on_write(self, index, subindex, od, data):
        self.writes.append((index, subindex, bytes(data)))
        self.written.set()

    def close(self):
        self.master_net.disconnect()
        self.drive_net.disconnect()


@pytest.fixture(params=["drive", "master"])
def side(request):
    return request.param


def test_sdo_write_answered_with_abort(side):
    pair = Pair(side, SdoAborts({(0x1010, 1): ABORT_CANNOT_STORE, 0x2100: 0x06090030}))
    try:
        with pytest.raises(canopen.SdoAbortedError) as info:
            pair.client.sdo[0x1010][1].raw = 0x65766173
        assert info.value.code == ABORT_CANNOT_STORE
        with pytest.raises(canopen.SdoAbortedError) as info:
            pair.client.sdo[0x2100][1].raw = 0.05
        assert info.value.code == 0x06090030
        pair.client.sdo[0x6080].raw = 2865  # other objects are untouched
        assert pair.writes == [(0x6080, 0, struct.pack("<I", 2865))]
        assert pair.faulty.stats["sdo_aborted"] == 2
    finally:
        pair.close()


def test_upload_answer_corrupted(side):
    pair = Pair(side, CorruptUploads({(0x2100, 1), (0x6080, 0)}))
    try:
        pair.client.sdo[0x2100][1].raw = 0.05
        value = pair.client.sdo[0x2100][1].raw
        assert value in (0.1, 0.025)
        pair.client.sdo[0x6080].raw = 2864
        assert pair.client.sdo[0x6080].raw == 2865
        assert pair.drive.sdo[0x2100][1].raw == 0.05  # the drive holds what was written
        assert pair.faulty.stats["upload_corrupted"] == 2
    finally:
        pair.close()


def test_refused_transition_keeps_the_controlword(side):
    pair = Pair(side, RefuseTransitions({"enable_operation"}))
    try:
        for cw in (0x06, 0x07, 0x0F):
            pair.client.sdo[0x6040].raw = cw
        assert [struct.unpack("<H", d)[0] for _, _, d in pair.writes] == [0x06, 0x07, 0x07]
        pair.client.sdo[0x6040].raw = 0x00  # towards safety is never refused
        pair.client.sdo[0x6040].raw = 0x80  # fault reset neither
        assert [struct.unpack("<H", d)[0] for _, _, d in pair.writes][3:] == [0x00, 0x80]
    finally:
        pair.close()


def test_refused_transition_in_rpdo1():
    ch = channel()
    with FaultyBus(ch, hooks=[RefuseTransitions({"switch_on"})]) as drive, plain(ch) as master:
        master.send(frame(0x201, struct.pack("<HbI", 0x07, 10, 1234)[:7]))
        master.send(frame(0x201, struct.pack("<HbI", 0x06, 10, 1234)[:7]))
        got = drain(drive, 2)
        assert [struct.unpack_from("<HbI", m.data)[0] for m in got] == [0x06, 0x06]
        assert [struct.unpack_from("<HbI", m.data)[2] for m in got] == [1234, 1234]


def test_fault_drive_writes_max_speed_zero(side):
    pair = Pair(side, TripDrive(Trigger(after_frames=1, frame_id=SYNC_ID), node_id=1))
    try:
        pair.client.sdo[0x6080].raw = 2865
        pair.written.clear()
        pair.master_net.send_message(SYNC_ID, b"")
        assert pair.written.wait(WAIT_S)
        assert pair.writes[-1] == (0x6080, 0, bytes(4))
        assert pair.faulty.stats["drive_fault_injected"] == 1
        assert pair.client.sdo[0x6080].raw == 0  # the client's SDO still works afterwards
    finally:
        pair.close()


def test_upload_corrupted_only_on_given_reads():
    pair = Pair("drive", CorruptUploads({(0x2100, 1): {2}}))
    try:
        pair.client.sdo[0x2100][1].raw = 0.05
        reads = [pair.client.sdo[0x2100][1].raw for _ in range(3)]
        assert reads[0] == 0.05 and reads[1] in (0.1, 0.025) and reads[2] == 0.05
    finally:
        pair.close()


def test_only_the_heartbeat_goes_silent():
    ch = channel()
    with FaultyBus(ch, silent_ids={0x701}) as drive, plain(ch) as master:
        drive.send(frame(0x701, b"\x05"))
        drive.send(frame(0x181))
        assert [m.arbitration_id for m in drain(master, 1)] == [0x181]
