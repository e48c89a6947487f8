"""Phase (ii) plan (eq. 2), the staircase (eq. 1), the PI rule (eq. 13) and the operator inputs."""

import math

import numpy as np
import pytest

from commissioning.errors import UsageError
from commissioning.method import Limits, TuningOptions, excitation, pi

TABLE1 = dict(torque_nm=10.0, speed_rad_s=300.0, position_rad=500.0, max_step_rad_s=200.0,
              motor_inertia_kg_m2=2.8e-4)


def test_table1_plan_exactly():
    levels = excitation.plan_levels(10.0, 300.0, 500.0, 2.8e-4)
    assert [round(lv.t_tot, 4) for lv in levels] == [1.6835, 1.7003]
    assert [round(lv.alpha, 4) for lv in levels] == [0.0100, 0.0198]
    assert levels[0].amplitude_nm == 10.0 and levels[1].amplitude_nm == 5.0
    assert levels[0].accel_bound_rad_s2 == pytest.approx(10.0 / (2 * 2.8e-4))
    assert levels[1].accel_bound_rad_s2 == pytest.approx(10.0 / (4 * 2.8e-4))


def test_table1_kp():
    kp, ti = pi.pi_gains(0.0173, 10.0, 200.0)
    assert round(kp, 3) == 0.050 and ti == 0.0173


def test_three_traits_is_the_trapezoid_with_peak_speed_and_travel():
    """Eq. 2 is the trapezoid: accelerate to v in t_a, coast, decelerate; travel = p."""
    a, v, p = 1234.0, 55.0, 77.0
    alpha, t_tot = excitation.three_traits(a, v, p)
    t_a = alpha * t_tot
    assert a * t_a == pytest.approx(v)
    assert v * (t_tot - t_a) == pytest.approx(p)  # area of the trapezoid


def test_law_samples_shape():
    lv = excitation.plan_levels(10.0, 300.0, 500.0, 2.8e-4)[0]
    law = excitation.law_samples(lv, 1e-3, -1.0)
    n_a = round(lv.t_a / 1e-3)
    assert law.size == round(lv.t_tot / 1e-3)
    assert np.all(law[:n_a] == -10.0) and np.all(law[-n_a:] == 10.0)
    assert np.all(law[n_a:-n_a] == 0.0)
    assert law.sum() == 0.0


def test_staircase_eq1():
    st = excitation.staircase(10.0, 20000, 2)
    assert st.size == 40000
    assert st[0] == st[1] == pytest.approx(0.0005)
    assert st[-1] == pytest.approx(10.0)
    assert np.all(np.diff(st) >= 0)


def test_limits_validate_and_name_the_field():
    Limits(**TABLE1)
    for field, bad in (("torque_nm", 0.0), ("speed_rad_s", -1.0), ("position_rad", math.inf),
                       ("motor_inertia_kg_m2", math.nan), ("max_step_rad_s", "x")):
        with pytest.raises(UsageError, match=field):
            Limits(**dict(TABLE1, **{field: bad}))
    with pytest.raises(UsageError, match="max_step_rad_s"):
        Limits(**dict(TABLE1, max_step_rad_s=301.0))


def test_options_validate():
    assert TuningOptions().omega_max(1e-3) == pytest.approx(math.pi / 5e-3)
    assert TuningOptions(omega_max_rad_s=300.0).omega_max(1e-3) == 300.0
    for kw in (dict(n_steps=0), dict(n_grid=2.5), dict(omega_min_rad_s=-1), dict(paper_mode="yes"),
               dict(omega_max_rad_s=0.05), dict(min_coherence=1.5)):
        with pytest.raises(UsageError):
            TuningOptions(**kw)
    d = TuningOptions(paper_mode=True).to_dict()
    assert TuningOptions.from_dict(d) == TuningOptions(paper_mode=True)


# --- the adaptive plan (default mode): a first short move measures the axis -------------------

def _run_default(plant_dict, seed=1):
    from commissioning.method import run_experiment
    from sim.axis import SimulatedAxis
    from sim.plant import load_plant

    plant = load_plant(plant_dict)
    axis = SimulatedAxis(plant, 1e-3, seed=seed)
    trace, info = run_experiment(axis, Limits(**TABLE1), TuningOptions())
    return plant, trace, info


RIGID = dict(Jm=2.8e-4, JL=0.007, Kf=0.05, Bm=0.032, i=5.0, te=2.5e-4, noise=3e-3)
#: Jtot 30 Jm, tp 1 s: the paper's plan (2 Jm) reaches 0.07 of the speed limit on it
HEAVY = dict(RIGID, JL=0.2, Bm=(2.8e-4 + 0.2 / 25))


