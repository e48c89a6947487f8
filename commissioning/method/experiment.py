"""Phases (i)-(ii) on an axis: noise, friction staircases both ways, the four excitation moves.

Knows nothing of the bus: it only calls ``axis.apply(torque_nm)`` and sets ``axis.phase``, the
label recorded with every sample, so the analysis can re-split the trace from the labels alone:

``noise`` (zero torque), ``friction+`` and ``friction-`` (staircase, then zero torque until
rest), ``probe`` (default mode: the first short move the plan is sized on, :mod:`.excitation`),
``excitation1+``, ``excitation1-``, ``excitation2+``, ``excitation2-`` (one law of motion
each, then zero torque until rest; in the default mode a proportional brake within the
amplitude until rest, :func:`.excitation.brake_torque`). Every cycle after the noise goes through the
:class:`Supervisor`. A load beyond the stiction, which falls at zero torque, is held first
(``hold``, :mod:`.hold`): every phase then runs around its holding torque instead of zero.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..axis import Axis, Trace
from ..errors import IdentificationError
from . import excitation, friction, hold
from .fine_velocity import position_velocity_resolution
from .limits import Limits, TuningOptions
from .supervisor import Supervisor

#: ``progress(phase, fraction)``: phase names of this module and ``"analysis"``, fraction 0..1.
ProgressCallback = Callable[[str, float], None]


class _Runner:
    def __init__(self, axis: Axis, limits: Limits, options: TuningOptions, progress: ProgressCallback | None):
        self.axis = axis
        self.limits = limits
        self.options = options
        self.progress = progress
        self.ts = axis.sample_time_s
        self.warnings: list[str] = []
        self.sup: Supervisor | None = None
        self.last = None  # last AxisSample
        self.last_torque = 0.0
        # Phase (i) reads the velocity from the position where one position count per cycle is
        # clearly finer than the drive's velocity object (fine_velocity.finer_velocity's rule)
        res = getattr(axis, "resolutions", None) or {}
        v_res, x_res = res.get("velocity_rad_s"), res.get("position_rad")
        self.fine = bool(v_res and x_res and position_velocity_resolution(x_res, self.ts) < v_res / 2)
        self.velocity = 0.0  # of the last cycle, as phase (i) reads it
        self.hold_nm = 0.0  # the torque that holds an overhauling load (0: none)
        self.hold_record: hold.HoldRecord | None = None

    # one cycle through the supervisor
    def cycle(self, planned_nm: float):
        if self.sup is None or self.last is None:
            tau = 0.0 if self.last is None else planned_nm
        else:
            tau = self.sup.command(planned_nm, self.last.time_s, self.last.velocity_rad_s,
                                   self.last.position_rad, self.last_torque)
        sample = self.axis.apply(tau)
        if self.fine and self.last is not None:
            self.velocity = (sample.position_rad - self.last.position_rad) / self.ts
        else:
            self.velocity = sample.velocity_rad_s
        self.last, self.last_torque = sample, tau
        if self.sup is not None:
            self.sup.check(tau, sample.velocity_rad_s, sample.position_rad)
        return sample

    def report(self, phase: str, fraction: float) -> None:
        if self.progress is not None:
            self.progress(phase, min(1.0, max(0.0, fraction)))

    def wait_rest(self, phase: str, brake_nm: float = 0.0) -> bool:
        """Zero torque (the holding torque) until |speed| stayed below the threshold for the
        rest window; with ``brake_nm``, once :data:`.excitation.BRAKE_AFTER_S` has passed, the
        proportional brake within it (:func:`.excitation.brake_torque`) while the axis moves."""
        need = max(1, int(round(self.options.rest_window_s / self.ts)))
        limit = int(round(self.options.max_rest_s / self.ts))
        after = int(round(excitation.BRAKE_AFTER_S / self.ts))
        jm = self.limits.motor_inertia_kg_m2
        quiet = 0
        for k in range(limit):
            brake = excitation.brake_torque(self.velocity, brake_nm, jm, self.ts, self.threshold) \
                if brake_nm and k >= after else 0.0
            self.cycle(self.hold_nm + brake)
            quiet = quiet + 1 if abs(self.velocity) <= self.threshold else 0
            if quiet >= need:
                return True
        self.warnings.append(f"{phase}: the axis did not come to rest within {self.options.max_rest_s:g} s")
        return False

    def run(self) -> dict[str, Any]:
        ax, opt, lim = self.axis, self.options, self.limits
        excitation.check_plan(excitation.plan_levels(lim.torque_nm, lim.speed_rad_s, lim.position_rad,
                                                     lim.motor_inertia_kg_m2))
        # (i) noise at standstill, zero torque (at the holding torque once a falling load is held)
        ax.phase = excitation.NOISE
        self.report(ax.phase, 0.0)
        n_noise = max(10, int(round(opt.noise_window_s / self.ts)))
        vs = self._standstill(n_noise)
        start = self.last.position_rad
        if friction.moving_at_rest(np.array(vs)):
            raise IdentificationError(
                "the axis moves at zero torque (a load beyond the stiction?): no standstill noise")
        peak, rms = friction.velocity_noise(np.array(vs))
        self.threshold = friction.motion_threshold(peak)
        self.sup = Supervisor(lim, self.ts, start_position_rad=start, speed_margin=opt.speed_margin,
                              travel_margin=opt.travel_margin, rest_speed_rad_s=self.threshold,
                              hold_torque_nm=self.hold_nm)
        # (i) staircases both ways
        breakaway = {}
        for sign, phase in ((1.0, excitation.FRICTION_POS), (-1.0, excitation.FRICTION_NEG)):
            ax.phase = phase
            self.sup.new_move(phase)
            self.report(phase, 0.0)
            stairs = self.hold_nm + excitation.staircase(
                lim.torque_nm, opt.n_steps, opt.hold_samples, sign,
                (getattr(ax, "resolutions", None) or {}).get("torque_nm", 0.0))
            taus, vels = [], []
            k_det = None
            for k, planned in enumerate(stairs):
                self.cycle(planned)
                v = self.velocity
                taus.append(self.last_torque)
                vels.append(v)
                if (k_det is None and abs(v) > self.threshold
                        and len(vels) > 1 and abs(vels[-2]) > self.threshold):
                    k_det = k  # two samples in a row: a single noise spike does not stop it
                if k_det is not None:
                    # go on until the early motion is well above the threshold (onset fit)
                    if abs(v) > 8 * self.threshold or k - k_det >= 40:
                        break
            else:
                self.cycle(self.hold_nm)
                raise IdentificationError(
                    f"the axis never moved in {phase} up to {lim.torque_nm:g} Nm: "
                    "stiction above the torque limit")
            try:
                breakaway[phase] = friction.onset_breakaway(
                    np.array(taus) - self.hold_nm, np.array(vels), self.ts, self.threshold).breakaway_nm
            except (IdentificationError, ValueError):
                breakaway[phase] = abs(taus[k_det] - self.hold_nm)
            self.wait_rest(phase)
        kf, load = friction.separate_load(breakaway[excitation.FRICTION_POS],
                                          breakaway[excitation.FRICTION_NEG])
        load += self.hold_nm
        self.sup.load_torque_nm = load
        # (ii) the four moves of the paper, around the holding torque; in the default mode
        # planned on the axis a first short move measures (the paper's assumes 2 Jm)
        levels = excitation.plan_levels(lim.torque_nm - abs(self.hold_nm), lim.speed_rad_s,
                                        lim.position_rad, lim.motor_inertia_kg_m2)
        fit = None
        if not opt.paper_mode:
            fit = self.probe(kf, load - self.hold_nm)
            if fit is not None:
                levels = excitation.plan_levels_measured(lim.torque_nm - abs(self.hold_nm),
                                                         lim.speed_rad_s, lim.position_rad, fit,
                                                         lim.motor_inertia_kg_m2)
                excitation.check_plan(levels)
            else:
                self.warnings.append("probe: the first move showed no inertia; the paper's plan (2 Jm)")
        phases = iter(excitation.EXCITATION_PHASES)
        for level in levels:
            for sign in (1.0, -1.0):
                phase = next(phases)
                ax.phase = phase
                self.sup.new_move(phase)
                law = self.hold_nm + excitation.law_samples(level, self.ts, sign)
                for k, planned in enumerate(law):
                    if k % 200 == 0:
                        self.report(phase, k / law.size)
                    self.cycle(planned)
                self.wait_rest(phase, 0.0 if opt.paper_mode else level.amplitude_nm)
                self.report(phase, 1.0)
        info = dict(
            noise_peak_rad_s=peak, noise_rms_rad_s=rms, motion_threshold_rad_s=self.threshold,
            start_position_rad=start, kf_online_nm=kf, load_online_nm=load,
            supervisor=dict(acted=self.sup.acted, events=list(self.sup.events),
                            inertia_estimate_kg_m2=self.sup.j_brake),
            levels=[lv.to_dict() for lv in levels], warnings=list(self.warnings))
        if self.hold_record is not None:
            info["hold"] = self.hold_record.to_dict()
        if fit is not None:
            info["probe"] = fit.to_dict()
        return info

    def probe(self, kf_nm: float, load_nm: float) -> excitation.ProbeFit | None:
        """The adaptive plan's first short move (phase ``probe``): a push of
        :data:`~.excitation.PROBE_PUSH_S` (:func:`~.excitation.probe_torque`), the opposite
        torque until the speed is back at the motion threshold, then rest at the holding
        torque. Returns what it showed (:func:`~.excitation.probe_fit`), or None."""
        ax, lim = self.axis, self.limits
        first = len(ax.trace)
        ax.phase = excitation.PROBE
        self.sup.new_move(excitation.PROBE)
        self.report(ax.phase, 0.0)
        a = excitation.probe_torque(lim.torque_nm - abs(self.hold_nm), lim.speed_rad_s,
                                    lim.motor_inertia_kg_m2, kf_nm + abs(load_nm))
        n_push = max(10, int(round(excitation.PROBE_PUSH_S / self.ts)))
        for _ in range(n_push):
            self.cycle(self.hold_nm + a)
        for _ in range(int(excitation.PROBE_BRAKE_FACTOR * n_push)):
            if self.velocity <= self.threshold:
                break
            self.cycle(self.hold_nm - a)
        self.wait_rest(excitation.PROBE)
        self.report(ax.phase, 1.0)
        rec = ax.trace.arrays()
        return excitation.probe_fit(rec["torque_nm"][first:], rec["position_rad"][first:],
                                    rec["position_rad"][first - 1], self.hold_nm,
                                    kf_nm + load_nm, self.ts)

    def _standstill(self, n_noise: int) -> list[float]:
        """The noise window's speeds. When the position leaves its start (a load beyond the
        stiction falls), the samples so far are relabelled ``hold``, the load is held
        (:class:`.hold.Holder`) and the window starts again at the holding torque."""
        ax = self.axis
        res = getattr(ax, "resolutions", None) or {}
        detect = hold.detect_distance_rad(res.get("position_rad"))
        first = len(ax.trace)
        positions: list[float] = []
        vs: list[float] = []
        k = 0
        holder = None
        while k < n_noise:
            self.cycle(self.hold_nm)
            vs.append(self.velocity)
            k += 1
            if holder is not None and k == n_noise and friction.moving_at_rest(np.array(vs)) \
                    and self.hold_record.settled <= hold.MAX_SETTLES:
                # it slipped at the holding torque: these samples are the hold's, settle again
                start = len(ax.trace) - n_noise
                for i in range(start, len(ax.trace)):
                    ax.trace.phase[i] = excitation.HOLD
                ax.phase = excitation.HOLD
                self.hold_record = holder.settle_again(ax.trace.position_rad[start:], self.hold_record)
                self.hold_nm = self.hold_record.holding_torque_nm
                ax.phase = excitation.NOISE
                vs, k = [], 0
            if self.hold_record is not None:
                continue
            positions.append(self.last.position_rad)
            if hold.fall_detected(positions, detect):
                for i in range(first, len(ax.trace)):
                    ax.trace.phase[i] = excitation.HOLD
                ax.phase = excitation.HOLD
                self.report(ax.phase, 0.0)
                holder = hold.Holder(self._hold_step, positions, self.limits.torque_nm,
                                     self.limits.speed_rad_s, self.limits.position_rad,
                                     self.limits.motor_inertia_kg_m2, self.ts, detect)
                self.hold_record = holder.run()
                self.hold_nm = self.hold_record.holding_torque_nm
                if abs(self.hold_nm) > hold.HOLD_MAX_SHARE * self.limits.torque_nm:
                    exc = IdentificationError(
                        f"the load takes {abs(self.hold_nm):.3g} Nm of the {self.limits.torque_nm:g} Nm "
                        f"torque limit to hold: the experiment needs at least "
                        f"{1 - hold.HOLD_MAX_SHARE:.0%} of it beside the load (to move and to brake "
                        f"along it); give --torque-limit {abs(self.hold_nm) / hold.HOLD_MAX_SHARE:.3g} "
                        "or more if the drive has it")
                    exc.hold = self.hold_record.to_dict()
                    raise exc
                ax.phase = excitation.NOISE
                self.report(ax.phase, 0.0)
                vs, k = [], 0
        return vs

    def _hold_step(self, torque_nm: float) -> tuple[float, float]:
        sample = self.cycle(torque_nm)
        return sample.velocity_rad_s, sample.position_rad


def run_experiment(axis: Axis, limits: Limits, options: TuningOptions | None = None,
                   progress: ProgressCallback | None = None) -> tuple[Trace, dict[str, Any]]:
    """Drive ``axis`` through phases (i)-(ii); return ``(trace, experiment_info)``.

    Limits the experiment cannot keep are refused first (:func:`check_feasible`, UsageError),
    before the first cycle. The trace holds only this experiment's samples (``axis.trace`` keeps everything). On any
    exception (a fault from ``axis.apply``, a LimitTripError, an IdentificationError when the
    axis never moves) ``axis.safe_stop()`` is tried and the exception propagates; the samples
    recorded so far stay in ``axis.trace``.
    """
    options = options or TuningOptions()
    first = len(axis.trace)
    runner = _Runner(axis, limits, options, progress)
    try:
        check_feasible(limits, axis.sample_time_s, options)
        info = runner.run()
    except BaseException as exc:
        try:
            axis.safe_stop()
        except Exception as stop_exc:  # the original fault matters more; keep both
            exc.add_note(f"safe_stop() also failed: {stop_exc!r}")
        raise
    info["first_sample"] = first
    info["n_samples"] = len(axis.trace) - first
    if first == 0:
        return axis.trace, info
    return _slice(axis.trace, first), info


def check_feasible(limits: Limits, sample_time_s: float, options: TuningOptions | None = None) -> None:
    """UsageError when the experiment cannot proceed within the limits
    (:meth:`Supervisor.refuse_infeasible`, the figure in the message); call before enabling."""
    options = options or TuningOptions()
    Supervisor(limits, sample_time_s, speed_margin=options.speed_margin,
               travel_margin=options.travel_margin).refuse_infeasible()


def _slice(trace: Trace, start: int) -> Trace:
    out = Trace()
    for name in Trace.COLUMNS + Trace.OPTIONAL_COLUMNS:
        setattr(out, name, list(getattr(trace, name)[start:]))
    return out
