"""The tuned parameters of a result as the drive holds them: the parameter list
(parameters.txt) and the DCF filled in from the drive's EDS (parameters.dcf).

Which objects, in which units, is the drive profile's tuning map
(:func:`commissioning.profiles.tuning_writes`): the result's profile (``sim`` by default).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import CommissioningError, UsageError


def biquad_tuples(result: Any) -> list[tuple[float, float, float, float, float]]:
    """The result's discrete biquads as ``(b0, b1, b2, a1, a2)`` tuples."""
    return [(float(b.b0), float(b.b1), float(b.b2), float(b.a1), float(b.a2)) for b in result.biquads]


def tuned_parameters(result: Any, profile=None) -> list[dict]:
    """The tuning objects of a :class:`~commissioning.method.Result` as its drive profile's map
    writes them: ``[{"object": "0x2100:01", "name": ..., "value": ..., "unit": ...}]``, every
    object once (slots the result does not use emptied: a pass-through; so is the set-point
    filter of a result without one). ``result.extra["drive_parameters"]`` when the run recorded
    them (in the drive's units, its torque constant known).

    Raises
    ------
    UsageError
        The profile has no tuning objects, or its map needs what the result lacks (a torque
        constant for gains in current).
    """
    listed = (getattr(result, "extra", None) or {}).get("drive_parameters")
    if listed:
        return listed
    from .profiles import tuning_writes

    profile = profile or _profile_of(result)
    sp = result.setpoint_filter
    plan = tuning_writes(profile, float(result.pi.kp), float(result.pi.ti), list(result.biquads), None,
                         float(result.sample_time_s), list(sp.biquads) if sp is not None else [])
    return plan.listing(profile)


def write_parameter_list(path: Path, result: Any) -> None:
    """``index:sub name value unit``, one parameter a line, plus the cycle time 0x1006 where the
    profile's cycle object is it. A profile without tuning objects (``cia402``), or a map the
    result cannot fill, gives the SI values under a comment saying why."""
    profile = _profile_of(result)
    ts_us = round(float(result.sample_time_s) * 1e6)
    lines = [(f"# tuned velocity loop; index:sub name value unit (drive profile {profile.name!r}, "
              "the drive's own units)")]
    try:
        listed = tuned_parameters(result, profile)
    except UsageError as e:
        lines = [f"# tuned velocity loop, SI; not as the drive's objects: {e}",
                 f"- velocity_loop_Kp {float(result.pi.kp):.17g} Nm/(rad/s)",
                 f"- velocity_loop_Ti {float(result.pi.ti):.17g} s"]
        lines += [f"- biquad_{n}_{c} {v:.17g} -" for n, bq in enumerate(biquad_tuples(result), start=1)
                  for c, v in zip(("b0", "b1", "b2", "a1", "a2"), bq)]
        listed = []
    for p in listed:
        v = p["value"]
        lines.append(f"{p['object']} {p['name'].replace(' ', '_')} "
                     f"{v if isinstance(v, int) else format(float(v), '.17g')} {p['unit']}")
    if profile.cycle.kind == "period_us" and profile.cycle.object is not None:
        lines.append(f"0x{profile.cycle.object.index:04X}:00 communication_cycle_period {ts_us} us")
    else:
        lines.append(f"# the cycle: {ts_us} us")
    path.write_text("\n".join(lines) + "\n")


def write_dcf_from_eds(path: Path, result: Any, node_id: int = 1, eds_path: str | Path | None = None) -> None:
    """The drive profile's EDS with the tuned values as ParameterValue, exported as a DCF (no
    drive needed)."""
    import canopen
    from canopen.objectdictionary import ODVariable, export_od

    profile = _profile_of(result)
    if eds_path is None:  # the object dictionary of the result's drive profile (default: sim's)
        eds_path = profile.eds
        if eds_path is None:
            raise CommissioningError("the result's drive profile ships no object dictionary for the DCF")
    od = canopen.import_od(str(eds_path), node_id)
    for p in tuned_parameters(result, profile):
        index, _, sub = p["object"].partition(":")
        obj = od[int(index, 16)]
        var = obj if isinstance(obj, ODVariable) else obj[int(sub or "0", 16)]
        var.value_raw = None
        var.value = p["value"]
    if profile.cycle.kind == "period_us" and profile.cycle.object is not None:
        cycle = od[profile.cycle.object.index]
        cycle.value_raw = None
        cycle.value = int(round(float(result.sample_time_s) * 1e6))
    export_od(od, str(path), doc_type="dcf")


def _profile_of(result: Any):
    from .profiles import load_profile

    return load_profile((result.drive.profile if result.drive is not None else None) or "sim")


def profile_has_tuning_objects(result: Any) -> bool:
    """Whether the EDS-based DCF applies: the result's drive profile ships an EDS that holds
    every object its tuning map writes for the result; False for ``cia402`` (no tuning
    objects), a profile without an EDS, or one whose EDS lacks some of them."""
    try:
        profile = _profile_of(result)
        if profile.eds is None or not profile.has_tuning_objects:
            return False
        listed = tuned_parameters(result, profile)
    except CommissioningError:  # a profile file no longer where it was; a map the result cannot fill
        return False
    import canopen
    from canopen.objectdictionary import ODArray, ODRecord

    od = canopen.import_od(str(profile.eds))
    for p in listed:
        index, _, sub = p["object"].partition(":")
        index, sub = int(index, 16), int(sub or "0", 16)
        if index not in od:
            return False
        obj = od[index]
        if (sub not in obj) if isinstance(obj, (ODArray, ODRecord)) else sub != 0:
            return False
    return True
