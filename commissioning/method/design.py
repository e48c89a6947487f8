"""Phases (iii)-(iv) from an FRF: resonance pairs, biquads, first-order model, PI.

One pure function, :func:`design_from_frf`, composed as :func:`~.loop_design.design_loop` uses
it, so other FRF sources (a PRBS/Welch estimate, a chirp, the true model) get exactly the same rules.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import IdentificationError
from . import margins, model, pi, resonance, response

# the pole-shift factors tried for each resonance (1: a plain notch). A factor f raises the
# gain at high frequency by f^2, which costs gain margin and multiplies the torque noise from
# the speed measurement: at most 1.4 (+6 dB). Measured on the benchmark's plants, 2.0 cut the
# gain margin from 19 to 8 dB and quadrupled the torque ripple for a few per cent less ringing.
POLE_SHIFT_FACTORS = (1.0, 1.2, 1.4)
# filters are kept only when the predicted ringing (motor and load, the larger) falls below this
# fraction of the bare loop's (the set-point notch has a rule of its own, setpoint.NOTCH_RINGING_SHARE)
FILTER_RINGING_SHARE = 0.8
# ... and the loop with them keeps these margins (on the measured FRF, one cycle of delay) ...
MIN_GAIN_MARGIN_DB = 12.0
MIN_PHASE_MARGIN_DEG = 45.0
# ... and overshoots the step by at most this much more than the loop without them
MAX_EXTRA_OVERSHOOT = 0.10
# nor when the loop without them rings less than this fraction of the step (nothing to cure)
NEGLIGIBLE_RINGING = 1e-3
# the step response the ringing is measured on (the residual oscillation is a mean amplitude
# over the window after 60 ms, so the window is part of the measure)
RINGING_WINDOW_S = 0.6
# a rational fit whose plain RMS log error (every point alike) is above this (about 5 % in
# magnitude) is trusted only when its RMS weighted by each point's certainty is within half of
# it and the plain one within the second: a right fit beside a lightly damped peak had 0.009
# weighted, 0.105 plain; a friction-dominated axis's FRF, biased 3-4 %, 0.040 and 0.111 (k 9 %,
# tp 18 % off)
MAX_FIT_ERROR = 0.05
MAX_PLAIN_FIT_ERROR = 0.15


def _fits(fit: model.RationalFit, added_mode: bool = False) -> bool:
    """The rational fit is trusted (:data:`MAX_FIT_ERROR`, :data:`MAX_PLAIN_FIT_ERROR`, tp > 0).
    With a mode no pair was found for (``added_mode``) both RMS errors within MAX_FIT_ERROR: a
    friction-dominated axis's FRF, biased 3-4 %, took such a mode at 0.029 / 0.067 (k 3 %, tp
    8 % off) where a three-mass axis's second mode fitted at 0.002 / 0.002."""
    plain = fit.rms_error_plain if math.isfinite(fit.rms_error_plain) else fit.rms_error
    if added_mode:
        return max(fit.rms_error, plain) <= MAX_FIT_ERROR and fit.tp > 0
    return (plain <= MAX_FIT_ERROR or (fit.rms_error <= 0.5 * MAX_FIT_ERROR and plain <= MAX_PLAIN_FIT_ERROR)) \
        and fit.tp > 0
# the stiff PI is designed to margins this much stricter than asked (dB, deg, Ms), for the
# measured FRF's error: the asked margins must hold on the true plant
STIFF_GUARD = (0.7, 2.0, 0.04)
# the FRF is trusted up to the first point of the grid's top octave (from this fraction of its
# top: the excitation's weakest) whose coherence falls below the asked one; above it the stiff
# PI keeps the loop's gain below the gain margin whatever the phase, on the upper envelope of
# the measured magnitude over a window of this factor either way. (Judged from points above
# the grid too, it held a random two-mass axis whose coherence fell at 716 rad/s to Kp 0.044,
# below eq. 13's, and its step then settled 66 % later than predicted.) A random plant with its resonance above the grid (peak 1294 rad/s, grid
# top 628 rad/s, coherence 0.1-0.9 from 600 rad/s on) measured 20-40 % low there: its true
# gain margin was 8.7 dB where the FRF said 11.6
ENVELOPE_FROM = 0.5
ENVELOPE_FACTOR = 1.3
# with the stiff PI, filters are kept when they cut the predicted peak speed drop under a load
# torque by this fraction, or leave it no larger and raise the integral gain by this one
MIN_DROP_GAIN = 0.01
MIN_STIFFNESS_GAIN = 0.05
# the stiff design's phase lead (:func:`.resonance.lead_biquad`), chosen with the PI for a free
# forward slot when there is a rational fit, or k/(tp s + 1)/(te s + 1) fits (Design.lag_fit: the
# predictions need the loop above the crossover, te included; the first-order model takes the
# plant as P/B, which would cancel the lead): its
# double zero at these fractions of the Nyquist frequency, its double pole LEAD_RATIOS times
# higher, at most LEAD_MAX_POLE of Nyquist. The drop's peak comes within a few cycles, where the
# cycle's delay, the zero-order hold and te cost the loop its phase: on the true rigid plant the
# best PI drops 0.40 of eq. 13's, the best PI behind a lead of zero 0.35 Nyquist, pole 0.7, 0.33
LEAD_ZEROS = (0.15, 0.25, 0.35, 0.45)
LEAD_RATIOS = (1.6, 2.0, 2.5)
LEAD_MAX_POLE = 0.9
# the leads are screened with a coarser grid of the stiff PI (Ti, Kp points; :func:`.pi.stiff_pi`),
# the LEAD_FINALISTS best then solved on the full grid
LEAD_SCREEN_GRID = (10, 20)
LEAD_FINALISTS = 1
# the forward filter slots the design fills when it is not told the drive's (the simulated
# drive's four, docs/drive-interface.md)
FORWARD_SLOTS = 4


