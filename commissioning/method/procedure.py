"""The whole procedure: the experiment (phases i-ii) and the analysis (phases i-iv).

:func:`analyze_trace` needs only the trace, its labels and the limits, so ``commission analyze``
re-runs it on a recorded trace.csv; :func:`run_procedure` does both on an axis. The phases
themselves: :mod:`.trace_flags` (the flagged cycles), :mod:`.measurements` (phases i-ii on the
trace), :mod:`.loop_design` (iii-iv), :mod:`.model_checks` (the model and its checks),
:mod:`.predictions` (the step and the disturbance on the model).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Protocol

import numpy as np

from ..axis import Axis, Trace
from ..errors import IdentificationError
from . import request
from .experiment import ProgressCallback, run_experiment
from .limits import Limits, TuningOptions
from .loop_design import design_loop, loop_margins, pi_gains, setpoint_filter
from .measurements import (
    Segments,
    hold_record,
    measure_frf,
    measure_friction,
    measure_noise,
    plan_record,
    refine_friction,
    supervision,
)
from .model_checks import (
    TP_MEASURABLE_FRACTION,
    check_identified_model,
    model_estimate,
    resonance_records,
)
from .predictions import predict_load_step, predict_step, step_request
from .result import Result
from .sections import Filters, Refusal
from .trace_flags import flagged_cycles


class FilterSlots(Protocol):
    """The filter slots a drive offers (its profile's), as the design sees them: how many at a
    place (``"forward"``, ``"command"``), and the designed filters as the drive would run them."""

    def count(self, where: str) -> int:
        ...

    def place(self, where: str, biquads: list, sample_time_s: float) -> tuple[list, dict]:
        """(the filters placed, as the drive runs them, in series order; a record of what went
        where and what could not be placed, and why: ``placed``, ``not_placed``, ``empty_slots``)."""
        ...

    def held_gains(self, kp: float, ti_s: float) -> tuple[float, float]:
        """(Kp Nm/(rad/s), Ti s) as the drive holds them once written (its integer steps)."""
        ...


def analyze_trace(trace: Trace, sample_time_s: float, limits: Limits, options: TuningOptions | None = None,
                  experiment_info: dict[str, Any] | None = None, filter_slots: FilterSlots | None = None
                  ) -> Result:
    """Phases (i)-(iv) from a recorded trace and its phase labels, one function per phase.

    ``filter_slots``: the drive's filter slots; the filters are then placed into them (what no
    slot takes is left out, named in ``result.extra["filter_placement"]`` and the warnings) and
    the margins and the prediction are those of the placed filters. None: as designed.

    Raises
    ------
    IdentificationError
        With a one-line reason when the data do not give a trustworthy model. Its ``result``
        attribute is the :class:`Result` as far as the analysis got (every estimate made so
        far; ``refusal`` holds the reason), for the outputs of a refused run.
    """
    options = options or TuningOptions()
    res = Result(sample_time_s=float(sample_time_s), limits=limits, options=options, trace=trace)
    try:
        return _analyze_into(res, trace, float(sample_time_s), limits, options, experiment_info,
                             filter_slots)
    except IdentificationError as exc:
        res.refusal = Refusal(reason=str(exc), exit_code=exc.exit_code)
        exc.result = res
        raise


def _forward_run(filter_slots: FilterSlots, ts: float, biquads: list) -> list | None:
    """The filters as the drive's forward slots run them, None when the slots cannot take them
    all: the stiff PI is designed for these (a PI designed behind a filter the slots then leave
    out loses its margins)."""
    run, record = filter_slots.place("forward", list(biquads), ts)
    return None if record.get("not_placed") else run


def _analyze_into(res: Result, trace: Trace, ts: float, limits: Limits, options: TuningOptions,
                  experiment_info: dict[str, Any] | None, filter_slots: FilterSlots | None = None) -> Result:
    """:func:`analyze_trace`, filling ``res`` phase by phase (a refusal keeps what is there)."""
    res.warnings = warnings = list((experiment_info or {}).get("warnings", []))
    segs = Segments(flagged_cycles(trace, warnings))
    res.noise = noise = measure_noise(segs)
    res.hold = hold_record(segs, experiment_info)
    res.friction = fr = measure_friction(segs, ts, noise, options, warnings)
    res.excitation = plan = plan_record(segs, ts, limits, fr)
    m = measure_frf(segs, ts, noise, fr, options, warnings)
    res.frf = m.record()
    given_step = limits.max_step_rad_s
    scratch = list(warnings)
    place_forward = None if filter_slots is None else functools.partial(_forward_run, filter_slots, ts)
    d, kind, inertia, designed = design_loop(m, ts, limits, plan, noise, fr, options, scratch, place_forward)
    # default mode: when the model passes its checks, the breakaways again on it; then the
    # FRF and the design again with them when they moved (a model the checks refuse is no
    # ground for a friction: refitted on one with tp 15 times too long, a disturbed record
    # then passed with k and tp 3-5 % off)
    refined = None
    if not options.paper_mode:
        tp_measurable = TP_MEASURABLE_FRACTION * max(lv.t_tot for lv in plan.levels)
        try:
            check_identified_model(segs, m, ts, fr, d, model_estimate(m, d, kind, inertia, tp_measurable),
                                   inertia, options)
        except IdentificationError:
            pass  # refused below, with the reason of this pass
        else:
            refined = refine_friction(segs, ts, fr, d.k, d.tp)
    if refined is None:
        warnings.extend(scratch[len(warnings):])
        limits = designed
    else:
        res.friction = fr = refined
        m = measure_frf(segs, ts, noise, fr, options, [])  # (its warnings are the first pass's)
        res.frf = m.record()
        d, kind, inertia, limits = design_loop(m, ts, limits, plan, noise, fr, options, warnings, place_forward)
    res.limits = limits
    placement: dict[str, Any] = {}
    if filter_slots is not None:  # the loop the drive will run: its slots' filters only
        d.biquads, placement["forward"] = filter_slots.place("forward", list(d.biquads), ts)
    res.resonances, res.biquads = resonance_records(d), list(d.biquads)
    res.filters = Filters.from_dict(dict(d.filter_choice, mode="paper: eqs. 6-9" if options.paper_mode
                                         else ("default, stiff PI" if d.pi_rule == "stiff" else "default")))
    tp_measurable = TP_MEASURABLE_FRACTION * max(lv.t_tot for lv in plan.levels)
    res.model = model_estimate(m, d, kind, inertia, tp_measurable)
    res.model = model = check_identified_model(segs, m, ts, fr, d, res.model, inertia, options, warnings)
    if filter_slots is not None:  # the gains as the drive holds them (an integer Vp, say)
        kp_held, ti_held = filter_slots.held_gains(d.kp, d.ti)
        if abs(kp_held - d.kp) > 1e-9 * abs(d.kp) or abs(ti_held - d.ti) > 1e-9 * abs(d.ti):
            warnings.append(f"the drive holds Kp {kp_held:.6g} Nm/(rad/s), Ti {ti_held:.6g} s in its "
                            f"units (designed {d.kp:.6g}, {d.ti:.6g}): the margins and the prediction "
                            "are those of the gains it holds")
        d.kp, d.ti = kp_held, ti_held
    res.pi = gains = pi_gains(d, ts, limits, noise, options)
    res.margins = loop_margins(m, ts, gains, d.biquads)
    n_command = 2 if filter_slots is None else filter_slots.count("command")
    res.setpoint_filter = spd = setpoint_filter(d, model, gains, ts, limits, n_command)
    if filter_slots is not None:
        if spd is not None:
            placed, placement["command"] = filter_slots.place("command", list(spd.biquads), ts)
            res.setpoint_filter = spd = dataclasses.replace(spd, biquads=placed)
        elif d.pi_rule == "stiff" and n_command == 0:
            placement["command"] = {"placed": [], "empty_slots": [], "not_placed": [
                {"kind": "set-point filter", "reason": "the drive has no command (set-point) filter "
                 "slot: the largest step is predicted without one"}]}
        res.extra["filter_placement"] = placement
        for where, rec in placement.items():
            for miss in rec.get("not_placed", []):
                warnings.append(f"filter not placed ({where}): {miss['reason']}; left out of the "
                                "drive's parameters and of the prediction")
    res.prediction = prediction = predict_step(model, gains, d.biquads, ts, limits, options, spd, fr, d.lag_fit)
    if given_step is None:  # the default step: what the axis can do within the travel, too
        for _ in range(3):
            travel = float(np.sum(np.abs(prediction.velocity_rad_s)) * ts)
            room = request.TRAVEL_FRACTION * limits.position_rad
            if travel <= room:
                break
            limits = dataclasses.replace(limits, max_step_rad_s=limits.max_step_rad_s * 0.98 * room / travel)
            res.limits = limits
            res.prediction = prediction = predict_step(model, gains, d.biquads, ts, limits, options, spd, fr, d.lag_fit)
    if not options.paper_mode:  # paper mode's first-order model is the designer's intent only
        res.disturbance = predict_load_step(d, model, gains, spd, fr, limits, ts, float(prediction.time_s[-1]))
    res.request = step_request(given_step, model, fr, limits, prediction, ts)
    res.supervisor, res.peaks = supervision(segs, ts, limits, options, experiment_info, plan)
    if res.supervisor.acted:
        warnings.append("the supervisor acted during the experiment (see supervisor.events); "
                        "the identification used the torque actually commanded")
    return res


def _with_finer_velocity(trace, sample_time_s: float, resolutions):
    """The trace the analysis reads: its velocity from the position where that is finer than the
    drive's velocity object (:func:`.fine_velocity.finer_velocity`); the recorded trace is kept."""
    import dataclasses

    from .fine_velocity import finer_velocity

    if not resolutions or not len(trace):
        return trace, None
    v, note = finer_velocity(trace.velocity_rad_s, trace.position_rad, sample_time_s, resolutions)
    if note is None:
        return trace, None
    return dataclasses.replace(trace, velocity_rad_s=[float(x) for x in v]), note


