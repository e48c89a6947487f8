"""``commission apply DIR``: write an earlier result's parameters into a drive, with the same checks.

For a series of identical machines: the drive must run at the result's sample time (the biquads
are discretised for it), its limits must not be tighter than those the result was designed for,
the parameters are written and read back, the closed-loop step is checked against the
prediction, and only a step that passes is stored (else the previous parameters are written
back; ``--keep-on-failure`` keeps and stores them anyway).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .. import outputs, result_check
from ..config import SIMULATED_TRAVEL_RAD, Settings, resolve_limits
from ..errors import CommissioningError, UsageError, VerificationFailedError
from ._common import (
    Console,
    check_same_model,
    check_verification_step,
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
    """The result.json of an output folder (or the file itself), checked whole before any use.

    Its ``margins`` are replaced by those recomputed from its own FRF, gains and filters
    (:mod:`commissioning.result_check`): the report shows what the file's parameters give.
    """
    p = Path(folder)
    path = p / outputs.RESULT_JSON if p.is_dir() else p
    if not path.is_file():
        raise UsageError(f"no {outputs.RESULT_JSON} in {p}")
    data = result_check.read_json_file(path)
    if isinstance(data, dict) and not all(data.get(k) for k in ("pi", "sample_time_s", "limits")):
        missing = next(k for k in ("pi", "sample_time_s", "limits") if not data.get(k))
        raise UsageError(f"{path} has no {missing!r}: not a commissioning result")
    result_check.check_result(data, str(path))
    data["margins"] = result_check.recomputed_margins(data, str(path)).to_dict()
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
    prepare_out(out_dir, console, s.log_file)
    with open_drive(s, console) as od:
        show_drive(console, od.info)
        check_same_model(data, od.info)
        data["drive"] = drive_record(od.info, s.node_id)
        limits = resolve_limits(designed, od.info.limits, od.plant_motor_inertia,
                                SIMULATED_TRAVEL_RAD if s.simulated else None)
        show_limits(console, limits)
        check_verification_step(data.get("prediction"), limits)  # before anything is written
        ts = set_sample_time(od, s, ts_result)
        show_result(console, data)
        written = None
        if may_write(s, console):
            clip_nm = od.drive.limit_torque(limits.torque_nm)
            console.say(f"Drive's max torque 0x6072 lowered to {clip_nm:g} Nm for the verification step")
            try:
                written = write_and_verify(od, data, limits, ts, console, s.keep_on_failure)
            except CommissioningError as exc:
                if getattr(exc, "record", None) is not None:
                    step = {k: [float(x) for x in v] for k, v in exc.record.items()}
                    outputs.write_outputs(out_dir, result=data, step=step, node_id=s.node_id)
                    exc.args = (f"{exc} (outputs in {out_dir})",) + exc.args[1:]
                raise
        paths = outputs.write_outputs(out_dir, result=data, step=written.step if written else None,
                                      step_onset_s=written.onset_s if written else 0.0,
                                      drive=od.drive if written else None, node_id=s.node_id)
        console.say(f"Outputs         {len(paths)} files in {out_dir}")
    v = data.get("verification")
    if v is not None and not v["passed"]:
        raise VerificationFailedError(f"verification failed: {v['reason']}; {written.drive_holds} "
                                      f"(outputs in {out_dir})")
    return data
