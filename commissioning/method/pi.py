"""Phase (iv): the PI of eqs. 11-13, the stiff PI the margins allow, and the discrete form.

C(s) = Kp (Ti s + 1) / (Ti s)  (eq. 11), Ti = tp (pole-zero cancellation, eq. 12),
Kp = tau_bar / delta_theta_dot_sp,max (eq. 13: the largest step does not saturate).

The drive (docs/drive-interface.md) integrates by backward Euler:
I[k] = I[k-1] + Kp Ts/Ti e[k], u[k] = Kp e[k] + I[k], i.e.
C(z) = Kp ((1 + Ts/Ti) - z^-1) / (1 - z^-1).

The stiff rule (:func:`stiff_pi`, the default's): the largest integral gain Kp/Ti, the gain a
constant load torque's speed error is integrated with, whose loop on the measured FRF keeps a
gain margin, a phase margin and a sensitivity peak (:class:`.margins.MarginTargets`). The
largest step then needs a set-point filter (:mod:`.setpoint`) to stay within the torque.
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


# --- the stiff rule: the largest integral gain the margins allow -------------------------

#: the integral times searched, as multiples of the rigid-body time constant tp (the paper's Ti)
TI_SPAN = (0.02, 3.0)
N_TI = 36
#: the gains searched, from the paper's rule down 10x and up 100x
KP_SPAN = (0.1, 100.0)
N_KP = 48


@dataclass(frozen=True)
class StiffPI:
    """The PI of :func:`stiff_pi` and what it achieves on the loop it was designed on (SI)."""

    kp: float  # Nm/(rad/s)
    ti: float  # s
    margins: margins_module.Margins
    torque_ripple_nm: float  # RMS torque the speed noise puts through the PI and filters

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


def stiff_pi(omega_rad_s: np.ndarray, plant_loop: np.ndarray, filters: np.ndarray,
             sample_time_s: float, targets: margins_module.MarginTargets, kp_reference: float,
             ti_reference_s: float, noise_rms_rad_s: float = 0.0,
             max_torque_ripple_nm: float = math.inf, n_ti: int = N_TI,
             n_kp: int = N_KP) -> StiffPI | None:
    """The PI with the largest integral gain Kp/Ti whose loop keeps ``targets`` and whose noise
    torque (:func:`noise_torque_rms`) stays within ``max_torque_ripple_nm``.

    ``plant_loop`` is the loop without the PI and filters on ``omega_rad_s`` (the drive's FRF
    with its zero-order hold and delay, up to near Nyquist), ``filters`` the biquads' response
    there. Brute force on a grid: for each Ti (:data:`TI_SPAN` times ``ti_reference_s``) the
    largest Kp (:data:`KP_SPAN` times ``kp_reference``) of the first feasible run upwards,
    refined by bisection; then Ti refined around the best. None when no PI of the grid keeps
    the targets. ``n_ti``, ``n_kp``: the grid's sizes.
    """
    w = np.asarray(omega_rad_s, float)
    g = np.asarray(plant_loop, complex) * np.asarray(filters, complex)
    z1 = np.exp(-1j * w * sample_time_s)

    def evaluate(kp, ti, final=False):
        c = kp * ((1.0 + sample_time_s / ti) - z1) / (1.0 - z1)
        loop = c * g
        mg = margins_module.margins(w, loop, sample_time_s)
        ok = mg.meets(targets)
        ripple = 0.0
        if (ok or final) and noise_rms_rad_s > 0:
            ripple = noise_torque_rms(w, c * filters, 1.0 / (1.0 + loop), noise_rms_rad_s, sample_time_s)
            ok = ripple <= max_torque_ripple_nm
        return ok, mg, ripple

    def best_kp(ti):
        kps = kp_reference * np.geomspace(*KP_SPAN, n_kp)
        last = None
        for i, kp in enumerate(kps):
            if evaluate(kp, ti)[0]:
                last = i
            elif last is not None:
                break
        if last is None:
            return None
        lo = kps[last]
        hi = kps[last + 1] if last + 1 < kps.size else kps[last]
        for _ in range(12):
            mid = math.sqrt(lo * hi)
            if evaluate(mid, ti)[0]:
                lo = mid
            else:
                hi = mid
        return lo

    best = None  # (integral gain, kp, ti)
    tis = ti_reference_s * np.geomspace(*TI_SPAN, n_ti)
    for ti in tis:
        if ti < sample_time_s:
            continue
        kp = best_kp(ti)
        if kp is not None and (best is None or kp / ti > best[0]):
            best = (kp / ti, kp, ti)
    if best is None:
        return None
    step = (TI_SPAN[1] / TI_SPAN[0]) ** (1.0 / (n_ti - 1))
    for ti in best[2] * np.geomspace(1.0 / step, step, 9):
        if ti < sample_time_s:
            continue
        kp = best_kp(ti)
        if kp is not None and kp / ti > best[0]:
            best = (kp / ti, kp, ti)
    _, kp, ti = best
    _, mg, ripple = evaluate(kp, ti, final=True)
    return StiffPI(float(kp), float(ti), mg, float(ripple))