def run_procedure(axis: Axis, limits: Limits, options: TuningOptions | None = None,
                  progress: ProgressCallback | None = None, filter_slots: FilterSlots | None = None
                  ) -> Result:
    """Experiment, ``axis.safe_stop()``, then analysis. A fault mid-experiment propagates (after
    ``axis.safe_stop()``); ``axis.trace`` keeps the data recorded so far."""
    options = options or TuningOptions()
    try:
        trace, info = run_experiment(axis, limits, options, progress)
    except IdentificationError as exc:  # a load that cannot be held: what was seen of its fall
        if getattr(exc, "hold", None) is not None and getattr(exc, "result", None) is None:
            exc.result = Result(sample_time_s=axis.sample_time_s, limits=limits, options=options,
                                trace=axis.trace, hold=dict(exc.hold),
                                refusal=Refusal(reason=str(exc), exit_code=exc.exit_code))
        raise
    axis.safe_stop()  # zero torque and disabled while the analysis runs (no SYNC meanwhile)
    if progress is not None:
        progress("analysis", 0.0)
    trace, note = _with_finer_velocity(trace, axis.sample_time_s, getattr(axis, "resolutions", None))
    result = analyze_trace(trace, axis.sample_time_s, limits, options, info, filter_slots)
    if note is not None:
        result.warnings.append(f"analysis: {note}")
    result.supervisor.inertia_estimate_kg_m2 = info["supervisor"].get("inertia_estimate_kg_m2")
    if progress is not None:
        progress("analysis", 1.0)
    return result
