"""The drive's own units, resolved: SI per count of torque, velocity and position, and the cycle.

Pure: :func:`resolve_units` takes the values the bus layer read from the drive (a mapping
``{(index, sub): value}``; an object the drive lacks is simply absent) and the operator's
overrides, and returns a :class:`DriveUnits`. Values a drive leaves at zero (0x6076, 0x608F)
or lacks are taken from the overrides, else from the profile, else the resolution fails with
a UsageError that names the object: the tool never guesses a unit.

The CiA 402 unit code 0x60A9 (velocity) is read as: bits 31-24 a signed power of ten, bits
23-16 the numerator unit, bits 15-8 the denominator unit (0x00B44700 = rev/min = rpm,
0xFDB44700 = 0.001 rpm, 0x00100300 = rad/s). Position in "increments" follows the factor group:
0x608F encoder increments per motor revolution, and where the drive gives a feed constant 0x6092,
one position unit is one feed unit (2 pi x gear 0x6091 / feed rad of the motor).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from ..errors import UsageError
from .model import CycleSpec, DriveProfile, ObjectRef

RAD_S_PER_RPM = 2.0 * math.pi / 60.0
#: CiA 402 / CiA 303-2 unit codes this tool reads in 0x60A9: numerator -> rad, denominator -> s.
SI_NUMERATOR_RAD = {0xB4: 2.0 * math.pi, 0x10: 1.0}  # revolution, radian
SI_DENOMINATOR_S = {0x03: 1.0, 0x47: 60.0}  # second, minute
RPM_SI_UNIT = 0x00B44700
GEAR_RATIO, FEED_CONSTANT = 0x6091, 0x6092  # the factor group besides 0x608F


@dataclass(frozen=True)
class DriveUnits:
    """SI per count of the drive's objects, as resolved for one drive.

    Attributes
    ----------
    torque_nm_per_count : float
        Nm per count of 0x6071/0x6077/0x6072 (per mille of the reference).
    velocity_rad_s_per_count : float
        rad/s per count of 0x606C/0x60FF.
    position_rad_per_count : float
        rad per count of 0x6064/0x607D.
    max_speed_rad_s_per_count : float
        rad/s per count of the max speed object (0x6080).
    fine_torque_nm_per_count : float or None
        Nm per count of the profile's fine torque objects (None: the drive has none).
    rated_torque_nm : float
        The torque reference of the per mille, Nm.
    torque_constant_nm_per_a : float or None
        The motor's torque constant, Nm/A, where gains or torque go through the current.
    """

    torque_nm_per_count: float
    velocity_rad_s_per_count: float
    position_rad_per_count: float
    max_speed_rad_s_per_count: float
    fine_torque_nm_per_count: float | None
    rated_torque_nm: float
    torque_constant_nm_per_a: float | None

    @property
    def command_torque_nm_per_count(self) -> float:
        """Resolution of the torque the tool commands: the fine object's where there is one."""
        return self.fine_torque_nm_per_count or self.torque_nm_per_count

    def resolutions(self) -> dict[str, float]:
        """The resolutions the result reports (SI per count)."""
        return {"torque_nm": self.command_torque_nm_per_count,
                "velocity_rad_s": self.velocity_rad_s_per_count,
                "position_rad": self.position_rad_per_count}


def velocity_si_unit_rad_s(code: int) -> float:
    """rad/s per count of a 0x60A9 unit code (e.g. 0x00B44700 = rpm -> 2 pi / 60)."""
    prefix = (code >> 24) & 0xFF
    exponent = prefix - 256 if prefix >= 128 else prefix
    num, den = (code >> 16) & 0xFF, (code >> 8) & 0xFF
    if num not in SI_NUMERATOR_RAD or den not in SI_DENOMINATOR_S:
        raise UsageError(f"velocity unit 0x60A9 = 0x{code:08X} is not an angle per time this tool "
                         "knows (rev or rad per s or min)")
    return 10.0 ** exponent * SI_NUMERATOR_RAD[num] / SI_DENOMINATOR_S[den]


