"""The drive's object dictionary as a table, and the generator of ``sim/data/drive.eds``.

The EDS file is the artefact the drive and the tool load (``from sim import EDS_PATH``); this
table is where it comes from. Regenerate after a change with ``python -m sim.objects`` (a test
checks that the committed file still matches the table). Units are those of
docs/drive-interface.md.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

from canopen import objectdictionary as odm
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable

from . import EDS_PATH
from .loop import PASS_THROUGH

U8, U16, U32 = odm.UNSIGNED8, odm.UNSIGNED16, odm.UNSIGNED32
I8, I16, I32 = odm.INTEGER8, odm.INTEGER16, odm.INTEGER32
F64, F32, VSTR = odm.REAL64, odm.REAL32, odm.VISIBLE_STRING

NODE_ID_DEFAULT = 1
DEVICE_NAME = "sim-drive"
VENDOR_ID = 0x00000CAF  # not a registered vendor: a simulator
PRODUCT_CODE = 0x00000402
REVISION = 0x00010000
SAVE_SIGNATURE = 0x65766173  # "save", CiA 301 0x1010
LOAD_SIGNATURE = 0x64616F6C  # "load", CiA 301 0x1011
SUPPORTED_CYCLES_US = (250, 500, 1000, 2000, 4000, 8000)
MODE_CSV = 9
MODE_CST = 10
SUPPORTED_MODES = (0, MODE_CSV, MODE_CST)  # 0 = no mode: zero torque
# 0x6502 bit 8 = cyclic synchronous velocity, bit 9 = cyclic synchronous torque (CiA 402)
SUPPORTED_MODES_BITS = (1 << 8) | (1 << 9)

DEFAULT_RATED_TORQUE_MNM = 10000  # 10 Nm, the paper's torque limit
DEFAULT_MAX_TORQUE_PERMILLE = 1000
DEFAULT_MAX_SPEED_RPM = 3000  # 314 rad/s, above the paper's 300 rad/s speed limit (Table 1)
DEFAULT_HEARTBEAT_MS = 100
BIQUAD_NAMES = ("b0", "b1", "b2", "a1", "a2")
#: The drive profile whose tuning objects (velocity loop, filter slots) the drive's own
#: dictionary holds, as REAL64: commissioning/profiles/sim.toml says which they are.
OWN_PROFILE = "sim"
# What "store parameters" (0x1010) keeps: sim.dictionary.stored_keys, from the drive profile.

# Process-data mapping (docs/drive-interface.md, "Process data"): (index, subindex, bits).
# 0x0006 is the CiA 301 dummy UNSIGNED16 entry: RPDO2's two pad bytes.
RPDO_MAPPING = {
    1: (0x200, [(0x6040, 0, 16), (0x6060, 0, 8), (0x2010, 0, 32)]),
    2: (0x300, [(0x60FF, 0, 32), (0x6071, 0, 16), (0x0006, 0, 16)]),
}
TPDO_MAPPING = {
    1: (0x180, [(0x6041, 0, 16), (0x6061, 0, 8), (0x2011, 0, 32)]),
    2: (0x280, [(0x606C, 0, 32), (0x6064, 0, 32)]),
}
# The object behind each signal of dbc/drive.dbc (a test checks it against the mapping above).
PDO_SIGNALS: dict[str, tuple[int, int]] = {
    "Controlword": (0x6040, 0),
    "ModesOfOperation": (0x6060, 0),
    "TorqueSetpointFine": (0x2010, 0),
    "TargetVelocity": (0x60FF, 0),
    "TargetTorque": (0x6071, 0),
    "Statusword": (0x6041, 0),
    "ModesOfOperationDisplay": (0x6061, 0),
    "TorqueActualFine": (0x2011, 0),
    "VelocityActual": (0x606C, 0),
    "PositionActual": (0x6064, 0),
}


def _var(name, index, sub, data_type, access, default=None, minimum=None, maximum=None,
         relative=False) -> ODVariable:
    v = ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    if default is not None:
        v.default = default
    v.min = minimum
    v.max = maximum
    v.relative = relative
    v.pdo_mappable = access in ("rww", "rwr")  # the process data
    return v


def _record(name, index, members) -> ODRecord:
    rec = ODRecord(name, index)
    count = _var("Highest sub-index supported", index, 0, U8, "const", len(members))
    rec.add_member(count)
    for sub, (mname, dtype, access, default) in enumerate(members, start=1):
        rec.add_member(_var(mname, index, sub, dtype, access, default))
    return rec


def build_object_dictionary() -> ObjectDictionary:
    """Return the drive's object dictionary for node 1 (COB-IDs of node 1, see the contract)."""
    od = ObjectDictionary()
    od.node_id = NODE_ID_DEFAULT
    od.device_information.product_name = DEVICE_NAME
    od.device_information.vendor_name = "servo-commissioning simulator"
    od.device_information.vendor_number = VENDOR_ID
    od.device_information.product_number = PRODUCT_CODE
    od.device_information.revision_number = REVISION
    od.device_information.order_code = "SIM-402"
    od.device_information.simple_boot_up_slave = True
    for rate in (125, 250, 500, 1000):
        od.device_information.allowed_baudrates.add(rate * 1000)
    add = od.add_object

    add(_var("Device type", 0x1000, 0, U32, "ro", 0x00020192))  # CiA 402 servo drive
    add(_var("Error register", 0x1001, 0, U8, "ro", 0))
    add(_var("COB-ID SYNC", 0x1005, 0, U32, "rw", 0x80))
    add(_var("Communication cycle period", 0x1006, 0, U32, "rw", 1000))
    add(_var("Manufacturer device name", 0x1008, 0, VSTR, "const", DEVICE_NAME))
    add(_record("Store parameters", 0x1010, [("Save all parameters", U32, "rw", 1)]))
    add(_record("Restore default parameters", 0x1011,
                [("Restore all default parameters", U32, "rw", 1)]))
    add(_var("Producer heartbeat time", 0x1017, 0, U16, "rw", DEFAULT_HEARTBEAT_MS))
    add(_record("Identity object", 0x1018, [
        ("Vendor-ID", U32, "ro", VENDOR_ID),
        ("Product code", U32, "ro", PRODUCT_CODE),
        ("Revision number", U32, "ro", REVISION),
        ("Serial number", U32, "ro", 1),
    ]))
    # Dummy entry for PDO padding (CiA 301 data type 0x0006 = UNSIGNED16).
    # canopen's EDS writer declares it in [DummyUsage] when the name is "Dummy0006".
    add(_var("Dummy0006", 0x0006, 0, U16, "const"))

    for pdo, (base, entries) in RPDO_MAPPING.items():
        _add_pdo(add, 0x1400 + pdo - 1, 0x1600 + pdo - 1, f"RPDO{pdo}", base, entries)
    for pdo, (base, entries) in TPDO_MAPPING.items():
        _add_pdo(add, 0x1800 + pdo - 1, 0x1A00 + pdo - 1, f"TPDO{pdo}", base, entries)

    add(_var("Torque set-point fine", 0x2010, 0, I32, "rww", 0))
    add(_var("Torque actual fine", 0x2011, 0, I32, "rwr", 0))
    _add_own_tuning_objects(add, own_profile())

    add(_var("Error code", 0x603F, 0, U16, "ro", 0))
    add(_var("Controlword", 0x6040, 0, U16, "rww", 0))
    add(_var("Statusword", 0x6041, 0, U16, "rwr", 0))
    add(_var("Modes of operation", 0x6060, 0, I8, "rww", 0))
    add(_var("Modes of operation display", 0x6061, 0, I8, "rwr", 0))
    add(_var("Position actual value", 0x6064, 0, I32, "rwr", 0))
    add(_var("Velocity actual value", 0x606C, 0, I32, "rwr", 0))
    add(_var("Target torque", 0x6071, 0, I16, "rww", 0))
    add(_var("Max torque", 0x6072, 0, U16, "rw", DEFAULT_MAX_TORQUE_PERMILLE))
    add(_var("Motor rated torque", 0x6076, 0, U32, "rw", DEFAULT_RATED_TORQUE_MNM))
    add(_var("Torque actual value", 0x6077, 0, I16, "rwr", 0))
    limit = ODArray("Software position limit", 0x607D)
    limit.add_member(_var("Highest sub-index supported", 0x607D, 0, U8, "const", 2))
    limit.add_member(_var("Min position limit", 0x607D, 1, I32, "rw", 0))
    limit.add_member(_var("Max position limit", 0x607D, 2, I32, "rw", 0))
    add(limit)
    add(_var("Max motor speed", 0x6080, 0, U32, "rw", DEFAULT_MAX_SPEED_RPM))
    add(_var("Target velocity", 0x60FF, 0, I32, "rww", 0))
    add(_var("Supported drive modes", 0x6502, 0, U32, "ro", SUPPORTED_MODES_BITS))
    return od


