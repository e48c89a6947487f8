"""Phase (iv): the PI of eqs. 11-13, the stiff PI the margins allow, and the discrete form.

C(s) = Kp (Ti s + 1) / (Ti s)  (eq. 11), Ti = tp (pole-zero cancellation, eq. 12),
Kp = tau_bar / delta_theta_dot_sp,max (eq. 13: the largest step does not saturate).

The drive (docs/drive-interface.md) integrates by backward Euler:
I[k] = I[k-1] + Kp Ts/Ti e[k], u[k] = Kp e[k] + I[k], i.e.
C(z) = Kp ((1 + Ts/Ti) - z^-1) / (1 - z^-1).

The stiff rule (:func:`stiff_pi`, the default's): the PI whose loop on the measured FRF keeps a
gain margin, a phase margin and a sensitivity peak (:class:`.margins.MarginTargets`) with the
smallest peak speed drop under a load-torque step (:class:`LoadStep`, from the same measured
loop). The largest step then needs a set-point filter (:mod:`.setpoint`) to stay within the
torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import margins as margins_module


def pi_gains(tp_s: float, torque_limit_nm: float, max_step_rad_s: float) -> tuple[float, float]:
    """Eqs. 12-13: ``(Kp Nm/(rad/s), Ti s)``."""
    return torque_limit_nm / max_step_rad_s, float(tp_s)


def pi_discrete(kp: float, ti_s: float, sample_time_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the drive's backward-Euler PI in z^-1 (Ti = 0: proportional only)."""
    if ti_s == 0:
        return np.array([kp, 0.0]), np.array([1.0, 0.0])
    return np.array([kp * (1.0 + sample_time_s / ti_s), -kp]), np.array([1.0, -1.0])


def pi_response(kp: float, ti_s: float, omega_rad_s: np.ndarray, sample_time_s: float) -> np.ndarray:
    """C(e^{j omega Ts}) of the discrete PI."""
    b, a = pi_discrete(kp, ti_s, sample_time_s)
    z1 = np.exp(-1j * np.asarray(omega_rad_s, float) * sample_time_s)
    return (b[0] + b[1] * z1) / (a[0] + a[1] * z1)


# --- the stiff rule: the smallest speed drop under a load torque the margins allow -------

#: the integral times searched: from this many cycles, and this many times the rigid-body time
#: constant tp (the paper's Ti; below it the set-point filter's lag, whose pole sits at the
#: PI's zero, and the friction the integral meets make the step settle later than predicted:
#: three random plants of tp 0.06-5 s, 45-143 ms measured for 26-86 ms predicted) ...
TI_MIN_CYCLES = 2.0
TI_MIN_TP = 0.02
#: ... up to this many times the rigid-body time constant tp (the paper's Ti), at least
#: :data:`TI_MAX_CYCLES` cycles
TI_MAX_TP = 3.0
TI_MAX_CYCLES = 100.0
N_TI = 36
#: the gains searched, from the paper's rule down 10x and up 100x
KP_SPAN = (0.1, 100.0)
N_KP = 48
#: the objectives :func:`stiff_pi` knows: the smallest peak speed drop under a load-torque
#: step (the default), or the largest integral gain Kp/Ti
OBJECTIVES = ("drop", "integral")
OBJECTIVE = "drop"
#: the drop is flat in Ti near its optimum: of the PIs within this fraction of the smallest drop,
#: the one with the largest integral gain (the load torque's error integrated away soonest)
DROP_TOLERANCE = 0.03
#: ... among those whose crossover is at least this share of the largest of them: on the heavy
#: preset (seed 1) the largest integral gain near the optimum took a longer Ti and a crossover
#: of 77 % of the brute-force optimum's
CROSSOVER_SHARE = 0.95
#: wherever the loop's gain is between 1 and :data:`CLEARANCE_UP_TO_DB`, its phase keeps this
#: far from -180 deg (:func:`.margins.phase_clearance_deg`): a random three-mass plant got a
#: loop whose measured phase touched -179.9 deg at a gain of 6.6 below its first mode, the
#: true one crossed (gain margin -16 dB on the true plant, 10.7 dB on the measured FRF)
MIN_PHASE_CLEARANCE_DEG = 10.0
CLEARANCE_UP_TO_DB = 30.0
#: the load-torque step's response is computed on a uniform grid of this many points (FFT)
N_FFT = 4096


