"""Axes outside the paper's two plants (issue 12): heavy loads, little viscous friction.

The plants are the ones the issue reports, run on the direct-physics axis with Table 1's
limits; each once failed (a crash, a tp 6.8 times too long, a refusal)."""

import numpy as np
import pytest

from commissioning.errors import IdentificationError
from commissioning.method import Limits, TuningOptions, run_procedure
from commissioning.method.model_checks import MODEL_FIRST_ORDER, MODEL_INERTIA
from sim.axis import SimulatedAxis
from sim.plant import PlantParameters, time_constant

TS = 1e-3


def limits_for(plant):
    return Limits(torque_nm=10.0, speed_rad_s=300.0, position_rad=500.0, max_step_rad_s=200.0,
                  motor_inertia_kg_m2=plant.Jm)


def tune(params, seed=1, **options):
    plant = PlantParameters(**params)
    return plant, run_procedure(SimulatedAxis(plant, TS, seed=seed), limits_for(plant),
                                TuningOptions(**options))


#: "commission: internal error: ValueError: zero-size array to reduction operation minimum":
#: a nearly frictionless heavy two-mass axis, tp = Jtot / Bm = 6.5 s (Kf / Bm 1900 rad/s)
CRASHED = dict(Jm=6.5e-4, JL=0.0125, i=10, Kf=0.23, Bm=1.2e-4, te=4.5e-4, noise=0.0042,
               K=22.9, C=0.0115)
#: Jtot 7 Jm: the speed saturates at k tau_bar = 213 rad/s and an excitation's spectral zero
#: at 22.6 rad/s fell below -3 dB: tp 0.276 s for 0.0405 s, then refused by the replay check
HEAVY_RIGID = dict(Jm=2.7e-4, JL=0.041, i=5, Kf=0.077, Bm=0.047, te=4.9e-4, noise=9e-4)
#: Jtot 5 Jm, tp 0.2 s: reported refused with the fit's tp 41 % off the reliable points
HEAVY_SLOW = dict(Jm=2.9e-4, JL=0.0315, i=5, Kf=0.028, Bm=0.0079, te=2.5e-4, noise=3e-3)


def test_nearly_frictionless_axis_is_tuned_on_its_inertia():
    plant, r = tune(CRASHED, pi_rule="paper")  # eq. 13 on the inertia model
    assert r.model.kind == MODEL_INERTIA
    assert r.model.jtot_kg_m2 == pytest.approx(plant.total_inertia, rel=0.02)
    assert r.model.tp / r.model.k == pytest.approx(r.model.jtot_kg_m2)
    assert any("tuned on the inertia" in w for w in r.warnings)
    assert r.pi.ti == r.model.tp and r.pi.kp == pytest.approx(10.0 / 200.0)
    # the predicted step is a few closed-loop time constants Jtot / Kp, not ten Ti
    assert r.prediction.time_s[-1] < 10 * r.pi.ti
    assert r.prediction.time_constant_s > 0


@pytest.mark.parametrize("params", [HEAVY_RIGID, HEAVY_SLOW], ids=["jtot-7jm", "jtot-5jm-tp-0.2s"])
def test_heavy_rigid_axes_have_k_and_tp(params):
    plant, r = tune(params)
    assert r.model.kind == MODEL_FIRST_ORDER
    assert r.model.k == pytest.approx(1.0 / plant.Bm, rel=0.02)
    assert r.model.tp == pytest.approx(time_constant(plant), rel=0.03)
    assert r.model.jtot_kg_m2 == pytest.approx(plant.total_inertia, rel=0.02)


# --- the step the axis can make (deliverable 4) ----------------------------------------------
#: k = 5 rad/s/Nm: within 10 Nm it holds at most 5 (10 - 0.1) = 49.5 rad/s
WEAK = dict(Jm=3e-4, JL=0.0075, i=5, Kf=0.1, Bm=0.2, te=2.5e-4, noise=3e-3)
#: Jtot 0.031 kg m^2, tp 1 s: a 200 rad/s step held ten Ti travels 2000 rad (the limit is 500)
HEAVY_LONG = dict(Jm=1e-3, JL=0.75, i=5, Kf=0.1, Bm=0.031, te=2.5e-4, noise=3e-3)


def run_with_step(params, step, seed=2):
    plant = PlantParameters(**params)
    limits = Limits(10.0, 300.0, 500.0, step, plant.Jm)
    return plant, run_procedure(SimulatedAxis(plant, TS, seed=seed), limits, TuningOptions())


