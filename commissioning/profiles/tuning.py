"""The tuning map: the design (Kp Nm/(rad/s), Ti s, designed filters) onto a drive's tuning
objects in its own units, and back.

Pure functions. A designed filter is a :class:`commissioning.method.resonance.Biquad` (its
continuous ``num_s``/``den_s`` and its discrete ``b0..a2`` at Ts). Each filter slot takes a
filter in one form (:data:`.model.FILTER_FORMS`):

- ``coefficients``: b0 b1 b2 a1 a2 at Ts (a0 = 1), as designed;
- ``frequency_q`` (AKD-like): [s^2/wz^2 + s/(Qz wz) + 1] / [s^2/wp^2 + s/(Qp wp) + 1], Fz Qz Fp Qp
  in Hz; the drive discretises it itself (the slot's ``discretization``);
- ``frequency_damping`` (Beckhoff-like): the same with dampings d = 1/(2 Q);
- ``lowpass`` (EPOS4-like): a cut-off frequency only.

:func:`place_filters` puts the designed filters into the slots and says which it could not
place and why; :func:`tuning_writes` gives the (object, value) writes; :func:`read_tuning`
turns values read back into the loop the drive runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import UsageError
from ..method.resonance import PASS_THROUGH, Biquad, bilinear_prewarped
from .model import DriveProfile, FilterSlot, Gain, ObjectRef
from .units import DriveUnits

#: A filter whose static gain differs from 1 by more than this cannot go into an s-domain slot
#: (their forms have unit static gain).
DC_GAIN_TOLERANCE = 1e-9
_TWO_PI = 2.0 * math.pi


# --- gains ---------------------------------------------------------------------------------

def _per_current(unit: str, kt: float | None) -> float:
    """Factor from Nm to the unit's current numerator (A, mA, uA); 1 for Nm units."""
    if unit.startswith("Nm"):
        return 1.0
    if kt is None:
        raise UsageError(f"a gain in {unit} needs the motor's torque constant (Nm/A)")
    scale = {"A": 1.0, "mA": 1e3, "uA": 1e6}[unit.split("/")[0]]
    return scale / kt


def kp_to_drive(gain: Gain, kp_nm_s_rad: float, kt: float | None) -> float:
    """Kp in Nm/(rad/s) -> the drive's value of ``gain`` (its unit, scale, integer)."""
    x = kp_nm_s_rad * _per_current(gain.unit, kt)
    if gain.unit.endswith("/Hz"):  # per rev/s of speed error
        x *= _TWO_PI
    return _quantise(gain, x / gain.scale)


def kp_from_drive(gain: Gain, value: float, kt: float | None) -> float:
    """The drive's Kp value -> Nm/(rad/s)."""
    x = float(value) * gain.scale
    if gain.unit.endswith("/Hz"):
        x /= _TWO_PI
    return x / _per_current(gain.unit, kt)


def integral_to_drive(gain: Gain, kp_nm_s_rad: float, ti_s: float, kt: float | None,
                      is_ki: bool) -> float:
    """Ti in s (0: no integral action) -> the drive's Ti or Ki value."""
    if is_ki:
        if ti_s == 0:
            return _quantise(gain, 0.0)
        x = {"Hz": 1.0 / (_TWO_PI * ti_s), "1/s": 1.0 / ti_s}.get(gain.unit)
        if x is None:  # Kp/Ti in the unit's torque or current
            x = kp_nm_s_rad / ti_s * _per_current(gain.unit, kt)
        return _quantise(gain, x / gain.scale)
    return _quantise(gain, ti_s * {"s": 1.0, "ms": 1e3, "us": 1e6}[gain.unit] / gain.scale)


def integral_from_drive(gain: Gain, value: float, kp_nm_s_rad: float, kt: float | None,
                        is_ki: bool) -> float:
    """The drive's Ti or Ki value -> Ti in s (0: no integral action)."""
    x = float(value) * gain.scale
    if not is_ki:
        return x / {"s": 1.0, "ms": 1e3, "us": 1e6}[gain.unit]
    if x == 0:
        return 0.0
    if gain.unit == "Hz":
        return 1.0 / (_TWO_PI * x)
    if gain.unit == "1/s":
        return 1.0 / x
    return kp_nm_s_rad * _per_current(gain.unit, kt) / x


