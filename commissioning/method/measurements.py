"""The recorded trace cut by its phase labels, and what phases (i)-(ii) read from it: the noise,
the holding torque, the friction, the plan, the frequency response, and what the supervisor did.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..axis import Trace
from ..errors import IdentificationError
from . import excitation, frf, friction, resonance
from .limits import Limits, TuningOptions
from .sections import Excitation, FrfRecord, Friction, Noise, Peaks, SupervisorRecord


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
    elif moving:
        # too few at rest to leave the others out: their sums miss the tail the record cut
        # (an inertia 3-6 % low from four records that did not stop, tp 4-9 s)
        warnings.append(f"the frequency response is estimated from {len(moving)} of {len(records)} "
                        "records that do not start and end at rest: Jtot (and k, tp) may be off")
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
