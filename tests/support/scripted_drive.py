"""A CANopen CiA 402 drive played frame by frame from the standards, for testing the session
without our simulator.

:class:`ScriptedDrive` listens on its own python-can bus and answers as CiA 301 and CiA 402
(and the frame layouts of docs/drive-interface.md) say a drive does. It shares no code with
``sim/`` nor with the tool: no canopen ``LocalNode``, no EDS, no DBC. The SDO server is written
from CiA 301 (expedited and segmented upload and download, abort 0x06020000 for an object it
does not have); the process data are packed with ``struct`` from the table of the document;
the power state machine is CiA 402's, on the controlword of RPDO1 or an SDO write of 0x6040.

Its motion is scripted, not simulated: a rigid axis whose speed changes by the torque times
``gain_rad_s2_per_nm`` each cycle. Tests change its behaviour through its attributes
(:attr:`objects`, :attr:`heartbeat_ms`, :meth:`trip`, :meth:`stop_heartbeat`) and read what it
was sent (:attr:`rpdo1`, :attr:`sdo_writes`).
"""

from __future__ import annotations

import struct
import threading

import can

NMT_STATES = {"initialising": 0x00, "stopped": 0x04, "operational": 0x05, "pre-operational": 0x7F}
#: NMT command specifiers (CiA 301): start, stop, enter pre-operational, reset node, reset comm.
_NMT_NEXT = {0x01: "operational", 0x02: "stopped", 0x80: "pre-operational",
             0x81: "pre-operational", 0x82: "pre-operational"}

#: CiA 402 statusword patterns (bits 0-3, 5, 6) with "voltage enabled" (bit 4) where it belongs.
STATUSWORD = {"SWITCH ON DISABLED": 0x0040, "READY TO SWITCH ON": 0x0031, "SWITCHED ON": 0x0033,
              "OPERATION ENABLED": 0x0037, "QUICK STOP ACTIVE": 0x0017, "FAULT": 0x0008}

ABORT_NO_OBJECT = 0x06020000  # object does not exist in the object dictionary
ABORT_TOGGLE = 0x05030000  # toggle bit not alternated
ABORT_COMMAND = 0x05040001  # client/server command specifier not valid or unknown


def _next_state(state: str, cw: int, previous_cw: int) -> str:
    """CiA 402-2, "device control commands" on "state machine": the state after controlword
    ``cw`` (bits 0-3 and 7)."""
    if cw & 0x80:
        return "SWITCH ON DISABLED" if state == "FAULT" and not previous_cw & 0x80 else state
    if state == "FAULT":
        return state
    if not cw & 0x02:  # disable voltage: 7, 9, 10, 12
        return "SWITCH ON DISABLED"
    if not cw & 0x04:  # quick stop: 11 from OPERATION ENABLED, 7/10 elsewhere
        if state == "OPERATION ENABLED":
            return "QUICK STOP ACTIVE"
        return state if state in ("SWITCH ON DISABLED", "QUICK STOP ACTIVE") else "SWITCH ON DISABLED"
    if cw & 0x0F == 0x06:  # shutdown: 2, 6, 8
        return "READY TO SWITCH ON" if state != "QUICK STOP ACTIVE" else state
    if cw & 0x0F == 0x07:  # switch on (3) / disable operation (5)
        return {"READY TO SWITCH ON": "SWITCHED ON", "OPERATION ENABLED": "SWITCHED ON"}.get(state, state)
    if cw & 0x0F == 0x0F:  # enable operation: 4, 16; from READY TO SWITCH ON 3 then 4
        if state in ("SWITCHED ON", "QUICK STOP ACTIVE", "READY TO SWITCH ON"):
            return "OPERATION ENABLED"
    return state


