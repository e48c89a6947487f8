"""``commission [run]``: connect, run phases i-iv, show, ask, write + read back + store, verify."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import outputs
from ..config import SIMULATED_TRAVEL_RAD, Settings, resolve_limits, tuning_options
from ..errors import CommissioningError, InterruptedByOperator, VerificationFailedError
from ..progress import Progress
from ._common import (
    Console,
    default_out_dir,
    drive_record,
    limits_dict,
    may_write,
    open_drive,
    prepare_out,
    set_sample_time,
    show_drive,
    show_limits,
    show_result,
    write_and_verify,
)


@dataclass
class _Partial:
    """What a run has so far, for the outputs written after a failure."""

    axis: Any = None
    limits: Any = None
    data: dict[str, Any] | None = None
    step: dict[str, Any] | None = None
    extras: dict[str, Any] = field(default_factory=dict)


def run(s: Settings, console: Console | None = None) -> dict[str, Any]:
    """Commission one drive; return the result dict (as in result.json).

    Raises
    ------
    CommissioningError
        With the outputs written as far as the data go (the partial trace at least).
    InterruptedByOperator
        On Ctrl-C / SIGTERM (KeyboardInterrupt): the axis stopped, the outputs written.
    """
    from ..method import run_procedure

    console = console or Console()
    t0 = time.monotonic()
    out_dir = Path(s.out) if s.out is not None else default_out_dir("run")
    options = tuning_options(s)
    prepare_out(out_dir, console, s.log_file)
    got = _Partial()
    try:
        with open_drive(s, console) as od:
            drive = od.drive
            drive.write_dbc(out_dir / outputs.PROCESS_DATA_DBC)
            show_drive(console, od.info)
            got.limits = limits = resolve_limits(s, od.info.limits, od.plant_motor_inertia,
                                                 SIMULATED_TRAVEL_RAD if s.simulated else None)
            if s.motor_inertia is None and od.plant_motor_inertia is not None:
                console.note(f"motor inertia not given: using the simulated plant's Jm "
                             f"{od.plant_motor_inertia:g} kg m^2")
            if s.max_step is None:
                console.note(f"--max-step not given: using 2/3 of the speed limit, "
                             f"{limits.max_step_rad_s:g} rad/s")
            ts = set_sample_time(od, s)
            show_limits(console, limits)
            console.say(f"  sample time {ts * 1e3:g} ms")
            clip_nm = drive.limit_torque(limits.torque_nm)
            console.say(f"  drive's max torque 0x6072 lowered to {clip_nm:g} Nm for the session")
            got.axis = axis = drive.torque_axis()
            progress = Progress(console.err)
            result = run_procedure(axis, limits, options, progress=progress)
            progress.done()
            drive.safe_stop()
            got.data = data = result.to_dict()
            data.setdefault("verification", None)
            data["drive"] = drive_record(od.info, s.node_id)
            console.say(f"Experiment      {len(axis.trace)} cycles, {len(axis.trace) * ts:.2f} s of "
                        "machine time")
            show_result(console, data)
            onset, written = 0.0, None
            if not drive.profile.has_tuning_objects:
                console.say(f"Not written: the drive profile {drive.profile.name!r} has no tuning objects; "
                            "nothing vendor-specific is written (the parameters are in the outputs).")
            elif may_write(s, console):
                offset = _offset_from_start(axis.trace)
                written = write_and_verify(od, data, limits, ts, console, s.keep_on_failure, offset)
                got.step, onset = written.step, written.onset_s
            paths = outputs.write_outputs(out_dir, trace=axis.trace, result=data, step=got.step,
                                          step_onset_s=onset, drive=drive if written else None,
                                          node_id=s.node_id)
            console.say(f"Outputs         {len(paths)} files in {out_dir}")
            console.say(f"Wall time       {time.monotonic() - t0:.1f} s for the whole run "
                        f"({len(axis.trace) * ts:.2f} s of experiment machine time)")
    except KeyboardInterrupt:
        where = (f"data so far in {out_dir}" if _save_partial(out_dir, got, s, console)
                 else "nothing was recorded yet")
        raise InterruptedByOperator(f"interrupted: the axis was stopped and disabled; {where}") from None
    except CommissioningError as exc:
        if getattr(exc, "record", None) is not None:  # a failed verification step keeps its data
            got.step = {k: [float(x) for x in v] for k, v in exc.record.items()}
        if _save_partial(out_dir, got, s, console):
            exc.args = (f"{exc} (data so far in {out_dir})",) + exc.args[1:]
        raise
    v = data.get("verification")
    if v is not None and not v["passed"]:
        raise VerificationFailedError(f"verification failed: {v['reason']}; {written.drive_holds} "
                                      f"(outputs in {out_dir})")
    return data


def _offset_from_start(trace: Any) -> float:
    """How far the axis ended from where the experiment started, rad (the travel limit's origin)."""
    if not len(trace):
        return 0.0
    return float(trace.position_rad[-1]) - float(trace.position_rad[0])


def _save_partial(out_dir: Path, got: _Partial, s: Settings, console: Console) -> bool:
    """Write what a failed run has (trace, result, step); True when something was written."""
    trace = got.axis.trace if got.axis is not None and len(got.axis.trace) else None
    if trace is None and got.data is None:
        return False
    try:
        outputs.write_outputs(out_dir, trace=trace, result=got.data, step=got.step, node_id=s.node_id,
                              limits=limits_dict(got.limits) if got.limits is not None else None)
    except CommissioningError as exc:  # the original failure matters more; say this one too
        console.note(f"also: {exc}")
        return False
    return True
