"""Issue 3 on a two-mass axis: the supervisor keeps the speed limit when the spring, not the
torque, drives the motor speed.

A light, weakly damped load (JL = Jm, dip 243 rad/s, peak 353 rad/s): the plan, made for 2 Jm
(here exactly Jtot), gives a rigid-body speed of 295 rad/s and cuts the torque with the motor
at 222 rad/s on the backward swing of the oscillation. At zero torque the spring then gives
the motor back its energy: alone, the plan reaches 303.8 rad/s 12 cycles later, beyond the
300 rad/s limit, and the guard, which only reduced a torque along the motion, had nothing to
reduce (LimitTripError "speed 303.8 rad/s beyond the limit 300 rad/s in phase excitation1+").
The supervisor now brakes when the measured acceleration would carry the speed past its
margin. The plants where the property's class tripped the guard (1 in ~400 of the class; 4 in
1500 elastic ones) all have Jtot = 2 Jm, what the plan assumes, and a weakly damped load.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_property_method import assert_within_limits, limits_for
from test_property_plants import SAMPLE_TIME_S, SPEED_LIMIT_RAD_S

from commissioning import method
from commissioning.errors import IdentificationError
from commissioning.method import excitation
from commissioning.method.supervisor import Supervisor
from sim.axis import SimulatedAxis
from sim.physics import PlantSimulator
from sim.plant import PlantParameters

#: the plant of the report (drawn by the property's class)
LIGHT_WEAK_LOAD = dict(Jm=math.exp(-8.5), JL=0.00020346836901064417, Kf=0.004957504353332716,
                       Bm=0.004957504353332716, i=1.0, te=0.00013645729586186955,
                       K=12.182493960703473, C=0.006223383545982993, noise=0.001)

#: found by the property's class (hypothesis, not derandomized): the same on a geared axis,
#: JL / i^2 = Jm = 1e-4 kg m^2, zeta 0.02, dip 289 rad/s, peak 411 rad/s; the plan's rigid-body
#: speed is 300 rad/s, and in excitation2+ (5 Nm) the motor speed rose from 207 to 307 rad/s at
#: zero torque (LimitTripError "speed 306.9 rad/s ... in phase excitation2+")
GEARED_WEAK_LOAD = dict(Jm=1e-4, JL=0.01, Kf=0.002290220130077577, Bm=0.002290220130077577,
                        i=10.0, te=0.0003521124861449034, K=837.8090981385321,
                        C=0.11577972866705348, noise=0.0035)

#: found the same way: i = 5, JL / i^2 = Jm, zeta 0.02 (the plan alone: 309.9 rad/s in excitation2+)
GEARED_WEAK_LOAD_5 = dict(Jm=1e-4, JL=0.0025, Kf=0.0014935772921182537, Bm=0.002792132978363291,
                          i=5.0, te=0.0002083868676871471, K=187.28413201141905,
                          C=0.027370358566260633, noise=0.0)

PLANTS = {"light-weak-load": LIGHT_WEAK_LOAD, "geared-weak-load": GEARED_WEAK_LOAD,
          "geared-weak-load-5": GEARED_WEAK_LOAD_5}


def plan_alone_peak_speed(plant: PlantParameters) -> float:
    """Largest |motor speed| of the excitation moves (+ direction) played without the supervisor."""
    lim = limits_for(plant)
    peak = 0.0
    for level in excitation.plan_levels(lim.torque_nm, lim.speed_rad_s, lim.position_rad,
                                        lim.motor_inertia_kg_m2):
        sim = PlantSimulator(plant, SAMPLE_TIME_S, seed=0)
        law = excitation.law_samples(level, SAMPLE_TIME_S)[:200]  # the acceleration and after
        peak = max(peak, max(abs(sim.step(t).velocity_rad_s) for t in law))
    return peak


@pytest.mark.parametrize("name", PLANTS)
def test_the_plan_alone_breaks_the_speed_limit(name):
    """The case is real: without the supervisor the speed limit is passed."""
    assert plan_alone_peak_speed(PlantParameters(**PLANTS[name])) > SPEED_LIMIT_RAD_S


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", PLANTS)
def test_the_supervisor_keeps_the_limits_on_a_two_mass_axis(name, seed):
    # the paper's plan (2 Jm), which alone breaks the limit; the default mode's measured plan
    # stays further from it (test_the_measured_plan_keeps_the_limits_on_a_two_mass_axis)
    plant = PlantParameters(**PLANTS[name])
    axis = SimulatedAxis(plant, SAMPLE_TIME_S, seed=seed)
    try:
        r = method.run_procedure(axis, limits_for(plant), method.TuningOptions(paper_mode=True))
    except IdentificationError as exc:  # the analysis may refuse; the experiment kept the limits
        assert str(exc)
        r = None
    assert_within_limits(axis.trace)
    v = np.abs(axis.trace.arrays()["velocity_rad_s"])
    assert v.max() < 0.95 * SPEED_LIMIT_RAD_S  # braked in time, well before the limit itself
    if r is not None:
        assert r.supervisor.acted
        assert "speed-brake" in {e["kind"] for e in r.supervisor.events}


@pytest.mark.parametrize("name", PLANTS)
def test_the_measured_plan_keeps_the_limits_on_a_two_mass_axis(name):
    plant = PlantParameters(**PLANTS[name])
    axis = SimulatedAxis(plant, SAMPLE_TIME_S, seed=0)
    try:
        method.run_procedure(axis, limits_for(plant), method.TuningOptions())  # no LimitTripError
    except IdentificationError as exc:
        assert str(exc)
    assert_within_limits(axis.trace)
    assert np.abs(axis.trace.arrays()["velocity_rad_s"]).max() < 0.95 * SPEED_LIMIT_RAD_S


def test_a_speed_rising_at_zero_torque_is_braked():
    """The spring drives the motor: no torque to reduce, so it brakes with the full torque."""
    lim = method.Limits(10.0, 300.0, 500.0, 200.0, 2e-4)
    sup = Supervisor(lim, 1e-3, speed_margin=0.9)
    sup.new_move("excitation1+")
    assert sup.command(0.0, 0.0, 238.5, 3.0, 0.0) == 0.0  # no acceleration known yet
    # +24 rad/s per cycle: 262.5 + 2.5 x 24 = 322.5 rad/s ahead, beyond 270
    assert sup.command(0.0, 0.001, 262.5, 3.3, 0.0) == -10.0
    assert sup.events[-1]["kind"] == "speed-brake"
    # the same in the other direction, and a planned torque along the motion is overridden
    sup.new_move("excitation1-")
    sup.command(-5.0, 0.0, -238.5, -3.0, 0.0)
    assert sup.command(-5.0, 0.001, -262.5, -3.3, 0.0) == 10.0


def test_a_speed_that_stops_rising_or_stays_below_the_margin_is_not_braked():
    lim = method.Limits(10.0, 300.0, 500.0, 200.0, 2e-4)
    sup = Supervisor(lim, 1e-3, speed_margin=0.9)
    sup.new_move("excitation1+")
    sup.command(0.0, 0.0, 280.0, 3.0, 0.0)
    assert sup.command(0.0, 0.001, 279.0, 3.3, 0.0) == 0.0  # above the margin but falling
    sup.new_move("excitation1+")
    sup.command(0.0, 0.0, 200.0, 3.0, 0.0)
    assert sup.command(0.0, 0.001, 210.0, 3.2, 0.0) == 0.0  # 235 rad/s ahead: below 270
    assert not sup.events
