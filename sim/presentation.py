"""How the simulated drive presents its physics: objects in the drive's own units (its profile).

The same drive profile the tool reads (``commissioning.profiles``) says in which objects and
units a drive family shows torque, velocity and position, and which tuning objects its loop
runs; this module applies it on the drive's side. Values an EDS leaves at zero or without a
default take the documented defaults of :class:`Presentation` (a real drive fills them from its
motor data): 0x6076 rated torque, 0x608F encoder increments, the torque constant, 0x6072.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from canopen.sdo import SdoAbortedError

from commissioning.errors import UsageError
from commissioning.profiles import DriveProfile, DriveUnits, read_tuning, resolve_units

from . import objects
from .loop import biquad_is_stable
from .pdo import ABORT_VALUE_RANGE
from .physics import Measurement

_I32 = (-(1 << 31), (1 << 31) - 1)
_I16 = (-(1 << 15), (1 << 15) - 1)

#: Documented defaults for what an EDS leaves empty or zero (each settable on the drive).
DEFAULT_RATED_TORQUE_NM = objects.DEFAULT_RATED_TORQUE_MNM * 1e-3  # the paper's torque limit
DEFAULT_INCREMENTS_PER_REV = 1 << 16
DEFAULT_TORQUE_CONSTANT_NM_PER_A = 1.0
DEFAULT_MAX_TORQUE_PERMILLE = objects.DEFAULT_MAX_TORQUE_PERMILLE  # where the drive has no 0x6072
DEFAULT_MAX_SPEED_RAD_S = objects.DEFAULT_MAX_SPEED_RPM * 2 * math.pi / 60  # 0x6080 where the file gives no value (ZeroErr)


def clip_int(value: float, bounds: tuple[int, int]) -> int:
    return int(min(max(round(value), bounds[0]), bounds[1]))


def wrap_i32(value: float) -> int:
    """Position counts wrap around like a real drive's 32-bit position register."""
    return (round(value) + (1 << 31)) % (1 << 32) - (1 << 31)