@pytest.mark.parametrize("plant_dict", [RIGID, HEAVY])
def test_the_probe_measures_the_axis(plant_dict):
    plant, trace, info = _run_default(plant_dict)
    assert "probe" in trace.phase
    assert info["probe"]["inertia_kg_m2"] == pytest.approx(plant.total_inertia, rel=0.05)
    assert info["probe"]["damping_nm_s"] == pytest.approx(plant.Bm, rel=0.1)


def test_the_heavy_axis_uses_the_speed_and_travel_envelope_within_the_limits():
    plant, trace, info = _run_default(HEAVY)
    a = trace.arrays()
    speed = np.max(np.abs(a["velocity_rad_s"])) / TABLE1["speed_rad_s"]
    travel = np.max(np.abs(a["position_rad"] - a["position_rad"][0])) / TABLE1["position_rad"]
    assert 0.6 < speed <= 0.9  # the paper's plan: 0.067 (benchmark table), the supervisor keeps 0.9
    assert 0.2 < travel <= 0.95  # the paper's plan: 0.023
    assert not info["supervisor"]["acted"]  # the plan alone kept them


@pytest.mark.parametrize("damping", [0.0, 0.032, 2e-3])
def test_measured_plan_stays_within_the_share_of_the_speed_limit(damping):
    """An axis as light and free as the margin allows reaches at most the share of the speed
    limit on the measured level; its total time covers the share of the travel frictionless."""
    fit = excitation.ProbeFit(5.6e-4, damping, 0.05, 100)
    levels = excitation.plan_levels_measured(10.0, 300.0, 500.0, fit, 2.8e-4)
    lv = levels[0]
    j = fit.inertia_kg_m2 / (1 + excitation.PLAN_MARGIN)
    b = damping / (1 + excitation.PLAN_MARGIN)
    v = (lv.amplitude_nm / b * (1 - math.exp(-lv.t_a * b / j))) if b else lv.amplitude_nm * lv.t_a / j
    assert v <= excitation.PLAN_SPEED_SHARE * 300.0 * (1 + 1e-9)
    if not damping:  # the law's travel (accelerate, coast, decelerate) is the share of the travel
        assert v * (lv.t_tot - lv.t_a) == pytest.approx(excitation.PLAN_TRAVEL_SHARE * 500.0)
    # the second level keeps the paper's short push (its higher frequencies)
    assert levels[1].t_a <= lv.t_a and levels[1].amplitude_nm == lv.amplitude_nm


#: A nearly pure inertia with Coulomb friction (campaign seed 7, #5: Jtot 22 Jm, tp 4.8 s): the
#: law's deceleration, as long as its push, drove it back at up to 20 rad/s after friction took
#: speed in the coast, it did not come to rest within 3 s, and Jtot came out 7 % low
PURE_INERTIA = dict(Jm=4.6e-4, JL=0.155, i=4.0, Kf=0.093, Bm=0.0021, te=3e-4, noise=5e-3)


def test_the_moves_end_at_rest_and_give_the_inertia_of_a_nearly_pure_inertia():
    from commissioning.method import run_procedure
    from sim.axis import SimulatedAxis
    from sim.plant import load_plant

    plant = load_plant(PURE_INERTIA)
    axis = SimulatedAxis(plant, 1e-3, seed=5)
    result = run_procedure(axis, Limits(**dict(TABLE1, max_step_rad_s=None)), TuningOptions())
    assert not [w for w in result.warnings if "rest" in w], result.warnings
    a = axis.trace.arrays()
    phases = np.array(axis.trace.phase)
    threshold = result.noise.motion_threshold_rad_s
    for phase in excitation.EXCITATION_PHASES:
        v = a["velocity_rad_s"][phases == phase]
        tau = a["torque_nm"][phases == phase]
        # braked to rest: the record ends still, and the brake stays within the move's amplitude
        assert np.all(np.abs(v[-50:]) <= threshold), phase
        assert np.max(np.abs(tau)) <= TABLE1["torque_nm"] * (1 + 1e-12)
    assert np.max(np.abs(a["velocity_rad_s"])) <= 0.9 * TABLE1["speed_rad_s"]
    assert np.max(np.abs(a["position_rad"] - a["position_rad"][0])) <= 0.95 * TABLE1["position_rad"]
    jtot = result.model.jtot_kg_m2
    assert jtot == pytest.approx(plant.total_inertia, rel=0.02)
