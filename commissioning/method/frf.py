"""Phase (ii) analysis: frequency grid (eqs. 3-5), friction removal, H1 / H2 / Hv and coherence.

Each record is one move from rest to rest, so the plain Fourier sum of the whole record at any
omega needs no window. With sample k holding the torque of cycle k and the speed measured at
its end (the mean speed over the cycle), the ratio of the sums is the exact discrete-time
response of the sampled axis (zero-order hold and the cycle-mean speed included); it differs
from the continuous FRF by sinc^2(omega Ts / 2) in magnitude and not at all in phase.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def frequency_grid(omega_min_rad_s: float, omega_max_rad_s: float, n: int) -> np.ndarray:
    """Eqs. 3-5: omega_i = 10^(W_i), W_i = log10(omega_min) + i Delta, i = 0..N, rad/s."""
    lo, hi = np.log10(omega_min_rad_s), np.log10(omega_max_rad_s)
    delta = (hi - lo) / n  # eq. 5
    return 10.0 ** (lo + delta * np.arange(n + 1))  # eqs. 3-4


def compensate_friction(torque_nm: np.ndarray, velocity_rad_s: np.ndarray, kf_nm: float,
                        load_nm: float, threshold_rad_s: float) -> np.ndarray:
    """Torque minus friction and load where the axis moves; zero where it is at rest, Nm.

    Moving means |speed| above the motion threshold; there the plant sees
    tau - Kf sgn(speed) - L. At rest the friction balances whatever torque there is, so the
    frictionless equivalent input is zero.
    """
    tau = np.asarray(torque_nm, dtype=float)
    v = np.asarray(velocity_rad_s, dtype=float)
    moving = np.abs(v) > threshold_rad_s
    return np.where(moving, tau - kf_nm * np.sign(v) - load_nm, 0.0)


def phasors(omega_rad_s: np.ndarray, n: int, sample_time_s: float) -> np.ndarray:
    """exp(-j omega k Ts) for k = 0..n-1, shape (len(omega), n), by running products (exact to
    a few 1e-13 for the record lengths here, and several times faster than ``exp``)."""
    z = np.exp(-1j * np.asarray(omega_rad_s, dtype=float) * sample_time_s)
    out = np.empty((z.size, n), dtype=complex)
    out[:, 0] = 1.0
    if n > 1:
        np.cumprod(np.broadcast_to(z[:, None], (z.size, n - 1)), axis=1, out=out[:, 1:])
    return out


def fourier_sums(x: np.ndarray, omega_rad_s: np.ndarray, sample_time_s: float,
                 table: np.ndarray | None = None) -> np.ndarray:
    """sum_k x_k exp(-j omega k Ts) for every omega; x of shape (n,) or (n, m); result (len(omega), m).

    ``table``: precomputed :func:`phasors` with at least n columns.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    n = x.shape[0]
    if table is None or table.shape[1] < n:
        table = phasors(omega_rad_s, n, sample_time_s)
    return table[:, :n] @ x


@dataclass
class SpectralSums:
    """Auto and cross spectra summed over the records, at each frequency.

    guu, gyy real; guy = sum conj(U) Y. ``n_records`` records; ``noise_power`` is the expected
    sum of |N|^2 of white velocity noise of the standstill RMS (sigma^2 times the samples).
    """

    omega_rad_s: np.ndarray
    guu: np.ndarray
    gyy: np.ndarray
    guy: np.ndarray
    n_records: int
    noise_power: float


Record = tuple  # (u, y) or (u, y, segments): see spectral_sums


def busy_segments(torque_nm: np.ndarray, velocity_rad_s: np.ndarray, threshold_rad_s: float,
                  min_rest: int = 50, margin: int = 10) -> list[tuple[int, int]]:
    """``[start, end)`` spans of a record outside its long rests.

    A rest is a run of at least ``min_rest`` samples with zero (compensated) input and the
    speed within the motion threshold: the axis is stuck, its true speed is zero and the
    samples only carry sensor noise. Leaving them out of the Fourier sums is the same as
    reading them as exactly zero (``margin`` samples of each rest are kept beside the motion).
    """
    u = np.asarray(torque_nm)
    v = np.asarray(velocity_rad_s)
    quiet = (u == 0.0) & (np.abs(v) <= threshold_rad_s)
    spans, n, i = [], len(u), 0
    start = 0
    while i < n:
        if quiet[i]:
            j = i
            while j < n and quiet[j]:
                j += 1
            if j - i >= min_rest:
                end = min(i + margin, n)
                if end > start:
                    spans.append((start, end))
                start = max(j - margin, end)
            i = j
        else:
            i += 1
    if start < n:
        spans.append((start, n))
    return spans


