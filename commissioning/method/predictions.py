"""What the designed loop is predicted to do on the model: the largest step (and the step request
it allows within the travel) and the load-torque disturbance the verification runs.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import design, request, response, setpoint
from .limits import Limits, TuningOptions
from .sections import Friction, Model, PiGains, StepRequestRecord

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


def lagged_polynomials(k: float, tp_s: float, lag_fit) -> tuple[list, np.ndarray]:
    """``(num, den)`` of the model k/(tp s + 1) with the lag te of ``lag_fit`` (the stiff
    design's k/(tp s + 1)/(te s + 1), :attr:`.design.Design.lag_fit`): the loop above the
    crossover that its phase lead works on, the model's own k and tp kept."""
    return [float(k)], np.polymul([float(tp_s), 1.0], [float(lag_fit.te), 1.0])


def predict_step(model: Model, gains: PiGains, biquads: list, ts: float, limits: Limits,
                 options: TuningOptions, spd: setpoint.SetpointDesign | None = None,
                 fr: Friction | None = None, lag_fit=None) -> response.StepPrediction:
    """The closed-loop step of the drive's discrete loop on the model (the rational fit with
    its resonances and the filters when there is one; else ``lag_fit``, the stiff design's
    k/(tp s + 1)/(te s + 1) behind its phase lead, :attr:`.design.Design.lag_fit`), through the
    set-point filter if any.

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
    if model.rational_fit is not None or lag_fit is not None:
        num, den = (model.rational_fit.polynomials() if model.rational_fit is not None
                    else lagged_polynomials(model.k, model.tp, lag_fit))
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
    if d.fit is not None or d.lag_fit is not None:  # the lag fit: the stiff design's, its lead in the loop
        plant = response.StateSpacePlant(*(d.fit.polynomials() if d.fit is not None
                                            else lagged_polynomials(k, tp, d.lag_fit)), ts)
        plant_step = plant.step
    else:
        first = response.FirstOrderPlant(k, tp, ts)
        inverse = response.InverseBiquads(coef)
        plant_step = (lambda tau: first.step(inverse.step(tau))) if coef else first.step
    after = max(0.2, window_s)
    return response.predict_disturbance(plant_step, loop, speed, -magnitude, window_s, after)