class ScriptedDrive(can.Listener):
    """One node on ``channel`` of the virtual bus (see the module docstring); a context manager."""

    def __init__(self, channel: str, node_id: int = 1, *, heartbeat_ms: int = 50,
                 gain_rad_s2_per_nm: float = 2000.0, sample_time_us: int = 1000,
                 device_name: str = "Scripted CiA 402 servo, rev. B"):
        self.node_id = node_id
        self.gain = gain_rad_s2_per_nm
        self.lock = threading.RLock()
        # object dictionary: (index, sub) -> raw little-endian bytes, as the drive holds them
        u8, u16, u32, i32 = (lambda v: struct.pack("<B", v)), (lambda v: struct.pack("<H", v)), \
            (lambda v: struct.pack("<I", v)), (lambda v: struct.pack("<i", v))
        self.objects: dict[tuple[int, int], bytes] = {
            (0x1000, 0): u32(0x00020192),  # CiA 402 drive, servo
            (0x1001, 0): u8(0),
            (0x1006, 0): u32(sample_time_us),
            (0x1008, 0): device_name.encode(),
            (0x1017, 0): u16(heartbeat_ms),
            (0x1018, 1): u32(0x0000ABCD), (0x1018, 2): u32(0x402), (0x1018, 3): u32(0x00020001),
            (0x1018, 4): u32(12345678),
            (0x2010, 0): i32(0), (0x2011, 0): i32(0),
            (0x6040, 0): u16(0), (0x6041, 0): u16(STATUSWORD["SWITCH ON DISABLED"]),
            (0x603F, 0): u16(0),
            (0x6060, 0): struct.pack("<b", 0), (0x6061, 0): struct.pack("<b", 0),
            (0x6071, 0): struct.pack("<h", 0), (0x6072, 0): u16(1000), (0x6076, 0): u32(10000),
            (0x6080, 0): u32(3000), (0x607D, 1): i32(0), (0x607D, 2): i32(0), (0x60FF, 0): i32(0),
            (0x2100, 1): struct.pack("<d", 0.0), (0x2100, 2): struct.pack("<d", 0.0),
            **{(0x2101 + n, s): struct.pack("<d", 1.0 if s == 1 else 0.0)
               for n in range(4) for s in range(1, 6)},
            (0x1010, 1): u32(1), (0x1011, 1): u32(1),
            (0x6064, 0): i32(0), (0x606C, 0): i32(0), (0x6077, 0): struct.pack("<h", 0),
        }
        # PDOs as a drive ships them (CiA 301 communication and mapping objects): a default
        # mapping that is NOT the tool's, event-driven TPDOs (transmission type 0xFF); the
        # session has to map its own. Mapping entries: index << 16 | sub << 8 | bits.
        defaults = {
            ("R", 1): (0x200, 0xFF, [(0x6040, 0, 16)]),
            ("R", 2): (0x300, 0xFF, [(0x60FF, 0, 32)]),
            ("T", 1): (0x180, 0xFF, [(0x6041, 0, 16)]),
            ("T", 2): (0x280, 0xFF, [(0x6064, 0, 32)]),
            ("T", 3): (0x380, 0xFF, [(0x606C, 0, 32)]),
            ("T", 4): (0x480 | 0x80000000, 0xFF, []),
        }
        for (kind, n), (cob, ttype, entries) in defaults.items():
            comm, mapping = (0x1400, 0x1600) if kind == "R" else (0x1800, 0x1A00)
            self.objects[(comm + n - 1, 1)] = u32(cob + node_id if cob < 0x80000000 else cob + node_id)
            self.objects[(comm + n - 1, 2)] = u8(ttype)
            self.objects[(mapping + n - 1, 0)] = u8(len(entries))
            for sub in range(1, 9):
                e = entries[sub - 1] if sub <= len(entries) else (0, 0, 0)
                self.objects[(mapping + n - 1, sub)] = u32(e[0] << 16 | e[1] << 8 | e[2])
        self.nmt = "pre-operational"
        self.state = "SWITCH ON DISABLED"
        self.previous_cw = 0
        self.velocity_rad_s = 0.0
        self.position_rad = 0.0
        self.torque_nm = 0.0
        self.rpdo1: list[tuple[int, int, int]] = []  # (controlword, mode, torque µNm) latched
        self.sdo_writes: list[tuple[int, int, bytes]] = []
        self.syncs = 0
        self._pending_rpdo: dict[int, bytes] = {}  # RPDO number -> data, until SYNC
        self._upload: dict | None = None  # segmented upload in progress
        self._download: dict | None = None  # segmented download in progress
        self._trip_at: tuple[int, int, int] | None = None  # (sync count, EMCY code, byte 3)
        self._silent_tpdo_from: int | None = None
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)
        self._heartbeat = None
        if heartbeat_ms:
            self._heartbeat = self.bus.send_periodic(self._heartbeat_frame(), heartbeat_ms / 1000.0)

    # --- what a test scripts --------------------------------------------------------
    def trip(self, at_sync: int, emcy_code: int = 0x8400, byte3: int = 1) -> None:
        """At SYNC number ``at_sync``: FAULT (zero torque), EMCY ``emcy_code`` with the
        manufacturer byte 3 (the contract's limit-trip byte), error code 0x603F."""
        self._trip_at = (at_sync, emcy_code, byte3)

    def stop_heartbeat(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat.stop()
            self._heartbeat = None

    def value(self, index: int, sub: int = 0, fmt: str = "<I"):
        return struct.unpack(fmt, self.objects[(index, sub)])[0]

    def close(self) -> None:
        self.stop_heartbeat()
        self.notifier.stop()
        self.bus.shutdown()

    def __enter__(self) -> ScriptedDrive:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- frames ---------------------------------------------------------------------
    def _send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def _heartbeat_frame(self) -> can.Message:
        return can.Message(arbitration_id=0x700 + self.node_id, data=[NMT_STATES[self.nmt]],
                           is_extended_id=False)

    def _set_nmt(self, state: str) -> None:
        self.nmt = state
        if self._heartbeat is not None:
            self._heartbeat.modify_data(self._heartbeat_frame())

    def on_message_received(self, msg: can.Message) -> None:
        cob_id, data = msg.arbitration_id, bytes(msg.data)
        with self.lock:
            if cob_id == 0x000 and len(data) == 2 and data[1] in (0, self.node_id):
                nxt = _NMT_NEXT.get(data[0])
                if nxt is not None:
                    if nxt != "operational" and self.state == "OPERATION ENABLED":
                        self._set_power("SWITCH ON DISABLED")
                    self._set_nmt(nxt)
            elif cob_id == 0x600 + self.node_id and len(data) == 8:
                self._sdo(data)
            elif cob_id == 0x080:
                self._sync()
            elif self.nmt == "operational" and (n := self._rpdo_of(cob_id)) is not None:
                self._pending_rpdo[n] = data

    # --- CiA 402 and the cycle ---------------------------------------------------------
    def _set_power(self, state: str) -> None:
        self.state = state
        self.objects[(0x6041, 0)] = struct.pack("<H", STATUSWORD[state])

    def _controlword(self, cw: int) -> None:
        self._set_power(_next_state(self.state, cw, self.previous_cw))
        self.previous_cw = cw
        self.objects[(0x6040, 0)] = struct.pack("<H", cw)

    def _sync(self) -> None:
        self.syncs += 1
        if self.nmt != "operational":
            return
        pending, self._pending_rpdo = self._pending_rpdo, {}
        cw_before = self.value(0x6040, 0, "<H")
        for n, data in sorted(pending.items()):
            self._apply_rpdo(n, data)
        if 1 in pending:
            cw = self.value(0x6040, 0, "<H")
            mode = self.value(0x6060, 0, "<b")
            self.objects[(0x6061, 0)] = struct.pack("<b", mode)
            self.rpdo1.append((cw, mode, self.value(0x2010, 0, "<i")))
            self.previous_cw = cw_before
            self._controlword(cw)
        if self._trip_at is not None and self.syncs >= self._trip_at[0] and self.state != "FAULT":
            _, code, byte3 = self._trip_at
            self._set_power("FAULT")
            self.objects[(0x603F, 0)] = struct.pack("<H", code)
            self._send(0x080 + self.node_id, struct.pack("<HB", code, 0x01) + bytes([byte3, 0, 0, 0, 0]))
        mode = struct.unpack("<b", self.objects[(0x6061, 0)])[0]
        torque = 0.0
        if self.state == "OPERATION ENABLED" and mode == 10:
            torque = struct.unpack("<i", self.objects[(0x2010, 0)])[0] * 1e-6
        self.torque_nm = torque
        ts = self.value(0x1006) * 1e-6
        self.position_rad += self.velocity_rad_s * ts + 0.5 * self.gain * torque * ts * ts
        self.velocity_rad_s += self.gain * torque * ts
        self.objects[(0x2011, 0)] = struct.pack("<i", round(torque * 1e6))
        self.objects[(0x606C, 0)] = struct.pack("<i", round(self.velocity_rad_s * 1e6))
        self.objects[(0x6064, 0)] = struct.pack("<i", round(self.position_rad * 1e5))
        for n in range(1, 5):
            self._send_tpdo(n)

    # --- CiA 301 PDOs: by their communication and mapping objects ----------------------
    def _mapping(self, index: int) -> list[tuple[int, int, int]]:
        count = self.value(index, 0, "<B")
        out = []
        for sub in range(1, count + 1):
            v = self.value(index, sub)
            out.append((v >> 16, (v >> 8) & 0xFF, v & 0xFF))
        return out

    def _rpdo_of(self, cob_id: int) -> int | None:
        for n in range(1, 5):
            cob = self.objects.get((0x1400 + n - 1, 1))
            if cob is not None and not struct.unpack("<I", cob)[0] & 0x80000000 \
                    and struct.unpack("<I", cob)[0] & 0x7FF == cob_id:
                return n
        return None

    def _apply_rpdo(self, n: int, data: bytes) -> None:
        entries = self._mapping(0x1600 + n - 1)
        if len(data) < sum(bits for *_, bits in entries) // 8:
            return  # shorter than its mapping: not taken (CiA 301)
        pos = 0
        for index, sub, bits in entries:
            size = bits // 8
            if index >= 0x1000:  # below: a dummy entry (its data type's index), skipped
                self.objects[(index, sub)] = data[pos:pos + size]
            pos += size

    def _send_tpdo(self, n: int) -> None:
        cob = self.value(0x1800 + n - 1, 1)
        ttype = self.value(0x1800 + n - 1, 2, "<B")
        if cob & 0x80000000 or not 1 <= ttype <= 240:  # not valid, or not synchronous
            return
        if ttype > 1 and self.syncs % ttype:
            return
        data = b"".join(self.objects[(index, sub)][:bits // 8]
                        for index, sub, bits in self._mapping(0x1A00 + n - 1))
        self._send(cob & 0x7FF, data)

    # --- CiA 301 SDO server --------------------------------------------------------------
    def _abort(self, index: int, sub: int, code: int) -> None:
        self._upload = self._download = None
        self._send(0x580 + self.node_id, struct.pack("<BHBI", 0x80, index, sub, code))

    def _sdo(self, data: bytes) -> None:
        ccs = data[0] >> 5
        index, sub = struct.unpack_from("<HB", data, 1)
        if ccs == 4:  # abort from the client
            self._upload = self._download = None
            return
        if ccs == 2:  # initiate upload
            value = self.objects.get((index, sub))
            if value is None:
                return self._abort(index, sub, ABORT_NO_OBJECT)
            if len(value) <= 4:  # expedited, size indicated: 0x43 | (4 - n) << 2
                self._send(0x580 + self.node_id, bytes([0x43 | ((4 - len(value)) << 2)])
                           + data[1:4] + value.ljust(4, b"\0"))
            else:  # segmented: initiate response with the size, then 7 bytes a segment
                self._upload = dict(value=value, pos=0, toggle=0, index=index, sub=sub)
                self._send(0x580 + self.node_id, bytes([0x41]) + data[1:4] + struct.pack("<I", len(value)))
            return
        if ccs == 3:  # upload segment
            up = self._upload
            if up is None:
                return self._abort(0, 0, ABORT_COMMAND)
            toggle = (data[0] >> 4) & 1
            if toggle != up["toggle"]:
                return self._abort(up["index"], up["sub"], ABORT_TOGGLE)
            chunk = up["value"][up["pos"]:up["pos"] + 7]
            up["pos"] += len(chunk)
            last = up["pos"] >= len(up["value"])
            head = (toggle << 4) | ((7 - len(chunk)) << 1) | (1 if last else 0)  # scs 0
            self._send(0x580 + self.node_id, bytes([head]) + chunk.ljust(7, b"\0"))
            up["toggle"] ^= 1
            if last:
                self._upload = None
            return
        if ccs == 1:  # initiate download
            if (index, sub) not in self.objects:
                return self._abort(index, sub, ABORT_NO_OBJECT)
            e, s = data[0] & 0x02, data[0] & 0x01
            if e:  # expedited
                n = 4 - ((data[0] >> 2) & 0x03) if s else 4
                self._store(index, sub, data[4:4 + n])
            else:
                size = struct.unpack_from("<I", data, 4)[0] if s else None
                self._download = dict(index=index, sub=sub, size=size, buf=b"", toggle=0)
            self._send(0x580 + self.node_id, bytes([0x60]) + data[1:4] + bytes(4))
            return
        if ccs == 0:  # download segment
            dn = self._download
            if dn is None:
                return self._abort(0, 0, ABORT_COMMAND)
            toggle = (data[0] >> 4) & 1
            if toggle != dn["toggle"]:
                return self._abort(dn["index"], dn["sub"], ABORT_TOGGLE)
            n = 7 - ((data[0] >> 1) & 0x07)
            dn["buf"] += data[1:1 + n]
            self._send(0x580 + self.node_id, bytes([0x20 | (toggle << 4)]) + bytes(7))
            dn["toggle"] ^= 1
            if data[0] & 0x01:  # last segment
                self._download = None
                self._store(dn["index"], dn["sub"], dn["buf"])
            return
        self._abort(index, sub, ABORT_COMMAND)

    def _store(self, index: int, sub: int, raw: bytes) -> None:
        self.sdo_writes.append((index, sub, bytes(raw)))
        if index == 0x6040:
            self._controlword(struct.unpack("<H", raw[:2])[0])
        else:
            self.objects[(index, sub)] = bytes(raw)