def spectral_sums(records: Sequence[Record], omega_rad_s: np.ndarray,
                  sample_time_s: float, noise_rms_rad_s: float = 0.0) -> SpectralSums:
    """Sum |U|^2, |Y|^2 and conj(U) Y over records of (input torque Nm, speed rad/s).

    A record may carry a third item, its ``[start, end)`` spans (:func:`busy_segments`): the
    Fourier sums then run over those samples only, each span with its own time offset.
    """
    w = np.asarray(omega_rad_s, dtype=float)
    guu = np.zeros(w.size)
    gyy = np.zeros(w.size)
    guy = np.zeros(w.size, complex)
    n_samples = 0
    pieces = []
    for rec in records:
        u, y = np.asarray(rec[0], float), np.asarray(rec[1], float)
        spans = rec[2] if len(rec) > 2 else [(0, len(u))]
        pieces.append((u, y, spans))
    longest = max((b - a for _, _, sp in pieces for a, b in sp), default=1)
    table = phasors(w, max(longest, 1), sample_time_s)
    for u, y, spans in pieces:
        U = np.zeros(w.size, complex)
        Y = np.zeros(w.size, complex)
        for a, b in spans:
            uy = fourier_sums(np.column_stack([u[a:b], y[a:b]]), w, sample_time_s, table)
            shift = np.exp(-1j * w * a * sample_time_s)
            U += shift * uy[:, 0]
            Y += shift * uy[:, 1]
            n_samples += b - a
        guu += np.abs(U) ** 2
        gyy += np.abs(Y) ** 2
        guy += np.conj(U) * Y
    return SpectralSums(w, guu, gyy, guy, len(records), noise_rms_rad_s**2 * n_samples)


def h1(s: SpectralSums) -> np.ndarray:
    """H1 = Guy / Guu (unbiased by output noise), (rad/s)/Nm."""
    return s.guy / s.guu


def h2(s: SpectralSums) -> np.ndarray:
    """H2 = Gyy / Gyu (unbiased by input noise), (rad/s)/Nm."""
    return s.gyy / np.conj(s.guy)


def hv(s: SpectralSums) -> np.ndarray:
    """Hv (Vold, Crowley, Rocklin 1984): the total-least-squares FRF of the summed spectra.

    The eigenvector of the smallest eigenvalue of [[Guu, Gyu], [Guy, Gyy]] gives
    Hv = (Gyy - Guu + sqrt((Guu - Gyy)^2 + 4 |Guy|^2)) / (2 Gyu); |H1| <= |Hv| <= |H2|.
    """
    d = s.gyy - s.guu
    return (d + np.sqrt(d * d + 4.0 * np.abs(s.guy) ** 2)) / (2.0 * np.conj(s.guy))


def coherence(s: SpectralSums) -> np.ndarray:
    """Ordinary coherence |Guy|^2 / (Guu Gyy) over the records (1 with one record)."""
    return np.abs(s.guy) ** 2 / (s.guu * s.gyy)


def snr(s: SpectralSums) -> np.ndarray:
    """Measured speed power over the expected power of the standstill noise at each frequency
    (inf for a noiseless sensor)."""
    if s.noise_power <= 0:
        return np.full(s.omega_rad_s.shape, np.inf)
    return s.gyy / s.noise_power


@dataclass
class FrequencyResponse:
    """The measured FRF on a grid: Hv (the estimate), H1, H2, coherence and SNR."""

    omega_rad_s: np.ndarray
    hv: np.ndarray
    h1: np.ndarray
    h2: np.ndarray
    coherence: np.ndarray
    snr: np.ndarray
    input_power: np.ndarray  # Guu summed over the records, (Nm s)^2


def estimate(records: Sequence[tuple[np.ndarray, np.ndarray]], omega_rad_s: np.ndarray,
             sample_time_s: float, noise_rms_rad_s: float = 0.0) -> FrequencyResponse:
    """All estimates at once on ``omega_rad_s`` from friction-compensated records."""
    s = spectral_sums(records, omega_rad_s, sample_time_s, noise_rms_rad_s)
    return FrequencyResponse(s.omega_rad_s, hv(s), h1(s), h2(s), coherence(s), snr(s), s.guu)


def input_notches(input_power: np.ndarray, fraction: float = 1e-3, half_width: int = 3) -> np.ndarray:
    """Grid points in a spectral zero of the excitation: Guu below ``fraction`` of its largest
    value within ``half_width`` grid points (boolean mask).

    Both levels of the three-traits law have their zeros at the same multiples of
    2 pi / (t_tot - t_a) = 2 pi speed / travel (3.77 rad/s for Table 1's limits). A grid point
    that falls on one sees, as input, only what the friction compensation left of the torque;
    the records disagree there (coherence 0.6-0.9 where the neighbours have 0.99+) and the
    ratio is off by up to 30 %.
    """
    g = np.asarray(input_power, float)
    m = g.size
    local = np.array([g[max(i - half_width, 0):i + half_width + 1].max() for i in range(m)])
    return g < fraction * local


@dataclass
class RigidBodyReference:
    """k and tp of 1/H = (1 + j omega tp)/k from the reliable points of a low band
    (:func:`rigid_body_reference`), with their 1-sigma; nan when too few points."""

    k: float
    tp: float
    sigma_k: float
    sigma_tp: float
    n_points: int  # reliable points used
    n_band: int  # points of the band