def _quantise(gain: Gain, x: float) -> float | int:
    if not math.isfinite(x):
        raise UsageError(f"{gain.object}: the value {x!r} is not finite")
    return int(round(x)) if gain.integer else float(x)


# --- filter forms --------------------------------------------------------------------------

class NotPlaceable(ValueError):
    """A filter that a slot's form cannot take (the message says why)."""


def _quadratic(p, what: str) -> tuple[float, float]:
    """(omega rad/s, Q) of p0 s^2 + p1 s + p2 with p0, p1, p2 > 0."""
    p0, p1, p2 = (float(c) for c in p)
    if p0 <= 0 or p2 <= 0:
        raise NotPlaceable(f"its {what} is not a second-order section with positive coefficients")
    if p1 <= 0:
        raise NotPlaceable(f"its {what} has no damping (infinite Q)")
    return math.sqrt(p2 / p0), math.sqrt(p0 * p2) / p1


def slot_values(slot: FilterSlot, bq: Biquad, sample_time_s: float) -> dict[str, float]:
    """The slot's field values (:data:`.model.FORM_FIELDS`) that realise ``bq``.

    Raises
    ------
    NotPlaceable
        The form cannot take this filter (the message says why).
    """
    if slot.form == "coefficients":
        s = slot.denominator_sign
        return {"b0": bq.b0, "b1": bq.b1, "b2": bq.b2, "a1": s * bq.a1, "a2": s * bq.a2}
    if bq.num_s is None or bq.den_s is None:
        raise NotPlaceable("it is given as discrete coefficients only; the slot takes a continuous filter")
    num, den = np.asarray(bq.num_s, float), np.asarray(bq.den_s, float)
    if slot.form == "lowpass":
        return {"f": _lowpass_hz(slot, num, den)}
    if num[2] <= 0 or den[2] <= 0 or abs(num[2] / den[2] - 1.0) > DC_GAIN_TOLERANCE:
        raise NotPlaceable(f"its static gain is {num[2] / den[2]:.6g}; a {slot.form} slot has 1")
    wz, qz = _quadratic(num, "numerator")
    wp, qp = _quadratic(den, "denominator")
    fz, fp = wz / _TWO_PI, wp / _TWO_PI
    for f in (fz, fp):
        if slot.min_hz is not None and f < slot.min_hz * (1 - 1e-12) or \
                slot.max_hz is not None and f > slot.max_hz * (1 + 1e-12):
            raise NotPlaceable(f"{f:.4g} Hz is outside the slot's {slot.min_hz:g}..{slot.max_hz:g} Hz")
    if slot.form == "frequency_q":
        return {"fz": fz, "qz": qz, "fp": fp, "qp": qp}
    return {"fz": fz, "dz": 1.0 / (2.0 * qz), "fp": fp, "dp": 1.0 / (2.0 * qp)}


def _lowpass_hz(slot: FilterSlot, num: np.ndarray, den: np.ndarray) -> float:
    if slot.order == 1 and num[0] == num[1] == den[0] == 0 and den[1] > 0 and num[2] == den[2] > 0:
        return den[2] / den[1] / _TWO_PI
    if slot.order == 2 and num[0] == num[1] == 0 and den[0] > 0:
        w, q = _quadratic(den, "denominator")
        if abs(q - 1.0 / math.sqrt(2.0)) < 1e-9 and abs(num[2] / den[2] - 1.0) <= DC_GAIN_TOLERANCE:
            return w / _TWO_PI
    raise NotPlaceable(f"the slot is a low-pass only (a cut-off frequency, order {slot.order}); "
                       "this filter is not that low-pass")


def continuous_of(slot: FilterSlot, values: Mapping[str, float]):
    """(num_s, den_s) the slot's s-domain values stand for (None for ``coefficients``)."""
    if slot.form == "coefficients":
        return None
    if slot.form == "lowpass":
        w = _TWO_PI * values["f"]
        if slot.order == 1:
            return (0.0, 0.0, 1.0), (0.0, 1.0 / w, 1.0)
        return (0.0, 0.0, 1.0), (1.0 / w**2, math.sqrt(2.0) / w, 1.0)
    wz, wp = _TWO_PI * values["fz"], _TWO_PI * values["fp"]
    if slot.form == "frequency_q":
        qz, qp = values["qz"], values["qp"]
    else:
        qz, qp = 1.0 / (2.0 * values["dz"]), 1.0 / (2.0 * values["dp"])
    return (1.0 / wz**2, 1.0 / (qz * wz), 1.0), (1.0 / wp**2, 1.0 / (qp * wp), 1.0)


