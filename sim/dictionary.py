"""The simulated drive's object dictionary: which one (our EDS, a vendor EDS/DCF, or one built
for a profile), its power-on values, its cycle object, its modes, what "save" keeps."""

from __future__ import annotations

import configparser
from pathlib import Path
from typing import Any

import canopen
from canopen.objectdictionary import ObjectDictionary, ODVariable

from commissioning.profiles import DriveProfile, cycle_time_s, cycle_values, find_profile, load_profile

from . import EDS_PATH
from . import objects as obj
from .pdo import is_pdo_parameter

MODE_CSV, MODE_CST = obj.MODE_CSV, obj.MODE_CST
# CiA 402 0x6502: bit 7 cyclic synchronous position, bit 8 velocity, bit 9 torque
_MODE_BITS = {MODE_CSV: 1 << 8, MODE_CST: 1 << 9}
#: The cycles the simulator runs, us (a drive that takes any cycle still gets one of these).
SUPPORTED_CYCLES_US = obj.SUPPORTED_CYCLES_US
DEFAULT_CYCLE_US = 1000


def as_profile(profile: DriveProfile | str | Path | None, eds: str | Path | None = None) -> DriveProfile:
    """A profile object from a profile, a shipped name or a file. None: without an EDS ``sim``;
    with one, the profile the tool would choose for it: by the file's identity 0x1018
    (``find_profile``), else ``cia402``."""
    if profile is None and eds is not None:
        try:
            od = canopen.import_od(str(eds))
        except (OSError, ValueError, KeyError, configparser.Error) as e:
            raise ValueError(f"cannot read the EDS {eds}: {e}") from e
        identity = {}
        if 0x1018 in od:
            for sub, key in ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial")):
                if sub in od[0x1018]:
                    var = od[0x1018][sub]
                    value = var.value if getattr(var, "value", None) is not None else var.default
                    if value is not None:
                        identity[key] = value
        return find_profile(identity) or load_profile("cia402")
    if profile is None:
        return load_profile("sim")
    if isinstance(profile, DriveProfile):
        return profile
    return load_profile(profile)


def load_dictionary(eds: str | Path | None, profile: DriveProfile, node_id: int) -> ObjectDictionary:
    """The dictionary the drive presents: ``eds`` (a vendor EDS or DCF, read by canopen) with
    the profile's tuning objects added where it lacks them; without an EDS, ours for the
    ``sim`` profile, else one built for the profile (:func:`sim.objects.profile_object_dictionary`).

    Raises
    ------
    ValueError
        The file cannot be read, or lacks an object the profile needs to present the drive.
    """
    if eds is None:
        if profile.name == "sim":
            od = canopen.import_od(str(EDS_PATH), node_id)
        else:
            od = obj.profile_object_dictionary(profile, node_id)
    else:
        try:
            od = canopen.import_od(str(eds), node_id)
        except (OSError, ValueError, KeyError, configparser.Error) as e:
            raise ValueError(f"cannot read the EDS {eds}: {e}") from e
        obj.add_tuning_objects(od, profile)
    t, v, x = profile.torque, profile.velocity, profile.position
    missing = [ref for ref in (t.target, t.actual, v.actual, x.actual) if not _has(od, ref.key)]
    if missing:
        names = ", ".join(str(r) for r in missing)
        raise ValueError(f"{eds or profile.name}: no {names}; the simulator presents drives that "
                         f"take a torque (0x6071) and report torque, velocity and position")
    return od


def _has(od: ObjectDictionary, key: tuple[int, int]) -> bool:
    index, sub = key
    if index not in od:
        return False
    o = od[index]
    return sub == 0 if isinstance(o, ODVariable) else sub in o


def variables(od: ObjectDictionary):
    for entry in od.values():
        yield from ([entry] if isinstance(entry, ODVariable) else entry.values())