def cycle_time_s(spec: CycleSpec, values: Mapping[tuple[int, int], int]) -> float:
    """Ts, s, from the cycle object's values (0x1006 us; 0x60C2 value x 10^index); a profile's
    ``fixed_us`` where the drive has no cycle object (its values absent)."""
    i = spec.object.index if spec.object is not None else None
    keys = [] if i is None else [(i, 0)] if spec.kind == "period_us" else [(i, 1), (i, 2)]
    if spec.kind == "fixed" or (spec.fixed_us and not all(k in values for k in keys)):
        return spec.fixed_us * 1e-6  # no cycle object (here): the drive follows the SYNC
    if spec.kind == "period_us":
        return values[(i, 0)] * 1e-6
    return values[(i, 1)] * 10.0 ** _signed8(values[(i, 2)])


def cycle_values(spec: CycleSpec, sample_time_s: float) -> list[tuple[int, int, int]]:
    """(index, sub, value) writes that set the cycle to ``sample_time_s``.

    Raises UsageError when the cycle cannot be written exactly (0x60C2 takes a value 0..255
    times 10^index with the profile's index, e.g. whole ms).
    """
    if spec.kind == "fixed":
        if abs(spec.fixed_us * 1e-6 - sample_time_s) > 1e-12:
            raise UsageError(f"the drive runs at {spec.fixed_us} us and has no cycle object to "
                             f"set {sample_time_s!r} s")
        return []
    i = spec.object.index
    if spec.kind == "period_us":
        us = round(sample_time_s * 1e6)
        if abs(us * 1e-6 - sample_time_s) > 1e-12 or us <= 0:
            raise UsageError(f"cycle {sample_time_s!r} s is not a whole number of us")
        return [(i, 0, us)]
    unit = 10.0 ** spec.index_exponent
    value = round(sample_time_s / unit)
    if not 1 <= value <= 255 or abs(value * unit - sample_time_s) > 1e-12:
        raise UsageError(f"cycle {sample_time_s!r} s cannot be written into 0x{i:04X} "
                         f"(1..255 x 1e{spec.index_exponent} s)")
    return [(i, 1, value), (i, 2, spec.index_exponent)]  # INTEGER8, signed


def _ratio(values: Mapping[tuple[int, int], int], index: int) -> float | None:
    """sub 1 / sub 2 of a factor-group object, None where absent or 0."""
    num, den = values.get((index, 1)), values.get((index, 2))
    return num / den if num and den else None


def _signed8(raw: int) -> int:
    """0x60C2:02 is INTEGER8; canopen gives it signed, a raw byte is 0..255."""
    return raw - 256 if raw >= 128 else int(raw)


def _value(values: Mapping[tuple[int, int], int], ref: ObjectRef | None, sub: int | None = None):
    if ref is None:
        return None
    key = (ref.index, ref.subindex if sub is None else sub)
    v = values.get(key)
    return v if v else None  # 0 = "the drive fills it in" (EPOS4, Elmo files): not a value