def realise(slot: FilterSlot, values: Mapping[str, float], sample_time_s: float,
            enabled: bool = True) -> tuple[float, float, float, float, float]:
    """The discrete biquad (b0, b1, b2, a1, a2), a0 = 1, that the drive runs at Ts for the
    slot's values (``enabled`` False: the type object says off, a pass-through)."""
    if not enabled:
        return PASS_THROUGH
    if slot.form == "coefficients":
        s = slot.denominator_sign
        return (float(values["b0"]), float(values["b1"]), float(values["b2"]),
                s * float(values["a1"]), s * float(values["a2"]))
    num, den = continuous_of(slot, values)
    if num == den:  # an s-domain slot set to zeros = poles: a pass-through
        return PASS_THROUGH
    if slot.form == "lowpass":
        w0 = _TWO_PI * values["f"]
    elif slot.discretization == "tustin_prewarp_fp":
        w0 = _TWO_PI * values["fp"]
    else:
        w0 = _TWO_PI * values["fz"]
    if slot.discretization == "tustin" or w0 * sample_time_s >= math.pi:
        w0 = 1e-9 / sample_time_s  # no pre-warping: K -> 2/Ts
    b, a = bilinear_prewarped(num, den, w0, sample_time_s)
    return (float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2]))


# --- placement -----------------------------------------------------------------------------

@dataclass(frozen=True)
class PlacedFilter:
    """A designed filter in a slot: the slot's values and the discrete filter the drive runs."""

    slot: FilterSlot
    filter: Biquad
    values: dict[str, float]
    realised: tuple[float, float, float, float, float]

    def to_dict(self) -> dict:
        return {"slot": self.slot.name, "form": self.slot.form, "kind": self.filter.kind,
                "values": dict(self.values), "realised": list(self.realised)}


@dataclass(frozen=True)
class NotPlaced:
    """A designed filter the profile's slots could not take, and why."""

    filter: Biquad
    reason: str

    def to_dict(self) -> dict:
        return {"kind": self.filter.kind, "omega_rad_s": self.filter.omega_rad_s,
                "reason": self.reason}


@dataclass(frozen=True)
class Placement:
    """Which designed filters went into which slots, which did not, and the slots left empty."""

    placed: tuple[PlacedFilter, ...]
    not_placed: tuple[NotPlaced, ...]
    empty: tuple[FilterSlot, ...]

    @property
    def complete(self) -> bool:
        return not self.not_placed

    def realised_biquads(self) -> list[tuple[float, float, float, float, float]]:
        """The placed filters as the drive runs them, in series order (empty slots left out)."""
        return [p.realised for p in self.placed]

    def to_dict(self) -> dict:
        return {"placed": [p.to_dict() for p in self.placed],
                "not_placed": [n.to_dict() for n in self.not_placed],
                "empty_slots": [s.name for s in self.empty]}


def place_filters(slots: Sequence[FilterSlot], filters: Sequence[Biquad], sample_time_s: float
                  ) -> Placement:
    """Put the designed ``filters`` (in their series order) into ``slots`` (one profile's,
    at one place, in series order): each filter into the first free slot whose form can take
    it. Filters commute, so a later slot may take an earlier filter. Those no slot takes are
    returned with the reasons of every slot that refused them."""
    free = list(slots)
    placed: list[tuple[int, PlacedFilter]] = []
    missed: list[NotPlaced] = []
    for bq in filters:
        reasons = []
        for slot in free:
            try:
                values = slot_values(slot, bq, sample_time_s)
            except NotPlaceable as e:
                reasons.append(f"{slot.name} ({slot.form}): {e}")
                continue
            placed.append((list(slots).index(slot), PlacedFilter(
                slot, bq, values, realise(slot, values, sample_time_s))))
            free.remove(slot)
            break
        else:
            if not slots:
                why = "the drive has no filter slot here"
            elif not free:
                why = f"all {len(slots)} slots are taken"
            else:
                why = "; ".join(reasons)
            at = f" at {bq.omega_rad_s / _TWO_PI:.4g} Hz" if math.isfinite(bq.omega_rad_s) else ""
            missed.append(NotPlaced(bq, f"{bq.kind}{at}: {why}"))
    placed.sort(key=lambda p: p[0])
    return Placement(tuple(p for _, p in placed), tuple(missed), tuple(free))