@dataclass(frozen=True)
class StiffRequest:
    """What the stiff PI (:func:`.pi.stiff_pi`) must keep: margins on the measured loop, and the
    torque ripple from the measured speed noise (RMS rad/s) within ``max_torque_ripple_nm``."""

    targets: margins.MarginTargets = margins.ROBUSTNESS["normal"]
    noise_rms_rad_s: float = 0.0
    max_torque_ripple_nm: float = math.inf


@dataclass
class Design:
    """What phases (iii)-(iv) decide from an FRF (SI units)."""

    pairs: list = field(default_factory=list)  # resonance.Pair
    biquads: list = field(default_factory=list)  # resonance.Biquad, in the drive's order
    k: float = math.nan  # (rad/s)/Nm
    tp: float = math.nan  # s
    omega_p: float = math.nan  # rad/s, 1/tp
    fitted_on: str = ""
    k_raw: float = math.nan  # the paper's rule on the FRF itself
    tp_raw: float = math.nan
    k_filtered: float = math.nan  # the paper's rule on the FRF times the filters
    tp_filtered: float = math.nan
    band_top_rad_s: float = math.nan  # upper end of the band the fit relies on
    kp: float = math.nan  # Nm/(rad/s)
    ti: float = math.nan  # s
    fit: model.RationalFit | None = None  # default mode with resonances
    filter_choice: dict = field(default_factory=dict)
    pi_rule: str = "paper"  # "paper": eq. 13; "stiff": pi.stiff_pi
    stiff: pi.StiffPI | None = None  # the stiff PI's figures on the measured loop
    # the stiff PI without a rational fit: k/(tp s + 1)/(te s + 1) fitted to the FRF, the loop
    # above the crossover for the phase lead and its predictions (None: no lead)
    lag_fit: model.RationalFit | None = None
    warnings: list = field(default_factory=list)


@dataclass(frozen=True)
class Candidate:
    """The predicted step of the loop with one set of filters (rad/s, fraction of the step, dB,
    deg)."""

    ringing_motor_rad_s: float
    ringing_load_rad_s: float
    overshoot: float
    gain_margin_db: float
    phase_margin_deg: float

    @property
    def ringing_rad_s(self) -> float:
        return max(self.ringing_motor_rad_s, self.ringing_load_rad_s)

    def to_dict(self) -> dict:
        return dict(ringing_rad_s=self.ringing_rad_s, ringing_motor_rad_s=self.ringing_motor_rad_s,
                    ringing_load_rad_s=self.ringing_load_rad_s, overshoot=self.overshoot,
                    gain_margin_db=self.gain_margin_db, phase_margin_deg=self.phase_margin_deg)