def resolve_units(profile: DriveProfile, values: Mapping[tuple[int, int], int], *,
                  rated_torque_nm: float | None = None, increments_per_rev: float | None = None,
                  torque_constant_nm_per_a: float | None = None) -> DriveUnits:
    """Resolve the profile's units against the drive's ``values`` and the overrides.

    Parameters
    ----------
    values : mapping (index, sub) -> int
        What the drive answered for the objects the profile names (rated torque 0x6076 mNm,
        rated current mA, 0x60A9, 0x608F:01/:02); absent or 0 means the drive gives none.
    rated_torque_nm, increments_per_rev, torque_constant_nm_per_a : float, optional
        The operator's values; they win over what the drive says.

    Raises
    ------
    UsageError
        A unit cannot be resolved: the message names the object and the option to give.
    """
    t, v, x = profile.torque, profile.velocity, profile.position
    kt = torque_constant_nm_per_a or profile.torque_constant_nm_per_a
    if rated_torque_nm is None:
        if t.reference == "rated_torque":
            mnm = _value(values, t.rated_torque)
            if mnm is None:
                raise UsageError(f"the drive gives no rated torque ({t.rated_torque} is absent or 0): "
                                 "give the motor's rated torque")
            rated_torque_nm = mnm * 1e-3
        else:
            ma = _value(values, t.rated_current)
            if ma is None:
                raise UsageError(f"the drive gives no rated current ({t.rated_current} is absent or 0)")
            if kt is None:
                raise UsageError("a torque in per mille of the rated current needs the torque constant")
            rated_torque_nm = ma * 1e-3 * kt
    if not (math.isfinite(rated_torque_nm) and rated_torque_nm > 0):
        raise UsageError(f"rated torque must be positive, got {rated_torque_nm!r} Nm")

    if x.unit == "scale":
        rad_per_count = x.scale_rad
    else:
        per_rev = increments_per_rev
        if per_rev is None and x.encoder is not None:
            inc, revs = _value(values, x.encoder, 1), _value(values, x.encoder, 2)
            # 1 increment per revolution (the Elmo DCF's default) is a placeholder, no encoder
            per_rev = inc / (revs or 1) if inc and inc > 1 else None
        from_drive = per_rev is not None and increments_per_rev is None
        per_rev = per_rev or x.increments_per_rev
        if not per_rev or per_rev <= 0:
            raise UsageError(f"the drive gives no encoder increments per revolution ({x.encoder}:01 "
                             "is absent or 0): give them")
        rad_per_count = 2.0 * math.pi / per_rev
        feed = _ratio(values, FEED_CONSTANT)
        if from_drive and feed is not None:
            # CiA 402 factor group: a position unit is one feed unit, 2 pi gear / feed rad of the
            # motor (gear 0x6091 motor per shaft revolutions, feed 0x6092 feed per shaft revolution);
            # a drive whose feed is its increments per revolution counts in increments
            rad_per_count = 2.0 * math.pi * (_ratio(values, GEAR_RATIO) or 1.0) / feed

    if v.unit == "scale":
        vel = v.scale_rad_s
    elif v.unit == "rpm":
        vel = RAD_S_PER_RPM
    elif v.unit == "increments_per_s":
        vel = rad_per_count
    else:
        code = values.get(v.si_unit.key)
        vel = velocity_si_unit_rad_s(code if code else RPM_SI_UNIT)  # CiA 402 default: rpm
    max_speed = RAD_S_PER_RPM if v.max_unit == "rpm" else vel
    fine = t.fine_target.scale_nm if t.fine_target is not None else None
    return DriveUnits(torque_nm_per_count=rated_torque_nm * 1e-3,
                      velocity_rad_s_per_count=vel, position_rad_per_count=rad_per_count,
                      max_speed_rad_s_per_count=max_speed, fine_torque_nm_per_count=fine,
                      rated_torque_nm=rated_torque_nm, torque_constant_nm_per_a=kt)


def objects_to_read(profile: DriveProfile) -> tuple[ObjectRef, ...]:
    """The objects :func:`resolve_units` wants read from the drive (read those that exist)."""
    t, v, x = profile.torque, profile.velocity, profile.position
    out = [r for r in (t.rated_torque, t.rated_current) if r is not None]
    if v.unit == "si_unit":
        out.append(v.si_unit)
    if x.unit == "increments" and x.encoder is not None:
        out += [ObjectRef(x.encoder.index, 1), ObjectRef(x.encoder.index, 2)]
        out += [ObjectRef(i, s) for i in (GEAR_RATIO, FEED_CONSTANT) for s in (1, 2)]
    c = profile.cycle.object
    if profile.cycle.kind == "period_us":
        out.append(ObjectRef(c.index, 0))
    elif profile.cycle.kind == "interpolation":
        out += [ObjectRef(c.index, 1), ObjectRef(c.index, 2)]
    return tuple(out)