@dataclass
class Presentation:
    """The drive's objects <-> its physics, per its profile.

    Attributes
    ----------
    profile : DriveProfile
    rated_torque_nm, increments_per_rev, torque_constant_nm_per_a : float
        What the drive fills in where its EDS gives 0 or nothing (0x6076, 0x608F, the motor's
        Kt for gains in current units).
    max_torque_permille : int
        The torque clip where the drive has no 0x6072.
    """

    profile: DriveProfile
    rated_torque_nm: float = DEFAULT_RATED_TORQUE_NM
    increments_per_rev: int = DEFAULT_INCREMENTS_PER_REV
    torque_constant_nm_per_a: float = DEFAULT_TORQUE_CONSTANT_NM_PER_A
    max_torque_permille: int = DEFAULT_MAX_TORQUE_PERMILLE

    def fill_defaults(self, values: dict, present: set[tuple[int, int]],
                      unset: set[tuple[int, int]] = frozenset()) -> None:
        """Fill what the file leaves zero: 0x6076 (mNm), 0x608F:01/:02 (increments per rev);
        and the max speed 0x6080 where it gives no value at all (``unset``: keys without a value
        or default in the file), :data:`DEFAULT_MAX_SPEED_RAD_S` in the object's unit (a 0
        written later stays 0: the drive then trips at any speed)."""
        self._fill_units(values, present)
        vmax = self.profile.velocity.max
        if vmax is not None and vmax.key in unset:
            values[vmax.key] = round(DEFAULT_MAX_SPEED_RAD_S / self.units(values).max_speed_rad_s_per_count)

    def _fill_units(self, values: dict, present: set[tuple[int, int]]) -> None:
        t = self.profile.torque
        if t.rated_torque is not None and t.rated_torque.key in present and not values.get(t.rated_torque.key):
            values[t.rated_torque.key] = round(self.rated_torque_nm * 1e3)
        if t.rated_current is not None and t.rated_current.key in present and not values.get(t.rated_current.key):
            values[t.rated_current.key] = round(self.rated_torque_nm / self.torque_constant_nm_per_a * 1e3)
        enc = self.profile.position.encoder
        if enc is not None and (enc.index, 1) in present and (values.get((enc.index, 1)) or 0) <= 1:
            values[(enc.index, 1)] = self.increments_per_rev
            if (enc.index, 2) in present:
                values[(enc.index, 2)] = 1
            if (0x6092, 1) in present and (0x6092, 2) in present:
                # and the feed with it, so that a position unit stays one increment
                values[(0x6092, 1)], values[(0x6092, 2)] = self.increments_per_rev, 1
                if (0x6091, 1) in present and (0x6091, 2) in present:
                    values[(0x6091, 1)], values[(0x6091, 2)] = 1, 1

    def units(self, values: dict) -> DriveUnits:
        """The drive's units from its own object values (and the defaults above)."""
        try:
            return resolve_units(self.profile, values, increments_per_rev=self._increments(values),
                                 torque_constant_nm_per_a=self.torque_constant_nm_per_a,
                                 rated_torque_nm=None if self._has_reference(values) else self.rated_torque_nm)
        except UsageError as e:
            raise ValueError(f"the drive cannot present profile {self.profile.name!r}: {e}") from e

    def _has_reference(self, values: dict) -> bool:
        t = self.profile.torque
        ref = t.rated_torque if t.reference == "rated_torque" else t.rated_current
        return bool(values.get(ref.key)) if ref is not None else False

    def _increments(self, values: dict) -> float | None:
        enc = self.profile.position.encoder
        if enc is not None and (values.get((enc.index, 1)) or 0) > 1:
            return None  # the drive's own 0x608F
        return self.profile.position.increments_per_rev or self.increments_per_rev

    # --- physics -> objects -------------------------------------------------------------------
    def publish(self, values: dict, units: DriveUnits, m: Measurement) -> None:
        """Measured values into the objects the TPDOs and the SDO server read."""
        t, v, x = self.profile.torque, self.profile.velocity, self.profile.position
        values[v.actual.key] = clip_int(m.velocity_rad_s / units.velocity_rad_s_per_count, _I32)
        values[x.actual.key] = wrap_i32(m.position_rad / units.position_rad_per_count)
        values[t.actual.key] = clip_int(m.torque_nm / units.torque_nm_per_count, _I16)
        if t.fine_actual is not None:
            values[t.fine_actual.object.key] = clip_int(m.torque_nm / t.fine_actual.scale_nm, _I32)

    # --- objects -> physics -------------------------------------------------------------------
    def max_torque_nm(self, values: dict, units: DriveUnits) -> float:
        """Tmax, Nm: 0x6072 per mille of the reference (or the default where there is none)."""
        ref = self.profile.torque.max
        permille = values.get(ref.key) if ref is not None and ref.key in values else self.max_torque_permille
        return permille * units.torque_nm_per_count

    def torque_command_nm(self, values: dict, units: DriveUnits) -> float:
        """Cyclic synchronous torque: target (per mille) + fine target + offset 0x60B2, Nm."""
        target = values.get(self.profile.torque.target.key, 0) * units.torque_nm_per_count
        return target + self.torque_offset_nm(values, units)

    def torque_offset_nm(self, values: dict, units: DriveUnits) -> float:
        """The torque added to the target (cyclic synchronous torque) or to the loop's output
        (cyclic synchronous velocity), Nm: the fine target 0x2010 and the CiA 402 offset 0x60B2,
        those the profile has."""
        t = self.profile.torque
        tau = 0.0
        if t.fine_target is not None:
            tau += values.get(t.fine_target.object.key, 0) * t.fine_target.scale_nm
        if t.offset is not None:
            tau += values.get(t.offset.key, 0) * units.torque_nm_per_count
        return tau

    def velocity_target_rad_s(self, values: dict, units: DriveUnits) -> float:
        ref = self.profile.velocity.target
        return values.get(ref.key, 0) * units.velocity_rad_s_per_count if ref is not None else 0.0

    def over_speed(self, values: dict, units: DriveUnits, velocity_rad_s: float) -> bool:
        ref = self.profile.velocity.max
        if ref is None or ref.key not in values:
            return False
        return abs(velocity_rad_s) > values[ref.key] * units.max_speed_rad_s_per_count

    def outside_position_limit(self, values: dict, units: DriveUnits, position_rad: float) -> bool:
        ref = self.profile.position.limits
        if ref is None or (ref.index, 1) not in values:
            return False
        low, high = values[(ref.index, 1)], values[(ref.index, 2)]
        return low < high and not low <= position_rad / units.position_rad_per_count <= high

    # --- tuning objects -------------------------------------------------------------------------
    def loop_parameters(self, values: dict, units: DriveUnits, sample_time_s: float):
        """(Kp Nm/(rad/s), Ti s, forward filters, command filters as run at Ts) from the tuning
        objects (the command filters: the speed set-point filter, the profile's "command"
        slots); a profile without tuning objects gives a loop with no gain."""
        if not self.profile.has_tuning_objects:
            return 0.0, 0.0, (), ()
        tuning = read_tuning(self.profile, values, units, sample_time_s)
        command = read_tuning(self.profile, values, units, sample_time_s, where="command").filters
        return tuning.kp_nm_s_rad, tuning.ti_s, tuning.filters, command

    def check_tuning_write(self, values: dict, index: int, subindex: int, value) -> None:
        """Refuse (SDO abort 0x06090030) a gain below zero or a filter the drive cannot run."""
        key = (index, subindex)
        loop = self.profile.velocity_loop
        if loop is None:
            return
        gains = [g.object.key for g in (loop.kp, loop.ti, loop.ki) if g is not None]
        if key in gains and value < 0:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        for slot in self.profile.filters:
            fields = {ref.key: name for name, ref in slot.objects.items()}
            if key not in fields:
                continue
            name = fields[key]
            if slot.form == "coefficients" and name in ("a1", "a2"):
                s = slot.denominator_sign
                a1 = value if name == "a1" else values[slot.objects["a1"].key]
                a2 = value if name == "a2" else values[slot.objects["a2"].key]
                if not biquad_is_stable(s * a1, s * a2):
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
            elif slot.form != "coefficients" and not (math.isfinite(value) and value > 0):
                raise SdoAbortedError(ABORT_VALUE_RANGE)  # frequencies, Q and damping are > 0

    def tuning_keys(self) -> set[tuple[int, int]]:
        return {ref.key for ref in self.profile.tuning_objects()}