def evaluate_candidate(fit: model.RationalFit, kp: float, ti: float, biquads, torque_limit_nm: float,
                       sample_time_s: float, step_rad_s: float, omega_rad_s: np.ndarray,
                       h: np.ndarray) -> Candidate:
    """The drive's loop with ``biquads`` closed on the fitted model, for a set-point step of
    ``step_rad_s``: residual oscillation of motor and load, overshoot; and its margins on the
    FRF ``h`` (continuous, on ``omega_rad_s``; the fit above the grid).

    The load's speed is the predicted torque through :meth:`model.RationalFit.load_polynomials`
    (the motor's speed through each mode's Z(s)): a loop that only quiets the motor by
    cancelling the anti-resonance leaves the load swinging there, and the load is what the
    machine builder sees. The ringing is
    :func:`response.residual_oscillation` over :data:`RINGING_WINDOW_S` from 60 ms on, between
    0.7 x the lowest anti-resonance and 1.5 x the highest resonance pole.
    """
    num, den = fit.polynomials()
    coef = [(b.b0, b.b1, b.b2, b.a1, b.a2) for b in biquads]
    pred = response.predict_step_on_model(num, den, kp, ti, coef, torque_limit_nm, sample_time_s,
                                          step_rad_s, RINGING_WINDOW_S)
    lo = 0.7 * min(m.omega_zero for m in fit.modes)
    hi = min(1.5 * max(m.omega_pole for m in fit.modes), 0.9 * math.pi / sample_time_s)

    def ring(v):
        return response.residual_oscillation(pred.time_s, v, 0.06, lo, hi, n_tau=30)

    motor = ring(pred.velocity_rad_s)
    load = 0.0
    for j in range(len(fit.modes)):  # each load driven by the predicted torque
        plant = response.StateSpacePlant(*fit.load_polynomials(j), sample_time_s)
        load = max(load, ring(plant.run(pred.torque_nm)))
    # margins: the measured FRF on its grid, the fit from there to Nyquist, as the drive sees
    # it (zero-order hold and cycle-mean speed: sinc^2)
    w = np.asarray(omega_rad_s, float)
    ext = margins.extension_grid(w, sample_time_s)
    wm = np.concatenate([w, ext])
    hm = np.concatenate([np.asarray(h, complex), fit.response(ext)])
    hm = hm * np.sinc(wm * sample_time_s / (2 * math.pi)) ** 2
    loop = margins.loop_gain(wm, hm, pi.pi_response(kp, ti, wm, sample_time_s),
                             resonance.cascade_response(biquads, wm, sample_time_s), sample_time_s)
    mg = margins.margins(wm, loop, sample_time_s)
    return Candidate(motor, load, pred.overshoot, mg.gain_margin_db, mg.phase_margin_deg)


def choose_filters(fit: model.RationalFit, kp: float, ti: float, torque_limit_nm: float,
                   sample_time_s: float, step_rad_s: float, omega_rad_s: np.ndarray,
                   h: np.ndarray) -> tuple[list, dict]:
    """The default filters: for each fitted resonance, none or a pole-shift biquad
    (:func:`resonance.pole_replacement_biquad`, factors :data:`POLE_SHIFT_FACTORS`), chosen one
    resonance after the other by the predicted ringing of motor and load
    (:func:`evaluate_candidate`) among the candidates that keep the margins
    (:data:`MIN_GAIN_MARGIN_DB`, :data:`MIN_PHASE_MARGIN_DEG`) and the overshoot
    (:data:`MAX_EXTRA_OVERSHOOT`). Kept only when the ringing falls below
    :data:`FILTER_RINGING_SHARE` of the loop without filters, and that loop's ringing is not
    negligible (:data:`NEGLIGIBLE_RINGING` of the step).

    Why not eqs. 6-9: their anti-notch at omega_a cancels the plant's anti-resonance, which is
    the load's own mode; the motor then looks rigid while the filter's lightly damped poles
    drive the load at that frequency (on the paper's elastic plant the load rings 14 times
    more than without filters). These filters never add a lightly damped pole.
    """
    def evaluate(bqs):
        return evaluate_candidate(fit, kp, ti, bqs, torque_limit_nm, sample_time_s, step_rad_s,
                                  omega_rad_s, h)

    bare = evaluate([])

    def acceptable(c: Candidate) -> bool:
        return (c.gain_margin_db >= MIN_GAIN_MARGIN_DB and c.phase_margin_deg >= MIN_PHASE_MARGIN_DEG
                and c.overshoot <= bare.overshoot + MAX_EXTRA_OVERSHOOT)

    chosen: list = [None] * len(fit.modes)
    factors: list = [None] * len(fit.modes)
    best = bare
    tried = []
    for j, m in enumerate(fit.modes):
        improvement = None  # (biquad, factor) lowering the ringing found so far
        for factor in POLE_SHIFT_FACTORS:
            try:
                bq = resonance.pole_replacement_biquad(m.omega_pole, m.zeta_pole, factor, sample_time_s)
            except ValueError:
                continue  # a pole beyond what the bilinear transform can pre-warp at Ts
            if not resonance.biquad_stable(bq):
                continue
            trial = list(chosen)
            trial[j] = bq
            c = evaluate([b for b in trial if b is not None])
            tried.append(dict(mode=j, factor=factor, acceptable=acceptable(c), **c.to_dict()))
            if acceptable(c) and c.ringing_rad_s < best.ringing_rad_s:
                best, improvement = c, (bq, factor)
        if improvement is not None:
            chosen[j], factors[j] = improvement
    biquads = [b for b in chosen if b is not None]
    if biquads and (best.ringing_rad_s > FILTER_RINGING_SHARE * bare.ringing_rad_s
                    or bare.ringing_rad_s < NEGLIGIBLE_RINGING * abs(step_rad_s)):
        biquads, factors, best = [], [None] * len(fit.modes), bare
    report = dict(rule=("per resonance: none, a notch or a pole-shift biquad; the least predicted "
                        "ringing of motor and load (the larger) among those keeping the margins "
                        f"(GM {MIN_GAIN_MARGIN_DB:g} dB, PM {MIN_PHASE_MARGIN_DEG:g} deg) and the "
                        f"overshoot (+{MAX_EXTRA_OVERSHOOT:.0%}); kept if it rings "
                        f"{1 - FILTER_RINGING_SHARE:.0%} less"),
                  without_filters_rad_s=bare.ringing_rad_s, with_filters_rad_s=best.ringing_rad_s,
                  without_filters=bare.to_dict(), with_filters=best.to_dict(), factors=factors,
                  tried=tried)
    return biquads, report


