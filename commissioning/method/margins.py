"""Gain and phase margins of the drive's velocity loop from the measured FRF.

Loop gain L(omega) = C(e^{j omega Ts}) B(e^{j omega Ts}) H(omega) e^{-j omega d}, with H the
measured discrete-time response (torque of a cycle to the speed measured at its end), C the
discrete PI, B the discrete biquads and d the loop delay: the drive commands the torque of the
next cycle from the speed measured at the end of this one, so d = Ts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Margins:
    gain_margin_db: float  # inf when the phase never reaches -180 deg on the grid
    phase_margin_deg: float  # inf when |L| never reaches 1
    crossover_rad_s: float | None
    phase_crossover_rad_s: float | None
    delay_s: float
    # Ms, the peak of |1/(1 + L)| on the grid: the inverse of the shortest distance of the
    # Nyquist curve to -1 (Ms 1.6 guarantees GM >= 8.5 dB and PM >= 36 deg by itself)
    sensitivity_peak: float = math.nan
    without_filters: Margins | None = None  # the same loop without the biquads (when there are some)

    def to_dict(self) -> dict:
        def num(x):
            return None if x is None or not math.isfinite(x) else float(x)
        d = dict(gain_margin_db=num(self.gain_margin_db), phase_margin_deg=num(self.phase_margin_deg),
                 crossover_rad_s=num(self.crossover_rad_s),
                 phase_crossover_rad_s=num(self.phase_crossover_rad_s), delay_s=self.delay_s)
        if not math.isnan(self.sensitivity_peak):  # absent in results before it was computed
            d["sensitivity_peak"] = num(self.sensitivity_peak)
        if self.without_filters is not None:
            d["without_filters"] = self.without_filters.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Margins:
        """Read ``to_dict``'s layout back (null margins: infinite, as computed; no Ms: NaN)."""
        def margin(x):
            return math.inf if x is None else float(x)
        bare = d.get("without_filters")
        ms = d.get("sensitivity_peak", math.nan)
        return cls(margin(d.get("gain_margin_db")), margin(d.get("phase_margin_deg")),
                   d.get("crossover_rad_s"), d.get("phase_crossover_rad_s"), d.get("delay_s"),
                   math.inf if ms is None else float(ms), cls.from_dict(bare) if isinstance(bare, dict) else None)

    def meets(self, targets: MarginTargets) -> bool:
        """True when every margin is at least its target (and the loop crosses over at all)."""
        return (self.crossover_rad_s is not None and self.gain_margin_db >= targets.gain_margin_db
                and self.phase_margin_deg >= targets.phase_margin_deg
                and self.sensitivity_peak <= targets.sensitivity_peak)


@dataclass(frozen=True)
class MarginTargets:
    """What a loop must keep: gain margin dB, phase margin deg, sensitivity peak Ms (ratio)."""

    gain_margin_db: float
    phase_margin_deg: float
    sensitivity_peak: float

    def tightened(self, gain_db: float, phase_deg: float, sensitivity: float) -> MarginTargets:
        """Stricter targets by a guard band (dB, deg, and Ms lowered by ``sensitivity``)."""
        return MarginTargets(self.gain_margin_db + gain_db, self.phase_margin_deg + phase_deg,
                             self.sensitivity_peak - sensitivity)

    def to_dict(self) -> dict:
        return dict(gain_margin_db=self.gain_margin_db, phase_margin_deg=self.phase_margin_deg,
                    sensitivity_peak=self.sensitivity_peak)


#: ``--robustness``: what the stiff PI keeps on the measured loop (normal: the vendors' usual
#: GM 10 dB, PM 45 deg, Ms 1.6; low trades robustness for speed, high the other way)
ROBUSTNESS = {
    "low": MarginTargets(8.0, 40.0, 1.8),
    "normal": MarginTargets(10.0, 45.0, 1.6),
    "high": MarginTargets(12.0, 50.0, 1.4),
}


def phase_clearance_deg(loop: np.ndarray, max_gain: float) -> float:
    """The smallest distance of the loop's phase from -180 deg (mod 360) wherever its gain is
    between 1 and ``max_gain``; inf where it never is. A loop whose phase touches -180 deg at a
    gain of a few units keeps its gain margin on paper (no crossing) yet crosses on a plant a
    degree away: conditionally stable, unstable when the torque saturates the gain down."""
    x = np.asarray(loop, complex)
    mag = np.abs(x)
    sel = (mag >= 1.0) & (mag <= max_gain)
    if not np.any(sel):
        return math.inf
    ph = np.degrees(np.angle(x[sel]))
    return float(np.min(np.abs((ph % 360.0) - 180.0)))


def extension_grid(omega_rad_s: np.ndarray, sample_time_s: float) -> np.ndarray:
    """Frequencies above a log grid, at its spacing, up to 0.98 of Nyquist: the margins need the
    loop up to where the phase crosses -180 deg, often above the identification grid."""
    w = np.asarray(omega_rad_s, float)
    step = math.log10(w[1] / w[0])
    return 10 ** np.arange(math.log10(w[-1]) + step, math.log10(0.98 * math.pi / sample_time_s), step)


