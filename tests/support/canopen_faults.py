"""A misbehaving CANopen drive, played on the frames: hooks for :class:`FaultyBus`.

Each hook is a small callable ``hook(msg, direction, bus) -> msg | None`` (see
:class:`tests.support.faultybus.Hook`), passed as ``FaultyBus(..., hooks=[...])``:

- :class:`SdoAborts`: an SDO download (write) of given objects is answered with an abort
  frame and never reaches the drive (e.g. the store command 0x1010 failing);
- :class:`CorruptUploads`: the answer to an SDO upload (read) of given objects has a bit
  flipped (a read-back mismatch);
- :class:`RefuseTransitions`: CiA 402 commands the "drive" ignores (the controlword, in RPDO1
  or an SDO write of 0x6040, is rewritten on its way so the drive stays put);
- :class:`TripDrive`: at a moment, the drive is sent, as a second master would, an SDO write
  of 0x6080 (max speed) = 0, so it trips over-speed on its own (a real EMCY and FAULT).

Which frames belong to whom follows the CANopen predefined connection set (CiA 301): a frame
whose COB-ID has function code EMCY, TPDO1-4, SDO server-to-client or heartbeat comes *from*
node ``cob_id & 0x7F`` (:func:`frames_from_node`); SDO client-to-server (0x600 + n) and RPDO1-4
go *to* it. A hook works on either side of the drive: ``direction`` says whether the bus's
user sends the frame (``"tx"``) or receives it (``"rx"``).
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Iterable, Mapping

import can

from .faultybus import FaultyBus, Trigger, as_trigger, copy_frame

SYNC_ID = 0x080
SDO_RESPONSE_BASE = 0x580
SDO_REQUEST_BASE = 0x600
RPDO1_BASE = 0x200
#: Function codes (cob_id >> 7) of the frames a node sends: EMCY, TPDO1-4, SDO answer, heartbeat.
_FROM_NODE_FUNCTIONS = (0x1, 0x3, 0x5, 0x7, 0x9, 0xB, 0xE)

#: SDO abort codes used by the campaign (CiA 301).
ABORT_HARDWARE = 0x06060000  # access failed due to a hardware error
ABORT_CANNOT_STORE = 0x08000020  # data cannot be transferred or stored
ABORT_VALUE_RANGE = 0x06090030  # value range of parameter exceeded

#: CiA 402 commands a test may refuse, with the controlword bit whose clearing turns the
#: command into the one that keeps the drive where it is.
REFUSABLE = {
    "shutdown": 0x02,  # 0x06 -> 0x04 (disable voltage: stays SWITCH ON DISABLED)
    "switch_on": 0x01,  # 0x07 -> 0x06 (shutdown: stays READY TO SWITCH ON)
    "enable_operation": 0x08,  # 0x0F -> 0x07 (switch on: stays SWITCHED ON)
}


def frame_node(cob_id: int) -> int | None:
    """Node id a frame comes from (EMCY, TPDO, SDO answer, heartbeat), else None."""
    if cob_id == SYNC_ID or cob_id > 0x7FF:
        return None
    node = cob_id & 0x7F
    if node and (cob_id >> 7) in _FROM_NODE_FUNCTIONS:
        return node
    return None


def frames_from_node(node_id: int) -> frozenset[int]:
    """Every COB-ID node ``node_id`` sends (for ``FaultyBus(silent_ids=...)``: the drive "dies")."""
    return frozenset((function << 7) | node_id for function in _FROM_NODE_FUNCTIONS)


def _sdo_request(msg: can.Message) -> tuple[int, int, int, int] | None:
    """``(node, command specifier, index, subindex)`` of an SDO request frame, else None."""
    cob_id = msg.arbitration_id
    if not (SDO_REQUEST_BASE < cob_id < SDO_REQUEST_BASE + 0x80 and msg.dlc == 8):
        return None
    index, sub = struct.unpack_from("<HB", msg.data, 1)
    return cob_id - SDO_REQUEST_BASE, msg.data[0] >> 5, index, sub


def _sdo_response_node(msg: can.Message) -> int | None:
    cob_id = msg.arbitration_id
    if SDO_RESPONSE_BASE < cob_id < SDO_RESPONSE_BASE + 0x80 and msg.dlc == 8:
        return cob_id - SDO_RESPONSE_BASE
    return None


def _answer(bus: FaultyBus, node: int, data: bytes, request_direction: str) -> None:
    """Answer an SDO request in place of the drive, towards the client."""
    frame = can.Message(arbitration_id=SDO_RESPONSE_BASE + node, data=data, is_extended_id=False)
    if request_direction == "tx":  # our user is the client
        bus.deliver(frame)
    else:  # our user is the drive: the client is on the bus
        bus.transmit(frame)


def _occurrences(value) -> frozenset[int] | None:
    return None if value is None else frozenset(value)


class SdoAborts:
    """SDO writes of given objects answered with an abort, never reaching the drive.

    ``rules``: ``{(index, subindex) or index: abort code or (abort code, occurrences)}``; with
    occurrences only those writes of each object (1 = its first through the bus) abort.
    """

    def __init__(self, rules: Mapping):
        self.rules: dict = {}
        for key, code in rules.items():
            if isinstance(code, (list, tuple)):
                code, occurrences = int(code[0]), _occurrences(code[1])
            else:
                code, occurrences = int(code), None
            self.rules[tuple(key) if isinstance(key, (list, tuple)) else int(key)] = (code, occurrences)
        self._count: Counter[tuple[int, int]] = Counter()

    def __call__(self, msg: can.Message, direction: str, bus: FaultyBus) -> can.Message | None:
        req = _sdo_request(msg)
        if req is None or req[1] != 1:  # not an initiate download
            return msg
        node, _ccs, index, sub = req
        self._count[(index, sub)] += 1
        rule = self.rules.get((index, sub), self.rules.get(index))
        if rule is None or rule[1] is not None and self._count[(index, sub)] not in rule[1]:
            return msg
        bus.stats["sdo_aborted"] += 1
        _answer(bus, node, bytes([0x80]) + struct.pack("<HBI", index, sub, rule[0]), direction)
        return None


class CorruptUploads:
    """The answer to an SDO read of given objects with one bit flipped: for a REAL64 (segmented
    answer) the exponent's lowest bit, so the value read is doubled or halved; for an
    expedited answer the lowest bit.

    ``objects``: iterable of ``(index, subindex)`` (every read) or a mapping
    ``{(index, subindex): occurrences}`` (only those reads, 1 = the first through the bus).
    """

    def __init__(self, objects: Iterable | Mapping):
        if isinstance(objects, Mapping):
            self.objects = {tuple(k): _occurrences(v) for k, v in objects.items()}
        else:
            self.objects = {tuple(k): None for k in objects}
        self._count: Counter[tuple[int, int]] = Counter()
        self._pending: dict[int, bool] = {}  # node -> its next upload answer is to corrupt

    def __call__(self, msg: can.Message, direction: str, bus: FaultyBus) -> can.Message | None:
        req = _sdo_request(msg)
        if req is not None:
            node, ccs, index, sub = req
            if ccs == 2:  # initiate upload
                key = (index, sub)
                self._count[key] += 1
                self._pending[node] = key in self.objects and (
                    self.objects[key] is None or self._count[key] in self.objects[key])
            return msg
        node = _sdo_response_node(msg)
        if node is None or not self._pending.get(node):
            return msg
        scs = msg.data[0] >> 5
        if scs == 2 and msg.data[0] & 0x02:  # expedited upload answer: value in bytes 4..7
            msg = copy_frame(msg)
            msg.data[4] ^= 0x01
        elif scs == 0:  # first segment: bytes 1..7 carry the value's bytes 0..6
            msg = copy_frame(msg)
            msg.data[7] ^= 0x10  # REAL64 byte 6, bit 4: the lowest exponent bit
        else:
            return msg
        self._pending[node] = False
        bus.stats["upload_corrupted"] += 1
        return msg


def _command_of(controlword: int) -> str | None:
    if controlword & 0x80:
        return None  # fault reset
    if controlword & 0x87 == 0x06:
        return "shutdown"
    if controlword & 0x8F == 0x07:
        return "switch_on"
    if controlword & 0x8F == 0x0F:
        return "enable_operation"
    return None


class RefuseTransitions:
    """CiA 402 commands (keys of :data:`REFUSABLE`) the drive ignores: the controlword, in
    RPDO1 or an SDO write of 0x6040, is rewritten on its way into the command that keeps the
    drive where it is. Commands towards safety (disable voltage, quick stop, fault reset) pass."""

    def __init__(self, commands: Iterable[str]):
        self.commands = frozenset(commands)
        unknown = self.commands - set(REFUSABLE)
        if unknown:
            raise ValueError(f"cannot refuse {sorted(unknown)}; known: {sorted(REFUSABLE)}")

    def _refuse(self, controlword: int, bus: FaultyBus) -> int:
        command = _command_of(controlword)
        if command in self.commands:
            bus.stats[f"refused_{command}"] += 1
            return controlword & ~REFUSABLE[command]
        return controlword

    def __call__(self, msg: can.Message, direction: str, bus: FaultyBus) -> can.Message | None:
        req = _sdo_request(msg)
        if req is not None:
            if req[1:] == (1, 0x6040, 0) and msg.data[0] & 0x02:  # expedited write of 0x6040
                offset = 4
            else:
                return msg
        elif RPDO1_BASE < msg.arbitration_id < RPDO1_BASE + 0x80 and msg.dlc >= 2:
            offset = 0
        else:
            return msg
        cw = struct.unpack_from("<H", msg.data, offset)[0]
        new = self._refuse(cw, bus)
        if new == cw:
            return msg
        msg = copy_frame(msg)
        struct.pack_into("<H", msg.data, offset, new)
        return msg


class TripDrive:
    """At ``at``, send node ``node_id`` an SDO write 0x6080 = 0 rpm (as a second master would),
    so it trips over-speed on its own: EMCY 0x8400 and FAULT. Its SDO answer is swallowed. On
    the drive side the request reaches the drive through its own receive; on the master side it
    goes out on the bus."""

    def __init__(self, at: Trigger | Mapping, node_id: int):
        self.at = as_trigger(at)
        self.node_id = int(node_id)
        self.done = False
        self._swallow = 0

    def __call__(self, msg: can.Message, direction: str, bus: FaultyBus) -> can.Message | None:
        if self._swallow and _sdo_response_node(msg) == self.node_id:
            self._swallow -= 1
            bus.stats["sdo_swallowed"] += 1
            return None
        if not self.done and self.at.observe(msg.arbitration_id, bus.elapsed_s):
            self.done = True
            request = can.Message(arbitration_id=SDO_REQUEST_BASE + self.node_id, is_extended_id=False,
                                  data=bytes([0x23]) + struct.pack("<HBI", 0x6080, 0, 0))
            self._swallow += 1
            bus.stats["drive_fault_injected"] += 1
            bus.deliver(request)  # drive side: reaches the drive through its own receive
            try:  # master side: reaches the drive over the bus
                bus.transmit(request)
            except can.CanError:
                pass
        return msg
