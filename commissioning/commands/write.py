"""Writing a result to the drive: the operator's consent, the checks before, the writes, the
verification step after, and the old values put back when any of it fails.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import sys
from collections.abc import Iterator
from typing import Any, TextIO

from ..config import Settings
from ..errors import CommissioningError, ParameterWriteError, UsageError
from ._common import Console
from .connect import OpenDrive


def may_write(s: Settings, console: Console, stdin: TextIO | None = None) -> bool:
    """Whether to write: --dry-run never, --yes always, else ask on a terminal, else not."""
    import click

    if s.dry_run:
        console.say("Dry run: nothing written to the drive.")
        return False
    if s.yes:
        return True
    stdin = stdin if stdin is not None else sys.stdin
    if stdin is None or not stdin.isatty():
        console.say("Not written: no terminal to ask on and no --yes (give --yes to write).")
        return False
    try:
        return click.confirm("Write these parameters into the drive and store them?", default=False)
    except click.Abort:  # Ctrl-C at the question: handled like any interrupt (outputs written)
        raise KeyboardInterrupt from None


def drive_record(info: Any, node_id: int):
    """``result.drive``: which drive the result was made on (for ``commission apply``)."""
    from ..method.sections import DriveRecord

    limits = getattr(info, "limits", None)
    return DriveRecord(node_id=node_id, device_name=getattr(info, "device_name", ""),
                       identity=dict(getattr(info, "identity", {}) or {}),
                       limits=limits_dict(limits) if limits is not None else None,
                       sample_time_s=getattr(info, "sample_time_s", None),
                       profile=getattr(info, "profile", None) or None,
                       resolutions=dict(getattr(info, "resolutions", {}) or {}))


def check_same_model(result: Any, info: Any) -> None:
    """``commission apply``: the drive must be the same model (vendor, product) as the result's."""
    had = result.drive.identity if result.drive is not None else {}
    now = dict(getattr(info, "identity", {}) or {})
    for key in ("vendor_id", "product_code"):
        if key in had and key in now and had[key] != now[key]:
            raise UsageError(f"the result was made on a drive with {key} 0x{had[key]:X}; this one has "
                             f"0x{now[key]:X}: not an identical machine")


@dataclasses.dataclass
class Written:
    """What :func:`write_and_verify` did.

    Attributes
    ----------
    step : dict of lists
        The verification step as measured (``DriveSession.velocity_step``).
    onset_s : float
        Time of its onset, s.
    stored : bool
        The new parameters were stored (0x1010).
    drive_holds : str
        What the drive holds now, for the report and the exit message.
    """

    step: dict[str, list[float]]
    onset_s: float
    stored: bool
    drive_holds: str