def loop_gain(omega_rad_s: np.ndarray, h: np.ndarray, controller: np.ndarray, filters: np.ndarray,
              delay_s: float) -> np.ndarray:
    """L = C B H e^{-j omega d} at each omega."""
    w = np.asarray(omega_rad_s, float)
    return controller * filters * h * np.exp(-1j * w * delay_s)


def _crossings(y: np.ndarray, level: float, lw: np.ndarray) -> list[tuple[int, float, float]]:
    """Where ``y`` crosses ``level`` either way: (index before, fraction, omega interpolated in
    log omega ``lw``)."""
    d = y - level
    idx = np.flatnonzero(((d[:-1] > 0) & (d[1:] <= 0)) | ((d[:-1] < 0) & (d[1:] >= 0)))
    out = []
    for i in idx:
        f = d[i] / (d[i] - d[i + 1])
        out.append((int(i), float(f), math.exp(lw[i] + f * (lw[i + 1] - lw[i]))))
    return out


def _crossing_points(d: np.ndarray) -> tuple[np.ndarray, ...]:
    """Where each row of ``d`` (a signal less a level) changes sign either way: (row, index
    before, fraction to the next sample) of every crossing."""
    a, b = d[..., :-1], d[..., 1:]
    rows, idx = np.nonzero(((a > 0) & (b <= 0)) | ((a < 0) & (b >= 0)))
    da, db = d[rows, idx], d[rows, idx + 1]
    return rows, idx, da / (da - db)


def meets(omega_rad_s: np.ndarray, loop: np.ndarray, targets: MarginTargets,
          log_omega: np.ndarray | None = None) -> bool:
    """``margins(omega_rad_s, loop, delay).meets(targets)``, worked out only as far as the answer
    needs (Ms first, then the phase margin, then the gain margins, each level's crossings at
    once): the same answer, element by element the same arithmetic, for a search that asks it
    thousands of times."""
    ms = float(np.max(1.0 / np.abs(1.0 + loop)))
    if not ms <= targets.sensitivity_peak:
        return False
    mag_db = 20.0 * np.log10(np.abs(loop))
    ph = np.degrees(np.unwrap(np.angle(loop)))
    _, i, f = _crossing_points((mag_db - 0.0)[None, :])
    if not i.size:
        return False  # no crossover
    p = ph[i] + f * (ph[i + 1] - ph[i])
    if np.any(np.abs((p % 360.0) - 180.0) < targets.phase_margin_deg):
        return False
    lo, hi = float(np.min(ph)), float(np.max(ph))
    levels = np.array([-180.0 - 360.0 * n for n in range(math.floor((-180.0 - hi) / 360.0),
                                                          math.ceil((-180.0 - lo) / 360.0) + 1)])
    if levels.size:
        _, i, f = _crossing_points(ph[None, :] - levels[:, None])
        if np.any(-(mag_db[i] + f * (mag_db[i + 1] - mag_db[i])) < targets.gain_margin_db):
            return False
    return True


def margins(omega_rad_s: np.ndarray, loop: np.ndarray, delay_s: float,
            log_omega: np.ndarray | None = None) -> Margins:
    """Margins of a loop gain sampled on an increasing grid, interpolated in log omega.

    The phase is unwrapped from the lowest frequency. The gain margin is the smallest over every
    crossing of -180 deg (mod 360, either way: a resonance the loop's gain lifts near -180 deg
    counts), the phase margin the smallest over every crossing of 0 dB; ``crossover_rad_s`` is
    the first 0 dB crossing (the bandwidth), ``phase_crossover_rad_s`` where the gain margin is
    smallest. ``log_omega``: ``np.log(omega_rad_s)`` when the caller has it (a search calls this
    thousands of times on one grid).
    """
    w = np.asarray(omega_rad_s, float)
    mag_db = 20.0 * np.log10(np.abs(loop))
    ph = np.degrees(np.unwrap(np.angle(loop)))
    lw = np.log(w) if log_omega is None else log_omega

    def crossings(y, level):
        return _crossings(y, level, lw)

    pm, wc = math.inf, None
    for i, f, wx in crossings(mag_db, 0.0):
        p = ph[i] + f * (ph[i + 1] - ph[i])
        margin = abs((p % 360.0) - 180.0)  # how far the phase is from -180 (mod 360)
        if wc is None:
            wc = wx
        pm = min(pm, margin)
    gm, wpc = math.inf, None
    lo, hi = float(np.min(ph)), float(np.max(ph))
    for n in range(int(math.floor((-180.0 - hi) / 360.0)), int(math.ceil((-180.0 - lo) / 360.0)) + 1):
        for i, f, wx in crossings(ph, -180.0 - 360.0 * n):
            g = -(mag_db[i] + f * (mag_db[i + 1] - mag_db[i]))
            if g < gm:
                gm, wpc = g, wx
    ms = float(np.max(1.0 / np.abs(1.0 + loop)))
    return Margins(gm, pm, wc, wpc, delay_s, ms)