def measured_loop(omega_rad_s: np.ndarray, h: np.ndarray, sample_time_s: float,
                  evaluate: Callable[[np.ndarray], np.ndarray] | None, fit: model.RationalFit | None,
                  k: float, tp: float) -> tuple[np.ndarray, np.ndarray]:
    """``(omega, L0)``: the loop without PI and filters as the drive sees it, the continuous FRF
    with the zero-order hold and cycle-mean speed (sinc^2) and one cycle of delay, on the grid
    and above it to 0.98 Nyquist (there ``evaluate``, else the fit, else k/(1 + j omega tp))."""
    w = np.asarray(omega_rad_s, float)
    ext = margins.extension_grid(w, sample_time_s)
    if evaluate is not None:
        h_ext = evaluate(ext)
    elif fit is not None:
        h_ext = fit.response(ext)
    else:
        h_ext = k / (1.0 + 1j * ext * tp)
    wm = np.concatenate([w, ext])
    hm = np.concatenate([np.asarray(h, complex), np.asarray(h_ext, complex)])
    hm = hm * np.sinc(wm * sample_time_s / (2 * math.pi)) ** 2
    return wm, hm * np.exp(-1j * wm * sample_time_s)


def upper_envelope(omega_rad_s: np.ndarray, loop: np.ndarray, from_rad_s: float,
                   factor: float = ENVELOPE_FACTOR) -> np.ndarray:
    """``loop`` with its magnitude, from ``from_rad_s`` on, raised to the largest within a
    factor ``factor`` either way in frequency (the phase kept): a bound for the margins where
    the measured FRF scatters (a point that reads low, the shoulder of a resonance between
    points)."""
    w = np.asarray(omega_rad_s, float)
    x = np.asarray(loop, complex)
    mag = np.abs(x)
    out = x.copy()
    lo = np.searchsorted(w, w / factor, "left")
    hi = np.searchsorted(w, w * factor, "right")
    for i in np.flatnonzero(w >= from_rad_s):
        top = float(np.max(mag[lo[i]:hi[i]]))
        if mag[i] > 0:
            out[i] = x[i] * (top / mag[i])
    return out


def lead_candidates(sample_time_s: float) -> list[resonance.Biquad]:
    """The leads :func:`stiff_design` tries (:data:`LEAD_ZEROS`, :data:`LEAD_RATIOS`,
    :data:`LEAD_MAX_POLE`)."""
    nyquist = math.pi / sample_time_s
    return [resonance.lead_biquad(z * nyquist, z * r * nyquist, sample_time_s)
            for z in LEAD_ZEROS for r in LEAD_RATIOS if z * r <= LEAD_MAX_POLE]


def _lead_corners(bq: resonance.Biquad) -> dict:
    """A lead's double zero and double pole, rad/s (:func:`.resonance.lead_biquad`)."""
    return dict(zero_rad_s=bq.num_s[1] / (2.0 * bq.num_s[0]), pole_rad_s=bq.den_s[1] / 2.0)


