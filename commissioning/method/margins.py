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
    without_filters: Margins | None = None  # the same loop without the biquads (when there are some)

    def to_dict(self) -> dict:
        def num(x):
            return None if x is None or not math.isfinite(x) else float(x)
        d = dict(gain_margin_db=num(self.gain_margin_db), phase_margin_deg=num(self.phase_margin_deg),
                 crossover_rad_s=num(self.crossover_rad_s),
                 phase_crossover_rad_s=num(self.phase_crossover_rad_s), delay_s=self.delay_s)
        if self.without_filters is not None:
            d["without_filters"] = self.without_filters.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Margins:
        """Read ``to_dict``'s layout back (null margins: infinite, as computed)."""
        def margin(x):
            return math.inf if x is None else float(x)
        bare = d.get("without_filters")
        return cls(margin(d.get("gain_margin_db")), margin(d.get("phase_margin_deg")),
                   d.get("crossover_rad_s"), d.get("phase_crossover_rad_s"), d.get("delay_s"),
                   cls.from_dict(bare) if isinstance(bare, dict) else None)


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


def margins(omega_rad_s: np.ndarray, loop: np.ndarray, delay_s: float) -> Margins:
    """Margins of a loop gain sampled on an increasing grid (first crossings, interpolated in
    log omega). The phase is unwrapped from the lowest frequency."""
    w = np.asarray(omega_rad_s, float)
    mag_db = 20.0 * np.log10(np.abs(loop))
    ph = np.degrees(np.unwrap(np.angle(loop)))
    lw = np.log(w)

    def crossing(y, level):
        d = y - level
        idx = np.flatnonzero((d[:-1] > 0) & (d[1:] <= 0))
        if idx.size == 0:
            return None
        i = int(idx[0])
        f = d[i] / (d[i] - d[i + 1])
        return i, f, math.exp(lw[i] + f * (lw[i + 1] - lw[i]))

    gc = crossing(mag_db, 0.0)
    if gc is None:
        pm, wc = math.inf, None
    else:
        i, f, wc = gc
        pm = 180.0 + ph[i] + f * (ph[i + 1] - ph[i])
    pc = crossing(ph, -180.0)
    if pc is None:
        gm, wpc = math.inf, None
    else:
        i, f, wpc = pc
        gm = -(mag_db[i] + f * (mag_db[i + 1] - mag_db[i]))
    return Margins(gm, pm, wc, wpc, delay_s)