def own_profile():
    """The drive profile of the simulator's own dictionary (:data:`OWN_PROFILE`)."""
    from commissioning.profiles import load_profile

    return load_profile(OWN_PROFILE)


def _add_own_tuning_objects(add, profile) -> None:
    """The profile's velocity loop and filter slots as REAL64 records (read back bit for bit):
    the gains' record "Velocity loop" (Kp, Ti: 0, no gain), one record per slot named after it
    (its fields, the slot's empty values: a pass-through). Every object must sit in a record
    of its own gains or slot, sub-indices 1.. in the profile's order."""
    loop = profile.velocity_loop
    gains = [(name, g.object) for name, g in (("Kp", loop.kp), ("Ti", loop.ti), ("Ki", loop.ki)) if g is not None]
    records = [("Velocity loop", [(name, ref, 0.0) for name, ref in gains])]
    for slot in profile.filters:
        records.append((slot.name[:1].upper() + slot.name[1:],
                        [(field, ref, slot.off[field]) for field, ref in slot.objects.items()]))
    for name, members in records:
        index = members[0][1].index
        if [(ref.index, ref.subindex) for _, ref, _ in members] != [(index, sub) for sub in range(1, len(members) + 1)]:
            raise ValueError(f"profile {profile.name!r}: {name} is not sub-indices 1.. of one object")
        add(_record(name, index, [(member, F64, "rw", default) for member, _, default in members]))