@dataclass(frozen=True)
class ProfileSlots:
    """One profile's filter slots for the design (:class:`commissioning.method.procedure.FilterSlots`):
    the designed filters placed into them, returned as the drive runs them (the discrete
    coefficients of :func:`realise`; the s-domain description kept)."""

    profile: DriveProfile
    torque_constant_nm_per_a: float | None = None

    def count(self, where: str) -> int:
        return len(self.profile.slots(where))

    def place(self, where: str, biquads: Sequence[Biquad], sample_time_s: float) -> tuple[list[Biquad], dict]:
        p = place_filters(self.profile.slots(where), list(biquads), sample_time_s)
        run = [dataclasses.replace(x.filter, **dict(zip(("b0", "b1", "b2", "a1", "a2"), x.realised)))
               for x in p.placed]
        return run, p.to_dict()

    def held_gains(self, kp_nm_s_rad: float, ti_s: float) -> tuple[float, float]:
        """(Kp, Ti) after the drive's units and integer steps (:func:`kp_to_drive` and back)."""
        loop = self.profile.velocity_loop
        if loop is None:
            return kp_nm_s_rad, ti_s
        kt = self.torque_constant_nm_per_a
        try:
            kp = kp_from_drive(loop.kp, kp_to_drive(loop.kp, kp_nm_s_rad, kt), kt)
            gain, is_ki = loop.ti or loop.ki, loop.ki is not None
            ti = integral_from_drive(gain, integral_to_drive(gain, kp, ti_s, kt, is_ki), kp, kt, is_ki)
        except UsageError:  # no torque constant yet: the writer says so, with the fix
            return kp_nm_s_rad, ti_s
        return kp, ti


# --- writes and read-back ------------------------------------------------------------------

@dataclass(frozen=True)
class TuningPlan:
    """What the tuning writer writes, in order, and where the filters went."""

    writes: tuple[tuple[ObjectRef, float | int], ...]
    placement: Placement

    def values(self) -> dict[tuple[int, int], float | int]:
        """The final value of every object written."""
        return {ref.key: v for ref, v in self.writes}

    def listing(self, profile: DriveProfile) -> list[dict]:
        """Every object written, once, with its final value, name and unit (for parameters.txt):
        ``[{"object": "0x3548:00", "name": ..., "value": ..., "unit": ...}]``."""
        names = object_names(profile)
        final = {ref.key: (ref, v) for ref, v in self.writes}
        return [{"object": str(ref), "name": names.get(key, ("", ""))[0], "value": v,
                 "unit": names.get(key, ("", ""))[1]} for key, (ref, v) in final.items()]


def object_names(profile: DriveProfile) -> dict[tuple[int, int], tuple[str, str]]:
    """(name, unit) of each tuning object of ``profile``: ``"velocity loop Kp"``,
    ``"biquad 1 b0"`` (the slot's name and field), ``"... type"``."""
    names: dict[tuple[int, int], tuple[str, str]] = {}
    loop = profile.velocity_loop
    if loop is not None:
        for what, g in (("velocity loop Kp", loop.kp), ("velocity loop Ti", loop.ti),
                        ("velocity loop Ki", loop.ki)):
            if g is not None:
                names[g.object.key] = (what, g.unit if g.scale == 1 else f"x{g.scale:g}_{g.unit}")
    for slot in profile.filters:
        for field, ref in slot.objects.items():
            names[ref.key] = (f"{slot.name} {field}", "Hz" if field.startswith("f") else "-")
        if slot.type is not None:
            names[slot.type.key] = (f"{slot.name} type", "-")
    return names


def slot_writes(slot: FilterSlot, values: Mapping[str, float] | None):
    """(object, value) for one slot; ``values`` None = empty. Coefficient slots are written
    a1 = 0, a2, a1, b0, b1, b2: every intermediate filter is then stable (a drive may refuse an
    unstable one), from any stable filter to any other."""
    out = []
    on = values is not None
    values = values if on else slot.off
    if slot.type is not None:
        out.append((slot.type, slot.type_off))
    if values:
        o = slot.objects
        if slot.form == "coefficients":
            out += [(o["a1"], 0.0), (o["a2"], values["a2"]), (o["a1"], values["a1"]),
                    (o["b0"], values["b0"]), (o["b1"], values["b1"]), (o["b2"], values["b2"])]
        else:
            out += [(o[k], float(values[k])) for k in o]
    if slot.type is not None and on:
        out.append((slot.type, slot.type_on))
    return out