def stiff_design(omega_rad_s: np.ndarray, plant_loop: np.ndarray, fit: model.RationalFit | None,
                 sample_time_s: float, kp_reference: float, ti_reference_s: float,
                 request: StiffRequest, margin_loop: np.ndarray | None = None,
                 gain_only: np.ndarray | None = None,
                 paired_modes: int | None = None,
                 place_forward: Callable[[list], list | None] | None = None,
                 try_lead: bool | None = None) -> tuple[pi.StiffPI | None, list, dict]:
    """PI and filters chosen together for the smallest speed drop under a load-torque step: the
    stiff PI (:func:`.pi.stiff_pi`, margins :attr:`StiffRequest.targets` tightened by
    :data:`STIFF_GUARD`) without filters, then for each fitted resonance a notch or pole-shift
    biquad (:data:`POLE_SHIFT_FACTORS`), then a phase lead (:func:`lead_candidates`; ``try_lead``:
    whether to try one, by default when there is a ``fit``: the predictions need the loop's lag),
    each kept when the stiff PI with it drops at least :data:`MIN_DROP_GAIN` less, or no more
    and integrates :data:`MIN_STIFFNESS_GAIN` faster. The PI is solved again for every set of
    filters, on the loop the drive will run: ``place_forward`` (the filters as the drive's
    forward slots realise them, None when they cannot take them all: the drive profile's) or,
    without it, at most :data:`FORWARD_SLOTS` filters as designed; a set the slots cannot take
    is not a candidate, so a drive with fewer slots gets the design its slots can hold.
    ``margin_loop`` / ``gain_only``: the loop the margins are judged on (default
    ``plant_loop``) and where only its gain is (:func:`.pi.stiff_pi`). ``paired_modes``: only
    the fit's first so many modes, those of the dip/peak pairs found (the result's resonances),
    take a filter; a mode the fit added without a pair (it models the FRF's shape, e.g. near
    45 rad/s on the rigid preset) takes none, so no filter is written that answers no resonance
    the result names (None: every mode).
    Returns ``(stiff PI or None, biquads as designed, report)``."""
    w = np.asarray(omega_rad_s, float)
    targets = request.targets.tightened(*STIFF_GUARD)

    def runnable(bqs):
        if place_forward is None:
            return list(bqs) if len(bqs) <= FORWARD_SLOTS else None
        return place_forward(list(bqs)) if bqs else []

    def solve(bqs, grid=(pi.N_TI, pi.N_KP)):
        run = runnable(bqs)
        if run is None:
            return None
        return pi.stiff_pi(w, plant_loop, resonance.cascade_response(run, w, sample_time_s),
                           sample_time_s, targets, kp_reference, ti_reference_s,
                           request.noise_rms_rad_s, request.max_torque_ripple_nm,
                           margin_loop=margin_loop, gain_only=gain_only, n_ti=grid[0], n_kp=grid[1])

    def drop(r):
        return None if r is None else r.peak_drop_rad_s_per_nm

    def stiffer(r, than):  # a smaller peak drop, or as small a one and a larger integral gain
        return (r.peak_drop_rad_s_per_nm < (1.0 - MIN_DROP_GAIN) * than.peak_drop_rad_s_per_nm
                or (r.peak_drop_rad_s_per_nm <= than.peak_drop_rad_s_per_nm
                    and r.integral_gain > (1.0 + MIN_STIFFNESS_GAIN) * than.integral_gain))

    best = solve([])
    modes = list(fit.modes if fit is not None else [])[:paired_modes]
    chosen: list = [None] * len(modes)
    factors: list = [None] * len(modes)
    tried = [dict(mode=None, factor=None, peak_drop_rad_s_per_nm=drop(best),
                  integral_gain=None if best is None else best.integral_gain)]
    for j, m in enumerate(modes):
        improvement = None
        for factor in POLE_SHIFT_FACTORS:
            try:
                bq = resonance.pole_replacement_biquad(m.omega_pole, m.zeta_pole, factor, sample_time_s)
            except ValueError:
                continue
            if not resonance.biquad_stable(bq):
                continue
            trial = list(chosen)
            trial[j] = bq
            r = solve([b for b in trial if b is not None])
            tried.append(dict(mode=j, factor=factor, peak_drop_rad_s_per_nm=drop(r),
                              integral_gain=None if r is None else r.integral_gain))
            if r is not None and (best is None or stiffer(r, best)):
                best, improvement = r, (bq, factor)
        if improvement is not None:
            chosen[j], factors[j] = improvement
    biquads = [b for b in chosen if b is not None]
    lead = None
    if fit is not None if try_lead is None else try_lead:  # screened coarse, the finalists in full
        screened = []
        for bq in lead_candidates(sample_time_s):
            r = solve(biquads + [bq], LEAD_SCREEN_GRID)
            tried.append(dict(mode=None, lead=_lead_corners(bq), screened=True,
                              peak_drop_rad_s_per_nm=drop(r)))
            if r is not None:
                screened.append((r.peak_drop_rad_s_per_nm, len(screened), bq))
        for _, _, bq in sorted(screened)[:LEAD_FINALISTS]:
            r = solve(biquads + [bq])
            tried.append(dict(mode=None, lead=_lead_corners(bq), peak_drop_rad_s_per_nm=drop(r),
                              integral_gain=None if r is None else r.integral_gain))
            if r is not None and (best is None or stiffer(r, best)):
                best, lead = r, bq
    if lead is not None:
        biquads.append(lead)
    report = dict(rule=("the smallest peak speed drop under a load-torque step keeping the margins "
                        f"on the measured loop (asked GM {request.targets.gain_margin_db:g} dB, PM "
                        f"{request.targets.phase_margin_deg:g} deg, Ms {request.targets.sensitivity_peak:g}; "
                        f"designed to GM {targets.gain_margin_db:g}, PM {targets.phase_margin_deg:g}, "
                        f"Ms {targets.sensitivity_peak:g}); per resonance none, a notch or a pole-shift "
                        "biquad, then with a fitted model (or its lag te) a phase lead, each kept if the PI solved "
                        f"with it drops {MIN_DROP_GAIN:.0%} less, or no more and integrates "
                        f"{MIN_STIFFNESS_GAIN:.0%} faster; the PI solved for the drive's forward slots"),
                  factors=factors, tried=tried,
                  lead=None if lead is None else _lead_corners(lead))
    return best, biquads, report


