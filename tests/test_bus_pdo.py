"""The process data the tool maps: layout from the profile and the object dictionary, the
generated DBC (cantools), the compiled codec, refusals; PDO set-up by SDO against the drive."""

from __future__ import annotations

import dataclasses
import random
import subprocess
import sys

import can
import canopen
import cantools
import pytest

from commissioning.bus import DriveSession, open_bus, pdo
from commissioning.bus.pdo_setup import COB_ID_NOT_VALID
from commissioning.errors import UsageError
from commissioning.profiles import PdoMap, load_profile, resolve_units
from commissioning.profiles.model import ObjectRef
from dbc import DBC_PATH
from sim.drive import SimulatedDrive
from sim.plant import load_plant

SIM = load_profile("sim")
SIM_OD = canopen.import_od(str(SIM.eds), 1)
SIM_UNITS = resolve_units(SIM, {(0x6076, 0): 10000})


def sim_pd(node_id: int = 1, profile=SIM):
    return pdo.process_data(profile, canopen.import_od(str(SIM.eds), node_id), SIM_UNITS, node_id)


def test_the_sim_profile_maps_the_frames_of_the_simulators_dbc():
    """Same ids, lengths and bytes as dbc/drive.dbc (the simulator's own description)."""
    pd = sim_pd()
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert [c.cob_id for c in pd.rpdos] == [0x201, 0x301]
    assert [c.cob_id for c in pd.tpdos] == [0x181, 0x281]
    assert pd.sync_cob_id == 0x080
    assert pd.frame_of("torque").scale("torque") == pytest.approx(1e-6)
    assert pd.frame_of("position").scale("position") == pytest.approx(1e-5)
    rng = random.Random(1)
    for codec in pd.rpdos + pd.tpdos:
        theirs = db.get_message_by_frame_id(codec.cob_id)
        assert theirs.length == codec.dlc
        for _ in range(100):
            raws = [rng.randint(-(1 << (e.bits - 1)), (1 << (e.bits - 1)) - 1) if e.signed
                    else rng.randint(0, (1 << e.bits) - 1) for e in codec.entries]
            data = codec.struct.pack(*raws)
            decoded = theirs.decode(data, scaling=False, decode_choices=False)
            # the DBC names the pad bytes of RPDO2 not at all: compare the signals it has
            by_start = {s.start: s.name for s in theirs.signals}
            start = 0
            for e, raw in zip(codec.entries, raws):
                if start in by_start:
                    assert decoded[by_start[start]] == raw
                start += e.bits


@pytest.mark.parametrize("node_id", [2, 17, 127])
def test_node_id_offsets_every_pdo_but_sync(node_id):
    pd = sim_pd(node_id)
    assert [c.cob_id for c in pd.rpdos + pd.tpdos] == [0x200 + node_id, 0x300 + node_id,
                                                       0x180 + node_id, 0x280 + node_id]
    assert pd.sync_cob_id == 0x080


@pytest.mark.parametrize("node_id", [0, 128, 1.0])
def test_bad_node_id(node_id):
    with pytest.raises(UsageError, match="node id"):
        pdo.process_data(SIM, SIM_OD, SIM_UNITS, node_id)


def test_generated_dbc_loads_strictly_and_decodes_like_the_codec(tmp_path):
    pd = sim_pd(3)
    path = pdo.write_dbc(pd, tmp_path / "process-data.dbc")
    db = cantools.database.load_file(str(path), strict=True)
    msg = db.get_message_by_frame_id(0x183)  # TPDO1 of node 3
    data = pd.tpdos[0].struct.pack(0x0027, 10, -1234567)
    decoded = msg.decode(data)
    assert decoded["Statusword"] == 0x0027
    assert decoded["Torque_actual_fine"] == pytest.approx(-1.234567)
    assert [s.unit for s in db.get_message_by_frame_id(0x283).signals] == ["rad/s", "rad"]


def _with_pdo(profile, kind: str, maps):
    return dataclasses.replace(profile, **{kind: tuple(maps)})


@pytest.mark.parametrize("kind,maps,fragment", [
    ("tpdo", [PdoMap(1, (ObjectRef(0x6041), ObjectRef(0x6061), ObjectRef(0x2011))),
              PdoMap(2, (ObjectRef(0x606C), ObjectRef(0x6099)))], "0x6099"),  # not in the dictionary
    ("tpdo", [PdoMap(1, (ObjectRef(0x6041), ObjectRef(0x6061), ObjectRef(0x2011), ObjectRef(0x606C))),
              PdoMap(2, (ObjectRef(0x6064),))], "11 bytes"),  # more than a CAN frame
    ("tpdo", [PdoMap(1, (ObjectRef(0x6041), ObjectRef(0x6061), ObjectRef(0x2011))),
              PdoMap(2, (ObjectRef(0x606C),))], "position"),  # a role mapped nowhere
    ("rpdo", [PdoMap(1, (ObjectRef(0x6040), ObjectRef(0x6060), ObjectRef(0x603F))),
              PdoMap(2, (ObjectRef(0x60FF),))], "not writable"),  # a read-only object in an RPDO
    ("rpdo", [PdoMap(5, (ObjectRef(0x6040), ObjectRef(0x6060), ObjectRef(0x2010))),
              PdoMap(2, (ObjectRef(0x60FF),))], "PDOs 1..4"),
])
def test_mappings_the_tool_refuses(kind, maps, fragment):
    with pytest.raises(UsageError, match=fragment) as info:
        pdo.process_data(_with_pdo(SIM, kind, maps), SIM_OD, SIM_UNITS, 1)
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------- set-up by SDO
@pytest.fixture
def rig(request, tmp_path):
    channel = f"test_pdo_{request.node.name}"
    drive = SimulatedDrive(load_plant("rigid"), channel, interface="virtual", seed=1,
                           store_path=tmp_path / "store.json")
    bus = open_bus(interface="virtual", channel=channel)
    checker = canopen.Network(can.Bus(interface="virtual", channel=channel))
    checker.NOTIFIER_CYCLE = 0.05
    checker.connect()
    node = checker.add_node(1, str(SIM.eds))
    node.sdo.RESPONSE_TIMEOUT = 1.0
    yield bus, node
    checker.disconnect()
    bus.shutdown()
    drive.close()


