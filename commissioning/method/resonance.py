"""Phase (iii): anti-resonance / resonance pairs and the biquads of eqs. 6-9.

Detection works on |Hv| in dB on the grid. A pair is a local minimum (dip, omega_a) followed
by the next local maximum (peak, omega_r) whose rise above the dip is both at least
``min_rise_db`` and many times the uncertainty of the two magnitudes (from the coherence over
the records and the signal-to-noise ratio). Noise makes wiggles of the size of that uncertainty
and the lag of te only bends the magnitude down, so neither fires. Each extremum is then refined
between grid points on the data themselves (the Fourier sums can be taken at any omega).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pair:
    """One anti-resonance / resonance pair: frequencies rad/s, magnitudes (rad/s)/Nm, R, F."""

    omega_a: float
    omega_r: float
    mag_a: float
    mag_r: float
    rise_db: float

    @property
    def R(self) -> float:
        """Eq. 7: R = omega_a/omega_r + omega_r/omega_a."""
        return self.omega_a / self.omega_r + self.omega_r / self.omega_a

    @property
    def F(self) -> float:
        """Eq. 8: F = 10^(A_r/20) / 10^(A_a/20) = |H(omega_r)| / |H(omega_a)|."""
        return self.mag_r / self.mag_a


def magnitude_uncertainty_db(coherence: np.ndarray, snr: np.ndarray, n_records: int) -> np.ndarray:
    """Standard deviation of 20 log10 |H|, dB, from the coherence over ``n_records`` records
    and from the speed's signal-to-noise ratio (whichever is larger)."""
    g2 = np.clip(np.asarray(coherence, float), 1e-12, 1.0)
    rel_coh = np.sqrt((1.0 - g2) / (2.0 * max(n_records, 1) * g2))
    with np.errstate(divide="ignore"):
        rel_snr = 1.0 / np.sqrt(np.asarray(snr, float))
    return 20.0 / math.log(10.0) * np.maximum(rel_coh, rel_snr)


#: A minimum after a peak is a dip of its own (it bounds the peak search of the dip before)
#: when the magnitude falls to it from the peak by at least this, dB (and by the uncertainty)
SEPARATION_DB = 1.0