def tuning_writes(profile: DriveProfile, kp_nm_s_rad: float, ti_s: float, filters: Sequence[Biquad],
                  units: DriveUnits | None, sample_time_s: float,
                  setpoint_filters: Sequence[Biquad] | None = ()) -> TuningPlan:
    """The writes that give the drive the designed loop: gains, then every forward slot in
    series order (placed filters, the others emptied), then every command slot likewise with
    ``setpoint_filters`` (None: the command slots are not written); the plan's placement is the
    forward one's, plus the command one's. ``units`` None: the profile's torque constant.

    Raises
    ------
    UsageError
        The profile has no tuning objects (``cia402``: nothing vendor-specific is written), or a
        value cannot be expressed (non-finite, a gain in current without a torque constant).
    """
    loop = profile.velocity_loop
    if loop is None:
        raise UsageError(f"profile {profile.name!r} has no tuning objects: the tool writes nothing "
                         "vendor-specific; set the exported parameters on the drive yourself")
    if not (math.isfinite(kp_nm_s_rad) and kp_nm_s_rad >= 0 and math.isfinite(ti_s) and ti_s >= 0):
        raise UsageError(f"Kp {kp_nm_s_rad!r} Nm/(rad/s) and Ti {ti_s!r} s must be finite and >= 0")
    kt = units.torque_constant_nm_per_a if units is not None else profile.torque_constant_nm_per_a
    writes: list[tuple[ObjectRef, float | int]] = [
        (loop.kp.object, kp_to_drive(loop.kp, kp_nm_s_rad, kt))]
    gain = loop.ti or loop.ki
    writes.append((gain.object, integral_to_drive(gain, kp_nm_s_rad, ti_s, kt, loop.ki is not None)))
    placement = place_filters(profile.slots("forward"), filters, sample_time_s)
    command_slots = profile.slots("command") if setpoint_filters is not None else ()
    command = place_filters(command_slots, setpoint_filters or (), sample_time_s)
    by_slot = {p.slot.name: p.values for p in placement.placed + command.placed}
    for slot in profile.slots("forward") + command_slots:
        writes += slot_writes(slot, by_slot.get(slot.name))
    placement = Placement(placement.placed + command.placed, placement.not_placed + command.not_placed,
                          placement.empty + command.empty)
    return TuningPlan(tuple(writes), placement)


@dataclass(frozen=True)
class DriveTuning:
    """The loop a drive runs, read back from its tuning objects (SI; filters as run at Ts)."""

    kp_nm_s_rad: float
    ti_s: float
    filters: tuple[tuple[float, float, float, float, float], ...]  # forward slots, series order


def read_tuning(profile: DriveProfile, values: Mapping[tuple[int, int], float], units: DriveUnits,
                sample_time_s: float, where: str = "forward") -> DriveTuning:
    """The loop that ``values`` (``{(index, sub): value}`` of :meth:`DriveProfile.tuning_objects`)
    give the drive: Kp, Ti and each slot's discrete filter (pass-through where empty)."""
    loop = profile.velocity_loop
    if loop is None:
        raise UsageError(f"profile {profile.name!r} has no tuning objects to read")
    kt = units.torque_constant_nm_per_a
    kp = kp_from_drive(loop.kp, values[loop.kp.object.key], kt)
    gain = loop.ti or loop.ki
    ti = integral_from_drive(gain, values[gain.object.key], kp, kt, loop.ki is not None)
    return DriveTuning(kp, ti, tuple(slot_filter(slot, values, sample_time_s)
                                     for slot in profile.slots(where)))


def slot_filter(slot: FilterSlot, values: Mapping[tuple[int, int], float], sample_time_s: float
                ) -> tuple[float, float, float, float, float]:
    """The discrete filter one slot's objects in ``values`` make the drive run."""
    enabled = slot.type is None or values[slot.type.key] == slot.type_on
    fields = {k: values[ref.key] for k, ref in slot.objects.items()}
    return realise(slot, fields, sample_time_s, enabled)
