"""The whole procedure: the experiment (phases i-ii) and the analysis (phases i-iv).

:func:`analyze_trace` needs only the trace, its labels and the limits, so ``commission analyze``
re-runs it on a recorded trace.csv; :func:`run_procedure` does both on an axis.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..axis import CYCLE_LATE, CYCLE_LOST, Axis, Trace
from ..errors import IdentificationError
from . import (
    design,
    excitation,
    frf,
    friction,
    margins,
    pi,
    request,
    resonance,
    response,
    setpoint,
    validation,
)
from .experiment import ProgressCallback, run_experiment
from .limits import Limits, TuningOptions
from .result import Result
from .sections import (
    Excitation,
    Filters,
    FrfRecord,
    Friction,
    Model,
    Noise,
    Peaks,
    PiGains,
    Refusal,
    Resonance,
    StepRequestRecord,
    SupervisorRecord,
)


def _blocks(phases: list[str]) -> dict[str, tuple[int, int]]:
    """First contiguous block ``[start, end)`` of every label."""
    out: dict[str, tuple[int, int]] = {}
    n = len(phases)
    i = 0
    while i < n:
        j = i
        while j < n and phases[j] == phases[i]:
            j += 1
        out.setdefault(phases[i], (i, j))
        i = j
    return out


def _plan_deviations(cols: dict[str, np.ndarray], blocks, limits: Limits, levels: list,
                     hold_nm: float, ts: float) -> list[dict[str, Any]]:
    """Where the recorded torque departs from the plan (``levels``, around the holding
    torque ``hold_nm``): the supervisor acted."""
    events = []
    tau, t = cols["torque_nm"], cols["time_s"]
    plans = {}
    for ph, (lv, sg) in zip(excitation.EXCITATION_PHASES,
                            [(levels[0], 1.0), (levels[0], -1.0), (levels[1], 1.0), (levels[1], -1.0)]):
        plans[ph] = hold_nm + excitation.law_samples(lv, ts, sg)
    for ph, plan in plans.items():
        if ph not in blocks:
            continue
        a, b = blocks[ph]
        rec = tau[a:b]
        n = min(plan.size, rec.size)
        bad = np.flatnonzero(np.abs(rec[:n] - plan[:n]) > 1e-9 * limits.torque_nm)
        if bad.size:
            events.append(dict(kind="inferred", phase=ph, time_s=float(t[a + bad[0]]),
                               planned_nm=float(plan[bad[0]]), commanded_nm=float(rec[bad[0]])))
    return events


def _check_model(w: np.ndarray, h: np.ndarray, est: frf.FrequencyResponse, sigma_db: np.ndarray,
                 d: design.Design, options: TuningOptions) -> None:
    """Refuse (IdentificationError) a first-order model the FRF does not support.

    Not one coherence threshold for every point: a grid point on a spectral zero of the
    excitation (both levels of the three-traits law have them at multiples of
    2 pi speed/travel, 3.77 rad/s for Table 1's limits) sees as input only what the friction
    compensation left, so its coherence over the four records is 0.65-0.95 while its
    neighbours have 0.99+, on any plant. Instead: the rigid-body part 1/H = (1 + j omega tp)/k
    is fitted on the reliable points below half the -3 dB point and an eighth of the first
    anti-resonance (coherence at least ``min_coherence``, not in a notch, weighted by their own
    uncertainty; the lag te adds te to its tp, at most 5 % of tp on the property's plants).
    That reference must be well determined (``max_fit_uncertainty``) and the model must agree
    with it (``max_fit_deviation``; in paper mode with a resonance pair only k:
    its tp is the -3 dB point, not the rigid-body one). A spoiled record leaves no reliable point.
    """
    reliable = (est.coherence >= options.min_coherence) & ~frf.input_notches(est.input_power)
    modes = d.fit.modes if d.fit is not None else ()
    top = min([0.5 / d.tp_raw] + [p.omega_a / 8.0 for p in d.pairs] + [mo.omega_zero / 8.0 for mo in modes])
    ref = frf.rigid_body_reference(w, h, sigma_db * math.log(10.0) / 20.0, reliable, top)
    low = w <= top
    if not (ref.k > 0 and ref.tp > 0):
        if ref.n_band < 5:
            raise IdentificationError(
                f"the FRF falls 3 dB below its low-frequency gain already near {1.0 / d.tp_raw:.3g} "
                f"rad/s: only {ref.n_band} grid points below {top:.3g} rad/s for the rigid-body part, "
                "the data do not give a trustworthy model")
        coh = float(np.min(est.coherence[low]))
        raise IdentificationError(
            f"FRF coherence below {options.min_coherence:g} at {ref.n_band - ref.n_points} of the "
            f"{ref.n_band} points up to {top:.4g} rad/s (lowest {coh:.3f}): too few reliable points "
            "for a trustworthy model")
    unc = max(ref.sigma_k / ref.k, ref.sigma_tp / ref.tp)
    if not unc <= options.max_fit_uncertainty:
        raise IdentificationError(
            f"the FRF up to {top:.4g} rad/s is too uncertain (coherence, noise): k +-{ref.sigma_k / ref.k:.1%}, "
            f"tp +-{ref.sigma_tp / ref.tp:.1%} (1 sigma), above {options.max_fit_uncertainty:.0%}: "
            "the data do not give a trustworthy model")
    # paper mode with a resonance: tp is the -3 dB point of the raw FRF by definition (the
    # paper's elastic 0.0196 s, 13 % above the rigid-body part): only k is compared
    rigid_body_tp = not (options.paper_mode and d.pairs)
    dev = max(abs(d.k / ref.k - 1.0), abs(d.tp / ref.tp - 1.0) if rigid_body_tp else 0.0)
    if not dev <= options.max_fit_deviation:
        raise IdentificationError(
            f"the model (k {d.k:.4g} rad/s/Nm, tp {d.tp:.4g} s) disagrees with the reliable FRF "
            f"points up to {top:.4g} rad/s (k {ref.k:.4g}, tp {ref.tp:.4g}) by {dev:.0%}, above "
            f"{options.max_fit_deviation:.0%}: the data do not give a trustworthy model")


#: The model kinds of ``result.model.kind``: eq. 10 with k and tp measured, or (default
#: mode) the inertia alone when the viscous friction is too small to measure.
MODEL_FIRST_ORDER = "first-order"
MODEL_INERTIA = "inertia"
#: The replay of an inertia model also tries this tp, s (no viscous friction to speak of)
INERTIA_REPLAY_TP_S = 1e4
#: tp is measured when it is at most this fraction of the longest move: a move that ends before
#: the speed approaches its steady state shows the inertia, not the viscous friction (tp 2 s
#: on 1.7 s moves: k and tp 15 % apart between the fit and the reliable points, Jtot 3 % off)
TP_MEASURABLE_FRACTION = 0.4


def _inertia_band_top(w: np.ndarray, d: design.Design, tp_measurable_s: float) -> float:
    """Upper end of the band the inertia is read from, rad/s: a tenth of the first
    anti-resonance (a two-mass axis shows Jtot below it, Jm above; 1 % off at a tenth), and
    at most 20 / tp_measurable (29 rad/s on Table 1's limits: a shallow resonance no pair was
    found for lies above it; with the whole grid a small load's dip at 141 rad/s cost 11 %)."""
    return min([float(w[-1]) / 4.0, 20.0 / tp_measurable_s] + [p.omega_a / 10.0 for p in d.pairs])


def _check_inertia(inertia: frf.InertiaReference, options: TuningOptions) -> None:
    """Refuse an inertia the FRF does not determine (``max_fit_uncertainty``, 1 sigma)."""
    unc = inertia.sigma_jtot / inertia.jtot
    if not unc <= options.max_fit_uncertainty:
        raise IdentificationError(
            f"the inertia from the FRF up to {inertia.omega_top_rad_s:.4g} rad/s is too uncertain "
            f"(coherence, noise): Jtot {inertia.jtot:.4g} kg m^2 +-{unc:.1%} (1 sigma), above "
            f"{options.max_fit_uncertainty:.0%}: the data do not give a trustworthy model")


#: Largest share of the cycles whose measurement was lost (a hole, filled by interpolation)
#: the identification takes; more and it refuses.
MAX_LOST_SHARE = 0.002
#: Largest share of the late cycles (the drive held the previous torque, which the trace
#: records, or ticked once more unrecorded) the identification takes; more and it refuses.
MAX_LATE_SHARE = 0.01


def flagged_cycles(trace: Trace, warnings: list[str]) -> Trace:
    """The trace the analysis uses, its flagged cycles accounted for (``Trace.cycle``).

    A late cycle holds the torque the drive applied (the previous one after a late RPDO) but may
    hide a cycle the drive ran unrecorded (a late SYNC); a lost cycle's velocity and position are a
    hole, here filled linearly between its neighbours. Both are counted in ``warnings``; more
    than :data:`MAX_LATE_SHARE` / :data:`MAX_LOST_SHARE` of the cycles and the data do not give
    a trustworthy model (IdentificationError, naming the counts). A trace without flags is
    returned as it is.
    """
    flags = trace.cycle_flags()
    late = [k for k, f in enumerate(flags) if f == CYCLE_LATE]
    lost = [k for k, f in enumerate(flags) if f == CYCLE_LOST]
    if not late and not lost:
        return trace
    n = len(flags)
    what = (f"{len(late)} late cycle{'s' if len(late) != 1 else ''} (a SYNC late or answered unseen, "
            f"or an RPDO after its SYNC) and {len(lost)} lost measurement{'s' if len(lost) != 1 else ''} "
            f"in {n} cycles")
    if len(late) > MAX_LATE_SHARE * n or len(lost) > MAX_LOST_SHARE * n:
        raise IdentificationError(
            f"the bus timing spoiled the record: {what} (at most {MAX_LATE_SHARE:.1%} late and "
            f"{MAX_LOST_SHARE:.1%} lost are taken): a slower cycle or a less loaded master")
    out = Trace(**{c: list(getattr(trace, c)) for c in Trace.COLUMNS + Trace.OPTIONAL_COLUMNS})
    if lost:
        good = np.array([f != CYCLE_LOST for f in flags])
        t = np.asarray(trace.time_s, float)
        for name in ("velocity_rad_s", "position_rad"):
            y = np.asarray(getattr(trace, name), float)
            y[~good] = np.interp(t[~good], t[good], y[good])
            setattr(out, name, y.tolist())
    warnings.append(f"{what}: the late ones used as the drive applied them, the lost ones interpolated")
    return out


class Segments:
    """A recorded trace cut by its phase labels: the first contiguous block of each label."""

    def __init__(self, trace: Trace):
        self.trace = trace
        self.columns = trace.arrays()
        self.blocks = _blocks(list(trace.phase))

    def __contains__(self, label: str) -> bool:
        return label in self.blocks

    def __getitem__(self, label: str) -> dict[str, np.ndarray]:
        a, b = self.blocks[label]
        return {k: v[a:b] for k, v in self.columns.items()}


@dataclass
class FrfMeasurement:
    """Phase (ii)'s frequency response and what it was estimated from.

    ``grid_rad_s`` the grid; ``estimate`` Hv, H1, H2, coherence (discrete); ``continuous`` Hv
    over the zero-order hold and the cycle-mean speed; ``records`` the friction-compensated
    ``(torque, speed, busy)`` moves; ``evaluate(omega)`` Hv at any frequency, ``evaluate_continuous``
    the continuous one; ``sigma_db`` the magnitude's uncertainty.
    """

    grid_rad_s: np.ndarray
    estimate: frf.FrequencyResponse
    continuous: np.ndarray
    records: list
    sigma_db: np.ndarray
    evaluate: Any
    evaluate_continuous: Any

    def record(self) -> FrfRecord:
        est = self.estimate
        return FrfRecord(omega_rad_s=self.grid_rad_s.tolist(), hv_re=est.hv.real.tolist(),
                         hv_im=est.hv.imag.tolist(), h1_re=est.h1.real.tolist(), h1_im=est.h1.imag.tolist(),
                         h2_re=est.h2.real.tolist(), h2_im=est.h2.imag.tolist(),
                         coherence=est.coherence.tolist(), snr=[float(min(x, 1e300)) for x in est.snr],
                         n_records=len(self.records))


def measure_noise(segs: Segments) -> Noise:
    """(i) The velocity noise at standstill and the motion threshold 1.5 x its peak."""
    if excitation.NOISE not in segs:
        raise IdentificationError("the trace has no 'noise' phase: cannot measure the velocity noise")
    v = segs[excitation.NOISE]["velocity_rad_s"]
    if friction.moving_at_rest(v):
        raise IdentificationError(
            "the axis moves at zero torque (a load beyond the stiction?): no standstill noise")
    peak, rms = friction.velocity_noise(v)
    return Noise(velocity_peak_rad_s=peak, velocity_rms_rad_s=rms,
                 motion_threshold_rad_s=friction.motion_threshold(peak))


def holding_torque(segs: Segments) -> float:
    """The torque the standstill was held at, Nm: zero, or the holding torque of an
    overhauling load (the ``noise`` phase then follows a ``hold`` phase, commissioning.method.hold);
    the staircases and the moves are around it."""
    if excitation.NOISE not in segs or excitation.HOLD not in segs:
        return 0.0
    return float(np.median(segs[excitation.NOISE]["torque_nm"]))


def hold_record(segs: Segments, experiment_info: dict[str, Any] | None) -> dict[str, Any] | None:
    """result.json's ``hold``: what the experiment reported of holding the load, or (a
    recorded trace alone) the holding torque and the fall the trace shows; None without a hold."""
    if excitation.HOLD not in segs:
        return None
    rec = dict((experiment_info or {}).get("hold") or {})
    h = segs[excitation.HOLD]
    x = h["position_rad"]
    rec.setdefault("holding_torque_nm", holding_torque(segs))
    rec["hold_phase_travel_rad"] = float(np.max(np.abs(x - x[0]))) if x.size else 0.0
    rec["hold_phase_speed_rad_s"] = float(np.max(np.abs(h["velocity_rad_s"]))) if x.size else 0.0
    return rec


def measure_friction(segs: Segments, ts: float, noise: Noise, options: TuningOptions,
                     warnings: list[str]) -> Friction:
    """(i) Static friction from the staircases, both ways, and the load torque separated
    (the staircases go from the holding torque of an overhauling load: the breakaways are
    read from it, and the load is it plus what they separate)."""
    thr = noise.motion_threshold_rad_s
    hold = holding_torque(segs)
    if excitation.FRICTION_POS not in segs:
        raise IdentificationError("the trace has no 'friction+' phase")
    onsets = {}
    paper = {}
    for label in (excitation.FRICTION_POS, excitation.FRICTION_NEG):
        if label not in segs:
            continue
        s = segs[label]
        tau = s["torque_nm"] - hold
        n = friction.staircase_end(tau)
        paper[label] = friction.paper_breakaway(tau[:n], s["velocity_rad_s"][:n], thr)[0]
        onsets[label] = friction.onset_breakaway(tau[:n], s["velocity_rad_s"][:n], ts, thr)
    kf_paper = paper[excitation.FRICTION_POS]
    kf_pos = onsets[excitation.FRICTION_POS].breakaway_nm
    if excitation.FRICTION_NEG in onsets:
        kf_neg = onsets[excitation.FRICTION_NEG].breakaway_nm
    else:
        kf_neg = kf_pos
        warnings.append("no 'friction-' phase: the load torque is taken as zero")
    if options.paper_mode:
        kf, load, method = kf_paper, hold, "paper: first sample above 1.5 x noise, positive direction"
    else:
        kf, load = friction.separate_load(kf_pos, kf_neg)
        load += hold
        method = "onset back-extrapolated, both directions, load separated"
    if kf < 0:
        raise IdentificationError(f"negative friction estimate {kf:.4g} Nm: the breakaways are inconsistent")
    return Friction(kf=kf, kf_paper=kf_paper, kf_positive=kf_pos, kf_negative=kf_neg,
                    load_torque_nm=load, method=method, kf_paper_negative=paper.get(excitation.FRICTION_NEG))


#: The breakaways refitted on the model are used when they move Kf or the load torque by more
#: than this fraction of Kf
FRICTION_REFIT_CHANGE = 0.01


def refine_friction(segs: Segments, ts: float, fr: Friction, k: float, tp: float) -> Friction | None:
    """(i) again, once the model is known: each direction's breakaway torque refitted on the
    model (:func:`.friction.model_breakaway`), Kf and the load separated again; None when that
    changes neither by :data:`FRICTION_REFIT_CHANGE` of Kf (or cannot be done)."""
    if not (k > 0 and tp > 0 and math.isfinite(k) and math.isfinite(tp) and fr.kf > 0):
        return None
    if excitation.FRICTION_POS not in segs or excitation.FRICTION_NEG not in segs:
        return None
    b = {}
    hold = holding_torque(segs)  # the staircases start from it (an overhauling load)
    for label, guess in ((excitation.FRICTION_POS, fr.kf_positive), (excitation.FRICTION_NEG, fr.kf_negative)):
        s = segs[label]
        b[label] = friction.model_breakaway(s["torque_nm"] - hold, s["velocity_rad_s"], ts, k, tp, guess)
    kf, load = friction.separate_load(b[excitation.FRICTION_POS], b[excitation.FRICTION_NEG])
    load += hold
    if not (kf > 0) or max(abs(kf - fr.kf), abs(load - fr.load_torque_nm)) <= FRICTION_REFIT_CHANGE * fr.kf:
        return None
    return dataclasses.replace(fr, kf=kf, kf_positive=b[excitation.FRICTION_POS],
                               kf_negative=b[excitation.FRICTION_NEG], load_torque_nm=load,
                               method=(f"{fr.method}; refitted on the model (k {k:.4g} rad/s/Nm, tp "
                                       f"{tp:.4g} s) over each staircase and its coast (was Kf "
                                       f"{fr.kf:.4g} Nm, load {fr.load_torque_nm:+.4g} Nm)"))


def probe_record(segs: Segments, ts: float, fr: Friction) -> excitation.ProbeFit | None:
    """(ii) What the adaptive plan's first move showed (its ``probe`` phase, default mode), as
    the experiment read it: the same samples, the same fit; None without one."""
    if excitation.PROBE not in segs:
        return None
    a, _ = segs.blocks[excitation.PROBE]
    if a == 0:
        return None
    p = segs[excitation.PROBE]
    hold = holding_torque(segs)
    return excitation.probe_fit(p["torque_nm"], p["position_rad"], float(segs.columns["position_rad"][a - 1]),
                                hold, fr.kf + (fr.load_torque_nm - hold), ts)


def plan_record(segs: Segments, ts: float, limits: Limits, fr: Friction | None = None) -> Excitation:
    """(ii) The three-trait plan of eq. 2 for the limits (the torque left beside a holding
    torque): the paper's on 2 Jm, or (default mode, a ``probe`` phase) on the axis the probe
    showed (:func:`.excitation.plan_levels_measured`); and the phases recorded."""
    torque = limits.torque_nm - abs(holding_torque(segs))
    fit = probe_record(segs, ts, fr) if fr is not None else None
    extra = {}
    if fit is not None:
        levels = excitation.plan_levels_measured(torque, limits.speed_rad_s, limits.position_rad, fit,
                                                 limits.motor_inertia_kg_m2)
        extra = dict(plan=(f"measured: on the probe's axis less {excitation.PLAN_MARGIN:.0%}, for "
                           f"{excitation.PLAN_SPEED_SHARE:g} of the speed and "
                           f"{excitation.PLAN_TRAVEL_SHARE:g} of the travel limit"), probe=fit.to_dict())
    else:
        levels = excitation.plan_levels(torque, limits.speed_rad_s, limits.position_rad,
                                        limits.motor_inertia_kg_m2)
        extra = dict(plan="paper: on 2 Jm")
    return Excitation(levels=list(levels), duration_s=float(len(segs.trace) * ts),
                      phases=[p for p in excitation.EXCITATION_PHASES if p in segs], extra=extra)


def _speed_before(segs: Segments, label: str) -> float:
    """The speed recorded just before the phase ``label`` starts, rad/s (0 at the trace's start)."""
    start = segs.blocks[label][0]
    return float(segs.columns["velocity_rad_s"][start - 1]) if start > 0 else 0.0


#: Records cut while the axis moves (at either end) are left out of the FRF when at least this
#: many start and end at rest
MIN_RECORDS_AT_REST = 2


def measure_frf(segs: Segments, ts: float, noise: Noise, fr: Friction, options: TuningOptions,
                warnings: list[str]) -> FrfMeasurement:
    """(ii) The frequency response of the friction-compensated moves on the grid, eqs. 3-5."""
    thr, rms = noise.motion_threshold_rad_s, noise.velocity_rms_rad_s
    records, moving = [], []
    for label in excitation.EXCITATION_PHASES:
        if label not in segs:
            continue
        s = segs[label]
        u = frf.compensate_friction(s["torque_nm"], s["velocity_rad_s"], fr.kf, fr.load_torque_nm, thr)
        v = s["velocity_rad_s"]
        records.append((u, v, frf.busy_segments(u, v, thr)))
        if abs(v[-1]) > 10 * thr:
            moving.append(len(records) - 1)
            warnings.append(f"{label}: the record does not end at rest")
        elif abs(_speed_before(segs, label)) > 10 * thr:  # (the one before it did not end at rest)
            moving.append(len(records) - 1)
            warnings.append(f"{label}: the record does not start at rest")
    if not records:
        raise IdentificationError("the trace has no excitation phase: no frequency response")
    if moving and len(records) - len(moving) >= MIN_RECORDS_AT_REST:
        # a record cut while the axis still moves, or begun before it came to rest, is no
        # transient from rest to rest: its sums miss a tail (Jtot 6-12 % low from two such
        # records of four, on an axis whose first move did not stop); the others suffice
        records = [r for i, r in enumerate(records) if i not in moving]
        warnings.append(f"the frequency response is estimated from the {len(records)} records "
                        "that start and end at rest")
    w = frf.frequency_grid(options.omega_min_rad_s, options.omega_max(ts), options.n_grid)
    if w[-1] >= math.pi / ts:
        raise IdentificationError(f"the grid reaches {w[-1]:.4g} rad/s, beyond Nyquist {math.pi / ts:.4g}")
    est = frf.estimate(records, w, ts, rms)
    # the continuous-time FRF of the plant: the discrete one over the zero-order hold and the
    # cycle-mean speed, sinc^2(omega Ts / 2) (no phase: see frf's module docstring)
    zoh = np.sinc(w * ts / (2 * math.pi)) ** 2

    def evaluate(omega):
        return frf.hv(frf.spectral_sums(records, np.asarray(omega, float), ts, rms))

    def evaluate_cont(omega):
        omega = np.asarray(omega, float)
        return evaluate(omega) / np.sinc(omega * ts / (2 * math.pi)) ** 2

    sigma = resonance.magnitude_uncertainty_db(est.coherence, est.snr, len(records))
    return FrfMeasurement(w, est, est.hv / zoh, records, sigma, evaluate, evaluate_cont)


def design_loop(m: FrfMeasurement, ts: float, limits: Limits, plan: Excitation, noise: Noise, fr: Friction,
                options: TuningOptions, warnings: list[str]
                ) -> tuple[design.Design, str, frf.InertiaReference, Limits]:
    """(iii)-(iv) Resonances, filters, the first-order model and the PI (eq. 13, or the stiff PI
    on the measured loop) from the FRF, for the operator's step or (not given) the one the axis
    can make; the model's kind (first-order, or the inertia alone), the inertia reference and the
    limits with the step designed for."""
    w, est, h_cont, sigma = m.grid_rad_s, m.estimate, m.continuous, m.sigma_db
    stiff = None
    if not options.paper_mode and options.pi_rule == "stiff":
        stiff = design.StiffRequest(margins.ROBUSTNESS[options.robustness], noise.velocity_rms_rad_s,
                                    options.max_torque_ripple * limits.torque_nm)
    unreliable = frf.input_notches(est.input_power)
    reliable = (est.coherence >= options.min_coherence) & ~unreliable
    longest = max(lv.t_tot for lv in plan.levels)
    tp_measurable = TP_MEASURABLE_FRACTION * longest

    def reliability(omega):
        """The FRF at ``omega``: (coherence at least the asked one and no spectral zero of the
        excitation, a spectral zero)."""
        sums = frf.spectral_sums(m.records, np.asarray(omega, float), ts, noise.velocity_rms_rad_s)
        zero = frf.input_notches(sums.guu)
        return (frf.coherence(sums) >= options.min_coherence) & ~zero, zero

    def design_for(step_rad_s: float):
        """Phases (iii)-(iv) for a step, and which model the data give: k and tp (eq. 10), or,
        where the moves are too short for the viscous friction to show (tp beyond a fraction
        of a move), only the inertia Jtot = tp/k."""
        d = design.design_from_frf(w, h_cont, sigma, ts, limits.torque_nm, step_rad_s,
                                   options.paper_mode, m.evaluate_continuous, unreliable=unreliable,
                                   stiff=stiff, reliability=reliability)
        inertia = frf.inertia_reference(w, h_cont, sigma * math.log(10.0) / 20.0, reliable,
                                        _inertia_band_top(w, d, tp_measurable))
        # the reliable points must agree that the viscous part is small (Re(1/H) = Bm): a
        # torque disturbance that fakes a long tp on a short-tp axis is left to the
        # first-order checks
        viscous_small = not inertia.bm - 2.0 * inertia.sigma_bm > inertia.jtot / tp_measurable
        if options.paper_mode or d.tp <= tp_measurable or not viscous_small:
            return d, inertia, MODEL_FIRST_ORDER
        if not inertia.jtot > 0:
            raise IdentificationError(
                f"the time constant ({d.tp:.3g} s) is beyond what moves of "
                f"{longest:.3g} s measure, and the FRF up to "
                f"{inertia.omega_top_rad_s:.4g} rad/s has only {inertia.n_points} reliable points "
                "for the inertia: the data do not give a trustworthy model")
        # the viscous friction is too small to measure: the model keeps the FRF's tp (at least
        # tp_measurable) and the measured inertia, k = tp / Jtot
        tp_model = d.tp if math.isfinite(d.tp) and d.tp > tp_measurable else tp_measurable
        d.tp, d.k, d.omega_p = tp_model, tp_model / inertia.jtot, 1.0 / tp_model
        if d.pi_rule != "stiff":  # the stiff PI rests on the measured loop, not on tp
            d.kp, d.ti = pi.pi_gains(d.tp, limits.torque_nm, step_rad_s)
        return d, inertia, MODEL_INERTIA

    # the step: the operator's, or (not given) what the axis can do, from the model
    given_step = limits.max_step_rad_s
    provisional = given_step if given_step is not None else request.SPEED_FRACTION * limits.speed_rad_s
    d, inertia, kind = design_for(provisional)
    if given_step is None:
        step = request.resolve_step(None, d.k, d.tp, fr.kf, fr.load_torque_nm, limits.torque_nm,
                                    limits.speed_rad_s, limits.position_rad).step_rad_s
        if step != provisional:
            d, inertia, kind = design_for(step)
        limits = dataclasses.replace(limits, max_step_rad_s=step)
    if d.fit is not None:
        d.pairs = extrema_on_fit(d.pairs, d.fit, w, m.evaluate_continuous)
    if kind == MODEL_INERTIA:
        warnings.append(
            f"the viscous friction is too small for moves of {longest:.3g} s "
            f"to measure (tp {d.tp:.3g} s or more): tuned on the inertia Jtot "
            f"{inertia.jtot:.4g} kg m^2; k and tp are lower bounds")
    warnings.extend(d.warnings)
    return d, kind, inertia, limits


#: A dip or peak is looked for on the fitted model within this many grid steps of the FRF's own
EXTREMUM_SEARCH_STEPS = 3


def extrema_on_fit(pairs: list, fit, omega_rad_s: np.ndarray, evaluate) -> list:
    """The pairs' dips and peaks located on the fitted model (:class:`.model.RationalFit`) near
    the FRF's own (within :data:`EXTREMUM_SEARCH_STEPS` grid steps), their magnitudes read on
    the FRF there (``evaluate``, continuous).

    A damped mode's extremum is flat: a few hundredths of a dB of noise moved the FRF's own
    by 4 % (a dip at 57.95 rad/s read at 60.3); the fit rests on every point of the band."""
    w = np.asarray(omega_rad_s, float)
    r = (w[1] / w[0]) ** EXTREMUM_SEARCH_STEPS
    out = []
    for p in pairs:
        wa, _ = resonance.refine_extremum(fit.response, p.omega_a / r, p.omega_a * r, "min", n=201)
        wr, _ = resonance.refine_extremum(fit.response, p.omega_r / r, p.omega_r * r, "max", n=201)
        if not (wa < wr):
            out.append(p)
            continue
        ma, mr = np.abs(evaluate(np.array([wa, wr])))
        out.append(resonance.Pair(wa, wr, float(ma), float(mr), 20.0 * math.log10(mr / ma)))
    return out


def resonance_records(d: design.Design) -> list[Resonance]:
    """(iii) The dip/peak pairs found, with the fitted modes in default mode."""
    out = [Resonance(omega_a=p.omega_a, omega_r=p.omega_r, R=p.R, F=p.F, rise_db=p.rise_db) for p in d.pairs]
    if d.fit is not None:  # the fitted modes: damping, and the pole below the magnitude peak
        for entry, mode in zip(out, d.fit.modes):
            entry.omega_zero, entry.zeta_zero = mode.omega_zero, mode.zeta_zero
            entry.omega_pole, entry.zeta_pole = mode.omega_pole, mode.zeta_pole
    return out


def model_estimate(m: FrfMeasurement, d: design.Design, kind: str, inertia: frf.InertiaReference,
                   tp_measurable_s: float) -> Model:
    """(iv) The model as the design estimated it, before it is checked (a refusal keeps it)."""
    w, est = m.grid_rad_s, m.estimate
    band = w <= max(d.band_top_rad_s, w[min(2, w.size - 1)])
    return Model(kind=kind, k=d.k, tp=d.tp, jtot_kg_m2=d.tp / d.k, omega_p_rad_s=d.omega_p,
                 inertia_reference_kg_m2=inertia.jtot, inertia_reference_sigma_kg_m2=inertia.sigma_jtot,
                 tp_measurable_s=tp_measurable_s, fitted_on=d.fitted_on, k_raw=d.k_raw, tp_raw=d.tp_raw,
                 min_coherence=float(np.min(est.coherence[band])), rational_fit=d.fit)


def check_identified_model(segs: Segments, m: FrfMeasurement, ts: float, fr: Friction, d: design.Design,
                           estimate: Model, inertia: frf.InertiaReference, options: TuningOptions) -> Model:
    """(iv) The model, checked in the time domain (replay) and against the FRF's reliable points
    (IdentificationError when the data do not support it)."""
    w, est = m.grid_rad_s, m.estimate
    k, tp = estimate.k, estimate.tp
    # the FRF and its fit can be wrong together (friction removal off): check in the time domain.
    # The first-order model answers for the rigid-body motion only, below the first dip (fit or
    # not: a three-mass axis whose two-mode fit failed had k and tp within 3 % and a replay
    # error of 70 % from its elastic modes alone); the FRF gate after it catches a distorted
    # low band
    replay_lowpass = None
    if d.pairs:
        replay_lowpass = 0.5 * min(p.omega_a for p in d.pairs)
    records = [(segs[label]["torque_nm"], segs[label]["velocity_rad_s"])
               for label in excitation.EXCITATION_PHASES if label in segs]
    replay = validation.replay_error(records, k, tp, fr.kf, fr.load_torque_nm, ts,
                                     lowpass_rad_s=replay_lowpass)
    if estimate.kind == MODEL_INERTIA:
        # the inertia model says only tp >= its tp: the best of that family (the same Jtot,
        # tp four times longer, or no viscous friction at all) is what the motion must match
        jtot = tp / k
        for tp_long in (4.0 * tp, INERTIA_REPLAY_TP_S):
            replay = min(replay, validation.replay_error(records, tp_long / jtot, tp_long, fr.kf,
                                                         fr.load_torque_nm, ts,
                                                         lowpass_rad_s=replay_lowpass))
    if not replay <= options.max_replay_error:
        raise IdentificationError(
            f"the identified model (k {k:.4g} rad/s/Nm, tp {tp:.4g} s, Kf {fr.kf:.4g} Nm) does not "
            f"explain the recorded motion: replay error {replay:.0%} above "
            f"{options.max_replay_error:.0%}")
    # the FRF must support the model: a rigid-body reference from its reliable points (after the
    # replay, so a model the motion refutes keeps that reason)
    if estimate.kind == MODEL_INERTIA:
        _check_inertia(inertia, options)
        jtot, fitted_on = inertia.jtot, (f"inertia from Im(1/H) = omega Jtot, {inertia.n_points} "
                                         f"reliable points {inertia.omega_low_rad_s:.3g}.."
                                         f"{inertia.omega_top_rad_s:.4g} rad/s")
    else:
        _check_model(w, m.continuous, est, m.sigma_db, d, options)
        jtot, fitted_on = tp / k, d.fitted_on
    return dataclasses.replace(estimate, jtot_kg_m2=jtot, fitted_on=fitted_on, k_filtered=d.k_filtered,
                               tp_filtered=d.tp_filtered, replay_error=replay)


def pi_gains(d: design.Design, ts: float, limits: Limits, noise: Noise, options: TuningOptions) -> PiGains:
    """(iv) The PI the design chose (eqs. 11-13, or the stiff PI and what it kept) and its
    discrete form at Ts."""
    kp, ti = d.kp, d.ti
    b, a = pi.pi_discrete(kp, ti, ts)
    gains = PiGains(kp=kp, ti=ti, b=b.tolist(), a=a.tolist(), rule=d.pi_rule,
                    integral_gain_nm_rad=kp / ti if ti else None)
    if d.stiff is not None:
        gains.robustness = options.robustness
        gains.targets = margins.ROBUSTNESS[options.robustness].to_dict()
        gains.torque_ripple_nm = d.stiff.torque_ripple_nm
        gains.max_torque_ripple_nm = options.max_torque_ripple * limits.torque_nm
        gains.velocity_noise_rms_rad_s = noise.velocity_rms_rad_s
    return gains


def loop_margins(m: FrfMeasurement, ts: float, gains: PiGains, biquads: list) -> margins.Margins:
    """Margins from the measured FRF, the filters, the PI and the delay of one cycle (and the
    same loop without the filters when there are some). The excitation's spectral zeros are left
    out, on the grid and above it: there the FRF is what the friction compensation left, and a
    dip there made a first "crossover" at 3.7 rad/s on a heavy rigid axis (above the grid, the
    zero at 1109 rad/s of the benchmark's plants read the FRF 30-100 % off)."""
    w = m.grid_rad_s
    ext = margins.extension_grid(w, ts)
    if ext.size:
        ext = ext[~frf.input_notches(frf.spectral_sums(m.records, ext, ts).guu)]
    keep = ~frf.input_notches(m.estimate.input_power)
    wm = np.concatenate([w[keep], ext])
    hm = np.concatenate([m.estimate.hv[keep], m.evaluate(ext)]) if ext.size else m.estimate.hv[keep]
    c = pi.pi_response(gains.kp, gains.ti, wm, ts)
    out = margins.margins(wm, margins.loop_gain(wm, hm, c, resonance.cascade_response(biquads, wm, ts), ts), ts)
    if biquads:
        bare = margins.margins(wm, margins.loop_gain(wm, hm, c, np.ones(wm.size), ts), ts)
        out = dataclasses.replace(out, without_filters=bare)
    return out


def setpoint_filter(d: design.Design, model: Model, gains: PiGains, ts: float,
                    limits: Limits, max_biquads: int = 2) -> setpoint.SetpointDesign | None:
    """The speed set-point filter (stiff PI only: eq. 13's Kp keeps the largest step within the
    torque by itself), designed on the fitted model within ``max_biquads`` biquads (the drive's
    command slots); None with eq. 13 or when the drive has no command slot."""
    if d.pi_rule != "stiff" or max_biquads <= 0:
        return None
    if d.fit is not None:
        num, den = d.fit.polynomials()
    else:
        num, den = [model.k], [model.tp, 1.0]
    coef = [(bq.b0, bq.b1, bq.b2, bq.a1, bq.a2) for bq in d.biquads]
    return setpoint.design_setpoint_filter(num, den, gains.kp, gains.ti, coef, limits.torque_nm, ts,
                                           limits.max_step_rad_s, d.fit, max_biquads=max_biquads)


#: The predicted step lasts at least this many settling times of the set-point filter alone
SETPOINT_SETTLINGS = 1.5


def setpoint_settling_s(coefficients: list, ts: float, band: float = 0.02, longest_s: float = 60.0) -> float:
    """Time until the unit step through the set-point biquads ``coefficients`` (b0, b1, b2, a1,
    a2) stays within ``band`` of 1, s (0 without biquads; at most ``longest_s``)."""
    if not coefficients:
        return 0.0
    from scipy import signal

    n = int(round(longest_s / ts))
    y = np.ones(n)
    for b0, b1, b2, a1, a2 in coefficients:
        y = signal.lfilter([b0, b1, b2], [1.0, a1, a2], y)
    outside = np.flatnonzero(np.abs(y - 1.0) > band)
    return 0.0 if outside.size == 0 else float(min(outside[-1] + 1, n) * ts)


def predict_step(model: Model, gains: PiGains, biquads: list, ts: float, limits: Limits,
                 options: TuningOptions, spd: setpoint.SetpointDesign | None = None,
                 fr: Friction | None = None) -> response.StepPrediction:
    """The closed-loop step of the drive's discrete loop on the model (the rational fit with
    its resonances and the filters when there is one), through the set-point filter if any.

    Default mode: with the identified friction and load torque in front of the model
    (``fr``, :class:`.response.CoulombFriction`), as the axis will run it: a slow set-point
    leaves the loop a small torque, and the integral must first build up the friction (a
    nearly frictionless model predicted 0.09 Nm on an axis that needs 0.36 Nm to move).
    Paper mode: the frictionless designer's intent."""
    kp, ti = gains.kp, gains.ti
    friction = None if options.paper_mode or fr is None else (fr.kf, fr.load_torque_nm)
    coef = [(bq.b0, bq.b1, bq.b2, bq.a1, bq.a2) for bq in biquads]
    # the window (default mode): ten Ti, or a few closed-loop time constants Jtot / Kp when
    # shorter (a long tp, a lower bound on an inertia model, needs no 10 Ti to show the step)
    window = None if options.paper_mode else request.window_s(ti, model.jtot_kg_m2, kp)
    sp_coef: list = []
    if spd is not None:
        sp_coef = setpoint.coefficients(spd.biquads)
        # the filtered set-point must itself arrive within the window: its poles at the PI's
        # zero rise with about Ti, longer than the window a stiff loop needs (Ti 0.3 s on a
        # 0.2 s window: the prediction, and then the verification, never saw 63.2 % of the step)
        window = max(window or max(0.2, 10.0 * ti), 10.0 * spd.lag_s,
                     SETPOINT_SETTLINGS * setpoint_settling_s(sp_coef, ts))
    if model.rational_fit is not None:
        num, den = model.rational_fit.polynomials()
        return response.predict_step_on_model(num, den, kp, ti, coef, limits.torque_nm, ts,
                                              limits.max_step_rad_s, duration_s=window,
                                              setpoint_biquads=sp_coef, friction=friction)
    return response.predict_step(model.k, model.tp, kp, ti, coef, limits.torque_nm, ts,
                                 limits.max_step_rad_s, fit_on_compensated=True, duration_s=window,
                                 setpoint_biquads=sp_coef, friction=friction)


def step_request(given_step_rad_s: float | None, model: Model, fr: Friction, limits: Limits,
                 prediction: response.StepPrediction, ts: float) -> StepRequestRecord:
    """The step the axis can make (torque), and its travel: refused here, before anything is
    written, with the figures (IdentificationError)."""
    req = request.resolve_step(given_step_rad_s, model.k, model.tp, fr.kf, fr.load_torque_nm,
                               limits.torque_nm, limits.speed_rad_s, limits.position_rad)
    if given_step_rad_s is None and limits.max_step_rad_s is not None and limits.max_step_rad_s < req.step_rad_s:
        # the default step, made smaller for the travel of the predicted step (its window: the
        # set-point filter's, or the closed loop's, longer than the rule's estimate)
        req = dataclasses.replace(req, step_rad_s=float(limits.max_step_rad_s),
                                  travel_bound_rad_s=float(limits.max_step_rad_s),
                                  rule=f"{req.rule}; made smaller so that the predicted step "
                                       f"travels {request.TRAVEL_FRACTION:g} x the travel limit")
    travel = float(np.sum(np.abs(prediction.velocity_rad_s)) * ts)
    window = float(prediction.time_s[-1])
    request.check_travel(req, travel, window, model.k, model.tp, limits.torque_nm,
                         limits.speed_rad_s, limits.position_rad)
    return StepRequestRecord.from_dict(dict(req.to_dict(), travel_rad=travel, window_s=window))


def supervision(segs: Segments, ts: float, limits: Limits, options: TuningOptions,
                experiment_info: dict[str, Any] | None, plan: Excitation | None = None
                ) -> tuple[SupervisorRecord, Peaks]:
    """What the supervisor did (as the experiment reported it, or inferred from where the
    recorded torque departs from the plan) and the peaks the experiment reached."""
    cols = segs.columns
    events = list((experiment_info or {}).get("supervisor", {}).get("events", []))
    if experiment_info is None:
        levels = plan.levels if plan is not None else plan_record(segs, ts, limits).levels
        events = _plan_deviations(cols, segs.blocks, limits, levels, holding_torque(segs), ts)
    start = cols["position_rad"][0] if len(segs.trace) else 0.0
    peaks = Peaks(torque_nm=float(np.max(np.abs(cols["torque_nm"]))),
                  speed_rad_s=float(np.max(np.abs(cols["velocity_rad_s"]))),
                  travel_rad=float(np.max(np.abs(cols["position_rad"] - start))))
    return SupervisorRecord(acted=bool(events), events=events), peaks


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
    d, kind, inertia, designed = design_loop(m, ts, limits, plan, noise, fr, options, scratch)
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
        d, kind, inertia, limits = design_loop(m, ts, limits, plan, noise, fr, options, warnings)
    res.limits = limits
    placement: dict[str, Any] = {}
    if filter_slots is not None:  # the loop the drive will run: its slots' filters only
        d.biquads, placement["forward"] = filter_slots.place("forward", list(d.biquads), ts)
    res.resonances, res.biquads = resonance_records(d), list(d.biquads)
    res.filters = Filters.from_dict(dict(d.filter_choice, mode="paper: eqs. 6-9" if options.paper_mode
                                         else ("default, stiff PI" if d.pi_rule == "stiff" else "default")))
    tp_measurable = TP_MEASURABLE_FRACTION * max(lv.t_tot for lv in plan.levels)
    res.model = model_estimate(m, d, kind, inertia, tp_measurable)
    res.model = model = check_identified_model(segs, m, ts, fr, d, res.model, inertia, options)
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
    res.prediction = prediction = predict_step(model, gains, d.biquads, ts, limits, options, spd, fr)
    if given_step is None:  # the default step: what the axis can do within the travel, too
        for _ in range(3):
            travel = float(np.sum(np.abs(prediction.velocity_rad_s)) * ts)
            room = request.TRAVEL_FRACTION * limits.position_rad
            if travel <= room:
                break
            limits = dataclasses.replace(limits, max_step_rad_s=limits.max_step_rad_s * 0.98 * room / travel)
            res.limits = limits
            res.prediction = prediction = predict_step(model, gains, d.biquads, ts, limits, options, spd, fr)
    if not options.paper_mode:  # paper mode's first-order model is the designer's intent only
        res.disturbance = predict_load_step(d, model, gains, spd, fr, limits, ts, float(prediction.time_s[-1]))
    res.request = step_request(given_step, model, fr, limits, prediction, ts)
    res.supervisor, res.peaks = supervision(segs, ts, limits, options, experiment_info, plan)
    if res.supervisor.acted:
        warnings.append("the supervisor acted during the experiment (see supervisor.events); "
                        "the identification used the torque actually commanded")
    return res


#: the disturbance test: at half the largest step, a braking torque offset of this fraction of
#: the torque limit (less where holding the speed already needs much of it)
DISTURBANCE_SHARE = 0.1
#: ... the loop's torque (hold plus twice the offset) stays within this share of the limit
DISTURBANCE_TORQUE_SHARE = 0.9


def predict_load_step(d: design.Design, model: Model, gains: PiGains, spd: setpoint.SetpointDesign | None,
                        fr: Friction, limits: Limits, ts: float,
                        window_s: float) -> response.DisturbancePrediction | None:
    """The load-torque disturbance the verification runs, predicted on the model (the fitted
    one with its resonances when there is one): at half the largest step, held one step
    window, then a braking offset (:data:`DISTURBANCE_SHARE`) for another window. None when
    holding that speed leaves no room for an offset within the torque."""
    k, tp, kf, load = model.k, model.tp, fr.kf, fr.load_torque_nm
    coef = [(bq.b0, bq.b1, bq.b2, bq.a1, bq.a2) for bq in d.biquads]
    sp_coef = setpoint.coefficients(spd.biquads) if spd is not None else []
    speed = 0.5 * limits.max_step_rad_s
    hold = abs(speed / k) + kf + abs(load)
    room = (DISTURBANCE_TORQUE_SHARE * limits.torque_nm - hold) / 2.0
    magnitude = min(DISTURBANCE_SHARE * limits.torque_nm, room)
    if not magnitude >= 0.01 * limits.torque_nm:
        return None
    loop = response.DriveLoop(gains.kp, gains.ti, coef, limits.torque_nm, ts, sp_coef)
    if d.fit is not None:
        plant = response.StateSpacePlant(*d.fit.polynomials(), ts)
        plant_step = plant.step
    else:
        first = response.FirstOrderPlant(k, tp, ts)
        inverse = response.InverseBiquads(coef)
        plant_step = (lambda tau: first.step(inverse.step(tau))) if coef else first.step
    after = max(0.2, window_s)
    return response.predict_disturbance(plant_step, loop, speed, -magnitude, window_s, after)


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
