"""The optimum: the best PI, filters and set-point filter under the tool's constraints, found by
brute force on the TRUE plant (no experiment, no model error).

The same objective as the tool's default (:func:`commissioning.method.design.stiff_design`: the
smallest peak speed drop under a load-torque step keeping GM 10 dB, PM 45 deg, Ms 1.6, here
with no guard band and a grid twice as fine), on the exact response of the sampled axis
(:func:`benchmarks.closed_loop.sampled_frf`, one cycle of delay); the filter candidates sit on
the true coupled modes, then the tool's phase leads (:func:`commissioning.method.design.lead_candidates`); the set-point filter
(:func:`commissioning.method.setpoint.design_setpoint_filter`) on the true transfer functions of
motor and load. What a tool that knew the plant exactly would write.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import signal

from commissioning.method import design, margins, pi, resonance, setpoint
from commissioning.method.model import ResonanceMode
from sim.plant import frf_extrema, linear_model, time_constant

from ..closed_loop import sampled_frf
from ..common import LIMITS, BenchLimits, Outcome, Tuning, method_grid


@dataclass
class TrueModel:
    """The true plant in the set-point filter's terms: its modes, the load's response."""

    modes: list
    load_num: np.ndarray
    load_den: np.ndarray

    def load_polynomials(self, j: int):
        return self.load_num, self.load_den


def true_transfer(plant, output_state: int, scale: float = 1.0):
    """num/den (descending powers of s) of torque -> the speed in ``output_state``."""
    a, b, _, n = linear_model(plant)
    c = np.zeros((1, n))
    c[0, output_state] = scale
    num, den = signal.ss2tf(a, b[:, None], c, np.zeros((1, 1)))
    num = np.trim_zeros(np.where(np.abs(num[0]) < 1e-12 * np.max(np.abs(num[0])), 0.0, num[0]), "f")
    return num, den


def true_model(plant, sample_time_s: float) -> TrueModel | None:
    if not plant.elastic:
        return None
    a, _, _, _ = linear_model(plant)
    poles = sorted((p for p in np.linalg.eigvals(a) if p.imag > 1e-6), key=abs)
    grid = method_grid(sample_time_s)
    pairs = frf_extrema(plant, grid[0], grid[-1])
    modes = [ResonanceMode(dip, 0.05, abs(p), -p.real / abs(p)) for (dip, _), p in zip(pairs, poles)]
    load = 5 if plant.three_mass else 3
    num, den = true_transfer(plant, load, plant.i)
    return TrueModel(modes, num, den)


def run(bp, limits: BenchLimits = LIMITS, seed: int = 0) -> Outcome:
    ts = bp.sample_time_s
    t0 = time.perf_counter()
    w = np.geomspace(0.1, 0.98 * math.pi / ts, 800)
    loop0 = sampled_frf(bp.plant, w, ts) * np.exp(-1j * w * ts)
    tm = true_model(bp.plant, ts)
    kp_ref, ti_ref = limits.torque_nm / limits.max_step_rad_s, time_constant(bp.plant)
    targets = margins.ROBUSTNESS["normal"]

    def solve(bqs):
        return pi.stiff_pi(w, loop0, resonance.cascade_response(bqs, w, ts), ts, targets, kp_ref, ti_ref,
                           n_ti=2 * pi.N_TI, n_kp=2 * pi.N_KP)

    best, chosen = solve([]), []
    for m in (tm.modes if tm else []):  # per mode: none or the pole shift that drops least
        pick = None
        for factor in design.POLE_SHIFT_FACTORS:
            try:
                bq = resonance.pole_replacement_biquad(m.omega_pole, m.zeta_pole, factor, ts)
            except ValueError:
                continue
            r = solve(chosen + [bq])
            if r is not None and (best is None or r.peak_drop_rad_s_per_nm < best.peak_drop_rad_s_per_nm):
                best, pick = r, bq
        if pick is not None:
            chosen.append(pick)
    # then the tool's phase leads (design.lead_candidates): screened on the tool's grid, the best
    # two on this one; kept when the PI behind it drops less
    screened = []
    for bq in design.lead_candidates(ts):
        r = pi.stiff_pi(w, loop0, resonance.cascade_response(chosen + [bq], w, ts), ts, targets, kp_ref, ti_ref)
        if r is not None:
            screened.append((r.peak_drop_rad_s_per_nm, len(screened), bq))
    lead = None
    for _, _, bq in sorted(screened)[:2]:
        r = solve(chosen + [bq])
        if r is not None and (best is None or r.peak_drop_rad_s_per_nm < best.peak_drop_rad_s_per_nm):
            best, lead = r, bq
    if lead is not None:
        chosen.append(lead)
    coef = [(q.b0, q.b1, q.b2, q.a1, q.a2) for q in chosen]
    num, den = true_transfer(bp.plant, 1)
    spd = setpoint.design_setpoint_filter(num, den, best.kp, best.ti, coef, limits.torque_nm, ts,
                                          limits.max_step_rad_s, tm)
    tuning = Tuning(kp=best.kp, ti_s=best.ti, biquads=coef, setpoint_biquads=setpoint.coefficients(spd.biquads),
                    looked_for_pairs=False, note="brute force on the true plant")
    return Outcome("optimum (true plant, brute force)", tuning, 0.0, time.perf_counter() - t0, 0.0, 0.0, 0.0)