@dataclass(frozen=True)
class StiffPI:
    """The PI of :func:`stiff_pi` and what it achieves on the loop it was designed on (SI)."""

    kp: float  # Nm/(rad/s)
    ti: float  # s
    margins: margins_module.Margins
    torque_ripple_nm: float  # RMS torque the speed noise puts through the PI and filters
    # the largest measured-speed deviation per Nm of a load-torque step (rad/s per Nm), from
    # the measured loop (:class:`LoadStep`)
    peak_drop_rad_s_per_nm: float = math.nan

    @property
    def integral_gain(self) -> float:
        """Kp/Ti, Nm/rad: what a constant load torque's speed error is integrated with."""
        return self.kp / self.ti


def noise_torque_rms(omega_rad_s: np.ndarray, controller_filters: np.ndarray,
                     sensitivity: np.ndarray, noise_rms_rad_s: float, sample_time_s: float) -> float:
    """RMS torque from a white speed-measurement noise of ``noise_rms_rad_s`` (per sample):
    the noise reaches the torque through C B S (PI, filters, sensitivity 1/(1 + L)), so
    tau_rms^2 = sigma^2 Ts/pi * integral over (0, pi/Ts) of |C B S|^2 d omega (trapezoid on
    the grid, which must reach close to Nyquist)."""
    w = np.asarray(omega_rad_s, float)
    g2 = np.abs(np.asarray(controller_filters) * np.asarray(sensitivity)) ** 2
    wn = math.pi / sample_time_s
    # the grid's ends: flat below its first point, the last value held up to Nyquist
    integral = float(np.sum(0.5 * (g2[1:] + g2[:-1]) * np.diff(w)) + g2[0] * w[0] + g2[-1] * max(0.0, wn - w[-1]))
    return float(noise_rms_rad_s) * math.sqrt(integral * sample_time_s / math.pi)