def test_a_step_beyond_the_torque_limit_is_refused_with_the_figure():
    with pytest.raises(IdentificationError, match=r"200 rad/s step is beyond what the axis can make"
                       r".* holds at most 4\d\.\d+ rad/s"):
        run_with_step(WEAK, 200.0)


def test_a_step_beyond_the_travel_is_refused_with_the_figure():
    with pytest.raises(IdentificationError, match=r"needs [\d.]+ rad of travel .* beyond the 500 rad"):
        run_with_step(HEAVY_LONG, 200.0)


@pytest.mark.parametrize("params", [WEAK, HEAVY_LONG], ids=["torque-bound", "travel-bound"])
def test_without_max_step_the_step_is_what_the_axis_can_do_and_verifies(params):
    from benchmarks.campaign import simulate_verification

    plant, r = run_with_step(params, None)
    req = r.request
    assert not req["given"] and r.limits.max_step_rad_s == req["step_rad_s"]
    assert req["step_rad_s"] <= 0.8 * req["torque_bound_rad_s"] * (1 + 1e-9)
    assert req["step_rad_s"] < 200.0  # the 2/3 of the speed limit it was before
    assert req["travel_rad"] <= 500.0
    # the stiff PI; its set-point filter keeps that step within the torque
    assert r.pi.rule == "stiff" and r.prediction.peak_torque_nm < 10.0
    assert r.prediction.step_rad_s == req["step_rad_s"]
    v = simulate_verification(plant, r, TS, seed=5)
    assert v.passed, v.reason


#: A campaign plant (benchmarks/campaign.py, seed 1, #53): nearly frictionless two-mass axis
#: (Jtot 2.3 Jm, tp 5.9 s). The paper's plan covers the whole travel on it; braked at the
#: margin, the motor was pulled on by the load's spring at zero torque and the trace reached
#: -500.0 rad of the 500 rad limit (LimitTripError in excitation2-)
DRIFTING = dict(Jm=0.00024195548834707876, JL=0.01945506512284428, Kf=0.024861228894128232,
                Bm=9.277213456116898e-05, i=8.0, te=0.00039020307472249543, K=163.11717869001694,
                C=0.5960059437909967, noise=0.004838413345039069, tau_load=0.01143091115099262)


def test_a_braked_axis_pulled_on_by_its_load_is_braked_again():
    """The paper's plan (paper mode) drives it to the travel margin, where the supervisor
    brakes, and again when the spring pulls it on; the default mode's moves, planned on the
    probe and braked to rest, stay well inside the travel and give the inertia model."""
    from commissioning.method.experiment import run_experiment

    plant = PlantParameters(**DRIFTING)
    limits = Limits(10.0, 300.0, 500.0, None, plant.Jm)
    axis = SimulatedAxis(plant, TS, seed=1053)
    trace, info = run_experiment(axis, limits, TuningOptions(paper_mode=True))
    a = trace.arrays()
    assert np.max(np.abs(a["position_rad"] - a["position_rad"][0])) <= 0.95 * 500.0 + 1.0
    assert any(e["kind"] == "travel" for e in info["supervisor"]["events"])
    axis = SimulatedAxis(plant, TS, seed=1053)
    r = run_procedure(axis, limits, TuningOptions())
    a = axis.trace.arrays()
    assert np.max(np.abs(a["position_rad"] - a["position_rad"][0])) <= 0.8 * 500.0
    assert r.model["kind"] == MODEL_INERTIA
    assert r.model["jtot_kg_m2"] == pytest.approx(plant.total_inertia, rel=0.02)


#: A campaign plant (seed 2026, #47): two-mass, Jtot 21 Jm, tp 1.3 s, dip 59 rad/s; the
#: rational fit fails (RMS 0.15), the inertia model is right (Jtot -0.6 %), but its replay over
#: the whole band, two-mass ringing included, was 73 %: refused
HEAVY_TWO_MASS = dict(Jm=0.00019184705030680411, JL=0.38142038977271997, Kf=0.30284827996768715,
                      Bm=0.0031120048687950166, i=10.0, te=0.000166992403266915,
                      K=1313.8889024508526, C=7.460665849936276, noise=0.009762467026410432,
                      tau_load=0.12284384236793605)


def test_an_inertia_model_is_replayed_below_the_first_dip():
    plant = PlantParameters(**HEAVY_TWO_MASS)
    r = run_procedure(SimulatedAxis(plant, TS, seed=2026047),
                      Limits(10.0, 300.0, 500.0, None, plant.Jm), TuningOptions())
    assert r.model["kind"] == MODEL_INERTIA
    assert r.model["jtot_kg_m2"] == pytest.approx(plant.total_inertia, rel=0.02)
    assert r.model["replay_error"] <= 0.5
