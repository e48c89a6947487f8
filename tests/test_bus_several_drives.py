"""Several drives on one virtual bus: the tool addresses only its own node (NMT, SDO, PDO set-up),
leaves the other nodes' PDOs alone, and its SYNC does not upset them.

Three simulated drives with different profiles share one python-can virtual channel: the
simulator's own (node 1), the Elmo Gold DCF behind ``cia402`` (node 2), the EPOS4 EDS behind
``epos4`` (node 3). They are commissioned one after another with the library's
``commission(bus=...)``; a separate canopen master on its own Bus object watches the others.
"""

from __future__ import annotations

import uuid
from pathlib import Path

import can
import canopen
import pytest

from commissioning import commission
from commissioning.bus import open_bus
from commissioning.profiles import load_profile
from sim.drive import SimulatedDrive
from sim.plant import load_plant

EDS_DIR = Path(__file__).parent / "data" / "eds"
#: node -> (EDS or DCF the drive presents, its profile, what the operator gives for it)
DRIVES = {
    1: (load_profile("sim").eds, "sim", {}),
    2: (EDS_DIR / "Elmo_Gold.dcf", "cia402", {}),
    3: (EDS_DIR / "maxon_EPOS4_0110h_6551h.eds", "epos4", {"increments_per_rev": 65536, "rated_torque_nm": 10.0}),
}
LIMITS = {"torque_nm": 5.0, "speed_rad_s": 200.0, "position_rad": 100.0, "motor_inertia_kg_m2": 2.8e-4}


def _pdo_config(node) -> dict:
    """Every PDO of a node as its dictionary holds it: COB-ID, transmission type, mapping."""
    out = {}
    for comm, mapping in ((0x1400, 0x1600), (0x1800, 0x1A00)):
        for n in range(4):
            if comm + n not in node.object_dictionary:
                continue
            count = node.sdo[mapping + n][0].raw
            out[comm + n] = (node.sdo[comm + n][1].raw, node.sdo[comm + n][2].raw,
                             tuple(node.sdo[mapping + n][s].raw for s in range(1, count + 1)))
    return out


@pytest.fixture
def bus_with_three_drives():
    channel = f"several-{uuid.uuid4().hex[:8]}"
    drives = [SimulatedDrive(load_plant("rigid"), channel, interface="virtual", node_id=n, seed=n,
                             eds=None if profile == "sim" else eds, profile=profile)
              for n, (eds, profile, _) in DRIVES.items()]
    watcher = canopen.Network(can.Bus(interface="virtual", channel=channel))
    watcher.NOTIFIER_CYCLE = 0.05
    watcher.connect()
    nodes = {}
    for n, (eds, _, _) in DRIVES.items():
        nodes[n] = watcher.add_node(n, str(eds))
        nodes[n].sdo.RESPONSE_TIMEOUT = 2.0
    bus = open_bus(interface="virtual", channel=channel)
    yield bus, nodes, watcher
    bus.shutdown()
    watcher.disconnect()
    for d in drives:
        d.close()


def test_three_drives_commissioned_one_after_another(bus_with_three_drives):
    bus, nodes, watcher = bus_with_three_drives
    emcy = []
    for node in nodes.values():
        node.emcy.add_callback(emcy.append)
    before = {n: _pdo_config(node) for n, node in nodes.items()}
    for n, (eds, profile, session) in DRIVES.items():
        others = [m for m in nodes if m != n]
        seen_tpdo = []
        for m in others:  # the other drives' TPDO COB-IDs: they must stay silent through our SYNCs
            for cob_id, _type, _map in (c for i, c in before[m].items() if i >= 0x1800):
                watcher.subscribers.pop(cob_id & 0x7FF, None)
                watcher.subscribe(cob_id & 0x7FF, lambda *a, m=m: seen_tpdo.append(m))
        for cob_id, _type, _map in (c for i, c in before[n].items() if i >= 0x1800):
            watcher.subscribers.pop(cob_id & 0x7FF, None)
        result = commission(bus=bus, node_id=n, eds=eds, profile=profile, limits=LIMITS,
                            tpdo_timeout_s=1.0, **session)
        assert result.drive["profile"] == profile and result.drive["node_id"] == n
        assert result.model["k"] == pytest.approx(1 / 0.032, rel=0.05)  # 1/Bm of the rigid plant
        assert not seen_tpdo, f"node(s) {sorted(set(seen_tpdo))} sent PDOs while node {n} was commissioned"
        for m in others:  # left as they were: PDOs, disabled, NMT pre-operational
            assert _pdo_config(nodes[m]) == before[m], f"node {n}'s commissioning changed node {m}'s PDOs"
            assert nodes[m].sdo[0x6041].raw & 0x4F == 0x40, f"node {m} left SWITCH ON DISABLED"
        # and our own node got its mapping back when done
        assert _pdo_config(nodes[n]) == before[n]
    assert not [e for e in emcy if e.code & 0xFF00], [hex(e.code) for e in emcy]