class LoadStep:
    """The measured speed's response to a 1 Nm step of torque at the plant's input (a load
    torque, or the drive's torque offset), from the loop's frequency response: the discrete
    loop's y = H / (1 + C B H z^-1) d, by the inverse DTFT on a uniform grid (:data:`N_FFT`
    points; the log grid's H and B H interpolated in log |.| and unwrapped phase, held below
    its first point and above its last).

    ``plant_loop`` is H z^-1 on ``omega_rad_s`` (the loop without PI and filters, with its
    cycle of delay), ``filters`` the feedback biquads' response there."""

    def __init__(self, omega_rad_s: np.ndarray, plant_loop: np.ndarray, filters: np.ndarray,
                 sample_time_s: float, n_fft: int = N_FFT):
        w = np.asarray(omega_rad_s, float)
        loop0 = np.asarray(plant_loop, complex)
        half = n_fft // 2
        self.n_fft, self.ts = int(n_fft), float(sample_time_s)
        self.omega = np.arange(half + 1) * math.pi / (sample_time_s * half)
        lx = np.log(np.clip(self.omega, w[0], w[-1]))
        lw = np.log(w)

        def interp(x):
            return np.exp(np.interp(lx, lw, np.log(np.abs(x))) + 1j * np.interp(lx, lw, np.unwrap(np.angle(x))))

        self.h = interp(loop0 * np.exp(1j * w * sample_time_s))
        self.g = interp(loop0 * np.broadcast_to(np.asarray(filters, complex), w.shape))
        self.z1 = np.exp(-1j * self.omega * sample_time_s)

    def response(self, kp: float, ti_s: float) -> np.ndarray:
        """The measured speed after the step, rad/s per Nm, sample k at the end of cycle k
        (over half the FFT's window)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            if ti_s > 0:
                c = kp * ((1.0 + self.ts / ti_s) - self.z1) / (1.0 - self.z1)
            else:
                c = np.full(self.z1.shape, kp, complex)
            f = self.h / (1.0 + c * self.g)
        if ti_s > 0:
            f[0] = 0.0  # the integral takes a constant torque out entirely
        return np.cumsum(np.fft.irfft(f, self.n_fft))[: self.n_fft // 2]

    def peak_drop(self, kp: float, ti_s: float) -> float:
        """The largest deviation of the measured speed, rad/s per Nm."""
        return float(np.max(np.abs(self.response(kp, ti_s))))


def stiff_pi(omega_rad_s: np.ndarray, plant_loop: np.ndarray, filters: np.ndarray,
             sample_time_s: float, targets: margins_module.MarginTargets, kp_reference: float,
             ti_reference_s: float, noise_rms_rad_s: float = 0.0,
             max_torque_ripple_nm: float = math.inf, n_ti: int = N_TI,
             n_kp: int = N_KP, objective: str | None = None,
             margin_loop: np.ndarray | None = None,
             gain_only: np.ndarray | None = None) -> StiffPI | None:
    """The PI with the smallest peak speed drop under a load-torque step (``objective``
    "drop", :class:`LoadStep`; "integral": the largest integral gain Kp/Ti) whose loop keeps
    ``targets`` and whose noise torque (:func:`noise_torque_rms`) stays within
    ``max_torque_ripple_nm``.

    ``plant_loop`` is the loop without the PI and filters on ``omega_rad_s`` (the drive's FRF
    with its zero-order hold and delay, up to near Nyquist), ``filters`` the biquads' response
    there; ``margin_loop``, when given, the same loop as the margins are judged on (a bound
    where the measured FRF is not trusted: :func:`.design.upper_envelope`), ``plant_loop``
    then only giving the drop. ``gain_only`` (a mask on ``omega_rad_s``): points where the FRF
    is not trusted enough for a phase; there the loop's gain alone must stay below the gain
    margin (whatever its phase), and the margins are judged on the other points. The phase
    keeps :data:`MIN_PHASE_CLEARANCE_DEG` from -180 deg wherever the gain is between 1 and
    :data:`CLEARANCE_UP_TO_DB`. Brute force on a grid: for each Ti (from :data:`TI_MIN_CYCLES` cycles to
    :data:`TI_MAX_TP` times ``ti_reference_s``, at least :data:`TI_MAX_CYCLES` cycles) the
    largest Kp (:data:`KP_SPAN` times ``kp_reference``) of the first feasible run upwards,
    refined by bisection (the drop falls with Kp at a given Ti, the margins bound it); then Ti
    refined around the best; of the PIs within :data:`DROP_TOLERANCE` of the smallest drop whose
    crossover is within :data:`CROSSOVER_SHARE` of the largest of theirs, the largest integral
    gain. None when no PI of the grid keeps the targets. ``n_ti``,
    ``n_kp``: the grid's sizes.

    Why the drop and not the integral gain: the peak of the speed drop comes within a few
    cycles, before the integral has acted; it is set by the loop's gain near the crossover,
    i.e. by Kp. On the benchmark's rigid plant the largest integral gain (Ti 5 ms) drops 0.43
    of eq. 13's, the smallest drop (Ti 29 ms, Kp 45 % higher) 0.39, both at the same margins.
    """
    objective = OBJECTIVE if objective is None else objective
    if objective not in OBJECTIVES:
        raise ValueError(f"objective {objective!r}: one of {', '.join(OBJECTIVES)}")
    w = np.asarray(omega_rad_s, float)
    judged = plant_loop if margin_loop is None else margin_loop
    g = np.asarray(judged, complex) * np.asarray(filters, complex)
    z1 = np.exp(-1j * w * sample_time_s)
    load_step = LoadStep(w, plant_loop, filters, sample_time_s)
    bound = np.zeros(w.size, bool) if gain_only is None else np.asarray(gain_only, bool)
    phased = ~bound
    any_bound = bool(bound.any())
    gain_limit = 10.0 ** (-targets.gain_margin_db / 20.0)
    clearance_gain = 10.0 ** (CLEARANCE_UP_TO_DB / 20.0)
    # what every evaluation uses, once: the same numbers, element by element
    one_less_z1 = 1.0 - z1
    w_phased, log_w_phased = w[phased], np.log(w[phased])

    def evaluate(kp, ti, final=False):
        c = kp * ((1.0 + sample_time_s / ti) - z1) / one_less_z1
        loop = c * g
        loop_phased = loop[phased]
        mg = margins_module.margins(w_phased, loop_phased, sample_time_s, log_omega=log_w_phased)
        ok = (mg.meets(targets) and (not any_bound or float(np.max(np.abs(loop[bound]))) <= gain_limit)
              and margins_module.phase_clearance_deg(loop_phased, clearance_gain) >= MIN_PHASE_CLEARANCE_DEG)
        ripple = 0.0
        if (ok or final) and noise_rms_rad_s > 0:
            ripple = noise_torque_rms(w, c * filters, 1.0 / (1.0 + c * np.asarray(plant_loop) * filters),
                                      noise_rms_rad_s, sample_time_s)
            ok = ok and ripple <= max_torque_ripple_nm
        return ok, mg, ripple

    def feasible(kp, ti):
        """``evaluate(kp, ti)[0]``, with the margins worked out only as far as needed."""
        c = kp * ((1.0 + sample_time_s / ti) - z1) / one_less_z1
        loop = c * g
        loop_phased = loop[phased]
        if not (margins_module.meets(w_phased, loop_phased, targets, log_omega=log_w_phased)
                and (not any_bound or float(np.max(np.abs(loop[bound]))) <= gain_limit)
                and margins_module.phase_clearance_deg(loop_phased, clearance_gain) >= MIN_PHASE_CLEARANCE_DEG):
            return False
        if noise_rms_rad_s > 0:
            ripple = noise_torque_rms(w, c * filters, 1.0 / (1.0 + c * np.asarray(plant_loop) * filters),
                                      noise_rms_rad_s, sample_time_s)
            return ripple <= max_torque_ripple_nm
        return True

    def best_kp(ti):
        kps = kp_reference * np.geomspace(*KP_SPAN, n_kp)
        last = None
        for i, kp in enumerate(kps):
            if feasible(kp, ti):
                last = i
            elif last is not None:
                break
        if last is None:
            return None
        lo = kps[last]
        hi = kps[last + 1] if last + 1 < kps.size else kps[last]
        for _ in range(12):
            mid = math.sqrt(lo * hi)
            if feasible(mid, ti):
                lo = mid
            else:
                hi = mid
        return lo

    def score(kp, ti):  # smaller is better
        return load_step.peak_drop(kp, ti) if objective == "drop" else -kp / ti

    found = []  # (score, kp, ti) of every Ti with a feasible Kp
    ti_lo = max(TI_MIN_CYCLES * sample_time_s, TI_MIN_TP * ti_reference_s)
    ti_hi = max(TI_MAX_TP * ti_reference_s, TI_MAX_CYCLES * sample_time_s)
    tis = np.geomspace(ti_lo, max(ti_hi, 2 * ti_lo), n_ti)

    def search(ti):
        kp = best_kp(ti)
        if kp is not None:
            found.append((score(kp, ti), kp, ti))

    for ti in tis:
        search(ti)
    if not found:
        return None
    step = tis[1] / tis[0]
    for ti in min(found)[2] * np.geomspace(1.0 / step, step, 9):
        if ti >= ti_lo:
            search(ti)
    best = min(found)
    if objective == "drop":  # a flat optimum: the largest integral gain near it, crossing over late
        near = [f for f in found if f[0] <= (1.0 + DROP_TOLERANCE) * best[0]]
        crossover = {f: evaluate(f[1], f[2])[1].crossover_rad_s or 0.0 for f in near}
        fastest = max(crossover.values())
        best = max((f for f in near if crossover[f] >= CROSSOVER_SHARE * fastest), key=lambda f: f[1] / f[2])
    _, kp, ti = best
    _, mg, ripple = evaluate(kp, ti, final=True)
    return StiffPI(float(kp), float(ti), mg, float(ripple), load_step.peak_drop(kp, ti))
