"""Cyclic process data: the PDO mapping the profile asks for, its DBC, and its codec.

The tool maps the PDOs it needs itself (:mod:`.pdo_setup`, CiA 301 by SDO), so the frames are
known from the drive profile's ``[pdo]`` (which object sits where), the drive's object
dictionary (each object's data type, hence its length and signedness) and the drive's units
(:class:`~commissioning.profiles.DriveUnits`: SI per count). :func:`process_data` builds that
layout for our node; :func:`build_database` writes it as a cantools database (a DBC written into
the output folder, so a ``--log-file`` decodes with ``python -m cantools decode``); and each
frame is compiled to one :class:`struct.Struct` for the hot path, checked once against
cantools' own ``encode``/``decode`` (about 0.3 us a frame instead of 5 us).

Roles name what the session reads and writes (:data:`RPDO_ROLES`, :data:`TPDO_ROLES`); other
mapped objects (a dummy pad, a second torque object) are sent as zero and not read.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path

from canopen.objectdictionary import datatypes as dt

from ..errors import UsageError

#: SYNC COB-ID (CiA 301 default; not offset by the node id).
SYNC_COB_ID = 0x080
#: CiA 301 predefined connection set: COB-ID of RPDO/TPDO 1..4 at node n is base + n.
RPDO_COB_BASE = (0x200, 0x300, 0x400, 0x500)
TPDO_COB_BASE = (0x180, 0x280, 0x380, 0x480)

#: What the session writes (the target velocity only for the velocity step: a drive without
#: cyclic synchronous velocity maps none; the torque offset 0x60B2, which cyclic synchronous
#: velocity adds to its loop's output, only for the load-torque step, where the profile maps it).
RPDO_ROLES = ("controlword", "mode", "torque", "target_velocity", "torque_offset")
REQUIRED_RPDO_ROLES = ("controlword", "mode", "torque")
#: What the session reads.
TPDO_ROLES = ("statusword", "mode_display", "torque_actual", "velocity", "position")

#: CiA 301 data type -> (bits, signed, struct code); the types a PDO of this tool may carry.
_TYPES = {dt.BOOLEAN: (8, False, "B"), dt.INTEGER8: (8, True, "b"), dt.UNSIGNED8: (8, False, "B"),
          dt.INTEGER16: (16, True, "h"), dt.UNSIGNED16: (16, False, "H"),
          dt.INTEGER32: (32, True, "i"), dt.UNSIGNED32: (32, False, "I")}


@dataclass(frozen=True)
class PdoEntry:
    """One mapped object: index, sub-index, length, signedness, role (or None), SI per count."""

    index: int
    subindex: int
    bits: int
    signed: bool
    name: str
    role: str | None = None
    scale: float = 1.0
    unit: str = ""

    @property
    def mapping_value(self) -> int:
        """The CiA 301 mapping entry: index << 16 | sub-index << 8 | length in bits."""
        return (self.index << 16) | (self.subindex << 8) | self.bits


@dataclass(frozen=True)
class FrameCodec:
    """One PDO compiled: its kind and number, COB-ID for our node, entries, struct layout."""

    kind: str  # "RPDO" or "TPDO"
    number: int
    cob_id: int
    entries: tuple[PdoEntry, ...]
    struct: struct.Struct

    @property
    def name(self) -> str:
        return f"{self.kind}{self.number}"

    @property
    def dlc(self) -> int:
        return self.struct.size

    @property
    def roles(self) -> tuple[str | None, ...]:
        return tuple(e.role for e in self.entries)

    def scale(self, role: str) -> float:
        return self.entries[self.roles.index(role)].scale

    def has(self, role: str) -> bool:
        return role in self.roles


@dataclass(frozen=True)
class ProcessData:
    """The PDOs the tool maps for one node, plus the SYNC id."""

    node_id: int
    rpdos: tuple[FrameCodec, ...]
    tpdos: tuple[FrameCodec, ...]
    sync_cob_id: int = SYNC_COB_ID

    def frame_of(self, role: str) -> FrameCodec:
        for f in self.rpdos + self.tpdos:
            if f.has(role):
                return f
        raise KeyError(role)


def _entry(od, ref, role: str | None, scale: float, unit: str, where: str) -> PdoEntry:
    index, sub = ref.index, ref.subindex
    if index < 0x20:  # a dummy entry: the index is the data type (CiA 301)
        data_type, name = index, f"Dummy{index:04X}"
    else:
        try:
            obj = od[index]
            var = obj[sub] if not hasattr(obj, "data_type") else obj
        except KeyError:
            raise UsageError(f"the profile maps {ref} in {where}, but the object dictionary has no such "
                             "object") from None
        data_type, name = var.data_type, var.name
        if where.startswith("RPDO") and not var.writable:
            raise UsageError(f"the profile maps {ref} ({name}) in {where}, but it is not writable")
    if data_type not in _TYPES:
        raise UsageError(f"{ref} ({name}) in {where} has data type 0x{data_type:02X}; a PDO of this tool "
                         "carries 8, 16 or 32-bit integers")
    bits, signed, _ = _TYPES[data_type]
    return PdoEntry(index, sub, bits, signed, name, role, scale, unit)


def _roles(profile, units) -> tuple[dict, dict]:
    """(object key -> (role, SI per count, unit)) for the RPDOs and the TPDOs."""
    t, v, x = profile.torque, profile.velocity, profile.position
    if t.fine_target is not None:
        torque_ref, torque_scale = t.fine_target.object, t.fine_target.scale_nm
    else:
        torque_ref, torque_scale = t.target, units.torque_nm_per_count
    if t.fine_actual is not None:
        actual_ref, actual_scale = t.fine_actual.object, t.fine_actual.scale_nm
    else:
        actual_ref, actual_scale = t.actual, units.torque_nm_per_count
    rx = {(0x6040, 0): ("controlword", 1.0, ""), (0x6060, 0): ("mode", 1.0, ""),
          torque_ref.key: ("torque", torque_scale, "Nm")}
    if v.target is not None:
        rx[v.target.key] = ("target_velocity", units.velocity_rad_s_per_count, "rad/s")
    if t.offset is not None and t.offset.key not in rx:  # in the same unit as the target torque
        rx[t.offset.key] = ("torque_offset", units.torque_nm_per_count, "Nm")
    tx = {(0x6041, 0): ("statusword", 1.0, ""), (0x6061, 0): ("mode_display", 1.0, ""),
          actual_ref.key: ("torque_actual", actual_scale, "Nm"),
          v.actual.key: ("velocity", units.velocity_rad_s_per_count, "rad/s"),
          x.actual.key: ("position", units.position_rad_per_count, "rad")}
    return rx, tx


def _compile(kind: str, number: int, node_id: int, entries: list[PdoEntry]) -> FrameCodec:
    bases = RPDO_COB_BASE if kind == "RPDO" else TPDO_COB_BASE
    if not 1 <= number <= len(bases):
        raise UsageError(f"{kind}{number}: the tool maps PDOs 1..4 (the CiA 301 predefined COB-IDs)")
    size = sum(e.bits for e in entries) // 8
    if size > 8:
        raise UsageError(f"{kind}{number} maps {size} bytes; a CAN PDO carries at most 8")
    fmt = "<" + "".join(_TYPES[_type_of(e)][2] for e in entries)
    return FrameCodec(kind, number, bases[number - 1] + node_id, tuple(entries), struct.Struct(fmt))


def _type_of(e: PdoEntry) -> int:
    for code, (bits, signed, _) in _TYPES.items():
        if bits == e.bits and signed == e.signed and code != dt.BOOLEAN:
            return code
    raise AssertionError(e)


def process_data(profile, od, units, node_id: int) -> ProcessData:
    """The PDO layout of the profile's ``[pdo]`` for ``node_id``, typed by ``od``, scaled by ``units``.

    Raises
    ------
    UsageError
        A mapped object the dictionary lacks or a PDO cannot carry, a PDO over 8 bytes, or a
        role the session needs (:data:`RPDO_ROLES`, :data:`TPDO_ROLES`) mapped nowhere.
    """
    if not (isinstance(node_id, int) and 1 <= node_id <= 127):
        raise UsageError(f"node id must be an integer 1..127, got {node_id!r}")
    rx, tx = _roles(profile, units)
    frames = {}
    for kind, maps, roles in (("RPDO", profile.rpdo, rx), ("TPDO", profile.tpdo, tx)):
        out = []
        for m in maps:
            where = f"{kind}{m.number}"
            entries = [_entry(od, ref, *roles.get(ref.key, (None, 1.0, "")), where=where) for ref in m.map]
            out.append(_compile(kind, m.number, node_id, entries))
        frames[kind] = tuple(out)
    pd = ProcessData(node_id, frames["RPDO"], frames["TPDO"])
    where = f"drive profile {profile.name!r}"
    for role in REQUIRED_RPDO_ROLES + TPDO_ROLES:
        try:
            pd.frame_of(role)
        except KeyError:
            raise UsageError(f"{where}: no PDO in [pdo] maps the {role.replace('_', ' ')} object") from None
    for codec in pd.rpdos + pd.tpdos:
        _self_check(codec, build_database(pd).get_message_by_frame_id(codec.cob_id))
    return pd


def _signal_name(entry: PdoEntry, taken: set[str]) -> str:
    base = re.sub(r"[^0-9A-Za-z]+", "_", entry.name).strip("_") or f"Object{entry.index:04X}"
    if base[0].isdigit():
        base = "O" + base
    name, n = base, 2
    while name in taken:
        name, n = f"{base}_{n}", n + 1
    taken.add(name)
    return name


def build_database(pd: ProcessData):
    """The process data as a cantools database (SYNC, the mapped RPDOs and TPDOs of our node)."""
    from cantools.database import Database
    from cantools.database.can import Message, Node, Signal
    from cantools.database.conversion import BaseConversion

    messages = [Message(frame_id=pd.sync_cob_id, name="SYNC", length=0, signals=[], senders=["Master"])]
    for codec in pd.rpdos + pd.tpdos:
        signals, start, taken = [], 0, set()
        sender, receiver = ("Master", "Drive") if codec.kind == "RPDO" else ("Drive", "Master")
        for e in codec.entries:
            comment = f"0x{e.index:04X}:{e.subindex:02X} {e.name}" + (f", {e.scale:g} {e.unit} per count" if e.unit else "")
            signals.append(Signal(
                name=_signal_name(e, taken), start=start, length=e.bits, byte_order="little_endian",
                is_signed=e.signed, conversion=BaseConversion.factory(scale=e.scale, offset=0),
                unit=e.unit or None, receivers=[receiver], comment=comment))
            start += e.bits
        messages.append(Message(
            frame_id=codec.cob_id, name=f"{codec.name}_node{pd.node_id}", length=codec.dlc, signals=signals,
            senders=[sender],
            comment=f"{codec.name} of node {pd.node_id}, mapped by the tool (CiA 301), transmission type 1 (SYNC)"))
    return Database(messages=messages, nodes=[Node("Master"), Node("Drive")],
                    version=f"servo-commissioning process data, node {pd.node_id}")


def write_dbc(pd: ProcessData, path: Path | str) -> Path:
    """Write :func:`build_database` as a DBC file (cantools' writer); returns the path."""
    path = Path(path)
    try:
        path.write_text(build_database(pd).as_dbc_string(), encoding="utf-8")
    except OSError as e:
        raise UsageError(f"cannot write the DBC {path}: {e}") from e
    return path


def _self_check(codec: FrameCodec, msg) -> None:
    """The compiled layout encodes and decodes like cantools does for the same message."""
    raws = []
    for i, e in enumerate(codec.entries):
        raws.append((-3 - 5 * i) if e.signed else (0x12 + 7 * i) & ((1 << e.bits) - 1))
    ours = codec.struct.pack(*raws)
    theirs = msg.encode({s.name: r for s, r in zip(msg.signals, raws)}, scaling=False, padding=False, strict=False)
    if bytes(theirs) != ours:
        raise UsageError(f"{codec.name}: cantools encodes {bytes(theirs).hex()}, the compiled layout {ours.hex()}")
    decoded = msg.decode(ours, decode_choices=False, scaling=False)
    if [decoded[s.name] for s in msg.signals] != raws:
        raise UsageError(f"{codec.name}: cantools decodes the compiled layout differently")