def _add_pdo(add, com_index, map_index, label, cob_base, entries) -> None:
    com = ODRecord(f"{label} communication parameter", com_index)
    com.add_member(_var("Highest sub-index supported", com_index, 0, U8, "const", 2))
    # $NODEID+ makes import_od add the node id (predefined connection set).
    cob = _var("COB-ID", com_index, 1, U32, "rw", cob_base + NODE_ID_DEFAULT)
    cob.default_raw = f"$NODEID+0x{cob_base:X}"
    com.add_member(cob)
    com.add_member(_var("Transmission type", com_index, 2, U8, "rw", 1))
    add(com)
    mapping = ODRecord(f"{label} mapping parameter", map_index)
    mapping.add_member(_var("Number of mapped objects", map_index, 0, U8, "rw", len(entries)))
    for sub, (index, subindex, bits) in enumerate(entries, start=1):
        mapping.add_member(_var(f"Mapped object {sub}", map_index, sub, U32, "rw",
                                (index << 16) | (subindex << 8) | bits))
    add(mapping)


def profile_object_dictionary(profile, node_id: int = NODE_ID_DEFAULT) -> ObjectDictionary:
    """The dictionary of a simulated drive that presents ``profile`` without an EDS.

    The standard objects of :func:`build_object_dictionary` (our vendor objects only where the
    profile names them), the standard objects the profile needs (0x60B2, 0x608F, 0x60C2,
    0x60A9), the profile's tuning objects (:func:`add_tuning_objects`), and the profile's PDO
    mapping as the default one (transmission type 1). For node ``node_id``.
    """
    od = build_object_dictionary()
    named = {ref.index for ref in profile.tuning_objects()}
    named |= {f.object.index for f in (profile.torque.fine_target, profile.torque.fine_actual) if f}
    for index in {0x2010, 0x2011} | {ref.index for ref in own_profile().tuning_objects()}:
        if index not in named:
            del od[index]
    add = od.add_object
    if profile.torque.offset is not None and profile.torque.offset.index not in od:
        add(_var("Torque offset", profile.torque.offset.index, 0, I16, "rww", 0))
    if profile.position.unit == "increments" and profile.position.encoder is not None:
        # 0 = "the drive fills it in" (sim.presentation's default increments per revolution)
        add(_record("Position encoder resolution", profile.position.encoder.index,
                    [("Encoder increments", U32, "rw", 0), ("Motor revolutions", U32, "rw", 1)]))
    if profile.cycle.kind == "interpolation":
        period = ODRecord("Interpolation time period", profile.cycle.object.index)
        period.add_member(_var("Highest sub-index supported", period.index, 0, U8, "const", 2))
        period.add_member(_var("Interpolation time period value", period.index, 1, U8, "rw", 1))
        period.add_member(_var("Interpolation time index", period.index, 2, I8, "rw", -3))
        add(period)
    if profile.velocity.unit == "si_unit":
        add(_var("SI unit velocity", profile.velocity.si_unit.index, 0, U32, "rw", 0x00B44700))
    add_tuning_objects(od, profile)
    for base in (0x1400, 0x1600, 0x1800, 0x1A00):
        for n in range(4):
            if base + n in od:
                del od[base + n]
    for maps, com, mapping, label in ((profile.rpdo, 0x1400, 0x1600, "RPDO"),
                                      (profile.tpdo, 0x1800, 0x1A00, "TPDO")):
        for m in maps:
            entries = [(r.index, r.subindex, _bits(od, r)) for r in m.map]
            cob_base = (0x200 if label == "RPDO" else 0x180) + 0x100 * (m.number - 1)
            _add_pdo(add, com + m.number - 1, mapping + m.number - 1, f"{label}{m.number}",
                     cob_base, entries)
    text = io.StringIO()
    odm.export_od(od, text, doc_type="eds")
    text.seek(0)
    text.name = f"{profile.name}.eds"  # import_od tells the format by the name
    return odm.import_od(text, node_id)