def _mapping(node, kind: str, n: int) -> tuple:
    base_c, base_m = (0x1400, 0x1600) if kind == "RPDO" else (0x1800, 0x1A00)
    count = node.sdo[base_m + n - 1][0].raw
    return (node.sdo[base_c + n - 1][1].raw, node.sdo[base_c + n - 1][2].raw,
            tuple(node.sdo[base_m + n - 1][s].raw for s in range(1, count + 1)))


def test_the_tool_maps_its_pdos_and_restores_the_drives_own(rig):
    bus, node = rig
    # the drive starts with another TPDO2 (event-driven, velocity only) and a TPDO3 of its own
    node.sdo[0x1801][1].raw = 0x281 | COB_ID_NOT_VALID
    node.sdo[0x1A01][0].raw = 0
    node.sdo[0x1A01][1].raw = 0x606C0020
    node.sdo[0x1A01][0].raw = 1
    node.sdo[0x1801][2].raw = 255
    node.sdo[0x1801][1].raw = 0x281
    own = {("TPDO", 2): _mapping(node, "TPDO", 2), ("RPDO", 1): _mapping(node, "RPDO", 1)}
    with DriveSession(bus) as s:
        s.connect()
        assert _mapping(node, "TPDO", 2) == (0x281, 1, (0x606C0020, 0x60640020))
        assert _mapping(node, "RPDO", 1) == (0x201, 1, (0x60400010, 0x60600008, 0x20100020))
        axis = s.torque_axis()
        for _ in range(5):
            axis.apply(0.0)
        s.safe_stop()
    assert _mapping(node, "TPDO", 2) == own[("TPDO", 2)]
    assert _mapping(node, "RPDO", 1) == own[("RPDO", 1)]


def test_the_tools_mapping_stored_when_asked(rig, tmp_path):
    bus, node = rig
    with DriveSession(bus, store_pdo_mapping=True) as s:
        s.connect()
    assert _mapping(node, "TPDO", 2) == (0x281, 1, (0x606C0020, 0x60640020))
    assert (tmp_path / "store.json").exists()


def test_cantools_decodes_a_bus_log_with_the_dbc_the_session_wrote(rig, tmp_path):
    bus, _ = rig
    log = tmp_path / "bus.log"
    with DriveSession(bus, log_file=log) as s:
        s.connect()
        dbc = s.write_dbc(tmp_path / "process-data.dbc")
        axis = s.torque_axis()
        for _ in range(3):
            axis.apply(0.25)
        s.safe_stop()
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)],
                         input=log.read_text(), capture_output=True, text=True, check=False, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "Torque_set_point_fine: 0.25 Nm" in out.stdout
    assert "Statusword" in out.stdout and "Position_actual_value" in out.stdout


def test_a_cyclic_frame_reaches_a_virtual_receiver_as_a_plain_message_would():
    """The exchange's frames copy themselves cheaply for python-can's virtual bus: the receiver
    gets what python-can's own Message copy would give, and a later change of the frame's data
    (the next cycle's pack) does not reach the copy already sent."""
    import copy
    import uuid

    import can

    from commissioning.bus.cyclic import CyclicFrame

    fields = {"arbitration_id": 0x201, "is_extended_id": False, "data": bytearray(b"\x0f\x00\x0a\x10\x27"),
              "channel": "ch", "timestamp": 12.5}
    ours, theirs = copy.deepcopy(CyclicFrame(**fields)), copy.deepcopy(can.Message(**fields))
    assert ours.equals(theirs) and type(ours) is can.Message
    channel = f"frame-{uuid.uuid4().hex[:8]}"
    sender, receiver = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    try:
        frame = CyclicFrame(arbitration_id=0x201, is_extended_id=False, data=bytearray(b"\x01\x02"))
        sender.send(frame)
        frame.data[0] = 9
        got = receiver.recv(1.0)
        assert (got.arbitration_id, bytes(got.data), got.is_rx) == (0x201, b"\x01\x02", True)
    finally:
        sender.shutdown()
        receiver.shutdown()