def find_pairs(omega_rad_s: np.ndarray, h: np.ndarray, sigma_db: np.ndarray,
               min_rise_db: float = 3.0, n_sigma: float = 8.0, max_pairs: int = 2,
               input_power: np.ndarray | None = None, notch_fraction: float = 1e-4,
               skip: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Grid indices ``(i_dip, i_peak)`` of the significant dip/peak pairs, by frequency.

    Parameters
    ----------
    omega_rad_s, h : arrays, shape (m,)
        Grid (rad/s) and FRF.
    sigma_db : array, shape (m,)
        Uncertainty of the magnitude in dB (:func:`magnitude_uncertainty_db`).
    min_rise_db, n_sigma : float
        A peak must rise above its dip by at least ``min_rise_db`` and by ``n_sigma`` times the
        combined uncertainty of the two points.
    max_pairs : int
        At most this many pairs (the drive has four biquad slots, two per pair); the most
        prominent are kept.
    input_power : array, shape (m,), optional
        Input auto-spectrum Guu (optional; :func:`.loop_design.design_loop` does not pass it: both
        levels of the three-traits law have their spectral zeros at the same multiples of
        2 pi / (t_tot - t_a) = 2 pi speed/travel, 3.8 rad/s apart, so above ~100 rad/s the grid
        points fall in and out of notches 100x deep while the ratio stays good). A dip or peak
        where it is below ``notch_fraction`` of its largest value within three grid points is
        skipped. A dip and a peak on neighbouring grid points are no pair either (narrower than
        the grid resolves; :func:`design.design_from_frf` also drops pairs whose refined dip and
        peak are closer than a grid step).
    skip : bool array, shape (m,), optional
        Grid points that are neither dip nor peak nor bound one (the excitation's spectral
        zeros, :func:`.frf.input_notches`: one such point 6 dB high split a pair in two).
    """
    if skip is not None and np.any(skip):
        keep = np.flatnonzero(~np.asarray(skip, bool))
        sub = find_pairs(np.asarray(omega_rad_s)[keep], np.asarray(h)[keep], np.asarray(sigma_db)[keep],
                         min_rise_db, n_sigma, max_pairs,
                         None if input_power is None else np.asarray(input_power)[keep], notch_fraction)
        return [(int(keep[i]), int(keep[j])) for i, j in sub]
    a = 20.0 * np.log10(np.abs(h))
    m = a.size
    minima = [i for i in range(1, m - 1) if a[i] < a[i - 1] and a[i] <= a[i + 1]]
    maxima = [i for i in range(1, m - 1) if a[i] > a[i - 1] and a[i] >= a[i + 1]]
    pairs = []
    for i_dip in minima:
        # the highest maximum before the next dip deeper than this one... take the next peak
        later = [j for j in maxima if j > i_dip]
        if not later:
            continue
        # among the maxima up to the next minimum that is deeper, or that a significant peak
        # separates from this one (it rises min_rise_db above this dip, and the magnitude falls
        # from it to that minimum by SEPARATION_DB and n_sigma uncertainties: a dip of its own;
        # a three-mass axis's first pair was read as its first dip and its second peak), the
        # highest
        bound = m
        for j in (j for j in minima if j > i_dip):
            i_top = i_dip + int(np.argmax(a[i_dip:j + 1]))
            top = float(a[i_top])
            fall = max(SEPARATION_DB, n_sigma * math.hypot(sigma_db[i_top], sigma_db[j]))
            if a[j] < a[i_dip] or (top - a[i_dip] >= min_rise_db and top - a[j] >= fall):
                bound = j
                break
        cands = [j for j in later if j < bound] or [later[0]]
        i_peak = max(cands, key=lambda j: a[j])
        rise = a[i_peak] - a[i_dip]
        sig = math.hypot(sigma_db[i_dip], sigma_db[i_peak])
        if i_peak - i_dip < 2:
            continue
        if input_power is not None and any(
                input_power[i] < notch_fraction * np.max(input_power[max(i - 3, 0):i + 4])
                for i in (i_dip, i_peak)):
            continue
        if rise >= min_rise_db and rise >= n_sigma * sig:
            pairs.append((i_dip, i_peak, rise))
    # drop pairs sharing a peak: keep the deepest dip
    best: dict[int, tuple[int, int, float]] = {}
    for p in pairs:
        if p[1] not in best or p[2] > best[p[1]][2]:
            best[p[1]] = p
    kept = sorted(best.values(), key=lambda p: -p[2])[:max_pairs]
    return [(p[0], p[1]) for p in sorted(kept)]


def refine_extremum(evaluate: Callable[[np.ndarray], np.ndarray], omega_lo: float,
                    omega_hi: float, kind: str, n: int = 41) -> tuple[float, float]:
    """Refine a dip (``kind="min"``) or a peak (``"max"``) of |H| between two frequencies.

    ``evaluate(omega)`` returns the FRF estimate at any frequencies (rad/s). A fine log grid
    of ``n`` points, then a least-squares parabola in (log omega, dB) over the points near the
    best one. Returns ``(omega, |H|)``.
    """
    w = np.geomspace(omega_lo, omega_hi, n)
    a = 20.0 * np.log10(np.abs(evaluate(w)))
    sgn = 1.0 if kind == "min" else -1.0
    j = int(np.argmin(sgn * a))
    # a parabola in (log omega, dB) by least squares over the points around the best one
    # whose level is within a third of the window's range: flat extrema are located by their
    # shape, not by the wiggles of single points
    x = np.log(w)
    near = np.abs(a - a[j]) <= max(np.ptp(a) / 3.0, 1e-9)
    near &= np.abs(np.arange(n) - j) <= n // 2
    if np.count_nonzero(near) >= 5:
        c2, c1, _ = np.polyfit(x[near], a[near], 2)
        if c2 * sgn > 0:
            xv = -c1 / (2 * c2)
            if x[0] <= xv <= x[-1]:
                wv = float(np.exp(xv))
                return wv, float(np.abs(evaluate(np.array([wv]))[0]))
    return float(w[j]), float(10 ** (a[j] / 20))


# --- biquads -----------------------------------------------------------------------------


#: The biquad that passes its input through: (b0, b1, b2, a1, a2) = (1, 0, 0, 0, 0), a0 = 1; what
#: an unused filter slot of the drive holds.
PASS_THROUGH = (1.0, 0.0, 0.0, 0.0, 0.0)

@dataclass(frozen=True)
class Biquad:
    """A continuous biquad num_s/den_s (descending powers of s) and its discrete form at Ts.

    Discrete: H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2), as the drive runs it
    (direct form II transposed, docs/drive-interface.md).
    """

    kind: str  # eqs. 6-9: "notch" or "peak"; the default's "notch", "pole-shift", "lead"
    omega_rad_s: float
    num_s: tuple[float, float, float]
    den_s: tuple[float, float, float]
    b0: float
    b1: float
    b2: float
    a1: float
    a2: float

    def to_dict(self) -> dict:
        return dict(kind=self.kind, omega_rad_s=self.omega_rad_s, num_s=list(self.num_s),
                    den_s=list(self.den_s), b0=self.b0, b1=self.b1, b2=self.b2, a1=self.a1,
                    a2=self.a2)

    @classmethod
    def from_dict(cls, d: dict) -> Biquad:
        return cls(d["kind"], d["omega_rad_s"], tuple(d["num_s"]), tuple(d["den_s"]),
                   d["b0"], d["b1"], d["b2"], d["a1"], d["a2"])

    @property
    def ba(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([self.b0, self.b1, self.b2]), np.array([1.0, self.a1, self.a2])


def bilinear_prewarped(num_s, den_s, omega0_rad_s: float, sample_time_s: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear (Tustin) transform with pre-warping at ``omega0``: s = K (z-1)/(z+1),
    K = omega0 / tan(omega0 Ts / 2), so the discrete response equals the continuous one at
    omega0. Returns (b, a) with a[0] = 1, coefficients of z^0, z^-1, z^-2."""
    if not 0 < omega0_rad_s * sample_time_s < math.pi:
        raise ValueError(f"cannot pre-warp at {omega0_rad_s} rad/s with Ts = {sample_time_s} s")
    K = omega0_rad_s / math.tan(omega0_rad_s * sample_time_s / 2.0)

    def tr(p):
        p0, p1, p2 = p  # p0 s^2 + p1 s + p2
        return np.array([p0 * K * K + p1 * K + p2, 2.0 * (p2 - p0 * K * K), p0 * K * K - p1 * K + p2])

    b, a = tr(num_s), tr(den_s)
    return b / a[0], a / a[0]


