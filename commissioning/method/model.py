"""Phase (iv): the first-order model P(s) = k / (tp s + 1) of eq. 10 from an FRF on the grid.

k is the mean magnitude at the three lowest frequencies; tp = 1/omega_p with omega_p where the
magnitude first falls 3 dB below k. We take the exact half-power point, |H| = k/sqrt(2)
(20 log10 sqrt 2 = 3.0103 dB, where a first-order lag is at omega = 1/tp), and interpolate
linearly in (log omega, dB) between the two grid points around the crossing: the raw grid
point alone is up to a grid step (4.5 % with the paper's grid) off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import IdentificationError

HALF_POWER_DB = 20.0 * math.log10(math.sqrt(2.0))


def first_order_fit(omega_rad_s: np.ndarray, h: np.ndarray, n_low: int = 3,
                    skip: np.ndarray | None = None) -> tuple[float, float, float]:
    """Return ``(k, tp, omega_p)``: gain (rad/s)/Nm, time constant s, crossing rad/s.

    ``skip``: grid points not to trust (the excitation's spectral zeros); they are left out of
    the crossing search (a heavy rigid axis whose speed saturates at k tau_bar put a zero at
    3.6 rad/s, 4 dB low, and the plain rule read tp 0.28 s for 0.041 s).

    Raises
    ------
    IdentificationError
        When the magnitude never falls 3 dB below k on the grid, or k is not positive.
    """
    w = np.asarray(omega_rad_s, float)
    a = 20.0 * np.log10(np.abs(np.asarray(h)))
    if skip is not None and np.any(skip):
        keep = ~np.asarray(skip, bool)
        keep[:n_low] = True
        w, h, a = w[keep], np.asarray(h)[keep], a[keep]
    k = float(np.mean(np.abs(h[:n_low])))
    if not (math.isfinite(k) and k > 0):  # the speed never answered the torque (a flat record)
        raise IdentificationError(f"the measured response at the lowest frequencies is {k:g} rad/s/Nm: "
                                  "no static gain to fit")
    level = 20.0 * math.log10(k) - HALF_POWER_DB
    below = np.flatnonzero(a[n_low:] < level)
    if below.size == 0:
        raise IdentificationError(
            f"no -3 dB crossing on the grid up to {w[-1]:.4g} rad/s: cannot fit the time constant")
    i = int(below[0]) + n_low
    x0, x1 = math.log(w[i - 1]), math.log(w[i])
    y0, y1 = a[i - 1], a[i]
    x = x0 + (level - y0) * (x1 - x0) / (y1 - y0) if y1 != y0 else x1
    omega_p = math.exp(x)
    return k, 1.0 / omega_p, omega_p


def low_frequency_fit(omega_rad_s: np.ndarray, h: np.ndarray, omega_max_rad_s: float,
                      n_low: int = 3, skip: np.ndarray | None = None) -> tuple[float, float]:
    """First-order model from the band below ``omega_max_rad_s``: ``(k, tp)``.

    Least squares of 1/H(j omega) = (1 + j omega tp) / k over the grid points up to
    ``omega_max_rad_s`` (at least ``n_low + 2`` of them). At low frequency every plant of
    eqs. 14 and 18 is 1/(Bm + Jtot s) + O(s^2) (the whole inertia moves together), so this is
    the rigid-body part a resonance pair leaves: used when a dip bends the magnitude before it
    reaches -3 dB (the -3 dB point of the raw elastic FRF is 13 % late, that of the FRF times
    the eqs. 6-9 filters 40 % early).
    """
    w = np.asarray(omega_rad_s, float)
    sel = w <= omega_max_rad_s
    if skip is not None:  # points not to trust (the excitation's spectral zeros)
        sel &= ~np.asarray(skip, bool)
    if np.count_nonzero(sel) < n_low + 2:
        sel = np.zeros(w.size, bool)
        sel[:n_low + 2] = True
    g = 1.0 / np.asarray(h)[sel]
    ws = w[sel]
    # real part: 1/k, imaginary part: omega tp / k
    inv_k = float(np.mean(g.real))
    slope = float(np.sum(ws * g.imag) / np.sum(ws * ws))
    if inv_k <= 0:
        raise IdentificationError("the low-frequency FRF has a non-positive real part: no first-order model")
    return 1.0 / inv_k, slope / inv_k


@dataclass(frozen=True)
class ResonanceMode:
    """One dip/peak pair as a factor of the FRF with unit static gain (rad/s, dimensionless):

    M(s) = (wp^2/wz^2) (s^2 + 2 zz wz s + wz^2) / (s^2 + 2 zp wp s + wp^2)

    For a two-mass transmission wz, zz are the load's own mode with the motor held (the
    anti-resonance) and wp, zp the coupled mode (the resonance pole; with heavy damping well
    below the magnitude peak). The load's speed follows the motor's through
    Z(s) = (2 zz wz s + wz^2) / (s^2 + 2 zz wz s + wz^2) (spring and damper in parallel).
    """

    omega_zero: float
    zeta_zero: float
    omega_pole: float
    zeta_pole: float

    def response(self, omega_rad_s: np.ndarray) -> np.ndarray:
        s = 1j * np.asarray(omega_rad_s, float)
        wz, zz, wp, zp = self.omega_zero, self.zeta_zero, self.omega_pole, self.zeta_pole
        return (wp / wz) ** 2 * (s * s + 2 * zz * wz * s + wz * wz) / (s * s + 2 * zp * wp * s + wp * wp)

    def load_polynomials(self) -> tuple[list[float], list[float]]:
        """``(num, den)`` of Z(s), descending powers of s."""
        wz, zz = self.omega_zero, self.zeta_zero
        return [2 * zz * wz, wz * wz], [1.0, 2 * zz * wz, wz * wz]

    def to_dict(self) -> dict:
        return dict(omega_zero=self.omega_zero, zeta_zero=self.zeta_zero,
                    omega_pole=self.omega_pole, zeta_pole=self.zeta_pole)


@dataclass(frozen=True)
class RationalFit:
    """H(s) = k / (tp_pole s + 1) / (te s + 1) * prod M_j(s), fitted to a measured FRF.

    ``tp`` is the rigid-body time constant Jtot/Bm: the first-order Taylor coefficient of H at
    s = 0 without the lag te (tp_pole + sum 2 zp/wp - 2 zz/wz), the same quantity the -3 dB
    rule measures on a rigid plant. ``rms_error`` is the weighted RMS of the complex log error,
    ``rms_error_plain`` the same with every point counted alike.
    """

    k: float
    tp: float
    tp_pole: float
    te: float
    modes: tuple
    rms_error: float
    band_top_rad_s: float
    rms_error_plain: float = math.nan  # the same RMS with every point counted alike

    def response(self, omega_rad_s: np.ndarray) -> np.ndarray:
        s = 1j * np.asarray(omega_rad_s, float)
        out = self.k / (self.tp_pole * s + 1.0) / (self.te * s + 1.0)
        for m in self.modes:
            out = out * m.response(omega_rad_s)
        return out

    def polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` of H(s), descending powers of s."""
        num = np.array([self.k])
        den = np.polymul([self.tp_pole, 1.0], [self.te, 1.0])
        for m in self.modes:
            g = (m.omega_pole / m.omega_zero) ** 2
            num = np.polymul(num, g * np.array([1.0, 2 * m.zeta_zero * m.omega_zero, m.omega_zero ** 2]))
            den = np.polymul(den, [1.0, 2 * m.zeta_pole * m.omega_pole, m.omega_pole ** 2])
        return num, den

    def load_polynomials(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` of torque -> speed of the load behind mode ``j`` (times the gear
        ratio, so in motor-side rad/s): H(s) Z_j(s), where the mode's zeros (the load's own
        mode with the motor held) cancel. Predicting the load from the torque through this,
        not from the motor's speed through Z_j, keeps a small error of the motor's speed at
        the anti-resonance from being multiplied by the mode's quality factor."""
        num = np.array([self.k])
        den = np.polymul([self.tp_pole, 1.0], [self.te, 1.0])
        for i, m in enumerate(self.modes):
            g = (m.omega_pole / m.omega_zero) ** 2
            if i == j:
                num = np.polymul(num, g * np.array(m.load_polynomials()[0]))
            else:
                num = np.polymul(num, g * np.array([1.0, 2 * m.zeta_zero * m.omega_zero, m.omega_zero ** 2]))
            den = np.polymul(den, [1.0, 2 * m.zeta_pole * m.omega_pole, m.omega_pole ** 2])
        return num, den

    def to_dict(self) -> dict:
        out = dict(k=self.k, tp=self.tp, tp_pole=self.tp_pole, te=self.te,
                   modes=[m.to_dict() for m in self.modes], rms_error=self.rms_error,
                   band_top_rad_s=self.band_top_rad_s)
        if math.isfinite(self.rms_error_plain):  # (a file from before it has none)
            out["rms_error_plain"] = self.rms_error_plain
        return out

    @classmethod
    def from_dict(cls, d: dict) -> RationalFit:
        return cls(d["k"], d["tp"], d["tp_pole"], d["te"], tuple(ResonanceMode(**m) for m in d["modes"]),
                   d["rms_error"], d["band_top_rad_s"], d.get("rms_error_plain", math.nan))


def rational_fit(omega_rad_s: np.ndarray, h: np.ndarray, sigma_db: np.ndarray, pairs,
                 k0: float, tp0: float, sample_time_s: float,
                 skip: np.ndarray | None = None, band_top_rad_s: float | None = None) -> RationalFit:
    """Fit :class:`RationalFit` (one :class:`ResonanceMode` per dip/peak pair) to ``h`` up to 2.5 times
    the highest peak, by least squares on log(model/h) (magnitude and phase), each point
    weighted by its uncertainty (``sigma_db``, floored at 0.03 dB).

    ``pairs`` give the starting frequencies (``omega_a``, ``omega_r`` of each pair), ``k0``,
    ``tp0`` the starting first-order model; grid points in ``skip`` are left out (the
    excitation's spectral zeros); ``band_top_rad_s`` another top of the band (fits to be compared
    by their RMS error must share one). Several starts: with a heavily damped transmission or a large
    viscous friction the coupled pole lies far below the magnitude peak and mixes with the
    rigid-body pole, and one start finds a local minimum.
    """
    from scipy import optimize

    w = np.asarray(omega_rad_s, float)
    h = np.asarray(h, complex)
    top = min(float(w[-1]), 2.5 * max(p.omega_r for p in pairs)) if pairs else float(w[-1])
    if band_top_rad_s is not None:
        top = min(float(w[-1]), float(band_top_rad_s))
    sel = w <= top
    if skip is not None:
        sel &= ~np.asarray(skip, bool)
    ws, hs = w[sel], h[sel]
    weight = 1.0 / np.maximum(np.asarray(sigma_db, float)[sel] * math.log(10.0) / 20.0, 0.0035)
    n = len(pairs)

    def unpack(x):
        e = np.exp(x)
        modes = tuple(ResonanceMode(*e[3 + 4 * j:7 + 4 * j]) for j in range(n))
        return e[0], e[1], e[2], modes

    def model(x, om):
        k, tpp, te, modes = unpack(x)
        return RationalFit(k, math.nan, tpp, te, modes, math.nan, top).response(om)

    def residual(x):
        e = np.log(model(x, ws) / hs) * weight
        return np.concatenate([e.real, e.imag])

    s = 1j * ws

    def jacobian(x):
        # d log H / d x, analytic (x holds the logs of the parameters): the residual is log H
        # less a constant, and each factor's log differentiates on its own
        e = np.exp(x)
        d = np.empty((ws.size, x.size), complex)
        d[:, 0] = 1.0
        d[:, 1] = -e[1] * s / (e[1] * s + 1.0)
        d[:, 2] = -e[2] * s / (e[2] * s + 1.0)
        for j in range(n):
            wz, zz, wp, zp = e[3 + 4 * j:7 + 4 * j]
            nz = s * s + 2 * zz * wz * s + wz * wz
            dp = s * s + 2 * zp * wp * s + wp * wp
            d[:, 3 + 4 * j] = (2 * zz * wz * s + 2 * wz * wz) / nz - 2.0
            d[:, 4 + 4 * j] = 2 * zz * wz * s / nz
            d[:, 5 + 4 * j] = 2.0 - (2 * zp * wp * s + 2 * wp * wp) / dp
            d[:, 6 + 4 * j] = -2 * zp * wp * s / dp
        d *= weight[:, None]
        return np.concatenate([d.real, d.imag])

    # bounds: damping ratios up to 2 (an over-damped pair is two real poles)
    lo = [-np.inf, math.log(1e-5), math.log(1e-7)] + [math.log(w[0]), math.log(1e-3),
                                                       math.log(w[0]), math.log(1e-3)] * n
    hi = [np.inf, math.log(1e3), math.log(20 * sample_time_s)] + [math.log(w[-1]), math.log(2.0),
                                                                   math.log(w[-1]), math.log(2.0)] * n
    best = None
    for pole_factor, zeta_pole, tp_factor in ((1.0, 0.1, 1.0), (0.8, 0.4, 1.0), (0.6, 0.8, 0.5)):
        x0 = [math.log(k0), math.log(tp0 * tp_factor), math.log(sample_time_s / 4)]
        for p in pairs:
            x0 += [math.log(p.omega_a), math.log(0.1), math.log(p.omega_r * pole_factor),
                   math.log(zeta_pole)]
        x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
        r = optimize.least_squares(residual, x0, jac=jacobian, bounds=(lo, hi), x_scale=1.0, max_nfev=400)
        if best is None or r.cost < best.cost:
            best = r
    k, tpp, te, modes = unpack(best.x)
    tp = tpp + sum(2 * m.zeta_pole / m.omega_pole - 2 * m.zeta_zero / m.omega_zero for m in modes)
    # the RMS of the complex log error, each point weighted by its certainty (as in the fit):
    # a lightly damped peak's few uncertain points do not fail a fit every other point confirms
    # (k and tp within 0.1 % of the truth at an unweighted RMS of 0.09)
    err2 = np.abs(np.log(model(best.x, ws) / hs)) ** 2
    rms = float(np.sqrt(np.sum(weight**2 * err2) / np.sum(weight**2)))
    return RationalFit(float(k), float(tp), float(tpp), float(te), modes, rms, top,
                       float(np.sqrt(np.mean(err2))))

