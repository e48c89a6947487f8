"""(iv) The identified model: its kind, its estimate from the design, the resonances on its fit,
and the checks (the replay, the FRF's reliable points) that refuse one the data do not support.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import IdentificationError
from . import design, excitation, frf, resonance, validation
from .limits import TuningOptions
from .measurements import FrfMeasurement, Segments
from .sections import Friction, Model, Resonance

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


#: The phase the measured FRF's low band is trusted to, rad, whatever its coherence: friction
#: compensation and noise leave about this much (0.4-0.7 of it on random three-mass axes with
#: tp 5-6 ms, k right within 0.3 %). tp is checked against the reliable points only where the
#: rigid-body lag turns the phase of their band enough that this is at most half the allowed
#: deviation (omega_top tp >= 0.1 with the defaults)
PHASE_FLOOR_RAD = 0.005


def _check_model(w: np.ndarray, h: np.ndarray, est: frf.FrequencyResponse, sigma_db: np.ndarray,
                 d: design.Design, options: TuningOptions) -> list[str]:
    """Refuse (IdentificationError) a first-order model the FRF does not support; return the
    caveats of what the check could not judge (tp, when the band does not resolve it).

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
    tp is judged only where the band resolves it (:data:`PHASE_FLOOR_RAD`): below an eighth of a
    dip at 70 rad/s a 5 ms tp turns the phase by 2.6 deg, and a few tenths of a degree of
    compensation residue put the reference 16 % off a fit within 3 % of the truth; there k alone
    is checked and the result says tp (and Jtot = tp/k) is not.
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
    # paper mode with a resonance: tp is the -3 dB point of the raw FRF by definition (the
    # paper's elastic 0.0196 s, 13 % above the rigid-body part): only k is compared
    rigid_body_tp = not (options.paper_mode and d.pairs)
    caveats = []
    lag_rad = top * ref.tp  # the rigid-body lag's phase at the band's top
    if rigid_body_tp and not options.paper_mode and PHASE_FLOOR_RAD / lag_rad > 0.5 * options.max_fit_deviation:
        rigid_body_tp = False
        caveats.append(
            f"tp not checked against the reliable FRF points: up to {top:.4g} rad/s (below the first "
            f"anti-resonance) the rigid-body lag turns the phase by {math.degrees(lag_rad):.2g} deg only, "
            f"too little to check tp {d.tp:.4g} s from the fit: tp and Jtot may be off")
    unc = max(ref.sigma_k / ref.k, ref.sigma_tp / ref.tp if rigid_body_tp else 0.0)
    if not unc <= options.max_fit_uncertainty:
        raise IdentificationError(
            f"the FRF up to {top:.4g} rad/s is too uncertain (coherence, noise): k +-{ref.sigma_k / ref.k:.1%}, "
            f"tp +-{ref.sigma_tp / ref.tp:.1%} (1 sigma), above {options.max_fit_uncertainty:.0%}: "
            "the data do not give a trustworthy model")
    dev = max(abs(d.k / ref.k - 1.0), abs(d.tp / ref.tp - 1.0) if rigid_body_tp else 0.0)
    if not dev <= options.max_fit_deviation:
        raise IdentificationError(
            f"the model (k {d.k:.4g} rad/s/Nm, tp {d.tp:.4g} s) disagrees with the reliable FRF "
            f"points up to {top:.4g} rad/s (k {ref.k:.4g}, tp {ref.tp:.4g}) by {dev:.0%}, above "
            f"{options.max_fit_deviation:.0%}: the data do not give a trustworthy model")
    return caveats


def _check_inertia(inertia: frf.InertiaReference, options: TuningOptions) -> None:
    """Refuse an inertia the FRF does not determine (``max_fit_uncertainty``, 1 sigma)."""
    unc = inertia.sigma_jtot / inertia.jtot
    if not unc <= options.max_fit_uncertainty:
        raise IdentificationError(
            f"the inertia from the FRF up to {inertia.omega_top_rad_s:.4g} rad/s is too uncertain "
            f"(coherence, noise): Jtot {inertia.jtot:.4g} kg m^2 +-{unc:.1%} (1 sigma), above "
            f"{options.max_fit_uncertainty:.0%}: the data do not give a trustworthy model")