def pair_biquads(pair: Pair, sample_time_s: float) -> list[Biquad]:
    """Eqs. 6 and 9: the notch at omega_r and the peak at omega_a, discretised at Ts."""
    R, F = pair.R, pair.F
    wr, wa = pair.omega_r, pair.omega_a
    out = []
    for kind, w, num, den in (
            ("notch", wr, (1.0, wr / F, wr * wr), (1.0, R * wr, wr * wr)),  # eq. 6
            ("peak", wa, (1.0, R * wa, wa * wa), (1.0, wa / F, wa * wa))):  # eq. 9
        b, a = bilinear_prewarped(num, den, w, sample_time_s)
        out.append(Biquad(kind, w, tuple(float(x) for x in num), tuple(float(x) for x in den),
                          float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2])))
    return out


def biquad_stable(bq: Biquad) -> bool:
    """True when both roots of z^2 + a1 z + a2 lie strictly inside the unit circle."""
    return bool(np.all(np.abs(np.roots([1.0, bq.a1, bq.a2])) < 1.0))


def cascade_response(biquads, omega_rad_s: np.ndarray, sample_time_s: float) -> np.ndarray:
    """Frequency response of the discrete biquads in series at omega (rad/s).

    ``biquads``: :class:`Biquad` records, or ``(b0, b1, b2, a1, a2)`` tuples as the drive holds them.
    """
    z1 = np.exp(-1j * np.asarray(omega_rad_s, float) * sample_time_s)
    out = np.ones(z1.shape, complex)
    for bq in biquads:
        b0, b1, b2, a1, a2 = (bq.b0, bq.b1, bq.b2, bq.a1, bq.a2) if isinstance(bq, Biquad) else bq
        out *= (b0 + b1 * z1 + b2 * z1 * z1) / (1.0 + a1 * z1 + a2 * z1 * z1)
    return out


def pole_replacement_biquad(omega_pole: float, zeta_pole: float, factor: float,
                            sample_time_s: float, zeta_new: float = 0.7) -> Biquad:
    """A biquad whose zeros cancel a resonance pole (omega_pole, zeta_pole) of the plant and whose
    poles sit at ``factor * omega_pole`` with damping ``zeta_new``; unit static gain, so the
    gain at high frequency is ``factor**2``. ``factor = 1`` is a notch of depth
    zeta_pole/zeta_new. The filter adds no lightly damped pole of its own, so a shift of the
    plant's mode leaves a well-damped mismatch, not a new resonance.
    """
    wp, wn = omega_pole, factor * omega_pole
    g = (wn / wp) ** 2
    num = (g, g * 2.0 * zeta_pole * wp, g * wp * wp)
    den = (1.0, 2.0 * zeta_new * wn, wn * wn)
    w0 = min(wp, wn)
    b, a = bilinear_prewarped(num, den, w0, sample_time_s)
    return Biquad("notch" if factor == 1.0 else "pole-shift", w0, tuple(float(x) for x in num),
                  tuple(float(x) for x in den), float(b[0]), float(b[1]), float(b[2]),
                  float(a[1]), float(a[2]))


def lead_biquad(omega_zero: float, omega_pole: float, sample_time_s: float) -> Biquad:
    """A phase lead: a double real zero at ``omega_zero`` and a double real pole at
    ``omega_pole`` (> ``omega_zero``), unit static gain,

        B(s) = (s/omega_zero + 1)^2 / (s/omega_pole + 1)^2,

    i.e. a second-order section with Q 0.5 above and below (a drive's frequency/Q slot takes
    it, as it does a notch). Its phase peaks at sqrt(omega_zero omega_pole), where the bilinear
    transform is pre-warped, with 2 asin((r - 1)/(r + 1)) for r = omega_pole/omega_zero; its gain
    far above the pole is r^2."""
    if not 0 < omega_zero < omega_pole:
        raise ValueError(f"a lead needs 0 < zero < pole, got {omega_zero} and {omega_pole} rad/s")
    wz, wp = float(omega_zero), float(omega_pole)
    g = (wp / wz) ** 2
    num = (g, g * 2.0 * wz, g * wz * wz)
    den = (1.0, 2.0 * wp, wp * wp)
    w0 = math.sqrt(wz * wp)
    b, a = bilinear_prewarped(num, den, w0, sample_time_s)
    return Biquad("lead", w0, tuple(float(x) for x in num), tuple(float(x) for x in den),
                  float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2]))
