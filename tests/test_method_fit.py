"""The identification's fit and checks on random axes of issue 12's class (benchmarks/campaign.py):
each case once gave a wrong figure without a word, or a refusal the data did not call for."""

import math
from pathlib import Path

import numpy as np
import pytest

from commissioning.method import TuningOptions, design, run_procedure
from commissioning.method.model import RationalFit, ResonanceMode
from commissioning.method.model_checks import extrema_on_fit
from commissioning.method.resonance import Pair
from sim.axis import SimulatedAxis
from sim.plant import PlantParameters, frf_extrema

from benchmarks import campaign

DATA = Path(__file__).parent / "data"


def test_a_flat_peak_is_the_fits_first_maximum_above_its_dip():
    """A heavily damped two-mass axis (seed 2026, #7 of the campaign): its peak rises 0.15 dB
    from 372 to 476 rad/s; read within three grid steps of the FRF's highest point it was 22 % low."""
    fit = RationalFit(k=3.455, tp=0.0295, tp_pole=0.02503, te=3.8e-4,
                      modes=(ResonanceMode(101.23, 0.2316, 389.72, 1.7664),), rms_error=0.006,
                      band_top_rad_s=628.3)
    w = np.geomspace(0.1, 628.3, 200)
    dense = np.geomspace(110.0, 628.3, 200001)
    true_peak = dense[np.argmax(np.abs(fit.response(dense)))]
    (p,) = extrema_on_fit([Pair(103.0, 372.0, 0.44, 1.36, 9.8)], fit, w, fit.response)
    assert p.omega_r == pytest.approx(true_peak, rel=1e-3)
    assert p.omega_a == pytest.approx(101.2, rel=0.02)


def test_modes_no_pair_shows_are_compared_on_one_band():
    """No dip/peak pair (a shallow one, 2 dB, at 353/481 rad/s: seed 2026, #9, its measured FRF
    in tests/data): the trial mode started at 30 rad/s was fitted up to 120 rad/s only and won
    on its smaller RMS error; the lag te went into tp, 4 % long."""
    x = np.loadtxt(DATA / "frf_shallow_mode.csv", delimiter=",")
    plant = PlantParameters(Jm=2.265e-4, JL=4.127e-3, i=7.0, Kf=0.134, Bm=0.025373, te=4.279e-4,
                            K=545.4, C=0.6382)
    d = design.design_from_frf(x[:, 0], x[:, 1] + 1j * x[:, 2], x[:, 3], 1e-3, 10.0, 200.0,
                               unreliable=x[:, 4] > 0)
    assert d.tp == pytest.approx(plant.total_inertia / plant.Bm, rel=0.01)
    assert d.k == pytest.approx(1.0 / plant.Bm, rel=0.01)


def _campaign_outcome(params, seed):
    plant = PlantParameters(**params)
    axis = SimulatedAxis(plant, campaign.SAMPLE_TIME_S, seed=seed)
    return plant, run_procedure(axis, campaign.limits_for(plant), TuningOptions())


#: Heavily viscous three-mass axis, tp 5.2 ms, first dip 69 rad/s (seed 2026, #42 of an earlier
#: draw): below an eighth of the dip the rigid-body lag turns the phase by 2.6-2.9 deg, and the
#: reliable points' tp was 16 % off a fit within 3 % ("disagrees with the reliable FRF points
#: ... by 11 %"); with moves braked to rest it passed, tp 3.4 % and Jtot 3.1 % long, unsaid
VISCOUS_LOW_DIP = dict(Jm=2.618e-4, JL=1.5225e-3, i=1.5, Kf=0.04696, Bm=0.25205, te=2.615e-4,
                       K=10.886, C=0.064312, J2=8.183e-4, K2=59.193, C2=0.117355, noise=6.71e-3,
                       tau_load=-0.022917)


def test_a_tp_the_reliable_points_cannot_resolve_is_tuned_and_named():
    plant, r = _campaign_outcome(VISCOUS_LOW_DIP, 2026042)
    assert r.model.k == pytest.approx(1.0 / plant.Bm, rel=0.02)
    caveat = [w for w in r.warnings if w.startswith("tp not checked")]
    assert caveat and "tp and Jtot may be off" in caveat[0]
    assert set(campaign.caveats(r, plant)) >= {"tp", "Jtot"}
    dips = [d for d, _ in frf_extrema(plant, 0.5, 700)]
    assert r.resonances and r.resonances[0].omega_a == pytest.approx(dips[0], rel=0.02)
    assert math.isfinite(r.pi.kp) and r.pi.kp > 0
