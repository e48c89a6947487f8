"""The tuned velocity loop closed on the simulated elastic plants, with and without the filters,
at the gain of eq. 13 (``pi_rule="paper"``).

The loop is the drive's own discrete loop (PI backward Euler, biquads DF2T, clip, anti-windup)
around PlantSimulator (exact stick/slip physics, preset noise), a 0 -> 200 rad/s set-point
step from rest. The measure is the residual oscillation amplitude
(:func:`commissioning.method.response.residual_oscillation`): the speed after the rise
(t >= 60 ms) minus its best exponential settling, its largest Fourier component between
0.7 omega_a and 1.5 omega_r, in rad/s. It is taken on the motor speed (what the drive
measures) and on the load speed times the gear ratio (what the machine does).

What the numbers show (rad/s, motor / load):

- `elastic` (the paper's plant): no filters 0.18 / 0.25, the paper's eqs. 6-9 0.22 / 3.5.
  Without filters the loop hardly rings (0.1 % of the step): its least damped closed-loop
  mode has a damping ratio of 0.41. The paper's anti-notch at omega_a cancels the plant's
  anti-resonance, which is the load's own mode, and drives it. The default writes no filter
  here: every candidate within the margins rings more than none.
- `heavy`, `flexible` and `three-mass` (benchmarks/plants.py) ring more without filters; the
  default filters cut the load's ringing by a third to a half. They cannot remove it: a
  motor-side PI with biquads adds little damping to the load's own mode at the gain of eq. 13.
"""

import numpy as np
import pytest

from benchmarks.plants import by_name
from commissioning.method import Limits, TuningOptions, response, run_procedure
from sim.axis import SimulatedAxis
from sim.physics import PlantSimulator
from sim.plant import load_plant
from tests.support.procedure import tuned as shared_run

LIMITS = Limits(10.0, 300.0, 500.0, 200.0, 2.8e-4)


def plant_of(name):
    if name == "elastic":
        return load_plant("elastic"), 1e-3
    bp = by_name(name)
    return bp.plant, bp.sample_time_s


def tuned(name, seed, paper_mode=False):
    # the filter choice at eq. 13's gain (the stiff PI's filters: tests/test_method_stiffness.py);
    # the run once per session (test_method_procedure asserts on the same elastic runs)
    return shared_run(name, seed, paper_mode=paper_mode, pi_rule="paper")


def closed_loop(name, result, with_filters: bool, seed: int, n: int = 600):
    """``(time_s, motor speed, load speed x i, torque)`` of the loop on the simulated plant."""
    plant, ts = plant_of(name)
    return closed_loop_on(plant, ts, result, with_filters, seed, LIMITS, n)


def closed_loop_on(plant, ts, result, with_filters: bool, seed: int, limits: Limits, n: int = 600):
    """:func:`closed_loop` on any plant, with the operator's ``limits``."""
    sim = PlantSimulator(plant, ts, seed=seed)
    load_index = 5 if plant.three_mass else 3  # the last mass
    coef = [(b.b0, b.b1, b.b2, b.a1, b.a2) for b in result.biquads] if with_filters else []
    loop = response.DriveLoop(result.pi.kp, result.pi.ti, coef, limits.torque_nm, ts)
    load = []

    def step(tau):
        m = sim.step(tau)
        load.append(sim.state[load_index] * plant.i)
        return m.velocity_rad_s

    t, v, u = response.closed_loop_step(loop, step, limits.max_step_rad_s, n)
    return t, v, np.array(load), u


def ringing(result, t, v):
    lo = 0.7 * min(p["omega_a"] for p in result.resonances)
    hi = 1.5 * max(p["omega_r"] for p in result.resonances)
    return response.residual_oscillation(t, v, 0.06, lo, hi)


def motor_and_load(name, result, with_filters, seed):
    t, v, vl, _ = closed_loop(name, result, with_filters, seed)
    return ringing(result, t, v), ringing(result, t, vl)


@pytest.mark.parametrize("seed", range(3))
def test_both_loops_track_and_respect_the_torque_limit(seed):
    r = tuned("elastic", seed)
    for filt in (True, False):
        t, v, _, u = closed_loop("elastic", r, filt, seed)
        assert np.max(np.abs(u)) <= LIMITS.torque_nm
        assert np.mean(v[-100:]) == pytest.approx(LIMITS.max_step_rad_s, rel=0.01)
        tc, overshoot = response.step_metrics(t, v, LIMITS.max_step_rad_s)
        assert overshoot < 0.1


def test_residual_oscillation_measure_sees_a_ringing_mode():
    t = np.arange(1, 501) * 1e-3
    smooth = 200 * (1 - np.exp(-t / 0.02))
    ring = smooth + 3.0 * np.exp(-(t - 0.06).clip(0) / 1.0) * np.sin(190 * t)
    assert response.residual_oscillation(t, smooth, 0.06, 80, 300) < 0.05
    assert response.residual_oscillation(t, ring, 0.06, 80, 300) == pytest.approx(3.0 * 0.8, rel=0.2)


