"""(iii)-(iv) The loop designed on the measured FRF: resonances, filters, the model's kind, the PI,
its margins, and the set-point filter.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from ..errors import IdentificationError
from . import design, frf, margins, pi, request, resonance, setpoint
from .limits import Limits, TuningOptions
from .measurements import FrfMeasurement
from .model_checks import (
    MODEL_FIRST_ORDER,
    MODEL_INERTIA,
    TP_MEASURABLE_FRACTION,
    extrema_on_fit,
)
from .predictions import lagged_polynomials
from .sections import Excitation, Friction, Model, Noise, PiGains


def _inertia_band_top(w: np.ndarray, d: design.Design, tp_measurable_s: float) -> float:
    """Upper end of the band the inertia is read from, rad/s: a tenth of the first
    anti-resonance (a two-mass axis shows Jtot below it, Jm above; 1 % off at a tenth), and
    at most 20 / tp_measurable (29 rad/s on Table 1's limits: a shallow resonance no pair was
    found for lies above it; with the whole grid a small load's dip at 141 rad/s cost 11 %)."""
    return min([float(w[-1]) / 4.0, 20.0 / tp_measurable_s] + [p.omega_a / 10.0 for p in d.pairs])


def design_loop(m: FrfMeasurement, ts: float, limits: Limits, plan: Excitation, noise: Noise, fr: Friction,
                options: TuningOptions, warnings: list[str],
                place_forward: Callable[[list], list | None] | None = None
                ) -> tuple[design.Design, str, frf.InertiaReference, Limits]:
    """(iii)-(iv) Resonances, filters, the first-order model and the PI (eq. 13, or the stiff PI
    on the measured loop) from the FRF, for the operator's step or (not given) the one the axis
    can make; the model's kind (first-order, or the inertia alone), the inertia reference and the
    limits with the step designed for. ``place_forward``: the drive's forward slots, for the stiff
    PI to be designed for the filters they run (:func:`.design.design_from_frf`)."""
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
                                   stiff=stiff, reliability=reliability, place_forward=place_forward)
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
    elif d.lag_fit is not None:  # the stiff design's lag te, which its phase lead works on
        num, den = lagged_polynomials(model.k, model.tp, d.lag_fit)
    else:
        num, den = [model.k], [model.tp, 1.0]
    coef = [(bq.b0, bq.b1, bq.b2, bq.a1, bq.a2) for bq in d.biquads]
    return setpoint.design_setpoint_filter(num, den, gains.kp, gains.ti, coef, limits.torque_nm, ts,
                                           limits.max_step_rad_s, d.fit, max_biquads=max_biquads)
