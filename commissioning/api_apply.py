"""``apply``: an earlier result's parameters written into a drive, with the checks of a run
(``commission apply``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from . import outputs, result_check
from .api_support import (
    WriteDecision,
    _check_verification,
    _decide,
    _dry_run_name,
    _limit_travel,
    _prepare_out,
    _report,
)
from .commands.connect import Connection, check_drive_modes, open_drive, set_sample_time
from .commands.report import show_drive, show_limits, show_result
from .commands.write import (
    check_same_model,
    check_verification_step,
    drive_record,
    write_and_verify,
)
from .errors import CommissioningError, UsageError
from .json_fields import read_json_file
from .limit_merge import (
    API_NAMES,
    LIMIT_FIELDS,
    SIMULATED_TRAVEL_RAD,
    given_limits,
    merge_limits,
)
from .method import Limits, Result


def load_result(path: str | Path) -> dict[str, Any]:
    """The result.json of an output folder (or the file itself), checked whole before any use
    (:func:`check_appliable`)."""
    p = Path(path)
    file = p / outputs.RESULT_JSON if p.is_dir() else p
    if not file.is_file():
        raise UsageError(f"no {outputs.RESULT_JSON} in {p}")
    data = read_json_file(file)
    check_appliable(data, str(file))
    return data


def check_appliable(data: Any, where: str) -> None:
    """A result ``apply`` may write: every field it uses checked (:mod:`commissioning.result_check`),
    its ``margins`` replaced by those recomputed from its own FRF, gains and filters (the report
    shows what the file's parameters give)."""
    if isinstance(data, dict) and not all(data.get(k) for k in ("pi", "sample_time_s", "limits")):
        missing = next(k for k in ("pi", "sample_time_s", "limits") if not data.get(k))
        raise UsageError(f"{where} has no {missing!r}: not a commissioning result")
    result_check.check_result(data, where)
    data["margins"] = result_check.recomputed_margins(data, where).to_dict()


def apply(result: Result | str | Path, interface: str | None = None, channel: Any = None, node_id: int = 1,
          limits: Limits | Mapping[str, float] | None = None, write: WriteDecision = False,
          out: str | Path | None = None, bus: Any = None, *, plant: Any = None, bitrate: int | None = None,
          sample_time_s: float | None = None, pacing: str | None = None,
          tpdo_timeout_s: float | None = None, log_file: str | Path | None = None,
          keep_on_failure: bool = False, report: Callable[[str], Any] | None = None,
          **session_options: Any) -> Result:
    """Write an earlier result's parameters into a drive (``commission apply``), with the same checks.

    ``result`` is a :class:`~commissioning.Result` or an output folder / result.json. The drive
    must be the same model and run at the result's sample time; its limits must not be tighter
    than those the result was designed for (``limits.torque_nm`` and ``limits.max_step_rad_s``,
    when given, must be the result's). The bus arguments, ``write`` and ``keep_on_failure`` are
    those of :func:`commission`: only a step that passes is stored.
    Returns the result with the new verification (None when not written).
    """
    conn = Connection(interface=interface, channel=channel, bitrate=bitrate, node_id=node_id, bus=bus,
                      plant=plant, pacing=pacing, tpdo_timeout_s=tpdo_timeout_s, log_file=log_file,
                      session_options=session_options)
    return run_apply(result, conn, given_limits(limits, API_NAMES), write=write, out=out,
                     sample_time_s=sample_time_s, keep_on_failure=keep_on_failure,
                     console=_report(report), names=API_NAMES)


def run_apply(result: Result | str | Path, conn: Connection, given: Mapping[str, float | None], *,
              write: WriteDecision, out: str | Path | None, sample_time_s: float | None,
              keep_on_failure: bool, console: Any, names: Mapping[str, str]) -> Result:
    """:func:`apply` with its inputs checked; ``names`` spell them in the messages."""
    if isinstance(result, Result):
        data = result.to_dict()
        check_appliable(data, "the result")
        where = "the result"
    else:
        data = load_result(result)
        where = str(result)
    ts_result = float(data["sample_time_s"])
    if sample_time_s is not None and abs(sample_time_s - ts_result) > 1e-9:
        raise UsageError(f"{names['sample_time_s']} {sample_time_s:g} s differs from the result's "
                         f"{ts_result:g} s (its filters are designed for that cycle)")
    lim = data["limits"]
    for key in ("torque_nm", "max_step_rad_s"):
        wanted = given.get(key)
        if wanted is not None and lim.get(key) is not None and abs(wanted - float(lim[key])) > 1e-9 * abs(wanted):
            raise UsageError(f"{names[key]} {wanted:g} differs from the {float(lim[key]):g} the result's gains "
                             "were designed for (eq. 13): commission again for other limits")
    designed = {f: given.get(f) if given.get(f) is not None else lim.get(f) for f in LIMIT_FIELDS}
    data["verification"] = None
    typed = Result.from_dict(data, where)
    out_dir = _prepare_out(out, console, conn.log_file, names)
    with open_drive(conn, console) as opened:
        show_drive(console, opened.info)
        check_same_model(typed, opened.info)
        check_drive_modes(opened.info, write is not False, _dry_run_name(names))
        typed.drive = drive_record(opened.info, conn.node_id)
        limits = merge_limits(designed, opened.info.limits, opened.plant_motor_inertia,
                              SIMULATED_TRAVEL_RAD if conn.simulated else None, names)
        show_limits(console, limits)
        check_verification_step(typed.prediction, limits)  # before anything is written
        ts = set_sample_time(opened, ts_result)
        show_result(console, typed)
        written = None
        if _decide(write, typed, console):
            clip_nm = opened.drive.limit_torque(limits.torque_nm)
            console.say(f"Drive's max torque 0x6072 lowered to {clip_nm:g} Nm for the verification step")
            _limit_travel(opened.drive, limits, console)
            try:
                written = write_and_verify(opened, typed, limits, ts, console, keep_on_failure)
            except CommissioningError as exc:
                if getattr(exc, "record", None) is not None and out_dir is not None:
                    step = {k: [float(x) for x in v] for k, v in exc.record.items()}
                    outputs.write_outputs(out_dir, result=typed, step=step, node_id=conn.node_id)
                    exc.args = (f"{exc} (outputs in {out_dir})",) + exc.args[1:]
                raise
        if out_dir is not None:
            paths = outputs.write_outputs(out_dir, result=typed, step=written.step if written else None,
                                          step_onset_s=written.onset_s if written else 0.0,
                                          drive=opened.drive if written else None, node_id=conn.node_id)
            console.say(f"Outputs         {len(paths)} files in {out_dir}")
    _check_verification(typed, written, out_dir)
    return typed
