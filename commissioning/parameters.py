"""The tuned parameters of a result as the drive holds them: the tuning-object map, the
parameter list (parameters.txt) and the DCF filled in from the drive's EDS (parameters.dcf)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import CommissioningError
from .method.resonance import PASS_THROUGH

#: Tuning objects of the drive (docs/drive-interface.md): (index, sub, name, unit).
TUNING_OBJECTS: tuple[tuple[int, int, str, str], ...] = (
    (0x2100, 1, "velocity loop Kp", "Nm/(rad/s)"),
    (0x2100, 2, "velocity loop Ti", "s"),
) + tuple(
    (0x2101 + n, sub + 1, f"biquad {n + 1} {coef}", "-")
    for n in range(4) for sub, coef in enumerate(("b0", "b1", "b2", "a1", "a2"))
) + tuple(
    (0x2105 + n, sub + 1, f"set-point biquad {n + 1} {coef}", "-")
    for n in range(2) for sub, coef in enumerate(("b0", "b1", "b2", "a1", "a2"))
)
MAX_BIQUADS = 4
MAX_SETPOINT_BIQUADS = 2


def biquad_tuples(result: Any) -> list[tuple[float, float, float, float, float]]:
    """The result's discrete biquads as ``(b0, b1, b2, a1, a2)`` tuples (for ``write_tuning``)."""
    return [(float(b.b0), float(b.b1), float(b.b2), float(b.a1), float(b.a2)) for b in result.biquads]


def setpoint_tuples(result: Any) -> list[tuple[float, float, float, float, float]]:
    """The result's speed set-point biquads as ``(b0, b1, b2, a1, a2)`` (none with eq. 13)."""
    sp = result.setpoint_filter
    return [] if sp is None else [(float(b.b0), float(b.b1), float(b.b2), float(b.a1), float(b.a2))
                                  for b in sp.biquads]


def tuned_parameters(result: Any) -> list[tuple[int, int, str, float, str]]:
    """The drive parameters of a :class:`~commissioning.method.Result`: ``(index, sub, name,
    value, unit)``, all 32 of them. Biquads the result does not use are pass-through (1, 0, 0, 0,
    0); so is the set-point filter of a result without one.
    """
    quads: list[tuple[float, ...]] = list(biquad_tuples(result))
    if len(quads) > MAX_BIQUADS:
        raise CommissioningError(f"the result has {len(quads)} biquads; the drive has {MAX_BIQUADS}")
    quads += [PASS_THROUGH] * (MAX_BIQUADS - len(quads))
    sp: list[tuple[float, ...]] = list(setpoint_tuples(result))
    if len(sp) > MAX_SETPOINT_BIQUADS:
        raise CommissioningError(f"the result has {len(sp)} set-point biquads; the drive has "
                                 f"{MAX_SETPOINT_BIQUADS}")
    sp += [PASS_THROUGH] * (MAX_SETPOINT_BIQUADS - len(sp))
    values = [float(result.pi.kp), float(result.pi.ti)] + [c for q in quads + sp for c in q]
    return [(i, s, n, v, u) for (i, s, n, u), v in zip(TUNING_OBJECTS, values)]


def write_parameter_list(path: Path, result: Any) -> None:
    """``index:sub name value unit``, one parameter a line, plus the cycle time 0x1006."""
    lines = ["# tuned velocity loop; index:sub name value unit"]
    listed = (getattr(result, "extra", None) or {}).get("drive_parameters")
    if listed:  # a vendor profile's objects, in the drive's own units
        lines[0] += f" (drive profile {_profile_name(result)!r}, the drive's own units)"
        for p in listed:
            v = p["value"]
            lines.append(f"{p['object']} {p['name'].replace(' ', '_')} "
                         f"{v if isinstance(v, int) else format(float(v), '.17g')} {p['unit']}")
    for index, sub, name, value, unit in ([] if listed else tuned_parameters(result)):
        lines.append(f"0x{index:04X}:{sub:02d} {name.replace(' ', '_')} {value:.17g} {unit}")
    ts_us = round(float(result.sample_time_s) * 1e6)
    lines.append(f"# the cycle: {ts_us} us" if listed else f"0x1006:00 communication_cycle_period {ts_us} us")
    path.write_text("\n".join(lines) + "\n")


def write_dcf_from_eds(path: Path, result: Any, node_id: int = 1, eds_path: str | Path | None = None) -> None:
    """The drive's EDS with the tuned values as ParameterValue, exported as a DCF (no drive needed)."""
    import canopen
    from canopen.objectdictionary import export_od

    if eds_path is None:  # the object dictionary of the result's drive profile (default: sim's)
        from .profiles import load_profile

        eds_path = load_profile(_profile_name(result)).eds
        if eds_path is None:
            raise CommissioningError("the result's drive profile ships no object dictionary for the DCF")
    od = canopen.import_od(str(eds_path), node_id)
    for index, sub, _name, value, _unit in tuned_parameters(result):
        var = od[index][sub]
        var.value_raw = None
        var.value = value
    cycle = od[0x1006]
    cycle.value_raw = None
    cycle.value = int(round(float(result.sample_time_s) * 1e6))
    export_od(od, str(path), doc_type="dcf")


def _profile_name(result: Any) -> str:
    return (result.drive.profile if result.drive is not None else None) or "sim"


def profile_has_tuning_objects(result: Any) -> bool:
    """Whether the EDS-based DCF applies: the result's drive profile holds the tuning objects
    this module fills in (:data:`TUNING_OBJECTS`, the sim profile's); False for ``cia402`` (no
    tuning objects) and for vendor profiles (their objects are in the drive's own units)."""
    from .profiles import load_profile

    try:
        objects = load_profile(_profile_name(result)).tuning_objects()
    except CommissioningError:  # a profile file no longer where it was
        return False
    return {(o.index, o.subindex) for o in objects} >= {(i, sub) for i, sub, _n, _u in TUNING_OBJECTS}
