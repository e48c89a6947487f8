"""The drive's PDO engine (CiA 301): mapping from the object values, remapping by SDO, coding.

The PDOs are whatever the communication (0x1400.., 0x1800..) and mapping (0x1600.., 0x1A00..)
objects say, from the EDS's defaults (or a DCF's configured values) until a master changes them
by SDO, the CiA 301 way: set COB-ID bit 31 (PDO not valid), write count 0, the entries, the
count, clear bit 31. Writes out of that order are refused with the abort codes of CiA 301.

Transmission types: 1..240 every n-th SYNC; 0 on a SYNC when the data changed (acyclic
synchronous); 254/255 event-driven. The simulated drive has no clock of its own besides SYNC,
so an event-driven TPDO is sent at a SYNC when its data changed since it was last sent, and an
event-driven RPDO takes effect when it arrives (a synchronous one at the next SYNC). Inhibit
times and event timers are not simulated. Only byte-aligned entries of 8, 16, 32 or 64 bits.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Mapping
from dataclasses import dataclass

from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.sdo import SdoAbortedError

logger = logging.getLogger(__name__)

ABORT_VALUE_RANGE = 0x06090030  # value range of parameter exceeded
ABORT_DEVICE_STATE = 0x08000022  # data cannot be transferred because of the present device state
ABORT_NOT_MAPPABLE = 0x06040041  # object cannot be mapped to the PDO
ABORT_PDO_LENGTH = 0x06040042  # the number and length of the objects would exceed the PDO length

RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
PDO_RANGE = 0x200  # 512 PDOs of each direction
COB_INVALID = 1 << 31
COB_ID_MASK = 0x7FF
MAX_ENTRIES = 8
MAX_BITS = 64
#: CiA 301 dummy entries (data types mapped only to skip bytes in an RPDO).
DUMMY_INDICES = range(0x0001, 0x0008)
_DUMMY_BITS = {0x0001: 1, 0x0002: 8, 0x0003: 16, 0x0004: 32, 0x0005: 8, 0x0006: 16, 0x0007: 32}
SYNCHRONOUS_TYPES = range(0, 241)
EVENT_TYPES = (254, 255)


def is_pdo_parameter(index: int) -> bool:
    """True for the communication and mapping objects of any RPDO or TPDO."""
    return any(base <= index < base + PDO_RANGE for base in (RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP))


@dataclass(frozen=True)
class Entry:
    """One mapped object: its key, byte offset and struct format (None: a dummy, skipped)."""

    key: tuple[int, int]
    offset: int
    fmt: struct.Struct | None


@dataclass(frozen=True)
class Pdo:
    """One valid PDO as it is mapped now."""

    number: int
    cob_id: int
    transmission_type: int
    entries: tuple[Entry, ...]
    length: int  # bytes

    def decode(self, data: bytes) -> dict[tuple[int, int], int | float]:
        return {e.key: e.fmt.unpack_from(data, e.offset)[0] for e in self.entries if e.fmt is not None}

    def encode(self, values: Mapping[tuple[int, int], int | float]) -> bytes:
        out = bytearray(self.length)
        for e in self.entries:
            if e.fmt is not None:
                e.fmt.pack_into(out, e.offset, values[e.key])
        return bytes(out)


class PdoLengthError(ValueError):
    """An RPDO shorter than its mapping (CiA 301: not processed, EMCY 0x8210)."""


class PdoEngine:
    """The PDOs of one drive, read from ``values`` (the drive's object values, shared).

    Parameters
    ----------
    od : ObjectDictionary
        The drive's dictionary (data types, access, PDO mappability).
    values : dict
        The drive's current object values ``{(index, sub): value}``; the engine reads the PDO
        parameters from it and never writes it.
    """

    def __init__(self, od: ObjectDictionary, values: dict[tuple[int, int], object]):
        self.od = od
        self.values = values
        self._cache: tuple[dict[int, Pdo], list[Pdo]] | None = None
        self._last_sent: dict[int, bytes] = {}

    def invalidate(self) -> None:
        """Forget the compiled PDOs (after a write to a PDO parameter, a reset)."""
        self._cache = None
        self._last_sent.clear()

    # --- the PDOs as mapped now ------------------------------------------------------------
    def _compiled(self) -> tuple[dict[int, Pdo], list[Pdo]]:
        if self._cache is None:
            rpdos = {p.cob_id: p for p in self._valid(RPDO_COMM, RPDO_MAP)}
            self._cache = (rpdos, self._valid(TPDO_COMM, TPDO_MAP))
        return self._cache

    def rpdos(self) -> dict[int, Pdo]:
        """The valid RPDOs by COB-ID."""
        return self._compiled()[0]

    def tpdos(self) -> list[Pdo]:
        """The valid TPDOs, by number."""
        return self._compiled()[1]

    def _valid(self, comm: int, mapping: int) -> list[Pdo]:
        out = []
        for n in range(PDO_RANGE):
            cob = self.values.get((comm + n, 1))
            if cob is None:
                continue
            if cob & COB_INVALID or (comm + n) not in self.od or (mapping + n) not in self.od:
                continue
            count = self.values.get((mapping + n, 0), 0) or 0
            if count == 0:
                continue  # CiA 301: no mapped object, the mapping is disabled
            entries, offset = [], 0
            for sub in range(1, count + 1):
                raw = self.values.get((mapping + n, sub)) or 0
                index, subindex, bits = raw >> 16, (raw >> 8) & 0xFF, raw & 0xFF
                fmt = None if index in DUMMY_INDICES else self._struct(index, subindex)
                if index not in DUMMY_INDICES and (fmt is None or fmt.size * 8 != bits):
                    # a file's mapping of an object it does not have (or at another length):
                    # the drive does not use that PDO (a master's mapping is checked on writing)
                    logger.warning("PDO 0x%04X entry %d (0x%08X) maps nothing this drive has: "
                                   "the PDO is not used", mapping + n, sub, raw)
                    break
                entries.append(Entry((index, subindex), offset, fmt))
                offset += bits // 8
            else:
                out.append(Pdo(n + 1, cob & COB_ID_MASK, self.values.get((comm + n, 2), 255),
                               tuple(entries), offset))
        return out

    def _var(self, index: int, subindex: int) -> ODVariable | None:
        try:
            obj = self.od[index]
        except KeyError:
            return None
        if isinstance(obj, ODVariable):
            return obj if subindex == 0 else None
        try:
            return obj[subindex]
        except KeyError:
            return None

    def _struct(self, index: int, subindex: int) -> struct.Struct | None:
        var = self._var(index, subindex)
        if var is None or var.data_type not in var.STRUCT_TYPES:
            return None
        return struct.Struct("<" + var.STRUCT_TYPES[var.data_type].format.lstrip("<"))

    # --- reception and transmission --------------------------------------------------------
    def decode_rpdo(self, cob_id: int, data: bytes) -> tuple[Pdo, dict[tuple[int, int], int | float]] | None:
        """The RPDO at ``cob_id`` and the values it carries; None if no valid RPDO has it.

        Raises PdoLengthError for a frame shorter than the mapping."""
        pdo = self.rpdos().get(cob_id)
        if pdo is None:
            return None
        if len(data) < pdo.length:
            raise PdoLengthError(f"RPDO{pdo.number}: {len(data)} bytes, mapped {pdo.length}")
        return pdo, pdo.decode(bytes(data))

    def tpdo_frames(self, sync_count: int) -> list[tuple[int, bytes]]:
        """(COB-ID, data) of the TPDOs due at this SYNC (the ``sync_count``-th, from 1)."""
        frames = []
        for pdo in self.tpdos():
            data = pdo.encode(self.values)
            t = pdo.transmission_type
            if 1 <= t <= 240:
                due = sync_count % t == 0
            elif t == 0 or t in EVENT_TYPES:
                due = self._last_sent.get(pdo.number) != data
            else:
                due = False
            if due:
                self._last_sent[pdo.number] = data
                frames.append((pdo.cob_id, data))
        return frames

    # --- SDO writes to the PDO parameters (CiA 301) -----------------------------------------
    def check_write(self, index: int, subindex: int, value: int) -> None:
        """Raise SdoAbortedError for a write CiA 301 does not allow in the present state."""
        for comm, mapping, receive in ((RPDO_COMM, RPDO_MAP, True), (TPDO_COMM, TPDO_MAP, False)):
            if comm <= index < comm + PDO_RANGE:
                self._check_comm(index, subindex, value, receive)
            elif mapping <= index < mapping + PDO_RANGE:
                self._check_mapping(index, subindex, value, comm + index - mapping, receive)

    def _check_comm(self, index: int, subindex: int, value: int, receive: bool) -> None:
        valid = not self.values.get((index, 1), COB_INVALID) & COB_INVALID
        if subindex == 1 and valid and not value & COB_INVALID and (
                value & COB_ID_MASK) != (self.values[(index, 1)] & COB_ID_MASK):
            raise SdoAbortedError(ABORT_VALUE_RANGE)  # a valid PDO's COB-ID is changed via bit 31
        if subindex == 2:
            allowed = (set(SYNCHRONOUS_TYPES) | set(EVENT_TYPES)) if receive else (
                set(SYNCHRONOUS_TYPES) | {252, 253, *EVENT_TYPES})
            if value not in allowed:
                raise SdoAbortedError(ABORT_VALUE_RANGE)

    def _check_mapping(self, index: int, subindex: int, value: int, comm: int, receive: bool) -> None:
        if not self.values.get((comm, 1), COB_INVALID) & COB_INVALID:
            raise SdoAbortedError(ABORT_DEVICE_STATE)  # the PDO is valid: set COB-ID bit 31 first
        if subindex != 0:
            if self.values.get((index, 0), 0):
                raise SdoAbortedError(ABORT_DEVICE_STATE)  # write count 0 first
            if value:
                self._check_entry(value, receive)
            return
        if not 0 <= value <= MAX_ENTRIES:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        bits = 0
        for sub in range(1, value + 1):
            raw = self.values.get((index, sub)) or 0
            self._check_entry(raw, receive)
            bits += raw & 0xFF
        if bits > MAX_BITS:
            raise SdoAbortedError(ABORT_PDO_LENGTH)

    def _check_entry(self, raw: int, receive: bool) -> None:
        index, subindex, bits = raw >> 16, (raw >> 8) & 0xFF, raw & 0xFF
        if index in DUMMY_INDICES:
            if not receive or _DUMMY_BITS[index] != bits or bits % 8:
                raise SdoAbortedError(ABORT_NOT_MAPPABLE)
            return
        var = self._var(index, subindex)
        if var is None or not var.pdo_mappable or var.data_type not in var.STRUCT_TYPES or len(var) != bits:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        if receive and not var.writable or not receive and not var.readable:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

