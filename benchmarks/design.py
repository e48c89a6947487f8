"""The design step every FRF-based method shares: filters, first-order fit and PI.

The one place where the benchmark calls the method's design, so that PRBS/Welch, the chirp and
the ideal (the true model) get exactly the rules our tool applies: it is
:func:`commissioning.method.design.design_from_frf`, the composition the method's own analysis
uses, in the tool's default mode. Not repeated here: the analysis' coherence gate on the band
of the fit (the alternatives' coherences are not on the same footing) and its margins and
predicted step (the benchmark measures those on the plant instead).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from commissioning.method import setpoint
from commissioning.method.design import StiffRequest, design_from_frf
from commissioning.method.resonance import magnitude_uncertainty_db

from .common import LIMITS, BenchLimits, Tuning

DESIGN_SOURCE = ("`commissioning.method.design.design_from_frf` in the tool's default mode (the stiff "
                 "PI, GM 10 dB, PM 45°, Ms 1.6) and its set-point filter "
                 "(`commissioning.method.setpoint`)")


def sigma_db_from_coherence(coherence: np.ndarray, n_averages) -> np.ndarray:
    """The method's magnitude uncertainty (dB) from a coherence over ``n_averages`` averages
    (scalar or per frequency); no separate signal-to-noise term."""
    coh = np.asarray(coherence, float)
    n = np.broadcast_to(np.asarray(n_averages, int), coh.shape)
    out = np.empty(coh.shape)
    for k in np.unique(n):
        sel = n == k
        out[sel] = magnitude_uncertainty_db(coh[sel], np.full(sel.sum(), np.inf), int(k))
    return out


def design(omega_rad_s: np.ndarray, frf: np.ndarray, sample_time_s: float,
           limits: BenchLimits = LIMITS, sigma_db: np.ndarray | None = None,
           evaluate: Callable[[np.ndarray], np.ndarray] | None = None,
           filters: bool = True) -> Tuning:
    """Biquads, first-order model and PI from an FRF, by the method's own design.

    Parameters
    ----------
    omega_rad_s, frf : arrays, shape (m,)
        Frequencies (rad/s, increasing) and the FRF torque -> speed ((rad/s)/Nm).
    sigma_db : array, shape (m,), optional
        Uncertainty of |H| in dB for the pair detection; zero (an exact FRF) if not given.
    evaluate : callable, optional
        FRF at any frequencies, to refine the dip and the peak between points (the method's
        default, a linear interpolation of ``frf``, if not given).
    filters : bool
        False: the same design (model, PI, set-point filter), with its biquads left out: a
        reference of what the filters add or cost.
    """
    w = np.asarray(omega_rad_s, float)
    sig = np.zeros(w.shape) if sigma_db is None else np.asarray(sigma_db, float)
    d = design_from_frf(w, np.asarray(frf, complex), sig, sample_time_s, limits.torque_nm,
                        limits.max_step_rad_s, evaluate=evaluate, stiff=StiffRequest())
    biquads = [(q.b0, q.b1, q.b2, q.a1, q.a2) for q in d.biquads] if filters else []
    sp = []
    if d.pi_rule == "stiff":
        num, den = d.fit.polynomials() if d.fit is not None else ([d.k], [d.tp, 1.0])
        spd = setpoint.design_setpoint_filter(num, den, d.kp, d.ti, biquads, limits.torque_nm,
                                              sample_time_s, limits.max_step_rad_s, d.fit)
        sp = setpoint.coefficients(spd.biquads)
    return Tuning(kp=d.kp, ti_s=d.ti, biquads=biquads,
                  k=d.k, tp_s=d.tp, resonances=[(p.omega_a, p.omega_r) for p in d.pairs],
                  looked_for_pairs=filters, setpoint_biquads=sp)
