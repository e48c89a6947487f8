"""The session against a drive played back from a candump of the VM run (tests/data/candump).

``commission`` ran over SocketCAN vcan0 in the qemu VM of tests/vcan against ``sim-drive`` as a
separate process, and candump logged the bus (tests/data/candump/SOURCE.md). Here the drive's
side of that log answers our session on a python-can virtual bus (tests/support/candump_replay.py:
it sends only frames of the log, the k-th SDO response to the k-th request, the k-th TPDO
frame to the k-th SYNC), and the session, driven through the steps ``commission`` takes, must
send the log's master frames one for one: NMT, the SDO set-up (identity, limits, the CiA 301
PDO mapping procedure), the CiA 402 enable by RPDO1 controlwords, every SYNC cycle, the safe
stop, the REAL64 tuning by segmented SDO, the velocity step in CSV, the store, the DCF export,
the mapping put back and NMT pre-operational on close. The experiment's long waits at zero
torque are cut out (two windows of its cycles are kept, see ``KEPT``).
"""

from __future__ import annotations

import json
import struct
import uuid
from pathlib import Path

import can
import pytest

from commissioning.bus import DriveSession
from commissioning.method import Result
from tests.support.candump_replay import NMT_ID, SYNC_ID, Capture, ReplayDrive

DATA = Path(__file__).parent / "data" / "candump"
LOG = DATA / "vcan-elastic-lockstep.log.gz"
NODE = 1
#: The experiment's cycles kept (0-based, from the first cycle after the NMT start): the
#: enable and the start at rest, and a window with torque (the friction ramps and a step);
#: the safe stop's cycles at the experiment's end are always kept.
KEPT = (range(120), range(495, 800))
#: SDO requests the tool makes now that it did not make in the logged run, with the answer of
#: the same drive (tests/data/candump/SOURCE.md): the supported drive modes 0x6502 at connect
#: (0x300: CSV and CST), read since 72b8eb7. Empty once the log is taken again.
INSERTED = {(0x600 + NODE, bytes.fromhex("4002650000000000")): bytes.fromhex("4302650000030000")}
#: The run's commands (tests/data/candump/commission.txt): the limits it lowered the drive's to.
TORQUE_LIMIT_NM, TRAVEL_RAD, SAMPLE_TIME_S = 10.0, 500.0, 1e-3


def _rpdo1(data: bytes) -> tuple[int, int, int]:
    """(controlword, mode, fine torque uNm) of the sim profile's RPDO1 (sim.toml [pdo])."""
    return struct.unpack("<HbI", data[:7])[:2] + struct.unpack("<i", data[3:7])


@pytest.fixture(scope="module")
def capture() -> tuple[Capture, int]:
    """The commission process's part of the log (a read-back process follows its NMT 0x80),
    with the experiment's cycles outside :data:`KEPT` cut out; and how many of the experiment's
    cycles come before the safe stop's."""
    full = Capture.read(LOG, NODE, stop_after=(NMT_ID, bytes([0x80, NODE])))
    start = full.master.index((NMT_ID, bytes([0x01, NODE])))
    first_sdo = next(i for i, (cob, _) in enumerate(full.master) if i > start and cob == 0x600 + NODE)
    spans = full.cycles()
    experiment = [(a, b) for a, b in spans if start < a < first_sdo]
    # the safe stop's own cycles end the experiment: zero torque with RPDO2, then disable voltage
    stop = next(k for k in range(len(experiment), 0, -1)
                if all(cob != 0x300 + NODE for cob, _ in full.master[slice(*experiment[k - 1])]))
    cut = full
    for lo, hi in reversed(list(zip([r.stop for r in KEPT], [r.start for r in KEPT[1:]] + [stop]))):
        cut = cut.without_cycles(lo, hi)
    return cut, sum(len(r) for r in KEPT)


@pytest.fixture(scope="module")
def result() -> Result:
    return Result.from_dict(json.loads((DATA / "result.json").read_text()))


def test_the_session_sends_what_the_vm_run_sent(capture, result, tmp_path):
    capture, torque_cycles = capture
    channel = f"replay-{uuid.uuid4().hex[:10]}"
    with ReplayDrive(capture, channel, INSERTED) as peer:
        bus = can.Bus(interface="virtual", channel=channel)
        session = DriveSession(bus, node_id=NODE, tpdo_timeout_s=2.0, sdo_timeout_s=2.0)
        try:
            info = session.connect()  # the profile by the identity the log's drive gives
            assert (info.profile, info.sample_time_s, info.device_name) == ("sim", SAMPLE_TIME_S, "sim-drive")
            assert info.supported_modes == 0x300  # the inserted answer, decoded
            session.limit_torque(TORQUE_LIMIT_NM)
            session.limit_travel(TRAVEL_RAD)
            axis = session.torque_axis()
            enabled = sum(1 for cob, _ in peer.received if cob == SYNC_ID)  # torque_axis()'s own cycles
            for a, b in capture.cycles()[enabled:torque_cycles]:
                rpdo1 = next(d for cob, d in capture.master[a:b] if cob == 0x200 + NODE)
                axis.apply(_rpdo1(rpdo1)[2] * 1e-6)
            session.safe_stop()
            sp = result.setpoint_filter
            previous = session.write_tuning(result.pi.kp, result.pi.ti, filters=list(result.biquads),
                                            setpoint_filters=list(sp.biquads) if sp is not None else [])
            pred = result.prediction
            session.velocity_step(pred.step_rad_s, pred.time_s[-1] - pred.time_s[0], SAMPLE_TIME_S)
            session.restore_limits()
            session.store_tuning(previous)
            session.export_dcf(tmp_path / "parameters.dcf")
        except Exception as e:  # the drive stops answering at the first frame the log does not have
            raise AssertionError(f"{e}; {peer.difference()}") from e
        finally:
            session.close()
            bus.shutdown()
        assert peer.mismatch is None and peer.received == capture.master, peer.difference()
        assert peer.inserted == list(INSERTED)  # each once, and nothing else the log lacks

    sent = capture.master
    # what the frames were, by protocol: NMT start and pre-operational on close
    assert [d for cob, d in sent if cob == NMT_ID] == [bytes([0x01, NODE]), bytes([0x80, NODE])]
    # CiA 402 by RPDO1: shutdown, switch on, enable operation in CST (mode 10), disable at the end
    words = [_rpdo1(d)[:2] for cob, d in sent if cob == 0x200 + NODE]
    assert words[:3] == [(0x06, 10), (0x07, 10), (0x0F, 10)]
    assert (0x0F, 9) in words and words[-1][0] == 0x00  # the velocity step in CSV, and the stop
    # the CiA 301 PDO mapping: COB-ID invalid, count 0, the entries, count, type, COB-ID valid
    rpdo1_setup = [d for cob, d in sent if cob == 0x600 + NODE and d[0] & 0xE0 == 0x20
                   and d[1:3] in (b"\x00\x14", b"\x00\x16")][:8]
    assert [(d[2] << 8 | d[1], d[3]) for d in rpdo1_setup] == [
        (0x1400, 1), (0x1600, 0), (0x1600, 1), (0x1600, 2), (0x1600, 3), (0x1600, 0), (0x1400, 2), (0x1400, 1)]
    assert rpdo1_setup[0][4:] == struct.pack("<I", 0x80000201) and rpdo1_setup[-1][4:] == struct.pack("<I", 0x201)
    assert sum(1 for cob, _ in sent if cob == SYNC_ID) == len(capture.tpdos[0x180 + NODE])
