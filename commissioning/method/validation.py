"""Does the identified model explain the recorded motion? A last check before a result is trusted.

The FRF and its fit can be wrong together (for example when the friction removal is off, on a
friction-dominated axis, the FRF is distorted at exactly the frequencies the fit uses), so the
check is made in the time domain on the raw records: the first-order model of eq. 10 with the
identified stiction/Coulomb friction and load torque is driven by the recorded torque, and its
velocity is compared with the measured one. With resonances the first-order model speaks only
for the rigid-body motion, so the difference is low-passed below the first anti-resonance
(zero-phase) before it is measured.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np


def replay_velocity(torque_nm: np.ndarray, k: float, tp: float, kf_nm: float, load_nm: float,
                    sample_time_s: float, velocity0_rad_s: float = 0.0) -> np.ndarray:
    """Velocity of ``k/(tp s + 1)`` with stiction ``kf_nm`` and load ``load_nm``, torque held per cycle.

    Model: ``tp dv/dt = k (tau - kf sgn(v) - load) - v`` (eq. 10 with the friction of eq. 14);
    at rest the axis stays stuck while ``|tau - load| <= kf``. Exact per cycle between events
    (exponential step), with the speed clamped at zero when friction would reverse it.
    """
    decay = math.exp(-sample_time_s / tp)
    out = np.empty(len(torque_nm))
    v = float(velocity0_rad_s)
    for n, tau in enumerate(torque_nm):
        drive = tau - load_nm
        if v == 0.0 and abs(drive) <= kf_nm:
            out[n] = 0.0
            continue
        sign = math.copysign(1.0, v if v != 0.0 else drive)
        target = k * (drive - kf_nm * sign)
        v_next = target + (v - target) * decay
        if v_next * sign < 0.0:  # friction brought it to rest within the cycle
            v_next = 0.0
        v = v_next
        out[n] = v
    return out


def replay_error(records: Iterable[tuple[np.ndarray, np.ndarray]], k: float, tp: float,
                 kf_nm: float, load_nm: float, sample_time_s: float,
                 lowpass_rad_s: float | None = None) -> float:
    """RMS of (replayed - measured velocity) over RMS of the measured velocity, all records.

    Parameters
    ----------
    records : iterable of (torque_nm, velocity_rad_s) arrays, shape (n,) each
        The raw excitation records (commanded torque, measured velocity), each starting at rest.
    lowpass_rad_s : float, optional
        Corner of a second-order Butterworth low-pass applied forwards and backwards to the
        difference (half the first anti-resonance: the elastic modes are not the first-order
        model's to explain).
    """
    from scipy import signal

    sos = None
    if lowpass_rad_s is not None and lowpass_rad_s < math.pi / sample_time_s:
        sos = signal.butter(2, lowpass_rad_s, fs=2 * math.pi / sample_time_s, output="sos")
    err = 0.0
    ref = 0.0
    for torque, velocity in records:
        model = replay_velocity(np.asarray(torque, float), k, tp, kf_nm, load_nm, sample_time_s,
                                float(velocity[0]) if abs(velocity[0]) > 0 else 0.0)
        diff = model - velocity
        if sos is not None and diff.size > 12:
            diff = signal.sosfiltfilt(sos, diff)
        err += float(np.sum(diff ** 2))
        ref += float(np.sum(np.asarray(velocity, float) ** 2))
    return math.sqrt(err / ref) if ref > 0 else math.inf


def missing_cycles(velocity_rad_s: np.ndarray, position_rad: np.ndarray, sample_time_s: float,
                   position_resolution_rad: float = 0.0) -> np.ndarray:
    """Rows after which the record lacks a cycle of the drive: the position moved about twice
    what the speed explains in one cycle.

    The drive reports the cycle-mean speed of the cycle that ends at its sample, so from one
    row to the next ``position[k+1] - position[k] = Ts * velocity[k+1]`` up to the resolutions.
    A cycle the drive ran but the record has no row for (its measurement answered a SYNC the
    master did not see) makes that step about ``2 Ts * velocity``, and shifts every later
    sample by a cycle against the commands: a spoiled time axis that no flag shows.

    Parameters
    ----------
    velocity_rad_s, position_rad : array, one value per row
    sample_time_s : float
        Ts, s.
    position_resolution_rad : float
        One position count, rad: rows whose step is below 20 counts are not judged.

    Returns
    -------
    numpy array of int
        Indices ``k`` of the rows ``k -> k + 1`` whose step is more than 1.5 times
        ``Ts * velocity[k+1]`` (speeds above 1 rad/s only).
    """
    v = np.asarray(velocity_rad_s, float)
    p = np.asarray(position_rad, float)
    if v.size < 2:
        return np.empty(0, dtype=int)
    step = np.diff(p)
    expected = sample_time_s * v[1:]
    judged = (np.abs(v[1:]) > 1.0) & (np.abs(expected) > 20.0 * position_resolution_rad)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(judged, step / np.where(judged, expected, 1.0), 1.0)
    return np.nonzero(judged & (ratio > 1.5))[0]