def _bits(od: ObjectDictionary, ref) -> int:
    if ref.index in range(1, 8):  # a dummy entry: its data type's size
        return {1: 1, 2: 8, 3: 16, 4: 32, 5: 8, 6: 16, 7: 32}[ref.index]
    obj = od[ref.index]
    var = obj if isinstance(obj, ODVariable) else obj[ref.subindex]
    return len(var)


def add_tuning_objects(od: ObjectDictionary, profile) -> None:
    """Add the profile's tuning objects that ``od`` lacks (a vendor EDS rarely lists them all):
    gains REAL32 (INTEGER32 where the profile says integer), filter fields REAL32 with the
    slot's empty values, type selectors UNSIGNED8 (off)."""
    kinds: dict[tuple[int, int], tuple[int, float]] = {}
    loop = profile.velocity_loop
    if loop is not None:
        for g in (loop.kp, loop.ti, loop.ki):
            if g is not None:
                kinds[g.object.key] = (I32 if g.integer else F32, 0)
    for slot in profile.filters:
        off = slot.off or dict(zip(BIQUAD_NAMES, PASS_THROUGH))
        for name, ref in slot.objects.items():
            kinds[ref.key] = (F32, off.get(name, 0.0))
        if slot.type is not None:
            kinds[slot.type.key] = (U8, slot.type_off)
    by_index: dict[int, list[tuple[int, int, float]]] = {}
    for (index, sub), (dtype, default) in sorted(kinds.items()):
        by_index.setdefault(index, []).append((sub, dtype, default))
    for index, members in by_index.items():
        if index in od:
            obj = od[index]
            missing = [m for m in members if not isinstance(obj, ODVariable) and m[0] not in obj]
            for sub, dtype, default in missing:
                obj.add_member(_var(f"Tuning 0x{index:04X}:{sub:02X}", index, sub, dtype, "rw", default))
            continue
        if [m[0] for m in members] == [0]:
            _, dtype, default = members[0]
            od.add_object(_var(f"Tuning 0x{index:04X}", index, 0, dtype, "rw", default))
            continue
        rec = ODRecord(f"Tuning 0x{index:04X}", index)
        rec.add_member(_var("Highest sub-index supported", index, 0, U8, "const", max(m[0] for m in members)))
        for sub, dtype, default in members:
            rec.add_member(_var(f"Tuning 0x{index:04X}:{sub:02X}", index, sub, dtype, "rw", default))
        od.add_object(rec)


#: The copy the ``sim`` drive profile ships (commissioning/profiles/sim.eds): the tool reads
#: the object dictionary from its profile, never from sim/.
PROFILE_EDS_FILE = Path(__file__).parents[1] / "commissioning" / "profiles" / "sim.eds"


def write_eds(path: str | Path = EDS_PATH) -> Path:
    """Write the EDS of :func:`build_object_dictionary` to ``path``; return the path."""
    path = Path(path)
    odm.export_od(build_object_dictionary(), str(path), doc_type="eds")
    return path


if __name__ == "__main__":  # python -m sim.objects [PATH]: the drive's EDS and the profile's copy
    if sys.argv[1:2]:
        print(write_eds(sys.argv[1]))
    else:
        print(write_eds(EDS_PATH))
        PROFILE_EDS_FILE.write_bytes(EDS_PATH.read_bytes())
        print(PROFILE_EDS_FILE)