@pytest.mark.parametrize("seed", range(3))
def test_the_paper_plant_gets_no_filter_and_rings_little(seed):
    """The default writes no filter on the paper's elastic plant: the loop without one rings
    0.1 % of the step, and every candidate within the margins rings more."""
    r = tuned("elastic", seed)
    assert r.biquads == []
    motor, load = motor_and_load("elastic", r, False, seed)
    assert motor < 0.002 * LIMITS.max_step_rad_s and load < 0.002 * LIMITS.max_step_rad_s
    # the prediction on the fitted model agrees with the simulated plant within 20 %
    assert r.filters.without_filters_rad_s == pytest.approx(max(motor, load), rel=0.2)


def test_paper_filters_drive_the_load_at_its_anti_resonance():
    """Eqs. 6-9 as printed (paper mode): the anti-notch's lightly damped poles at omega_a."""
    r = tuned("elastic", 0, paper_mode=True)
    assert [b.kind for b in r.biquads] == ["notch", "peak"]
    _, load_f = motor_and_load("elastic", r, True, 0)
    _, load_n = motor_and_load("elastic", r, False, 0)
    assert load_f > 5 * load_n


@pytest.mark.parametrize("name", ["heavy", "flexible", "three-mass"])
def test_default_filters_cut_the_ringing_of_a_load_that_rings(name):
    """Measured at seed 1 (motor / load, rad/s): heavy 0.85 / 1.49 without, 0.64 / 1.02 with;
    flexible 3.8 / 21.9 and 4.4 / 11.6; three-mass 2.2 / 9.5 and 2.2 / 4.5. The motor's own
    ringing may grow a little: the load's is what the filters are chosen for."""
    r = tuned(name, 1)
    assert r.biquads and all(b.kind in ("notch", "pole-shift") for b in r.biquads)
    t, v_f, vl_f, u_f = closed_loop(name, r, True, 1)
    _, v_n, vl_n, _ = closed_loop(name, r, False, 1)
    load_f, load_n = ringing(r, t, vl_f), ringing(r, t, vl_n)
    assert load_f < 0.75 * load_n
    assert ringing(r, t, v_f) < 1.25 * ringing(r, t, v_n)
    # within the margins and the overshoot the choice allows, measured on the plant
    assert r.margins.gain_margin_db >= 12 and r.margins.phase_margin_deg >= 45
    assert response.step_metrics(t, v_f, LIMITS.max_step_rad_s)[1] <= \
        response.step_metrics(t, v_n, LIMITS.max_step_rad_s)[1] + 0.1
    assert np.max(np.abs(u_f)) <= LIMITS.torque_nm


#: Random plants (tests/test_property_plants.py's class) that once went wrong in the default
#: mode: a notch chosen from a misprediction that made the load ring 6x more (the load was
#: predicted from the motor's speed through Z(s), which multiplied small errors by the mode's
#: quality factor), and a rational fit in a local minimum (tp 17 % high; its coupled pole,
#: damping 0.79, sits next to the rigid-body pole).
ONCE_WRONG = [
    (dict(Jm=0.00041244610756786, JL=0.02639655088434304, Kf=0.036598815021798535,
          Bm=0.04958469677493746, i=8.0, te=0.0001051662546938351, K=2384.449370862808,
          C=0.3173420593595998, noise=0.0), 65535),
    (dict(Jm=0.0003799669841243825, JL=0.21222994240720527, Kf=0.2, Bm=0.25022664081964346,
          i=10.0, te=0.0004605157848306405, K=6525.953873606446, C=1.488625037944787,
          noise=5.960464477539063e-08), 414),
]


@pytest.mark.parametrize("params,seed", ONCE_WRONG, ids=["misprediction", "local-minimum"])
def test_random_plants_once_wrong(params, seed):
    from sim.plant import PlantParameters, time_constant

    plant = PlantParameters(**params)
    # no --max-step: the step the axis can make (the second holds 39 rad/s within 10 Nm: a
    # 200 rad/s step is refused)
    limits = Limits(10.0, 300.0, 500.0, None, plant.Jm)
    r = run_procedure(SimulatedAxis(plant, 1e-3, seed=seed), limits, TuningOptions(pi_rule="paper"))
    assert r.model.tp == pytest.approx(time_constant(plant), rel=0.02)
    sim_ring = {}
    for filt in (True, False):
        t, v, load, _ = closed_loop_on(plant, 1e-3, r, filt, 0, r.limits)
        sim_ring[filt] = max(ringing(r, t, v), ringing(r, t, load))
    assert sim_ring[True] <= 1.05 * sim_ring[False] + 1e-3  # never worse with the filters
    # the prediction the choice rests on matches the plant
    assert r.filters.without_filters_rad_s == pytest.approx(sim_ring[False], rel=0.35, abs=0.005)
