"""The operator's limits merged with the drive's own: the rules of ``commission`` and of the API.

A limit given must be a positive finite number and no looser than the drive's (0x6072 torque,
0x6080 speed, 0x607D software position limits); a limit not given is the drive's own. The
largest set-point step defaults to 2/3 of the speed limit; the motor inertia has no object on
the drive and must be given (a simulated drive's plant supplies it). Every violation is a
:class:`~commissioning.errors.UsageError` of one line that names the limit as its caller spells
it: ``names`` maps each field of :class:`commissioning.method.Limits` to that spelling
(:data:`CLI_NAMES` for the command line, :data:`API_NAMES` for the library).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from .errors import UsageError, require_positive

#: Velocity-loop cycle accepted, s: a drive's 0x1006 from 1 us to 100 ms (the command line's
#: --sample-time and a result.json's sample_time_s alike).
MIN_SAMPLE_TIME_S, MAX_SAMPLE_TIME_S = 1e-6, 0.1

#: Fields of :class:`commissioning.method.Limits`, in its order.
LIMIT_FIELDS = ("torque_nm", "speed_rad_s", "position_rad", "max_step_rad_s", "motor_inertia_kg_m2")

#: How the command line spells each limit (and the other inputs the messages name).
CLI_NAMES = {"torque_nm": "--torque-limit", "speed_rad_s": "--speed-limit",
                   "position_rad": "--position-limit", "max_step_rad_s": "--max-step",
                   "motor_inertia_kg_m2": "--motor-inertia", "sample_time_s": "--sample-time",
                   "plant": "--plant", "log_file": "--log-file", "write": "--dry-run, nothing written to the drive"}

#: How the library (``commissioning.commission(limits=...)``) spells them.
API_NAMES = {**{f: f"limits.{f}" for f in LIMIT_FIELDS}, "sample_time_s": "sample_time_s", "plant": "plant",
             "log_file": "log_file"}

_UNITS = {"torque_nm": "Nm", "speed_rad_s": "rad/s", "position_rad": "rad", "max_step_rad_s": "rad/s",
          "motor_inertia_kg_m2": "kg m^2"}

#: Fraction of the speed limit used as the largest set-point step when none is given.

#: Travel limit of a simulated run when the drive has no software position limits (Table 1).
SIMULATED_TRAVEL_RAD = 500.0

#: Relative slack when comparing an operator's limit with the drive's (unit rounding: the drive
#: stores speed in whole rpm and torque in per mille of the rated torque).
LIMIT_COMPARE_RTOL = 1e-3


def given_limits(limits: Any, names: Mapping[str, str] = API_NAMES) -> dict[str, float | None]:
    """The limits a caller gave, keyed as :class:`~commissioning.method.Limits` (None: not given).

    ``limits`` is a ``Limits``, a mapping of some of its fields, or None (all from the drive).
    Each value given must be a positive finite number.
    """
    if limits is None:
        values: Mapping[str, Any] = {}
    elif dataclasses.is_dataclass(limits) and not isinstance(limits, type):
        values = dataclasses.asdict(limits)
    elif isinstance(limits, Mapping):
        values = limits
    else:
        raise UsageError(f"limits must be a Limits, a mapping of its fields or None, got {limits!r}")
    unknown = sorted(set(values) - set(LIMIT_FIELDS))
    if unknown:
        raise UsageError(f"limits: unknown limit {unknown[0]!r} (known: {', '.join(LIMIT_FIELDS)})")
    out = {f: values.get(f) for f in LIMIT_FIELDS}
    for f, v in out.items():
        check_positive(names[f], v, _UNITS[f])
    return out


def check_positive(name: str, value: Any, unit: str) -> None:
    """``value`` is None or a positive finite number, else a UsageError naming ``name``."""
    if value is not None:
        require_positive(name, value, unit)


def drive_travel_rad(position_min_rad: float | None, position_max_rad: float | None) -> float | None:
    """Travel the drive's software position limits allow from a start at 0, rad (None: no limits).

    The contract (docs/drive-interface.md) disables the limits when min >= max. With 0 inside
    the window the travel is the distance to the nearer limit, else half the window.
    """
    if position_min_rad is None or position_max_rad is None or position_min_rad >= position_max_rad:
        return None
    if position_min_rad < 0 < position_max_rad:
        return min(position_max_rad, -position_min_rad)
    return (position_max_rad - position_min_rad) / 2.0


def _tighter(name: str, given: float | None, drive: float | None, unit: str, what: str,
             untrusted: str | None = None) -> float:
    if given is None:
        if untrusted:  # the drive gave a value that is no limit: the operator's is needed
            raise UsageError(f"{untrusted}: give {name}")
        if drive is None or not math.isfinite(drive) or drive <= 0:
            raise UsageError(f"the drive reports no {what}: give {name}")
        return float(drive)
    if drive is not None and given > drive * (1 + LIMIT_COMPARE_RTOL):
        raise UsageError(f"{name} {given:g} {unit} is looser than the drive's own {what} "
                         f"{drive:g} {unit}: give {drive:g} or less")
    return float(given)


def merge_limits(given: Mapping[str, float | None], drive_limits: Any,
                 plant_motor_inertia: float | None = None, default_travel_rad: float | None = None,
                 names: Mapping[str, str] = API_NAMES):
    """The given limits checked against the drive's, missing ones filled from it.

    Parameters
    ----------
    given : mapping
        Field of :class:`~commissioning.method.Limits` -> value, None when not given
        (:func:`given_limits`).
    drive_limits : commissioning.bus.DriveLimits
        ``torque_nm`` (0x6072), ``speed_rad_s`` (0x6080), ``position_min_rad`` and
        ``position_max_rad`` (0x607D), as the drive reports them (None: nothing to be tighter than);
        ``untrusted`` names the values it gave that are no limit (absent, 0, a file default such
        as 50000 per mille): such a limit needs the caller's value.
    plant_motor_inertia : float or None
        Jm of the simulated plant, kg m^2: the default motor inertia of a simulated run.
        A real drive needs the nameplate value.
    default_travel_rad : float or None
        Travel limit when neither the caller nor the drive gives one (its 0x607D is off):
        :data:`SIMULATED_TRAVEL_RAD` for the built-in simulated drive.
    names : mapping
        How the caller spells each limit, for the messages.

    Returns
    -------
    commissioning.method.Limits
    """
    from .method import Limits

    untrusted = getattr(drive_limits, "untrusted", None) or {}
    torque = _tighter(names["torque_nm"], given.get("torque_nm"), drive_limits.torque_nm, "Nm",
                      "torque limit (0x6072)", untrusted.get("torque_nm"))
    speed = _tighter(names["speed_rad_s"], given.get("speed_rad_s"), drive_limits.speed_rad_s, "rad/s",
                     "speed limit (0x6080)", untrusted.get("speed_rad_s"))
    travel = drive_travel_rad(drive_limits.position_min_rad, drive_limits.position_max_rad)
    if travel is None and given.get("position_rad") is None and default_travel_rad is not None:
        travel = default_travel_rad
    position = _tighter(names["position_rad"], given.get("position_rad"), travel, "rad",
                        "travel (its software position limits 0x607D are off)" if travel is None
                        else "travel within its software position limits (0x607D)")
    max_step = given.get("max_step_rad_s")  # None: the analysis sizes it for the axis
    if max_step is not None and max_step > speed * (1 + 1e-12):
        raise UsageError(f"{names['max_step_rad_s']} {max_step:g} rad/s is above the speed limit "
                         f"{speed:g} rad/s")
    inertia = given.get("motor_inertia_kg_m2")
    if inertia is None:
        inertia = plant_motor_inertia
    if inertia is None:
        raise UsageError(f"{names['motor_inertia_kg_m2']} is required for a real drive (the motor's "
                         "nameplate inertia, kg m^2; the drive has no object for it)")
    return Limits(torque_nm=torque, speed_rad_s=speed, position_rad=position,
                  max_step_rad_s=None if max_step is None else float(max_step),
                  motor_inertia_kg_m2=float(inertia))