def design_from_frf(omega_rad_s: np.ndarray, h: np.ndarray, sigma_db: np.ndarray,
                    sample_time_s: float, torque_limit_nm: float, max_step_rad_s: float,
                    paper_mode: bool = False,
                    evaluate: Callable[[np.ndarray], np.ndarray] | None = None,
                    input_power: np.ndarray | None = None,
                    unreliable: np.ndarray | None = None,
                    stiff: StiffRequest | None = None,
                    reliability: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
                    place_forward: Callable[[list], list | None] | None = None
                    ) -> Design:
    """Filters, first-order model (eq. 10) and PI (eqs. 11-13) from an FRF.

    Paper mode: the biquads of eqs. 6-9 and the -3 dB rule. Default, with resonance pairs:
    :func:`model.rational_fit` (k, the rigid-body tp = Jtot/Bm and one two-mass factor per
    pair), then :func:`choose_filters`; if the fit fails, the band below the first dip and
    no filters (a warning says so).

    Parameters
    ----------
    omega_rad_s, h : arrays, shape (m,)
        The grid (rad/s, increasing from its lowest frequency) and the continuous-time FRF
        torque -> speed ((rad/s)/Nm).
    sigma_db : array, shape (m,)
        Uncertainty of 20 log10 |h| (:func:`resonance.magnitude_uncertainty_db`).
    evaluate : callable, optional
        The FRF at any frequencies (to refine dips and peaks between grid points); by default
        a linear interpolation of ``h``.
    paper_mode : bool
        True: eqs. 6-9 and the first-order model by the paper's -3 dB rule on the FRF itself,
        even with a resonance (the paper's elastic tp = 0.0196). False: as above; the -3 dB
        rule when there is no pair.
    input_power : array, shape (m,), optional
        The input auto-spectrum, to skip extrema in notches of the excitation
        (:func:`resonance.find_pairs`).
    unreliable : bool array, shape (m,), optional
        Grid points the model fits leave out (:func:`frf.input_notches`: a point on a spectral
        zero of the excitation sees only what the friction compensation left, up to 30 % off).
    stiff : StiffRequest, optional
        Not in paper mode: the PI and filters by :func:`stiff_design` instead of eq. 13 and
        :func:`choose_filters` (the eq. 13 design stays when no PI keeps the margins, with a
        warning).
    place_forward : callable, optional
        With ``stiff``: the filters as the drive's forward slots run them once placed, None when
        the slots cannot take them all (the drive profile's, :func:`stiff_design`); the design
        is made for those slots. None: at most :data:`FORWARD_SLOTS`, as designed.

    Raises
    ------
    IdentificationError
        No -3 dB crossing on the grid, or (paper mode) a biquad unstable at Ts.
    """
    w = np.asarray(omega_rad_s, float)
    h = np.asarray(h, complex)
    evaluate_given = evaluate
    if evaluate is None:
        def evaluate(x):
            return np.interp(x, w, h.real) + 1j * np.interp(x, w, h.imag)
    d = Design()
    last = w.size - 1
    for i_dip, i_peak in resonance.find_pairs(w, h, np.asarray(sigma_db, float),
                                               input_power=input_power,
                                               skip=None if paper_mode else unreliable):
        wa, ma = resonance.refine_extremum(evaluate, w[max(i_dip - 1, 0)], w[min(i_dip + 1, last)], "min")
        wr, mr = resonance.refine_extremum(evaluate, w[max(i_peak - 1, 0)], w[min(i_peak + 1, last)], "max")
        if wr < wa * (w[1] / w[0]):
            continue  # dip and peak closer than a grid step: a wiggle the grid cannot resolve
        d.pairs.append(resonance.Pair(wa, wr, ma, mr, 20 * math.log10(mr / ma)))
    d.k_raw, d.tp_raw, wp_raw = model.first_order_fit(w, h, skip=None if paper_mode else unreliable)
    unseen = None if paper_mode or d.pairs else _unseen_mode_fit(w, h, sigma_db, d.k_raw, d.tp_raw,
                                                                  sample_time_s, unreliable)
    if paper_mode or (not d.pairs and unseen is None):
        for p in d.pairs:
            d.biquads.extend(resonance.pair_biquads(p, sample_time_s))
        for bq in d.biquads:
            if not resonance.biquad_stable(bq):
                raise IdentificationError(f"the {bq.kind} biquad at {bq.omega_rad_s:.4g} rad/s is unstable at Ts")
        if d.biquads:
            d.k_filtered, d.tp_filtered, _ = model.first_order_fit(
                w, h * resonance.cascade_response(d.biquads, w, sample_time_s))
        else:
            d.k_filtered, d.tp_filtered = d.k_raw, d.tp_raw
        d.k, d.tp, d.omega_p = d.k_raw, d.tp_raw, wp_raw
        d.fitted_on = "FRF, -3 dB point"
        d.band_top_rad_s = 2.0 * wp_raw
        d.kp, d.ti = pi.pi_gains(d.tp, torque_limit_nm, max_step_rad_s)
        if stiff is not None and not paper_mode:
            lag = _rational_fit(w, h, sigma_db, [], d.k_raw, d.tp_raw, sample_time_s, unreliable)
            d.lag_fit = lag if lag is not None and _fits(lag) else None
            _apply_stiff(d, w, h, sample_time_s, evaluate_given, stiff, unreliable, reliability,
                         place_forward)
        return d
    top = min([p.omega_a for p in d.pairs] + [wp_raw]) / 8.0
    try:
        k_low, tp_low = d.k_raw, model.low_frequency_fit(w, h, top, skip=unreliable)[1]
    except IdentificationError:  # Re(1/H) = Bm lost in the noise: a nearly frictionless axis
        k_low, tp_low = d.k_raw, d.tp_raw  # (the analysis then tunes on the inertia)
    tp_start = tp_low if tp_low > 0 and math.isfinite(tp_low) else d.tp_raw
    fit = unseen or _rational_fit(w, h, sigma_db, d.pairs, k_low, tp_start, sample_time_s, unreliable)
    if (fit is None or not _fits(fit)) and len(d.pairs) < MAX_FITTED_MODES:
        # a mode no pair was found for (too shallow beside a pair, or damped): one more mode,
        # started at a few frequencies; kept when it fits well (a three-mass axis with one pair
        # found: k 4 % off from the band below the dip, within 0.1 % with two modes)
        added = None
        for wa in EXTRA_MODE_STARTS_RAD_S:
            if wa >= w[-1] or any(abs(math.log(wa / p.omega_a)) < 0.2 for p in d.pairs):
                continue
            extra = resonance.Pair(wa, EXTRA_MODE_PEAK_RATIO * wa, 1.0, 1.0, 0.0)
            trial = _rational_fit(w, h, sigma_db, d.pairs + [extra], k_low, tp_start, sample_time_s,
                                  unreliable)
            if trial is not None and _fits(trial, added_mode=True) and (
                    added is None or trial.rms_error < added.rms_error):
                added = trial
        if added is not None:
            fit = added
    if fit is not None and _fits(fit):
        d.fit = fit
        d.k, d.tp = fit.k, fit.tp
        d.fitted_on = (f"rational fit up to {fit.band_top_rad_s:.4g} rad/s: k/(tp s + 1)/(te s + 1) "
                       f"x one two-mass factor per pair; tp the rigid-body Jtot/Bm")
        d.band_top_rad_s = fit.band_top_rad_s
    else:
        why = "it cannot be fitted" if fit is None else f"RMS error {fit.rms_error:.2g}"
        d.warnings.append(f"the two-mass model does not fit the FRF ({why}): "
                          "first-order model from the band below the first dip, no filters")
        d.k, d.tp = k_low, tp_low
        d.fitted_on = f"FRF below {top:.4g} rad/s (rigid-body part, 1/H = (1 + j omega tp)/k)"
        d.band_top_rad_s = 2.0 * top
    d.omega_p = 1.0 / d.tp
    d.kp, d.ti = pi.pi_gains(d.tp, torque_limit_nm, max_step_rad_s)
    d.biquads = []
    if stiff is not None:
        _apply_stiff(d, w, h, sample_time_s, evaluate_given, stiff, unreliable, reliability,
                         place_forward)
    elif d.fit is not None:
        d.biquads, d.filter_choice = choose_filters(d.fit, d.kp, d.ti, torque_limit_nm,
                                                    sample_time_s, max_step_rad_s, w, h)
    if d.biquads:
        d.k_filtered, d.tp_filtered, _ = model.first_order_fit(
            w, h * resonance.cascade_response(d.biquads, w, sample_time_s))
    else:
        d.k_filtered, d.tp_filtered = d.k_raw, d.tp_raw
    return d