def check_verification_step(prediction: Any, limits: Any, offset_rad: float = 0.0) -> Any:
    """The prediction of the verification step, checked before anything is written.

    The step must keep the operator's limits: its predicted peak speed plus the verification's
    overshoot tolerance within the speed limit, and the travel of the step and of the return to
    rest (bounded by that speed over twice the step's duration) within what is left of the
    travel limit after ``offset_rad`` (the axis' distance from the start point).

    Raises
    ------
    UsageError
        No usable prediction, or a step that would pass a limit (the figure in the message).
    """
    from ..verification import OVERSHOOT_ATOL

    if prediction is None:
        raise UsageError("the result has no predicted step to verify against ('prediction')")
    try:
        step = float(prediction.step_rad_s)
        time_s = [float(x) for x in prediction.time_s]
        velocity = [float(x) for x in prediction.velocity_rad_s]
        [float(x) for x in prediction.torque_nm]
    except (AttributeError, TypeError, ValueError) as exc:
        raise UsageError(f"the result's 'prediction' is incomplete or not numbers ({exc})") from exc
    if not (math.isfinite(step) and step != 0):
        raise UsageError(f"the result's prediction.step_rad_s must be a non-zero finite speed, got {step!r}")
    if len(time_s) < 2 or len(velocity) != len(time_s) or not all(map(math.isfinite, time_s + velocity)):
        raise UsageError("the result's prediction needs time_s and velocity_rad_s of one length (2 or more), "
                         "finite")
    duration = time_s[-1] - time_s[0]
    if not duration > 0:
        raise UsageError(f"the result's prediction.time_s must increase, spans {duration!r} s")
    peak = max(abs(v) for v in velocity) + OVERSHOOT_ATOL * abs(step)
    speed_limit = float(limits.speed_rad_s)
    if peak > speed_limit:
        raise UsageError(f"the verification step of {step:g} rad/s is predicted to reach {peak:.4g} rad/s "
                         f"(with the {OVERSHOOT_ATOL:.0%} overshoot tolerance), past the speed limit "
                         f"{speed_limit:g} rad/s: lower --max-step")
    travel = peak * 2.0 * (duration + time_s[0])
    room = float(limits.position_rad) - abs(offset_rad)
    if travel > room:
        raise UsageError(f"the verification step of {step:g} rad/s for {duration:g} s may travel {travel:.4g} rad, "
                         f"more than the {room:.4g} rad left of the travel limit {float(limits.position_rad):g} "
                         f"rad: lower --max-step (to about {max(room, 0.0) / (2.0 * duration) / (1 + OVERSHOOT_ATOL):.3g} "
                         "rad/s) or give more travel")
    return prediction


def write_and_verify(opened: OpenDrive, result: Any, limits: Any, sample_time_s: float,
                     console: Console, keep_on_failure: bool = False, offset_rad: float = 0.0) -> Written:
    """Write PI and biquads and read them back, run the closed-loop velocity step, and store only
    when it passes (or ``keep_on_failure``); else write the previous parameters back.

    The step's prediction is checked against the limits first (:func:`check_verification_step`),
    before anything is written. The drive's max torque 0x6072 should already be lowered to the
    torque limit (``DriveSession.limit_torque``): its own loop then clips there; it is written
    back before the store (0x1010 stores 0x6072 too). Sets ``result.verification``.

    Raises
    ------
    ParameterWriteError
        Writing, reading back, storing or writing back failed (the message says what the drive
        holds).
    CommissioningError
        A fault during the step: the previous parameters were written back first (the
        exception's ``record`` holds the step so far, its message says what the drive holds).
    """
    from ..verification import step_onset, verify_step

    pred = check_verification_step(result.prediction, limits, offset_rad)
    drive = opened.drive
    sp = result.setpoint_filter
    previous = drive.write_tuning(float(result.pi.kp), float(result.pi.ti), filters=list(result.biquads),
                                  setpoint_filters=list(sp.biquads) if sp is not None else [])
    console.say("Written and read back (not stored yet).")
    duration = float(pred.time_s[-1]) - float(pred.time_s[0])
    with _put_back_on_failure(drive, previous, console):  # a fault or Ctrl-C: the loop is not checked
        step = drive.velocity_step(float(pred.step_rad_s), duration, sample_time_s)
    step = {k: [float(x) for x in v] for k, v in step.items()}
    v = verify_step(step, pred, sample_time_s, torque_limit_nm=float(limits.torque_nm))
    result.verification = v
    try:
        onset = step_onset(step["time_s"], step["setpoint_rad_s"], float(pred.step_rad_s))
    except ValueError:
        onset = float(step["time_s"][0]) if step["time_s"] else 0.0
    console.say(f"Verification    {'PASSED' if v.passed else 'FAILED'}: {v.reason}")
    passed, reason = v.passed, v.reason
    if v.passed and result.disturbance is not None:
        moved = step["position_rad"][-1] - step["position_rad"][0] if step.get("position_rad") else 0.0
        dv = _verify_disturbance(drive, result, limits, sample_time_s, console, previous,
                                 abs(offset_rad) + abs(moved))
        if dv is not None:
            v = dataclasses.replace(v, disturbance=dv)
            if not dv.passed:
                passed, reason = False, f"load-torque step: {dv.reason}"
                v = dataclasses.replace(v, passed=False, reason=reason)
            result.verification = v
    if not passed and not keep_on_failure:
        try:
            drive.restore_tuning(previous)
        except ParameterWriteError as exc:
            exc.record = step
            exc.args = (f"verification failed ({reason}); {exc}",) + exc.args[1:]
            raise
        holds = ("the drive holds its previous parameters again (written back and read back); "
                 "nothing was stored")
        console.say(f"Not stored      {holds}")
        return Written(step, onset, False, holds)
    try:
        drive.restore_limits()  # the drive's own 0x6072 and 0x607D back before 0x1010 stores them
    except ParameterWriteError as exc:  # never store the session's limits: nothing new either
        exc.record = step
        exc.args = (f"{exc}; {_put_back(drive, previous)}",) + exc.args[1:]
        raise
    drive.store_tuning(previous)
    if passed:
        holds = "the new parameters are stored"
        console.say("Stored (0x1010).")
    else:
        holds = "the new parameters are stored although the verification failed (--keep-on-failure)"
        console.say("Stored (0x1010) although the verification failed: --keep-on-failure.")
    return Written(step, onset, True, holds)


