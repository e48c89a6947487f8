"""Phase (i): standstill velocity noise and the static friction from the torque staircase (eq. 1).

Two estimators of the breakaway torque from the same staircase record:

- :func:`paper_breakaway`: the paper's rule, the torque at the first sample whose speed exceeds
  1.5 times the standstill noise (late by the time the speed needs to grow above the threshold,
  hence the paper's +4 %);
- :func:`onset_breakaway`: the onset of motion back-extrapolated. Under a torque ramp of slope r
  the speed after breakaway grows as c (t - t0)^2 (any plant whose motor has a finite inertia);
  the measured speed is the mean over the cycle, so sample k (cycle from (k-1) Ts to k Ts) reads
  c / (3 Ts) [max(k Ts - t0, 0)^3 - max((k-1) Ts - t0, 0)^3]. Fitting c and t0 by least squares
  and reading the ramp at t0 removes the detection lag.

With both directions, breakaway torques tau_+ = Kf + L and tau_- = Kf - L separate the friction
Kf from a constant load torque L (a hoist's gravity): Kf = (tau_+ + tau_-)/2, L = (tau_+ - tau_-)/2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from ..errors import IdentificationError

#: The paper's motion threshold, as a multiple of the standstill noise peak.
THRESHOLD_FACTOR = 1.5


def velocity_noise(velocity_rad_s: np.ndarray) -> tuple[float, float]:
    """Peak and RMS of the standstill velocity, rad/s (step 1 of phase (i)).

    Returns ``(peak, rms)``; the peak is the paper's theta_dot_noise.
    """
    v = np.asarray(velocity_rad_s, dtype=float)
    if v.size == 0:
        raise IdentificationError("no standstill samples to measure the velocity noise")
    return float(np.max(np.abs(v))), float(np.sqrt(np.mean(v * v)))


def moving_at_rest(velocity_rad_s: np.ndarray) -> bool:
    """True when the 'standstill' speed is not noise: its mean exceeds half its RMS (white noise
    has |mean| about RMS / sqrt(n)). A load beyond the stiction moves the axis at zero torque."""
    v = np.asarray(velocity_rad_s, dtype=float)
    rms = float(np.sqrt(np.mean(v * v))) if v.size else 0.0
    return rms > 0 and abs(float(np.mean(v))) > 0.5 * rms


def motion_threshold(noise_peak_rad_s: float, floor_rad_s: float = 1e-9) -> float:
    """Speed above which the axis moves, rad/s: 1.5 theta_dot_noise (with a tiny floor for a
    noiseless sensor)."""
    return max(THRESHOLD_FACTOR * noise_peak_rad_s, floor_rad_s)


def first_motion(velocity_rad_s: np.ndarray, threshold_rad_s: float, confirm: int = 1) -> int | None:
    """Index of the first sample whose |speed| exceeds the threshold for ``confirm`` samples in a row."""
    above = np.abs(np.asarray(velocity_rad_s, dtype=float)) > threshold_rad_s
    if confirm <= 1:
        idx = np.flatnonzero(above)
        return int(idx[0]) if idx.size else None
    run = np.convolve(above.astype(int), np.ones(confirm, int), mode="valid")
    idx = np.flatnonzero(run == confirm)
    return int(idx[0]) if idx.size else None


def paper_breakaway(torque_nm: np.ndarray, velocity_rad_s: np.ndarray, threshold_rad_s: float
                    ) -> tuple[float, int]:
    """The paper's K_f: |torque| of the first sample above the threshold.

    Returns ``(breakaway_nm, index)``. Raises IdentificationError if the axis never moved.
    """
    k = first_motion(velocity_rad_s, threshold_rad_s)
    if k is None:
        raise IdentificationError(
            "the axis never moved during the friction staircase: stiction above the torque limit")
    return float(abs(torque_nm[k])), k


@dataclass(frozen=True)
class Onset:
    """Back-extrapolated onset of motion on a staircase record."""

    breakaway_nm: float  # |ramp torque| at the onset, Nm
    onset_time_s: float  # onset time from the start of the record, s
    curvature: float  # c of v = c (t - t0)^2, rad/s^3
    n_points: int


def _mean_speed(t_end: np.ndarray, t0: float, c: float, ts: float) -> np.ndarray:
    a = np.maximum(t_end - t0, 0.0)
    b = np.maximum(t_end - ts - t0, 0.0)
    return c * (a**3 - b**3) / (3.0 * ts)


def onset_breakaway(torque_nm: np.ndarray, velocity_rad_s: np.ndarray, sample_time_s: float,
                    threshold_rad_s: float, upper_factor: float = 2.5, lead_samples: int = 20
                    ) -> Onset:
    """Back-extrapolated breakaway torque of a staircase record (see the module docstring).

    Parameters
    ----------
    torque_nm, velocity_rad_s : arrays, shape (n,)
        Commanded torque of each cycle (Nm) and speed measured at its end (rad/s); the record
        starts at rest with the staircase.
    sample_time_s : float
    threshold_rad_s : float
        Motion threshold (1.5 theta_dot_noise).
    upper_factor : float
        The fit uses speeds up to ``upper_factor`` thresholds: the early motion, where the
        quadratic onset holds (viscous friction and a transmission's compliance bend it later;
        on the paper's plants a longer window biases K_f low, 1.5 % at 10 thresholds).
    lead_samples : int
        Samples before the first detection included in the fit (they pin the onset).

    Returns
    -------
    Onset
        ``breakaway_nm`` is the staircase, seen as a ramp (least squares through its values
        at the cycle mid times), at the fitted onset t0.
    """
    tau = np.asarray(torque_nm, dtype=float)
    v = np.asarray(velocity_rad_s, dtype=float)
    ts = float(sample_time_s)
    k_det = first_motion(v, threshold_rad_s, confirm=2)
    if k_det is None:
        raise IdentificationError(
            "the axis never moved during the friction staircase: stiction above the torque limit")
    sign = math.copysign(1.0, v[k_det])
    s = sign * v
    beyond = np.flatnonzero(s[k_det:] > upper_factor * threshold_rad_s)
    k_end = k_det + (int(beyond[0]) if beyond.size else v.size - 1 - k_det)
    k_end = min(max(k_end, k_det + 2), v.size - 1)
    k_start = max(0, k_det - lead_samples)
    idx = np.arange(k_start, k_end + 1)
    t_end = (idx + 1) * ts  # sample k is measured at the end of cycle k (local time)
    y = s[idx]

    def fit(t0: float) -> tuple[float, float]:
        m = _mean_speed(t_end, t0, 1.0, ts)
        mm = float(m @ m)
        c = float(m @ y) / mm if mm > 0 else 0.0
        r = m * c - y
        return float(r @ r), c

    t_det = (k_det + 1) * ts
    lo = max(t_det - 2 * lead_samples * ts, -ts)
    grid = np.linspace(lo, t_det, 201)
    costs = [fit(g)[0] for g in grid]
    j = int(np.argmin(costs))
    res = optimize.minimize_scalar(lambda t0: fit(t0)[0], method="bounded",
                                   bounds=(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]),
                                   options=dict(xatol=1e-4 * ts))
    t0 = float(res.x)
    c = fit(t0)[1]
    # The staircase as a ramp: cycle k holds tau[k] over (k Ts, (k+1) Ts]; regress on mid times.
    kk = np.arange(k_end + 1)
    slope, intercept = np.polyfit((kk + 0.5) * ts, sign * tau[:k_end + 1], 1)
    return Onset(float(slope * t0 + intercept), t0, c, int(idx.size))


def separate_load(breakaway_positive_nm: float, breakaway_negative_nm: float) -> tuple[float, float]:
    """``(Kf, L)`` from the breakaway magnitudes in both directions (both positive numbers, Nm).

    tau_+ = Kf + L, tau_- = Kf - L (L > 0 pulls towards negative motion).
    """
    return ((breakaway_positive_nm + breakaway_negative_nm) / 2.0,
            (breakaway_positive_nm - breakaway_negative_nm) / 2.0)


def staircase_end(torque_nm: np.ndarray) -> int:
    """Number of staircase samples in a friction record: up to the first zero torque after the
    largest one (the record goes on at zero torque until rest)."""
    tau = np.abs(np.asarray(torque_nm, dtype=float))
    if tau.size == 0:
        return 0
    k_max = int(np.argmax(tau))
    zeros = np.flatnonzero(tau[k_max:] == 0.0)
    return k_max + (int(zeros[0]) if zeros.size else tau.size - k_max)


def model_breakaway(torque_nm: np.ndarray, velocity_rad_s: np.ndarray, sample_time_s: float,
                    k: float, tp_s: float, first_guess_nm: float) -> float:
    """The breakaway torque of a friction record (its staircase and the coast to rest after it,
    one direction) that makes the identified first-order model ``k / (tp s + 1)`` with that
    stiction (:func:`.validation.replay_velocity`) follow the recorded speed best, Nm.

    :func:`onset_breakaway` assumes the speed grows as (t - t0)^2 after the onset, which holds
    while t - t0 is short against tp; on a strongly viscous axis (tp a few ms) the speed is
    already a ramp k r (t - t0 - tp) when it crosses the motion threshold, and the quadratic
    read the onset late (Kf 26 % high at tp 6 ms). With k and tp known the whole record, stuck
    part, ramp and coast, pins the breakaway torque (least squares, bounded around
    ``first_guess_nm``)."""
    from .validation import replay_velocity

    tau = np.abs(np.asarray(torque_nm, float))
    v = np.asarray(velocity_rad_s, float)
    sign = 1.0 if float(np.sum(v)) >= 0 else -1.0
    y = sign * v

    def cost(b: float) -> float:
        r = replay_velocity(tau, k, tp_s, b, 0.0, sample_time_s) - y
        return float(r @ r)

    g = max(float(first_guess_nm), 1e-9)
    grid = np.linspace(0.5 * g, 1.5 * g, 41)
    costs = [cost(b) for b in grid]
    j = int(np.argmin(costs))
    res = optimize.minimize_scalar(cost, method="bounded",
                                   bounds=(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]),
                                   options=dict(xatol=1e-5 * g))
    return float(res.x)
