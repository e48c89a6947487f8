"""The speed set-point filter: up to two biquads on the velocity reference, designed with the PI.

A stiff PI (:func:`.pi.stiff_pi`) would meet the largest set-point step with Kp times the step,
several times the torque limit, and its zero at 1/Ti makes the step overshoot. The drive
filters the reference before the loop (like a drive's velocity command filter), two biquads in
direct form II transposed at Ts (0x2105, 0x2106 on the simulated drive):

- a lag: poles at the PI's discrete zero 1/(1 + Ts/Ti) (the reference then sees the loop as an
  I-P controller: no zero, no overshoot from it) and at exp(-Ts/tf), unit static gain; tf the
  shortest that keeps the predicted torque of the largest step within :data:`TORQUE_SHARE` of
  the limit and its overshoot within :data:`MAX_OVERSHOOT`;
- for a fitted two-mass model, a notch whose zeros sit on the least damped closed-loop pole
  pair of the load's mode (the loop's own ringing mode, from the fitted model, the PI, the
  filters and the delay), its poles at :data:`NOTCH_POLE_FACTOR` times that frequency with
  damping :data:`NOTCH_DAMPING` (a real double pole: its own transient is over within the step):
  the reference then does not excite that mode. Kept when it cuts the predicted residual
  ringing of the load (:func:`.response.residual_oscillation`) below :data:`NOTCH_RINGING_SHARE`
  of that without it.

Pure numerics on the fitted model; the prediction is :func:`.response.predict_step_on_model`
with ``setpoint_biquads``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal

from . import response
from .resonance import Biquad

#: the predicted peak torque of the largest step stays within this share of the torque limit
#: (the rest is the model's error and the friction's)
TORQUE_SHARE = 0.85
#: ... and its overshoot within this fraction of the step
MAX_OVERSHOOT = 0.02
#: the notch's poles: well damped, so a shifted mode leaves a smooth mismatch, and faster than
#: the mode, so their own transient is over soon
NOTCH_DAMPING = 1.0
NOTCH_POLE_FACTOR = 2.0
#: closed-loop pole pairs less damped than this are candidates for the notch
MAX_MODE_DAMPING = 0.3
#: the notch is kept when the load's predicted residual ringing falls below this fraction of that
#: without it (the forward filters' rule is design.FILTER_RINGING_SHARE, on another measure)
NOTCH_RINGING_SHARE = 0.8
#: the window the prediction and the ringing are measured on, s
WINDOW_S = 0.6
#: lag time constants searched, s
TF_SPAN_S = (1e-4, 1.0)


@dataclass
class SetpointDesign:
    """The set-point biquads (in the drive's order) and what the design predicted."""

    biquads: list
    lag_s: float  # tf of the lag, s (0: poles at the PI zero only)
    peak_torque_nm: float
    overshoot: float
    ringing_load_rad_s: float | None  # with the filter; None without a two-mass model
    ringing_load_without_notch_rad_s: float | None
    notch_mode: dict | None  # the closed-loop mode the notch sits on

    def to_dict(self) -> dict:
        return dict(biquads=[b.to_dict() for b in self.biquads], lag_s=self.lag_s,
                    peak_torque_nm=self.peak_torque_nm, overshoot=self.overshoot,
                    ringing_load_rad_s=self.ringing_load_rad_s,
                    ringing_load_without_notch_rad_s=self.ringing_load_without_notch_rad_s,
                    notch_mode=self.notch_mode, torque_share=TORQUE_SHARE,
                    max_overshoot=MAX_OVERSHOOT)

    @classmethod
    def from_dict(cls, d: dict) -> SetpointDesign:
        """Read ``to_dict``'s layout back (``torque_share`` and ``max_overshoot`` are this
        module's constants)."""
        from .resonance import Biquad

        return cls([Biquad.from_dict(b) for b in d["biquads"]], d["lag_s"], d["peak_torque_nm"],
                   d["overshoot"], d.get("ringing_load_rad_s"), d.get("ringing_load_without_notch_rad_s"),
                   d.get("notch_mode"))


def coefficients(biquads) -> list[tuple[float, float, float, float, float]]:
    """The discrete (b0, b1, b2, a1, a2) of biquads, as the loop and the drive take them."""
    return [(b.b0, b.b1, b.b2, b.a1, b.a2) for b in biquads]


def lag_biquad(ti_s: float, lag_s: float, sample_time_s: float) -> Biquad:
    """Unit-gain poles at the discrete PI's zero 1/(1 + Ts/Ti) and at exp(-Ts/tf) (tf = 0: at 0)."""
    p1 = 1.0 / (1.0 + sample_time_s / ti_s) if ti_s > 0 else 0.0
    p2 = math.exp(-sample_time_s / lag_s) if lag_s > 0 else 0.0
    b0 = (1.0 - p1) * (1.0 - p2)
    t1 = sample_time_s / -math.log(p1) if p1 > 0 else 0.0
    return Biquad("setpoint-lag", 1.0 / max(t1 + lag_s, sample_time_s), (0.0, 0.0, 1.0),
                  (t1 * lag_s, t1 + lag_s, 1.0), b0, 0.0, 0.0, -(p1 + p2), p1 * p2)


def notch_biquad(pole_z: complex, sample_time_s: float, damping: float | None = None,
                 factor: float | None = None) -> Biquad:
    """Zeros on the discrete pole pair ``pole_z`` (and its conjugate), poles at ``factor``
    (:data:`NOTCH_POLE_FACTOR`) times its frequency with ``damping`` (:data:`NOTCH_DAMPING`),
    unit static gain."""
    damping = NOTCH_DAMPING if damping is None else damping
    factor = NOTCH_POLE_FACTOR if factor is None else factor
    s = np.log(pole_z) / sample_time_s
    wn = abs(s)
    zeta_z = -s.real / wn
    wp = factor * wn
    r = math.exp(-damping * wp * sample_time_s)
    if damping < 1.0:
        c = math.cos(wp * math.sqrt(1.0 - damping ** 2) * sample_time_s)
    else:  # a real double pole (critically damped)
        c = 1.0
    a1, a2 = -2.0 * r * c, r * r
    c1, c2 = -2.0 * abs(pole_z) * math.cos(np.angle(pole_z)), abs(pole_z) ** 2
    g = (1.0 + a1 + a2) / (1.0 + c1 + c2)
    return Biquad("setpoint-notch", float(wn), (1.0, 2.0 * zeta_z * wn, wn * wn),
                  (1.0, 2.0 * damping * wp, wp * wp), g, g * c1, g * c2, a1, a2)


def closed_loop_modes(num_s, den_s, kp: float, ti_s: float, biquads: Sequence[Sequence[float]],
                      sample_time_s: float) -> list[tuple[complex, float, float]]:
    """The drive's loop closed on num/den (torque held, mean speed measured, one cycle of delay):
    its complex poles as ``(z, omega_rad_s, damping)``, upper half plane, least damped first."""
    plant = response.StateSpacePlant(num_s, den_s, sample_time_s)
    n = plant.n
    c = (plant.ad[n, :] - np.eye(n + 1)[n]) / sample_time_s
    d = plant.bd[n] / sample_time_s
    ng, dg = signal.ss2tf(plant.ad, plant.bd[:, None], c[None, :], np.array([[d]]))
    ng, dg = np.atleast_1d(ng[0]), np.atleast_1d(dg)
    # controller and filters in z^-1, as polynomials in z of the same degree
    nc = np.array([kp * (1.0 + sample_time_s / ti_s), -kp]) if ti_s > 0 else np.array([kp, 0.0])
    dc = np.array([1.0, -1.0]) if ti_s > 0 else np.array([1.0, 0.0])
    for b0, b1, b2, a1, a2 in biquads:
        nc = np.polymul(nc, [b0, b1, b2])
        dc = np.polymul(dc, [1.0, a1, a2])
    # 1 + z^-1 C B G = 0  ->  z dc dg + nc ng = 0 (all in descending powers of z)
    char = np.polyadd(np.polymul(np.polymul([1.0, 0.0], dc), dg), np.polymul(nc, ng))
    out = []
    for z in np.roots(char):
        if z.imag <= 1e-9 or abs(z) >= 1.0 or abs(z) < 1e-9:
            continue
        s = np.log(z) / sample_time_s
        wn = abs(s)
        out.append((complex(z), float(wn), float(-s.real / wn)))
    return sorted(out, key=lambda m: m[2])


def _predict(num_s, den_s, kp, ti_s, biquads, setpoint, torque_limit_nm, sample_time_s, step_rad_s,
             duration_s=WINDOW_S):
    return response.predict_step_on_model(num_s, den_s, kp, ti_s, biquads, torque_limit_nm,
                                          sample_time_s, step_rad_s, duration_s,
                                          setpoint_biquads=coefficients(setpoint))


def torque_bound_nm(torque_limit_nm: float, steady_torque_nm: float) -> float:
    """The peak torque the largest step may use: :data:`TORQUE_SHARE` of the limit, or, on an
    axis whose friction needs more than that to hold the step's speed, halfway from that torque
    to the limit."""
    share = TORQUE_SHARE * torque_limit_nm
    steady = abs(steady_torque_nm)
    return share if steady < share else min(torque_limit_nm, 0.5 * (steady + torque_limit_nm))


def _acceptable(pred, bound_nm: float) -> bool:
    return pred.peak_torque_nm <= bound_nm and pred.overshoot <= MAX_OVERSHOOT


def _shortest_lag(num_s, den_s, kp, ti_s, biquads, extra, torque_limit_nm, sample_time_s,
                  step_rad_s) -> tuple[float, list]:
    """The shortest tf (and the filters with it) whose predicted step is acceptable."""
    def filters(tf):
        return [lag_biquad(ti_s, tf, sample_time_s)] + list(extra)

    steady = step_rad_s / (num_s[-1] / den_s[-1]) if den_s[-1] and num_s[-1] else 0.0
    bound = torque_bound_nm(torque_limit_nm, steady)

    def ok(tf):
        return _acceptable(_predict(num_s, den_s, kp, ti_s, biquads, filters(tf), torque_limit_nm,
                                    sample_time_s, step_rad_s), bound)

    if ok(0.0):
        return 0.0, filters(0.0)
    lo, hi = math.log(TF_SPAN_S[0]), math.log(TF_SPAN_S[1])
    if not ok(math.exp(hi)):
        return math.exp(hi), filters(math.exp(hi))
    for _ in range(18):
        mid = 0.5 * (lo + hi)
        if ok(math.exp(mid)):
            hi = mid
        else:
            lo = mid
    return math.exp(hi), filters(math.exp(hi))


def design_setpoint_filter(num_s, den_s, kp: float, ti_s: float, biquads, torque_limit_nm: float,
                           sample_time_s: float, step_rad_s: float, fit=None,
                           max_biquads: int = 2) -> SetpointDesign:
    """The set-point filter for the loop (see the module docstring).

    ``num_s``/``den_s`` the plant model torque -> motor speed (the fitted model with its
    resonances, or k/(tp s + 1)); ``biquads`` the loop's filters (b0, b1, b2, a1, a2); ``fit``
    the :class:`.model.RationalFit` (its modes and the load's response), None for a rigid model.
    ``max_biquads``: the drive's set-point slots; with one, the lag alone (no mode notch).
    """
    coef = [tuple(map(float, b)) for b in biquads]
    tf, chosen = _shortest_lag(num_s, den_s, kp, ti_s, coef, [], torque_limit_nm, sample_time_s,
                               step_rad_s)
    ring_without = ring_with = None
    mode_info = None
    if fit is not None and fit.modes and max_biquads >= 2:
        # the ringing band as the feedback filters' choice measures it; the modes a bit wider
        ring_lo = 0.7 * min(m.omega_zero for m in fit.modes)
        ring_hi = min(1.5 * max(m.omega_pole for m in fit.modes), 0.9 * math.pi / sample_time_s)
        lo, hi = 0.5 * ring_lo / 0.7, min(2.0 * ring_hi / 1.5, 0.9 * math.pi / sample_time_s)

        def load_ringing(filters):
            pred = _predict(num_s, den_s, kp, ti_s, coef, filters, torque_limit_nm, sample_time_s,
                            step_rad_s)
            worst = 0.0
            for j in range(len(fit.modes)):
                plant = response.StateSpacePlant(*fit.load_polynomials(j), sample_time_s)
                worst = max(worst, response.residual_oscillation(
                    pred.time_s, plant.run(pred.torque_nm), 0.06, ring_lo, ring_hi, n_tau=30))
            return worst

        ring_without = ring_with = load_ringing(chosen)
        for z, wn, zeta in closed_loop_modes(num_s, den_s, kp, ti_s, coef, sample_time_s):
            if zeta >= MAX_MODE_DAMPING or not lo <= wn <= hi:
                continue
            notch = notch_biquad(z, sample_time_s)
            tf_n, trial = _shortest_lag(num_s, den_s, kp, ti_s, coef, [notch], torque_limit_nm,
                                        sample_time_s, step_rad_s)
            r = load_ringing(trial)
            if r < ring_with and r < NOTCH_RINGING_SHARE * ring_without:
                ring_with, tf, chosen = r, tf_n, trial
                mode_info = dict(omega_rad_s=wn, damping=zeta)
    final = _predict(num_s, den_s, kp, ti_s, coef, chosen, torque_limit_nm, sample_time_s, step_rad_s)
    return SetpointDesign(chosen, tf, final.peak_torque_nm, final.overshoot, ring_with,
                          ring_without, mode_info)
