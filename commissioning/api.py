"""The library: commission a drive, analyse a recorded trace, apply a result to another drive.

::

    from commissioning import commission, Limits

    result = commission(interface="virtual", channel="bench", node_id=1,
                        limits={"motor_inertia_kg_m2": 2.8e-4, "position_rad": 100.0})
    print(result.model.k, result.pi.kp)

Each function does what its ``commission`` subcommand does (``commission run``, ``analyze``,
``apply``; the CLI is a thin layer over them) and returns the :class:`~commissioning.Result`.
Nothing is printed unless asked: ``report`` is called with each line of the report the CLI
prints, ``progress(phase, fraction)`` as the experiment goes. Files are written only when
``out`` names a folder. Errors are :class:`~commissioning.errors.CommissioningError` subclasses
whose messages name the arguments as spelled here (``limits.torque_nm``, ``sample_time_s``)."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import outputs
from .api_analyze import analyze
from .api_apply import apply
from .api_support import (
    Report,
    WriteDecision,
    _check_verification,
    _decide,
    _dry_run_name,
    _filter_slots,
    _limit_travel,
    _options,
    _prepare_out,
    _report,
)
from .bus.timing import describe as describe_timing
from .commands.connect import Connection, check_drive_modes, open_drive, set_sample_time
from .commands.report import show_drive, show_limits, show_result
from .commands.write import (
    drive_record,
    limits_dict,
    write_and_verify,
)
from .errors import (
    CommissioningError,
    IdentificationError,
    InterruptedByOperator,
    UsageError,
)
from .limit_merge import API_NAMES, SIMULATED_TRAVEL_RAD, given_limits, merge_limits
from .method import Limits, Result, TuningOptions
from .method.experiment import ProgressCallback

#: The library's names (``commissioning`` exports the first three, with the method's types).
__all__ = ["commission", "analyze", "apply", "run_commissioning", "Limits", "TuningOptions", "Result",
           "Report", "WriteDecision"]


def _offset_from_start(trace: Any) -> float:
    """How far the axis ended from where the experiment started, rad (the travel limit's origin)."""
    if not len(trace):
        return 0.0
    return float(trace.position_rad[-1]) - float(trace.position_rad[0])


@dataclass
class _Partial:
    """What a run has so far, for the outputs written after a failure."""

    axis: Any = None
    limits: Any = None
    result: Result | None = None
    step: dict[str, Any] | None = None
    extras: dict[str, Any] = field(default_factory=dict)


def commission(interface: str | None = None, channel: Any = None, node_id: int = 1,
               limits: Limits | Mapping[str, float] | None = None,
               options: TuningOptions | Mapping[str, Any] | None = None, write: WriteDecision = False,
               out: str | Path | None = None, progress: ProgressCallback | None = None, bus: Any = None, *,
               plant: Any = None, bitrate: int | None = None, sample_time_s: float | None = None,
               pacing: str | None = None, tpdo_timeout_s: float | None = None,
               log_file: str | Path | None = None, keep_on_failure: bool = False,
               report: Callable[[str], Any] | None = None, eds: str | Path | None = None,
               profile: Any = None, **session_options: Any) -> Result:
    """Commission one drive: identify the axis, tune its velocity loop, write it, check it.

    Parameters
    ----------
    interface, channel, bitrate : python-can bus to open (python-can's configuration fills what is
        not given; socketcan when it names no interface). Or ``bus``: an open python-can bus
        (yours: it stays open). Or ``plant`` (``"rigid"``, ``"elastic"``, a plant file, a
        ``sim.plant.PlantParameters``): the built-in simulated drive on a private virtual bus.
    node_id : int
        The drive's CANopen node id, 1..127.
    limits : Limits, mapping or None
        The operator's limits (fields of :class:`~commissioning.Limits`); those not given are the
        drive's own (0x6072, 0x6080, 0x607D), ``max_step_rad_s`` what the axis can do (sized by the
        analysis, :mod:`commissioning.method.request`; at most 2/3 of the speed limit). A real
        drive needs ``motor_inertia_kg_m2``; one with 0x607D off needs ``position_rad``.
    options : TuningOptions, mapping or None
        The method's constants (None: the paper's defaults).
    write : bool or callable
        Write the parameters into the drive (read back), check the closed-loop step, and store
        them (0x1010) only when it passes, else write the previous ones back: True, False (the
        default: tune only), or ``write(result) -> bool`` deciding on the result.
    keep_on_failure : bool
        Store the new parameters even when the verification step fails.
    out : path or None
        Folder for result.json, trace.csv, the DCF, plots (None: no files). After a failure it
        holds the data recorded so far.
    progress : callable ``(phase, fraction)`` or None
    sample_time_s : float or None
        Set the drive's cycle 0x1006 first (None: keep it).
    pacing, tpdo_timeout_s, log_file, **session_options
        Passed to :class:`commissioning.bus.DriveSession` (``store_pdo_mapping``,
        ``rated_torque_nm``, ``increments_per_rev``, ...).
    eds : path or None
        The drive's EDS or DCF (None: the drive profile's own object dictionary).
    profile : str, path, DriveProfile or None
        The drive profile (a shipped name such as ``"cia402"``, a TOML file); None: chosen by
        the drive's identity 0x1018, ``cia402`` when no shipped profile matches.
    report : callable ``(line)`` or None
        Receives the report the CLI prints, line by line.

    Raises
    ------
    UsageError, DriveNotFoundError, BusError, CommunicationTimeoutError, DriveFaultError,
    LimitTripError, IdentificationError, ParameterWriteError, InterruptedByOperator
        The drive is left at zero torque and disabled.
    VerificationFailedError
        The parameters were written but the step differs from the prediction (``.result``).
    """
    conn = Connection(interface=interface, channel=channel, bitrate=bitrate, node_id=node_id, bus=bus,
                      plant=plant, pacing=pacing, tpdo_timeout_s=tpdo_timeout_s, log_file=log_file,
                      session_options=session_options, eds=eds, profile=profile)
    return run_commissioning(conn, given_limits(limits, API_NAMES), _options(options), write=write,
                             out=out, progress=progress, sample_time_s=sample_time_s,
                             keep_on_failure=keep_on_failure, console=_report(report), names=API_NAMES)


def run_commissioning(conn: Connection, given: Mapping[str, float | None], options: TuningOptions, *,
                      write: WriteDecision, out: str | Path | None, progress: ProgressCallback | None,
                      sample_time_s: float | None, keep_on_failure: bool, console: Any,
                      names: Mapping[str, str]) -> Result:
    """:func:`commission` with its inputs checked; ``names`` spell them in the messages."""
    from .method import run_procedure
    from .method.experiment import check_feasible

    t0 = time.monotonic()
    out_dir = _prepare_out(out, console, conn.log_file, names)
    got = _Partial()
    plotter = None
    try:
        with open_drive(conn, console) as opened:
            drive = opened.drive
            if out_dir is not None and drive.pacing == "lockstep":
                # the figures in their own process, which imports matplotlib meanwhile (in
                # realtime the other core is left to the cycles: drawn here at the end)
                plotter = outputs.PlotWorker()
            if out_dir is not None:
                drive.write_dbc(out_dir / outputs.PROCESS_DATA_DBC)
            show_drive(console, opened.info)
            check_drive_modes(opened.info, write is not False and drive.profile.has_tuning_objects,
                              _dry_run_name(names))
            got.limits = limits = merge_limits(given, opened.info.limits, opened.plant_motor_inertia,
                                               SIMULATED_TRAVEL_RAD if conn.simulated else None, names)
            if given.get("motor_inertia_kg_m2") is None and opened.plant_motor_inertia is not None:
                console.note(f"motor inertia not given: using the simulated plant's Jm "
                             f"{opened.plant_motor_inertia:g} kg m^2")
            if given.get("max_step_rad_s") is None:
                console.note(f"{names['max_step_rad_s']} not given: the largest step the axis can "
                             "make, sized from the model (at most 2/3 of the speed limit)")
            ts = set_sample_time(opened, sample_time_s)
            show_limits(console, limits)
            console.say(f"  sample time {ts * 1e3:g} ms")
            check_feasible(limits, ts, options)  # before the axis is enabled
            if write is not False and drive.profile.has_tuning_objects:
                _check_tuning_map(drive, ts)
            clip_nm = drive.limit_torque(limits.torque_nm)
            console.say(f"  drive's max torque {drive.torque_cap.ref} lowered to {clip_nm:g} Nm for the session"
                        if drive.torque_cap.ref is not None else
                        "  the drive has no max torque object: its own loop is not capped")
            _limit_travel(drive, limits, console)
            got.axis = axis = drive.torque_axis()
            try:
                result = run_procedure(axis, limits, options,
                                       progress=_drawing_the_experiment(progress, plotter, out_dir, axis, limits),
                                       filter_slots=_filter_slots(drive.profile, drive.units))
            except IdentificationError as exc:  # a refusal keeps the timing too (it may be why)
                if getattr(exc, "result", None) is not None:
                    exc.result.timing = drive.timing
                raise
            if drive.pacing == "realtime":
                _refuse_missing_cycles(axis.trace, ts, result, drive)
            done = getattr(progress, "done", None)
            if done is not None:
                done()
            drive.safe_stop()
            result.drive = drive_record(opened.info, conn.node_id)
            _record_drive_parameters(drive, result, ts)
            result.timing = drive.timing
            got.result = result
            console.say(f"Experiment      {len(axis.trace)} cycles, {len(axis.trace) * ts:.2f} s of "
                        "machine time")
            console.say(f"Timing          {describe_timing(result.timing)}")
            show_result(console, result)
            if plotter is not None:  # drawn while the parameters are written and verified
                outputs.submit_plots(plotter, out_dir, trace=axis.trace, result=result)
            onset, written = 0.0, None
            if not drive.profile.has_tuning_objects:
                console.say(f"Not written: the drive profile {drive.profile.name!r} has no tuning objects; "
                            "nothing vendor-specific is written (the parameters are in the outputs).")
            elif _decide(write, result, console, names):
                offset = _offset_from_start(axis.trace)
                written = write_and_verify(opened, result, limits, ts, console, keep_on_failure, offset)
                got.step, onset = written.step, written.onset_s
            if out_dir is not None:
                paths = outputs.write_outputs(out_dir, trace=axis.trace, result=result, step=got.step,
                                              step_onset_s=onset, drive=drive if written else None,
                                              node_id=conn.node_id, plotter=plotter)
                plotter = None
                console.say(f"Outputs         {len(paths)} files in {out_dir}")
            console.say(f"Wall time       {time.monotonic() - t0:.1f} s for the whole run "
                        f"({len(axis.trace) * ts:.2f} s of experiment machine time)")
    except KeyboardInterrupt as exc:
        if plotter is not None:  # a failed run draws what it has itself
            plotter.close()
        if getattr(exc, "record", None) is not None:  # interrupted in the verification step
            got.step = {k: [float(x) for x in v] for k, v in exc.record.items()}
        where = (f"data so far in {out_dir}" if _save_partial(out_dir, got, conn.node_id, console)
                 else "nothing was recorded yet")
        raise InterruptedByOperator(f"interrupted: the axis was stopped and disabled; {where}") from None
    except Exception as exc:  # any failure, a bug or a MemoryError too: the data recorded first
        if plotter is not None:
            plotter.close()
        if getattr(exc, "record", None) is not None:  # a failed verification step keeps its data
            got.step = {k: [float(x) for x in v] for k, v in exc.record.items()}
        if got.result is None and getattr(exc, "result", None) is not None:
            got.result = exc.result  # a refused analysis: the estimates and the reason
        if _save_partial(out_dir, got, conn.node_id, console):
            if isinstance(exc, CommissioningError):
                exc.args = (f"{exc} (data so far in {out_dir})",) + exc.args[1:]
            else:
                exc.add_note(f"data so far in {out_dir}")
        raise
    _check_verification(result, written, out_dir)
    return result


def _drawing_the_experiment(progress: ProgressCallback | None, plotter: Any, out_dir: Path | None,
                            axis: Any, limits: Limits) -> ProgressCallback | None:
    """``progress``, and traces.png handed to ``plotter`` once the experiment's cycles are done
    (drawn while the analysis runs)."""
    if plotter is None:
        return progress

    def report(phase: str, fraction: float) -> None:
        if phase == "analysis" and fraction == 0.0:
            outputs.submit_plots(plotter, out_dir, trace=axis.trace, limits=limits.to_dict())
        if progress is not None:
            progress(phase, fraction)

    return report


def _record_drive_parameters(drive: Any, result: Result, sample_time_s: float) -> None:
    """The profile's tuning objects as the writer would write them, in the drive's units, into
    ``result.extra["drive_parameters"]`` (parameters.txt lists them) when they depend on what
    the drive's units know and the profile does not (the torque constant); nothing otherwise
    (the result's profile gives them again) or for a profile without tuning objects."""
    from .profiles import tuning_writes

    profile = drive.profile
    kt = drive.units.torque_constant_nm_per_a if drive.units is not None else None
    if not profile.has_tuning_objects or result.pi.kp is None or kt == profile.torque_constant_nm_per_a:
        return
    sp = result.setpoint_filter
    try:
        plan = tuning_writes(profile, float(result.pi.kp), float(result.pi.ti), list(result.biquads),
                             drive.units, sample_time_s, list(sp.biquads) if sp is not None else [])
    except UsageError as e:  # a dry run without the torque constant: say why there is no list
        result.warnings.append(f"the drive's tuning objects are not listed: {e}")
        return
    result.extra["drive_parameters"] = plan.listing(profile)


def _refuse_missing_cycles(trace: Any, sample_time_s: float, result: Result, drive: Any) -> None:
    """Realtime pacing: refuse a record that lacks cycles of the drive (a SYNC the drive answered
    and the master did not see: every later sample is a cycle off its command, and no flag shows
    it). The refusal keeps the result and the timing, as an identification refusal does."""
    from .method.sections import Refusal
    from .method.trace_flags import flagged_cycles
    from .method.validation import missing_cycles

    cols = flagged_cycles(trace, []).arrays()  # the lost rows' holes filled, as the analysis did
    resolution = float(drive.units.position_rad_per_count) if drive.units is not None else 0.0
    holes = missing_cycles(cols["velocity_rad_s"], cols["position_rad"], sample_time_s, resolution)
    if holes.size:
        exc = IdentificationError(
            f"{holes.size} cycle(s) of the drive are missing from the record (first after row "
            f"{int(holes[0]) + 1}: the position moved two cycles' worth in one): the bus timing "
            "spoiled the time axis; run again, or at a longer --sample-time")
        result.timing = drive.timing
        result.refusal = Refusal(reason=str(exc), exit_code=exc.exit_code)
        exc.result = result
        raise exc


def _check_tuning_map(drive: Any, sample_time_s: float) -> None:
    """Refuse before the axis moves what the tuning writer would refuse after the experiment:
    a gain in current without the motor's torque constant (UsageError, exit 2)."""
    from .profiles import tuning_writes

    try:
        tuning_writes(drive.profile, 1.0, 1.0, [], drive.units, sample_time_s)
    except UsageError as e:
        raise UsageError(f"{e}: give --torque-constant (torque_constant_nm_per_a=)") from e


def _save_partial(out_dir: Path | None, got: _Partial, node_id: int, console: Any) -> bool:
    """Write what a failed run has (trace, result, step); True when something was written."""
    if out_dir is None:
        return False
    trace = got.axis.trace if got.axis is not None and len(got.axis.trace) else None
    if trace is None and got.result is None:
        return False
    try:
        outputs.write_outputs(out_dir, trace=trace, result=got.result, step=got.step, node_id=node_id,
                              limits=limits_dict(got.limits) if got.limits is not None else None)
    except Exception as exc:  # the original failure matters more; say this one too
        console.note(f"also: {exc}")
        if trace is None:
            return False
        try:  # the trace alone, the one output every failure must leave
            outputs.write_outputs(out_dir, trace=trace, node_id=node_id)
        except Exception as again:
            console.note(f"also: {again}")
            return False
    return True
