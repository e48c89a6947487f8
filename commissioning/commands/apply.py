"""``commission apply DIR``: write an earlier result's parameters into a drive, with the same checks.

For a series of identical machines: the drive must run at the result's sample time (the biquads
are discretised for it), its limits must not be tighter than those the result was designed for,
the parameters are read back and stored, and the closed-loop step is checked against the
prediction.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from .. import outputs
from ..config import SIMULATED_TRAVEL_RAD, Settings, resolve_limits
from ..errors import UsageError, VerificationFailedError
from ._common import (
    Console,
    check_same_model,
    default_out_dir,
    drive_record,
    limits_from_result,
    may_write,
    open_drive,
    prepare_out,
    set_sample_time,
    show_drive,
    show_limits,
    show_result,
    write_and_verify,
)


def load_result(folder: str | Path) -> dict[str, Any]:
    """The result.json of an output folder (or the file itself), checked for what apply needs."""
    p = Path(folder)
    path = p / outputs.RESULT_JSON if p.is_dir() else p
    if not path.is_file():
        raise UsageError(f"no {outputs.RESULT_JSON} in {p}")
    try:
        data = json.loads(path.read_text())
    except (ValueError, OSError) as exc:
        raise UsageError(f"cannot read {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise UsageError(f"{path} does not hold a result object")
    for key in ("pi", "sample_time_s", "limits"):
        if not data.get(key):
            raise UsageError(f"{path} has no {key!r}: not a commissioning result")
    try:
        outputs.tuned_parameters(data)
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{path}: the parameters are incomplete ({exc})") from exc
    for n, (b0, b1, b2, a1, a2) in enumerate(outputs.setpoint_tuples(data), start=1):
        if not all(math.isfinite(c) for c in (b0, b1, b2, a1, a2)):
            raise UsageError(f"{path}: set-point biquad {n} has a non-finite coefficient")
        if not (abs(a2) < 1.0 and abs(a1) < 1.0 + a2):
            raise UsageError(f"{path}: set-point biquad {n} is unstable (a1 {a1:g}, a2 {a2:g})")
        if not math.isclose(b0 + b1 + b2, 1.0 + a1 + a2, rel_tol=1e-6, abs_tol=1e-9):
            raise UsageError(f"{path}: set-point biquad {n} does not have unit static gain: the "
                             "speed would not reach its set-point")
    return data


def apply_result(folder: str | Path, s: Settings, console: Console | None = None) -> dict[str, Any]:
    """Write the result in ``folder`` into the drive; return it with the new verification."""
    console = console or Console()
    data = load_result(folder)
    ts_result = float(data["sample_time_s"])
    if s.sample_time is not None and abs(s.sample_time - ts_result) > 1e-9:
        raise UsageError(f"--sample-time {s.sample_time:g} s differs from the result's {ts_result:g} s "
                         "(its filters are designed for that cycle)")
    lim = data["limits"]
    for opt, given, key in (("--torque-limit", s.torque_limit, "torque_nm"),
                            ("--max-step", s.max_step, "max_step_rad_s")):
        if given is not None and lim.get(key) is not None and abs(given - float(lim[key])) > 1e-9 * abs(given):
            raise UsageError(f"{opt} {given:g} differs from the {float(lim[key]):g} the result's gains were "
                             "designed for (eq. 13): run `commission` for other limits")
    designed = limits_from_result(s, lim)
    out_dir = Path(s.out) if s.out is not None else default_out_dir("apply")
    data["verification"] = None
    prepare_out(out_dir, console)
    with open_drive(s, console) as od:
        show_drive(console, od.info)
        check_same_model(data, od.info)
        data["drive"] = drive_record(od.info, s.node_id)
        limits = resolve_limits(designed, od.info.limits, od.plant_motor_inertia,
                                SIMULATED_TRAVEL_RAD if s.simulated else None)
        show_limits(console, limits)
        ts = set_sample_time(od, s, ts_result)
        show_result(console, data)
        step, onset, written = None, 0.0, False
        if may_write(s, console):
            step, onset = write_and_verify(od, data, limits, ts, console)
            written = True
        paths = outputs.write_outputs(out_dir, result=data, step=step, step_onset_s=onset,
                                      drive=od.drive if written else None, node_id=s.node_id)
        console.say(f"Outputs         {len(paths)} files in {out_dir}")
    v = data.get("verification")
    if v is not None and not v["passed"]:
        raise VerificationFailedError(f"verification failed: {v['reason']} (outputs in {out_dir})")
    return data