#: With the pairs found the rational fit fails: one more mode is tried, started at these
#: anti-resonances (rad/s, its resonance EXTRA_MODE_PEAK_RATIO higher), up to this many modes
EXTRA_MODE_STARTS_RAD_S = (30.0, 45.0, 60.0, 90.0, 120.0, 180.0, 240.0, 360.0, 480.0)
EXTRA_MODE_PEAK_RATIO = 1.6
MAX_FITTED_MODES = 3


#: Without a pair, a mode is fitted only when it halves the RMS error of the first-order model
UNSEEN_MODE_GAIN = 0.5


def _unseen_mode_fit(w, h, sigma_db, k0, tp0, sample_time_s, unreliable):
    """Without a dip/peak pair: a rational fit with one mode (started at
    :data:`EXTRA_MODE_STARTS_RAD_S`) when the first-order model with its lag,
    k/(tp s + 1)/(te s + 1), leaves a misfit that the mode cuts to :data:`UNSEEN_MODE_GAIN`
    and within :data:`MAX_FIT_ERROR`, else None (the -3 dB rule). A damped mode shows no
    dip but bends the magnitude before -3 dB: tp 10 % long from the -3 dB point. Every fit is
    over the whole grid, so their RMS errors compare (each start's own band, 2.5 x its peak,
    let a mode started at 30 rad/s win on a fit up to 120 rad/s alone: tp 4 % long, the lag te
    taken into it)."""
    base = _rational_fit(w, h, sigma_db, [], k0, tp0, sample_time_s, unreliable)
    if base is None:
        return None
    best = None
    for wa in EXTRA_MODE_STARTS_RAD_S:
        if wa >= w[-1]:
            continue
        pair = resonance.Pair(wa, EXTRA_MODE_PEAK_RATIO * wa, 1.0, 1.0, 0.0)
        trial = _rational_fit(w, h, sigma_db, [pair], k0, tp0, sample_time_s, unreliable, float(w[-1]))
        if trial is not None and trial.tp > 0 and (best is None or trial.rms_error < best.rms_error):
            best = trial
    if best is not None and _fits(best, added_mode=True) and best.rms_error <= UNSEEN_MODE_GAIN * base.rms_error:
        return best
    return None