def rigid_body_reference(omega_rad_s: np.ndarray, h: np.ndarray, rel_sigma: np.ndarray,
                         reliable: np.ndarray, omega_top_rad_s: float, min_points: int = 5,
                         sigma_floor: float = 1e-3) -> RigidBodyReference:
    """Weighted least squares of 1/H = (1 + j omega tp)/k over the ``reliable`` grid points up to
    ``omega_top_rad_s``, each weighted by its own uncertainty (``rel_sigma``: relative 1-sigma
    of H, in magnitude and phase alike, floored at ``sigma_floor``).

    Re(1/H) = 1/k and Im(1/H) = omega tp/k are two independent weighted fits; the 1-sigma of k
    and tp follows from theirs. Below an eighth of the first anti-resonance and of the -3 dB
    point every plant of eqs. 14 and 18 is this rigid-body part within a few per cent, so a
    fit of the method that disagrees with it rests on something the reliable data do not show.
    """
    w = np.asarray(omega_rad_s, float)
    band = w <= omega_top_rad_s
    sel = band & np.asarray(reliable, bool) & np.isfinite(np.asarray(h, complex))
    n = int(np.count_nonzero(sel))
    nan = math.nan
    if n < min_points:
        return RigidBodyReference(nan, nan, nan, nan, n, int(np.count_nonzero(band)))
    g = 1.0 / np.asarray(h, complex)[sel]
    ws = w[sel]
    s = np.maximum(np.asarray(rel_sigma, float)[sel], sigma_floor) * np.abs(g)
    wt = 1.0 / s**2
    a = float(np.sum(wt * g.real) / np.sum(wt))
    var_a = 1.0 / float(np.sum(wt))
    b = float(np.sum(wt * ws * g.imag) / np.sum(wt * ws * ws))
    var_b = 1.0 / float(np.sum(wt * ws * ws))
    if not (a > 0 and b > 0):
        return RigidBodyReference(nan, nan, nan, nan, n, int(np.count_nonzero(band)))
    k, tp = 1.0 / a, b / a
    rel_a2, rel_b2 = var_a / a**2, var_b / b**2
    return RigidBodyReference(k, tp, k * math.sqrt(rel_a2), tp * math.sqrt(rel_a2 + rel_b2), n,
                              int(np.count_nonzero(band)))


@dataclass
class InertiaReference:
    """Jtot of 1/H = Bm + j omega Jtot from the imaginary part alone (:func:`inertia_reference`),
    kg m^2, with its 1-sigma; nan when too few points."""

    jtot: float
    sigma_jtot: float
    n_points: int
    omega_low_rad_s: float
    omega_top_rad_s: float
    bm: float = math.nan  # Re(1/H) over the same points, Nm s/rad (what is left of Bm)
    sigma_bm: float = math.nan


def inertia_reference(omega_rad_s: np.ndarray, h: np.ndarray, rel_sigma: np.ndarray,
                      reliable: np.ndarray, omega_top_rad_s: float, min_points: int = 5,
                      sigma_floor: float = 1e-3) -> InertiaReference:
    """Weighted least squares of Im(1/H) = omega Jtot over the ``reliable`` grid points up to
    ``omega_top_rad_s`` (weights as :func:`rigid_body_reference`).

    The inertia is what the data give best when the viscous friction is too small to measure:
    the real part of 1/H is Bm (a few 1e-4 Nm s/rad on a nearly frictionless axis) plus
    whatever the Coulomb friction compensation left, which moves in phase with the speed; the
    imaginary part is omega Jtot (plus omega Bm te for the torque lag, exactly, on a rigid axis)
    at every frequency below the first anti-resonance.
    """
    w = np.asarray(omega_rad_s, float)
    sel = (w <= omega_top_rad_s) & np.asarray(reliable, bool) & np.isfinite(np.asarray(h, complex))
    n = int(np.count_nonzero(sel))
    if n < min_points:
        return InertiaReference(math.nan, math.nan, n, math.nan, float(omega_top_rad_s))
    g = 1.0 / np.asarray(h, complex)[sel]
    ws = w[sel]
    s = np.maximum(np.asarray(rel_sigma, float)[sel], sigma_floor) * np.abs(g)
    wt = 1.0 / s**2
    b = float(np.sum(wt * ws * g.imag) / np.sum(wt * ws * ws))
    var_b = 1.0 / float(np.sum(wt * ws * ws))
    a = float(np.sum(wt * g.real) / np.sum(wt))
    sigma_a = math.sqrt(1.0 / float(np.sum(wt)))
    if not b > 0:
        return InertiaReference(math.nan, math.nan, n, float(ws[0]), float(omega_top_rad_s), a, sigma_a)
    return InertiaReference(b, math.sqrt(var_b), n, float(ws[0]), float(omega_top_rad_s), a, sigma_a)
