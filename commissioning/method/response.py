"""The drive's discrete velocity loop (docs/drive-interface.md) and its predicted step response.

:class:`DriveLoop` is the loop exactly as the drive runs it each cycle: backward-Euler PI,
four biquads in direct form II transposed, clip to +-Tmax, anti-windup (undo this cycle's
integral increment when the output was clipped and sign(e) == sign(y)). The torque computed
from the speed measured at the end of a cycle is applied during the next cycle.

:func:`predict_step` closes that loop on the identified model: the fitted first-order P(s),
discretised exactly for a torque held over the cycle and a speed measured as the mean over the
cycle (what the drive measures). With biquads the plant is taken as P/B (``fit_on_compensated``):
the filters are designed to cancel the pair, so the loop the PI sees is P, as eq. 12 assumes;
the clip and the anti-windup stay in. The prediction is thus the designer's intent at the
drive's sampling, not a model of the resonance (the margins, from the measured FRF, are).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np


class DriveLoop:
    """One axis's velocity controller as the drive runs it (stateful, one call per cycle).

    Parameters
    ----------
    kp : float
        Nm/(rad/s).
    ti_s : float
        s; 0 disables the integral.
    biquads : sequence of (b0, b1, b2, a1, a2)
        At most four, applied in order.
    torque_limit_nm : float
        Tmax.
    sample_time_s : float
    setpoint_biquads : sequence of (b0, b1, b2, a1, a2)
        At most two, applied in order on the speed set-point before the loop
        (:mod:`.setpoint`).
    """

    def __init__(self, kp: float, ti_s: float, biquads: Sequence[Sequence[float]],
                 torque_limit_nm: float, sample_time_s: float,
                 setpoint_biquads: Sequence[Sequence[float]] = ()):
        self.kp, self.ti, self.tmax, self.ts = float(kp), float(ti_s), float(torque_limit_nm), float(sample_time_s)
        self.coef = [tuple(float(c) for c in bq) for bq in biquads]
        if len(self.coef) > 4:
            raise ValueError("the drive has four biquads")
        self.setpoint_coef = [tuple(float(c) for c in bq) for bq in setpoint_biquads]
        if len(self.setpoint_coef) > 2:
            raise ValueError("the drive has two set-point biquads")
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.state = [[0.0, 0.0] for _ in self.coef]
        self.setpoint_state = [[0.0, 0.0] for _ in self.setpoint_coef]

    @staticmethod
    def _cascade(coef, states, x: float) -> float:
        for (b0, b1, b2, a1, a2), s in zip(coef, states):
            y = b0 * x + s[0]
            s[0] = b1 * x - a1 * y + s[1]
            s[1] = b2 * x - a2 * y
            x = y
        return x

    def step(self, w_ref: float, w_meas: float, offset_nm: float = 0.0) -> float:
        """Torque for the next cycle, Nm (``offset_nm``: the torque offset of CSV, added to the
        filters' output before the clip)."""
        w_ref = self._cascade(self.setpoint_coef, self.setpoint_state, w_ref)
        e = w_ref - w_meas
        inc = self.kp * self.ts / self.ti * e if self.ti else 0.0
        self.integral += inc
        x = self._cascade(self.coef, self.state, self.kp * e + self.integral) + offset_nm
        tau = min(self.tmax, max(-self.tmax, x))
        if tau != x and math.copysign(1.0, e) == math.copysign(1.0, x):
            self.integral -= inc
        return tau


class FirstOrderPlant:
    """k/(tp s + 1) with the torque held over a cycle; output the mean speed over the cycle."""

    def __init__(self, k: float, tp_s: float, sample_time_s: float):
        self.k, self.tp, self.ts = k, tp_s, sample_time_s
        self.a = math.exp(-sample_time_s / tp_s)
        self.x = 0.0

    def step(self, tau: float) -> float:
        x0, xf = self.x, self.k * tau
        self.x = xf + (x0 - xf) * self.a
        return xf + (x0 - xf) * (self.tp / self.ts) * (1.0 - self.a)


class StateSpacePlant:
    """A strictly proper continuous transfer function num/den (descending powers of s), torque
    Nm -> speed rad/s, with the torque held over each cycle (exact zero-order-hold
    discretisation); the output is the mean speed over the cycle, as the drive measures it
    (the angle's change over the cycle divided by Ts)."""

    #: The discretisations made so far, by (num, den, Ts): a design predicts many steps on one
    #: model (the set-point filter's search: 40-odd), each a matrix exponential. Read-only.
    _made: ClassVar[dict[tuple, tuple[np.ndarray, np.ndarray, int]]] = {}
    _MADE_MAX = 64

    def __init__(self, num_s: Sequence[float], den_s: Sequence[float], sample_time_s: float):
        key = (tuple(np.asarray(num_s, float).ravel()), tuple(np.asarray(den_s, float).ravel()),
               float(sample_time_s))
        made = StateSpacePlant._made.get(key)
        if made is None:
            made = self._discretise(num_s, den_s, sample_time_s)
            if len(StateSpacePlant._made) >= self._MADE_MAX:
                StateSpacePlant._made.clear()
            StateSpacePlant._made[key] = made
        self.ad, self.bd, self.n = made
        self.ts = float(sample_time_s)
        self.x = np.zeros(self.n + 1)

    @staticmethod
    def _discretise(num_s, den_s, sample_time_s: float) -> tuple[np.ndarray, np.ndarray, int]:
        from scipy import signal

        a, b, c, _ = signal.tf2ss(num_s, den_s)
        n = a.shape[0]
        # the angle as one more state: its change over a cycle is the integral of the speed
        aa = np.zeros((n + 1, n + 1))
        aa[:n, :n] = a
        aa[n, :n] = c[0]
        ba = np.concatenate([b[:, 0], [0.0]])
        ad, bd, _, _, _ = signal.cont2discrete((aa, ba[:, None], np.eye(n + 1), np.zeros((n + 1, 1))),
                                               sample_time_s, "zoh")
        bd = bd[:, 0].copy()
        ad.flags.writeable = bd.flags.writeable = False
        return ad, bd, n

    def step(self, tau: float) -> float:
        angle0 = self.x[self.n]
        self.x = self.ad @ self.x + self.bd * tau
        return float((self.x[self.n] - angle0) / self.ts)

    def run(self, torque_nm: Sequence[float]) -> np.ndarray:
        """The speeds for a whole torque sequence, from rest."""
        self.x = np.zeros(self.n + 1)
        return np.array([self.step(float(t)) for t in torque_nm])


class InverseBiquads:
    """1/B(z) of biquads (b0, b1, b2, a1, a2) in series, direct form II transposed."""

    def __init__(self, biquads: Sequence[Sequence[float]]):
        self.coef = []
        for b0, b1, b2, a1, a2 in biquads:
            self.coef.append((1.0 / b0, a1 / b0, a2 / b0, b1 / b0, b2 / b0))
        self.state = [[0.0, 0.0] for _ in self.coef]

    def step(self, x: float) -> float:
        return DriveLoop._cascade(self.coef, self.state, x)


class CoulombFriction:
    """A plant step with the identified friction in front: the torque the plant sees is
    tau - load - Kf sgn(speed) while it moves; at rest it stays at rest (input 0) while
    |tau - load| <= Kf (eq. 14's stiction = Coulomb friction, and a constant load torque), Nm.

    The speed the sign is taken from is the last one measured (the cycle-mean speed), so a
    reversal is seen one cycle late, as the friction acts on the true axis within the cycle.
    """

    def __init__(self, plant_step: Callable[[float], float], kf_nm: float, load_nm: float):
        self.plant_step, self.kf, self.load = plant_step, abs(float(kf_nm)), float(load_nm)
        self.v = 0.0

    def step(self, tau: float) -> float:
        drive = tau - self.load
        if self.v == 0.0 and abs(drive) <= self.kf:
            u = 0.0
        else:
            u = drive - self.kf * math.copysign(1.0, self.v if self.v != 0.0 else drive)
        v = self.plant_step(u)
        if self.v != 0.0 and v * self.v < 0.0 and abs(drive) <= self.kf:
            v = 0.0  # the friction brought it to rest within the cycle
        self.v = v
        return v


def closed_loop_step(loop: DriveLoop, plant_step: Callable[[float], float], step_rad_s: float,
                     n_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the loop against ``plant_step(torque) -> measured speed`` from rest.

    Returns ``(time_s, velocity_rad_s, torque_nm)``, sample k being the end of cycle k+1 (the
    first torque acts during the first cycle, computed from a zero speed).
    """
    v = 0.0
    t = np.arange(1, n_samples + 1) * loop.ts
    vel = np.empty(n_samples)
    tor = np.empty(n_samples)
    for k in range(n_samples):
        tau = loop.step(step_rad_s, v)
        v = plant_step(tau)
        vel[k], tor[k] = v, tau
    return t, vel, tor


@dataclass
class StepPrediction:
    step_rad_s: float
    time_s: np.ndarray
    velocity_rad_s: np.ndarray
    torque_nm: np.ndarray
    time_constant_s: float
    overshoot: float
    peak_torque_nm: float

    def to_dict(self) -> dict:
        return dict(step_rad_s=self.step_rad_s, time_s=self.time_s.tolist(),
                    velocity_rad_s=self.velocity_rad_s.tolist(), torque_nm=self.torque_nm.tolist(),
                    time_constant_s=self.time_constant_s, overshoot=self.overshoot,
                    peak_torque_nm=self.peak_torque_nm)

    @classmethod
    def from_dict(cls, d: dict) -> StepPrediction:
        """Read ``to_dict``'s layout back (a figure written as null: NaN)."""
        def num(x):
            return math.nan if x is None else float(x)
        return cls(float(d["step_rad_s"]), np.asarray(d["time_s"], float),
                   np.asarray(d["velocity_rad_s"], float), np.asarray(d["torque_nm"], float),
                   num(d.get("time_constant_s")), num(d.get("overshoot")), num(d.get("peak_torque_nm")))


#: The level that defines a step response's time constant: 1 - 1/e = 63.2 % of the step.
RISE_FRACTION = 1.0 - math.exp(-1.0)


def rise_time_constant_s(time_s: np.ndarray, normalised: np.ndarray) -> float:
    """The time constant of a step response: the first time ``normalised`` (the speed over the
    step, 1 = reached) reaches :data:`RISE_FRACTION`, linearly interpolated between the samples
    around it (the first sample's own time when it already has); NaN when it never does."""
    t = np.asarray(time_s, float)
    y = np.asarray(normalised, float)
    reached = np.flatnonzero(y >= RISE_FRACTION)
    if reached.size == 0:
        return math.nan
    k = int(reached[0])
    if k == 0:
        return float(t[0])
    y0, y1 = y[k - 1], y[k]
    frac = (RISE_FRACTION - y0) / (y1 - y0) if y1 != y0 else 0.0
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def step_metrics(t: np.ndarray, v: np.ndarray, step: float) -> tuple[float, float]:
    """``(time_constant_s, overshoot)`` of a response from rest: the speeds ``v`` at ``t``
    (from the end of the first cycle on; the response is taken at rest at t = 0, the start of
    the first cycle), :func:`rise_time_constant_s`, and (max - step)/step (0 when below)."""
    y = np.concatenate([[0.0], np.asarray(v, float) * math.copysign(1.0, step) / abs(step)])
    tt = np.concatenate([[0.0], np.asarray(t, float)])
    return rise_time_constant_s(tt, y), max(0.0, float(np.max(y)) - 1.0)


def predict_step(k: float, tp_s: float, kp: float, ti_s: float, biquads: Sequence[Sequence[float]],
                 torque_limit_nm: float, sample_time_s: float, step_rad_s: float,
                 fit_on_compensated: bool = True, duration_s: float | None = None,
                 setpoint_biquads: Sequence[Sequence[float]] = (),
                 friction: tuple[float, float] | None = None) -> StepPrediction:
    """Predicted response of the drive's loop to a set-point step (see the module docstring).
    ``friction``: (Kf, load torque) Nm put in front of the plant (:class:`CoulombFriction`)."""
    if duration_s is None:
        duration_s = max(0.2, 10.0 * ti_s)
    n = int(round(duration_s / sample_time_s))
    loop = DriveLoop(kp, ti_s, biquads, torque_limit_nm, sample_time_s, setpoint_biquads)
    plant = FirstOrderPlant(k, tp_s, sample_time_s)
    if fit_on_compensated and biquads:
        inv = InverseBiquads(biquads)
        step = lambda tau: plant.step(inv.step(tau))
    else:
        step = plant.step
    if friction is not None:
        step = CoulombFriction(step, *friction).step
    t, v, u = closed_loop_step(loop, step, step_rad_s, n)
    tc, os_ = step_metrics(t, v, step_rad_s)
    return StepPrediction(step_rad_s, t, v, u, tc, os_, float(np.max(np.abs(u))))


def predict_step_on_model(num_s: Sequence[float], den_s: Sequence[float], kp: float, ti_s: float,
                          biquads: Sequence[Sequence[float]], torque_limit_nm: float,
                          sample_time_s: float, step_rad_s: float,
                          duration_s: float | None = None,
                          setpoint_biquads: Sequence[Sequence[float]] = (),
                          friction: tuple[float, float] | None = None) -> StepPrediction:
    """Predicted response of the drive's loop, with its filters (and set-point filter), on a
    fitted model num/den that includes the resonances (:class:`StateSpacePlant`): what the
    drive will do, ringing included, as far as the model is right. ``friction``: (Kf, load
    torque) Nm in front of the model (:class:`CoulombFriction`)."""
    if duration_s is None:
        duration_s = max(0.2, 10.0 * ti_s)
    n = int(round(duration_s / sample_time_s))
    loop = DriveLoop(kp, ti_s, biquads, torque_limit_nm, sample_time_s, setpoint_biquads)
    plant = StateSpacePlant(num_s, den_s, sample_time_s)
    step = plant.step if friction is None else CoulombFriction(plant.step, *friction).step
    t, v, u = closed_loop_step(loop, step, step_rad_s, n)
    tc, os_ = step_metrics(t, v, step_rad_s)
    return StepPrediction(step_rad_s, t, v, u, tc, os_, float(np.max(np.abs(u))))


def residual_oscillation(time_s: np.ndarray, velocity_rad_s: np.ndarray, t_from_s: float,
                         omega_lo_rad_s: float, omega_hi_rad_s: float, n_tau: int = 60) -> float:
    """Residual oscillation amplitude of a step response in a band, rad/s.

    The speed after ``t_from_s`` minus the best least-squares settling c0 + c1 exp(-t/tau)
    (tau searched from 2 ms to 0.5 s: the approach of a first-order loop to its set-point),
    then the amplitude 2 |X(omega)| / n of the largest Fourier component of the rest between
    ``omega_lo_rad_s`` and ``omega_hi_rad_s`` (a zero-padded FFT, finer than 1 rad/s): what a
    ringing mode around the resonance pair leaves, not the noise floor nor the slow approach.
    The amplitude is a mean over the window, so compare responses of the same length.
    """
    t = np.asarray(time_s, float)
    sel = t >= t_from_s
    if np.count_nonzero(sel) < 30:
        return math.nan
    tt = t[sel] - t[sel][0]
    v = np.asarray(velocity_rad_s, float)[sel]
    n = tt.size
    # every tau at once: the 2x2 normal equations of [1, exp(-t/tau)]
    taus = np.geomspace(2e-3, 0.5, n_tau)
    e = np.exp(-tt[None, :] / taus[:, None])
    se, see, sev, sv = e.sum(1), (e * e).sum(1), e @ v, v.sum()
    det = n * see - se * se
    ok = det > 1e-12 * n * n
    c0 = np.where(ok, (see * sv - se * sev) / np.where(ok, det, 1.0), sv / n)
    c1 = np.where(ok, (n * sev - se * sv) / np.where(ok, det, 1.0), 0.0)
    cost = (v @ v) - 2 * c0 * sv - 2 * c1 * sev + n * c0 ** 2 + 2 * c0 * c1 * se + c1 ** 2 * see
    j = int(np.argmin(cost))
    resid = v - c0[j] - c1[j] * e[j]
    dt = float(tt[1] - tt[0]) if n > 1 else 1.0
    n_fft = 1 << max(13, int(math.ceil(math.log2(max(4 * n, 2 * math.pi / (dt * 1.0))))))
    spec = np.fft.rfft(resid, n_fft)
    omega = 2 * math.pi * np.fft.rfftfreq(n_fft, dt)
    band = (omega >= omega_lo_rad_s) & (omega <= omega_hi_rad_s)
    if not np.any(band):
        return math.nan
    return float(2.0 * np.max(np.abs(spec[band])) / n)


# --- the load-torque disturbance ------------------------------------------------------------

#: the recovery is over when the speed's deviation is back below this fraction of its peak
RECOVERY_FRACTION = 0.2
#: the speed before the disturbance is the mean over this long before its onset, s
BEFORE_S = 0.05


def disturbance_figures(time_s, velocity_rad_s, offset_nm) -> tuple[float, float, float, float]:
    """``(onset_s, speed_before_rad_s, peak_drop_rad_s, recovery_s)`` of a load-torque step.

    The onset is the first sample with a non-zero ``offset_nm``; the speed before, the mean over
    :data:`BEFORE_S` before it; the drop, the largest deviation from it in the direction the
    offset pushes (a braking offset slows the axis); the recovery, the time from the onset until
    the deviation stays below :data:`RECOVERY_FRACTION` of the peak (NaN: never within the
    record)."""
    t = np.asarray(time_s, float)
    v = np.asarray(velocity_rad_s, float)
    off = np.asarray(offset_nm, float)
    on = np.flatnonzero(off != 0)
    if on.size == 0:
        raise ValueError("the record has no torque offset")
    i0 = int(on[0])
    onset = float(t[i0 - 1]) if i0 > 0 else float(t[0])  # the offset acts from the cycle before
    ts = float(t[1] - t[0]) if t.size > 1 else 1.0
    before = v[max(0, i0 - max(1, round(BEFORE_S / ts))):i0]
    v0 = float(np.mean(before)) if before.size else 0.0
    active = np.flatnonzero(off[i0:] != 0)
    i1 = i0 + int(active[-1]) + 1
    # positive: pushed the offset's way (a braking offset slows the axis)
    drop = float(np.max((v[i0:i1] - v0) * math.copysign(1.0, float(off[i0]))))
    dev = np.abs(v[i0:i1] - v0)
    peak_at = int(np.argmax(dev))
    above = np.flatnonzero(dev[peak_at:] >= RECOVERY_FRACTION * dev[peak_at])
    last = peak_at + int(above[-1])
    recovery = math.nan if last >= dev.size - 1 else float(t[i0 + last + 1] - onset)
    return onset, v0, drop, recovery


@dataclass
class DisturbancePrediction:
    """A load-torque step in CSV: the loop at ``speed_rad_s`` (reached through the set-point
    filter from rest and held ``settle_s``) when ``offset_nm`` joins its torque for
    ``after_s``. Arrays over the whole record (``time_s`` from the set-point step)."""

    speed_rad_s: float
    offset_nm: float
    settle_s: float
    after_s: float
    time_s: np.ndarray
    velocity_rad_s: np.ndarray
    torque_nm: np.ndarray
    offset_profile_nm: np.ndarray
    peak_drop_rad_s: float
    recovery_s: float

    def to_dict(self) -> dict:
        return dict(speed_rad_s=self.speed_rad_s, offset_nm=self.offset_nm, settle_s=self.settle_s,
                    after_s=self.after_s, time_s=self.time_s.tolist(),
                    velocity_rad_s=self.velocity_rad_s.tolist(), torque_nm=self.torque_nm.tolist(),
                    offset_profile_nm=self.offset_profile_nm.tolist(),
                    peak_drop_rad_s=self.peak_drop_rad_s, recovery_s=self.recovery_s)

    @classmethod
    def from_dict(cls, d: dict) -> DisturbancePrediction:
        """Read ``to_dict``'s layout back (a figure written as null: NaN)."""
        def num(x):
            return math.nan if x is None else float(x)
        return cls(float(d["speed_rad_s"]), float(d["offset_nm"]), float(d["settle_s"]), float(d["after_s"]),
                   np.asarray(d["time_s"], float), np.asarray(d["velocity_rad_s"], float),
                   np.asarray(d["torque_nm"], float), np.asarray(d["offset_profile_nm"], float),
                   num(d.get("peak_drop_rad_s")), num(d.get("recovery_s")))


def predict_disturbance(plant_step: Callable[[float], float], loop: DriveLoop, speed_rad_s: float,
                        offset_nm: float, settle_s: float, after_s: float) -> DisturbancePrediction:
    """Run ``loop`` on ``plant_step(torque) -> measured speed`` (from rest): a set-point of
    ``speed_rad_s`` from the first cycle, the offset from ``settle_s`` on; its figures by
    :func:`disturbance_figures`."""
    ts = loop.ts
    n_settle, n_after = round(settle_s / ts), round(after_s / ts)
    n = n_settle + n_after
    t = np.arange(1, n + 1) * ts
    vel, tor = np.empty(n), np.empty(n)
    off = np.where(np.arange(n) >= n_settle, float(offset_nm), 0.0)
    v = 0.0
    for k in range(n):
        tau = loop.step(speed_rad_s, v, float(off[k]))
        v = plant_step(tau)
        vel[k], tor[k] = v, tau
    _, _, drop, recovery = disturbance_figures(t, vel, off)
    return DisturbancePrediction(float(speed_rad_s), float(offset_nm), float(settle_s), float(after_s),
                                 t, vel, tor, off, drop, recovery)