def _rational_fit(w, h, sigma_db, pairs, k0, tp0, sample_time_s, unreliable, band_top_rad_s=None):
    """:func:`model.rational_fit`, None when the data cannot be fitted at all."""
    try:
        return model.rational_fit(w, h, sigma_db, pairs, k0, tp0, sample_time_s, skip=unreliable,
                                  band_top_rad_s=band_top_rad_s)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        return None  # spoiled data: the gates downstream judge the fallback


def _apply_stiff(d: Design, w, h, sample_time_s: float, evaluate, request: StiffRequest,
                 unreliable=None, reliability=None, place_forward=None) -> None:
    """PI and filters of :func:`stiff_design` into ``d`` (eq. 13 and no filters kept, with a
    warning, when no PI keeps the margins). The ``unreliable`` grid points are left out, and
    with ``reliability`` (see :func:`design_from_frf`) the spectral zeros above the grid; above
    the first unreliable point of the grid's top octave only the gain is judged."""
    if unreliable is not None:
        keep = ~np.asarray(unreliable, bool)
        w, h = np.asarray(w)[keep], np.asarray(h)[keep]
    wm, loop0 = measured_loop(w, h, sample_time_s, evaluate, d.fit or d.lag_fit, d.k, d.tp)
    margin_loop = gain_only = None
    trusted_to = None
    if reliability is not None:
        reliable, zero = (np.asarray(x, bool) for x in reliability(wm))
        keep = ~zero
        wm, loop0, reliable = wm[keep], loop0[keep], reliable[keep]
        doubtful = np.flatnonzero((wm >= ENVELOPE_FROM * w[-1]) & (wm <= w[-1]) & ~reliable)
        if doubtful.size:
            trusted_to = float(wm[doubtful[0]])
            gain_only = wm >= trusted_to
            margin_loop = upper_envelope(wm, loop0, trusted_to)
    kp_paper, ti_paper = d.kp, d.ti
    best, biquads, report = stiff_design(wm, loop0, d.fit, sample_time_s, kp_paper, ti_paper, request,
                                         margin_loop=margin_loop, gain_only=gain_only,
                                         paired_modes=len(d.pairs), place_forward=place_forward,
                                         try_lead=d.fit is not None or d.lag_fit is not None)
    report["frf_trusted_to_rad_s"] = trusted_to  # None: up to 0.98 Nyquist
    d.filter_choice = report
    if best is None:
        d.warnings.append("no PI keeps the asked margins on the measured loop: the paper's rule "
                          "(eq. 13) is used instead")
        return
    d.pi_rule, d.stiff, d.kp, d.ti, d.biquads = "stiff", best, best.kp, best.ti, biquads