def power_on_values(od: ObjectDictionary) -> dict[tuple[int, int], Any]:
    """Each object's power-on value: a DCF's configured value (ParameterValue), else the
    EDS default, else 0 for numbers (a mapped object always has a value to send)."""
    values = {}
    for var in variables(od):
        value = var.value if getattr(var, "value", None) is not None else var.default
        if value is None and var.data_type in var.STRUCT_TYPES:
            value = 0.0 if var.data_type in (canopen.objectdictionary.REAL32, canopen.objectdictionary.REAL64) else 0
        if value is not None:
            values[(var.index, var.subindex)] = value
    return values


def unset_keys(od: ObjectDictionary) -> set[tuple[int, int]]:
    """The numeric objects the file gives neither a value nor a default (the drive fills them)."""
    return {(var.index, var.subindex) for var in variables(od)
            if getattr(var, "value", None) is None and var.default is None and var.data_type in var.STRUCT_TYPES}


def supported_modes(od: ObjectDictionary, modes: tuple[int, ...] | None = None) -> tuple[int, ...]:
    """The modes of operation the drive takes: 0 and those 0x6502 names among 9 (CSV) and 10
    (CST); where the file gives no 0x6502 value (the Elmo DCF), both; ``modes`` overrides."""
    if modes is not None:
        return (0, *modes)
    if 0x6502 in od:
        var = od[0x6502]
        bits = var.value if getattr(var, "value", None) is not None else var.default
        if bits is not None:
            return (0, *(m for m, b in _MODE_BITS.items() if bits & b))
    return (0, MODE_CSV, MODE_CST)


def mode_bits(modes: tuple[int, ...]) -> int:
    """0x6502 for the modes the drive runs (bits 8 and 9 of :data:`_MODE_BITS`)."""
    return sum(b for m, b in _MODE_BITS.items() if m in modes)


def stored_keys(profile: DriveProfile, values: dict) -> tuple[tuple[int, int], ...]:
    """What 0x1010 "save" keeps: the tuning objects, the limits, the cycle, the heartbeat and
    the PDO parameters, those the drive has."""
    keys = [ref.key for ref in profile.tuning_objects()]
    refs = [profile.torque.max, profile.velocity.max]
    keys += [r.key for r in refs if r is not None]
    if profile.position.limits is not None:
        keys += [(profile.position.limits.index, 1), (profile.position.limits.index, 2)]
    keys += cycle_keys(profile)
    if profile.heartbeat is not None:
        keys.append(profile.heartbeat.key)
    keys += sorted(k for k in values if is_pdo_parameter(k[0]))
    seen = set()
    return tuple(k for k in keys if k in values and not (k in seen or seen.add(k)))


def cycle_keys(profile: DriveProfile, od: ObjectDictionary | None = None) -> list[tuple[int, int]]:
    """The cycle object's keys (none where the drive has no cycle object, or ``od`` lacks it)."""
    c = profile.cycle
    if od is not None and c.object is not None and c.object.index not in od:
        return []
    if c.kind == "period_us":
        return [(c.object.index, 0)]
    if c.kind == "interpolation":
        return [(c.object.index, 1), (c.object.index, 2)]
    return []


def cycle_of(profile: DriveProfile, values: dict, fixed_s: float) -> float:
    """Ts, s, as the cycle object says (a fixed-cycle drive: ``fixed_s``)."""
    if profile.cycle.kind == "fixed" or not cycle_keys(profile) or cycle_keys(profile)[0] not in values:
        return fixed_s  # no cycle object (in this file): the drive follows the SYNC
    return cycle_time_s(profile.cycle, values)


def set_cycle(profile: DriveProfile, values: dict, sample_time_s: float) -> None:
    """Write the cycle object for ``sample_time_s`` (the power-on cycle)."""
    if profile.cycle.kind == "fixed" or not cycle_keys(profile) or cycle_keys(profile)[0] not in values:
        return
    for index, sub, value in cycle_values(profile.cycle, sample_time_s):
        values[(index, sub)] = value


def cycle_supported(sample_time_s: float) -> bool:
    return any(abs(sample_time_s - us * 1e-6) < 1e-12 for us in SUPPORTED_CYCLES_US)