def _verify_disturbance(drive: Any, result: Any, limits: Any, sample_time_s: float,
                        console: Console, previous: dict, away_rad: float):
    """The load-torque step of ``result.disturbance`` on the drive (CSV, the torque offset
    of RPDO1), judged by :func:`commissioning.verification.verify_disturbance`; None (with a
    note) when its travel would not fit in what is left of the travel limit ``away_rad`` from
    the start."""
    from ..verification import verify_disturbance

    dist = result.disturbance
    if not getattr(drive, "csv_takes_torque_offset", True):
        console.say("Load-torque step not run: the drive's PDOs carry no torque that cyclic synchronous "
                    f"velocity adds to its loop (profile {drive.profile.name!r} maps its target torque, "
                    "which CSV ignores)")
        return None
    speed, settle, after = float(dist.speed_rad_s), float(dist.settle_s), float(dist.after_s)
    duration = settle + after
    hold = 0.1 * duration
    travel = abs(speed) * 1.2 * (2.0 * duration + hold)  # there, and back to rest
    if travel > float(limits.position_rad) - away_rad or abs(speed) * 1.2 > float(limits.speed_rad_s):
        console.say(f"Load-torque step not run: {travel:.4g} rad of travel at {speed:g} rad/s does not fit "
                    f"the {float(limits.position_rad) - away_rad:.4g} rad left")
        return None
    with _put_back_on_failure(drive, previous, console):
        rec = drive.velocity_step(speed, duration, sample_time_s, hold_s=hold,
                                  offset_nm=float(dist.offset_nm), offset_from_s=settle)
    rec = {k: [float(x) for x in v] for k, v in rec.items()}
    noise = float(result.noise.velocity_rms_rad_s or 0.0)
    dv = verify_disturbance(rec, dist, sample_time_s, noise)
    console.say(f"Load-torque step {'PASSED' if dv.passed else 'FAILED'}: {dv.reason}")
    return dv


@contextlib.contextmanager
def _put_back_on_failure(drive: Any, previous: dict, console: Console) -> Iterator[None]:
    """On any exception in the block (a fault, Ctrl-C), write the previous parameters back first;
    the error's message (or a note, for an interrupt) says what the drive now holds."""
    try:
        yield
    except BaseException as exc:
        note = _put_back(drive, previous)
        if isinstance(exc, CommissioningError):
            exc.args = (f"{exc}; {note}",) + exc.args[1:]
        else:
            console.note(note)
        raise


def _put_back(drive: Any, previous: dict) -> str:
    """Write the previous parameters back after a failed step; say what the drive holds."""
    return drive.roll_back_tuning(previous)


def limits_dict(limits: Any) -> dict[str, float]:
    if dataclasses.is_dataclass(limits):
        return dataclasses.asdict(limits)
    return dict(vars(limits))