#: A dip or peak is looked for on the fitted model within this many grid steps of the FRF's own
EXTREMUM_SEARCH_STEPS = 3


def _fit_extremum(response, omega_lo: float, omega_hi: float, kind: str, first: bool = False,
                  n: int = 601) -> float | None:
    """An extremum of the fitted model's magnitude between two frequencies, rad/s, located exactly
    (bounded search in log omega around the best of a fine grid): the deepest dip
    (``kind="min"``), or the highest peak, or with ``first`` the first local maximum above
    ``omega_lo``; None when the magnitude has none inside the interval."""
    from scipy import optimize

    x = np.geomspace(omega_lo, omega_hi, n)
    sgn = 1.0 if kind == "min" else -1.0
    a = sgn * np.log(np.abs(response(x)))
    inner = np.flatnonzero((a[1:-1] <= a[:-2]) & (a[1:-1] <= a[2:])) + 1
    if inner.size == 0:
        return None
    j = int(inner[0]) if first else int(inner[np.argmin(a[inner])])
    r = optimize.minimize_scalar(lambda lw: sgn * math.log(abs(response(np.array([math.exp(lw)]))[0])),
                                 bounds=(math.log(x[j - 1]), math.log(x[j + 1])), method="bounded",
                                 options=dict(xatol=1e-9))
    return float(math.exp(r.x))


def extrema_on_fit(pairs: list, fit, omega_rad_s: np.ndarray, evaluate) -> list:
    """The pairs' dips and peaks located on the fitted model (:class:`.model.RationalFit`): the
    dip within :data:`EXTREMUM_SEARCH_STEPS` grid steps of the FRF's own, the peak the fit's
    first maximum above it (before the next pair's dip, within the fit's band); their magnitudes
    read on the FRF there (``evaluate``, continuous).

    A damped mode's extremum is flat: a few hundredths of a dB of noise moved the FRF's own
    by 4 % (a dip at 57.95 rad/s read at 60.3); the fit rests on every point of the band. A peak
    of a heavily damped mode is flatter still (0.15 dB from 370 to 476 rad/s on a random
    two-mass axis): within a few grid steps of the FRF's highest point it was read 22 % low."""
    w = np.asarray(omega_rad_s, float)
    r = (w[1] / w[0]) ** EXTREMUM_SEARCH_STEPS
    top = min(float(w[-1]), float(fit.band_top_rad_s))
    out = []
    for i, p in enumerate(pairs):
        wa = _fit_extremum(fit.response, p.omega_a / r, p.omega_a * r, "min")
        hi = min([top] + [q.omega_a for q in pairs[i + 1:] if q.omega_a > p.omega_a])
        wr = None if wa is None or not hi > wa * 1.001 else _fit_extremum(fit.response, wa * 1.001, hi, "max", first=True)
        if wa is None or wr is None:  # no extremum of the fit there: the old windows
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
                           estimate: Model, inertia: frf.InertiaReference, options: TuningOptions,
                           warnings: list[str] | None = None) -> Model:
    """(iv) The model, checked in the time domain (replay) and against the FRF's reliable points
    (IdentificationError when the data do not support it); what the checks could not judge is
    added to ``warnings``."""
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
        caveats = _check_model(w, m.continuous, est, m.sigma_db, d, options)
        if warnings is not None:
            warnings.extend(caveats)
        jtot, fitted_on = tp / k, d.fitted_on
    return dataclasses.replace(estimate, jtot_kg_m2=jtot, fitted_on=fitted_on, k_filtered=d.k_filtered,
                               tp_filtered=d.tp_filtered, replay_error=replay)
