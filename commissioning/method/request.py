"""The largest set-point step: what the axis can make, the default, and refusing the impossible.

Eq. 13 sizes Kp = tau_bar / step so that the largest step does not saturate at its start; it
says nothing of the end. There the torque must hold the new speed against the friction:
step / k + Kf + |L| <= tau_bar, so no step above

    step_torque = k (tau_bar - Kf - |L|)          (rad/s; k in (rad/s)/Nm, torques in Nm)

can be made within the torque limit (with k a lower bound on an axis tuned on its inertia,
so is this). The verification step holds the set-point for the predicted window, so it needs
about step x window of travel (:func:`step_travel_rad`), and the travel limit bounds it too.

When the operator gives no step (``Limits.max_step_rad_s`` None) the default is what the
axis can do: the least of 2/3 of the speed limit (Table 1's 200 of 300 rad/s),
:data:`TORQUE_FRACTION` of step_torque and the step whose travel stays within
:data:`TRAVEL_FRACTION` of the travel limit. A step given beyond step_torque, or one whose
travel exceeds the travel limit, is refused before anything is written, with the figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import IdentificationError

#: Fraction of the speed limit used as the largest step when none is given (Table 1).
SPEED_FRACTION = 2.0 / 3.0
#: Fraction of the torque-limited step the default uses (the rest for the PI's transient).
TORQUE_FRACTION = 0.8
#: Fraction of the travel limit the default step's verification may use.
TRAVEL_FRACTION = 0.8
#: The predicted step lasts at least this, s, and at most ten Ti or this many closed-loop
#: time constants Jtot / Kp (Ti = tp cancels the pole: the loop is Kp / (Jtot s)).
MIN_WINDOW_S = 0.2
CLOSED_LOOP_CONSTANTS = 30.0


def torque_limited_step(k: float, torque_nm: float, kf_nm: float, load_nm: float) -> float:
    """k (tau_bar - Kf - |L|), rad/s: the largest speed the torque can hold (<= 0: none)."""
    return k * (torque_nm - kf_nm - abs(load_nm))


def window_s(ti_s: float, jtot_kg_m2: float, kp: float) -> float:
    """Duration of the predicted (and verified) step, s."""
    return max(MIN_WINDOW_S, min(10.0 * ti_s, CLOSED_LOOP_CONSTANTS * jtot_kg_m2 / kp))


def step_travel_rad(step_rad_s: float, ti_s: float, jtot_kg_m2: float, torque_nm: float) -> float:
    """Travel a step needs, rad: the step held over its window (Kp = tau_bar / step)."""
    return abs(step_rad_s) * window_s(ti_s, jtot_kg_m2, torque_nm / abs(step_rad_s))


@dataclass(frozen=True)
class StepRequest:
    """The step used, and what bounds it (rad/s, rad); ``given`` False: the default."""

    step_rad_s: float
    given: bool
    speed_bound_rad_s: float
    torque_bound_rad_s: float
    travel_bound_rad_s: float
    rule: str

    def to_dict(self) -> dict:
        return dict(step_rad_s=self.step_rad_s, given=self.given,
                    speed_bound_rad_s=self.speed_bound_rad_s,
                    torque_bound_rad_s=self.torque_bound_rad_s,
                    travel_bound_rad_s=self.travel_bound_rad_s, rule=self.rule)


def _travel_bound(ti_s: float, jtot_kg_m2: float, torque_nm: float, travel_rad: float,
                  speed_rad_s: float) -> float:
    """Largest step whose :func:`step_travel_rad` is at most ``travel_rad`` (bisection: the
    travel grows with the step), rad/s, at most ``speed_rad_s``."""
    if step_travel_rad(speed_rad_s, ti_s, jtot_kg_m2, torque_nm) <= travel_rad:
        return speed_rad_s
    lo, hi = 0.0, speed_rad_s
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mid > 0 and step_travel_rad(mid, ti_s, jtot_kg_m2, torque_nm) <= travel_rad:
            lo = mid
        else:
            hi = mid
    return lo


def resolve_step(given_rad_s: float | None, k: float, tp_s: float, kf_nm: float, load_nm: float,
                 torque_nm: float, speed_rad_s: float, position_rad: float) -> StepRequest:
    """The step to design for (see the module docstring); IdentificationError for one the axis
    cannot make, naming the figures. ``tp_s`` is Ti (eq. 12), Jtot = tp / k."""
    jtot = tp_s / k
    torque_bound = torque_limited_step(k, torque_nm, kf_nm, load_nm)
    if not torque_bound > 0:
        raise IdentificationError(
            f"the friction ({kf_nm:.4g} Nm) and the load ({load_nm:+.4g} Nm) take the whole "
            f"{torque_nm:g} Nm torque limit: the axis can hold no speed")
    if given_rad_s is not None:
        if given_rad_s > torque_bound:
            fit = min(TORQUE_FRACTION * torque_bound,
                      _travel_bound(tp_s, jtot, torque_nm, TRAVEL_FRACTION * position_rad, speed_rad_s))
            raise IdentificationError(
                f"a {given_rad_s:g} rad/s step is beyond what the axis can make: within the "
                f"{torque_nm:g} Nm torque limit it holds at most {torque_bound:.4g} rad/s "
                f"(k {k:.4g} rad/s/Nm, friction {kf_nm:.3g} Nm, load {load_nm:+.3g} Nm); give "
                f"--max-step {fit:.3g} or less (its verification travels about "
                f"{step_travel_rad(fit, tp_s, jtot, torque_nm):.3g} rad of the {position_rad:g} rad "
                "travel limit)")
        return StepRequest(float(given_rad_s), True, speed_rad_s, torque_bound,
                           _travel_bound(tp_s, jtot, torque_nm, position_rad, speed_rad_s),
                           "given by the operator")
    speed_bound = SPEED_FRACTION * speed_rad_s
    travel_bound = _travel_bound(tp_s, jtot, torque_nm, TRAVEL_FRACTION * position_rad, speed_rad_s)
    step = min(speed_bound, TORQUE_FRACTION * torque_bound, travel_bound)
    if not step > 0 or not math.isfinite(step):
        raise IdentificationError(f"no step fits the limits (travel {position_rad:g} rad)")
    rule = (f"the least of {SPEED_FRACTION:.3g} x the speed limit, {TORQUE_FRACTION:g} x the "
            f"torque-limited step and the step whose verification travels "
            f"{TRAVEL_FRACTION:g} x the travel limit")
    return StepRequest(float(step), False, speed_bound, torque_bound, travel_bound, rule)


def check_travel(request: StepRequest, travel_rad: float, window_s_: float, k: float, tp_s: float,
                 torque_nm: float, speed_rad_s: float, position_rad: float) -> None:
    """IdentificationError when the predicted step travels beyond the travel limit, naming the
    travel and the step that would fit."""
    if travel_rad <= position_rad:
        return
    fit = _travel_bound(tp_s, tp_s / k, torque_nm, TRAVEL_FRACTION * position_rad, speed_rad_s)
    # the window may be longer than the estimate's (a set-point filter's lag): scale by what
    # the prediction travelled
    fit = min(fit, request.step_rad_s * TRAVEL_FRACTION * position_rad / travel_rad)
    raise IdentificationError(
        f"a {request.step_rad_s:.4g} rad/s step needs {travel_rad:.4g} rad of travel (held "
        f"{window_s_:.3g} s for the verification), beyond the {position_rad:g} rad travel limit; "
        f"give --max-step {fit:.3g} or less")
