"""A hypothesis strategy of realistic plants, and checks of the class against sim/plant.py's truth.

The class (all SI, around Table 1 of the paper; the operator's limits are Table 1's: 10 Nm,
300 rad/s, 500 rad, a 200 rad/s step, Ts = 1 ms):

- motor inertia Jm 1e-4..1e-3 kg m^2 (nameplate, exact);
- gear ratio i in {1, 2, 3, 5, 8, 10}; inertia ratio JL / (i^2 Jm) 0.3..10;
- mechanical time constant Jtot / Bm 10..100 ms (Bm follows);
- Coulomb friction (= stiction) Kf: Kf / Bm (the speed where Coulomb and viscous friction
  are equal) 0.3..5 rad/s (Table 1: 1.6), and at most 2 % of the torque limit. Plants where
  Coulomb friction dominates further are outside the class: the method may refuse them
  (test_property_method.py, the friction-dominated case), and the rate of plants identified
  is asserted over this class only;
- electrical lag te 0.1..0.5 ms;
- velocity noise 0..10 mrad/s RMS (the preset has 3);
- elastic plants: undamped anti-resonance sqrt(K / JL) from max(50, 5 / tp) rad/s up to where
  the resonance stays below 500 rad/s (the grid ends at pi / (5 Ts) = 628 rad/s), damping
  ratio 0.02..0.15 (C = 2 zeta sqrt(K JL)), keeping only resonances of more than 8 dB from
  dip to peak (shallower ones need no filter and are outside the class).

The tests below check that every plant drawn is valid, inside the class and has the truth the
identification is judged against (one dip/peak pair inside the grid for an elastic plant, with
a visible resonance).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from sim.plant import PlantParameters, dc_gain, frf, frf_extrema, time_constant

TORQUE_LIMIT_NM = 10.0
SPEED_LIMIT_RAD_S = 300.0
POSITION_LIMIT_RAD = 500.0
MAX_STEP_RAD_S = 200.0
SAMPLE_TIME_S = 1e-3
OMEGA_MIN_RAD_S = 0.1
OMEGA_MAX_RAD_S = math.pi / (5 * SAMPLE_TIME_S)
RESONANCE_MAX_RAD_S = 500.0
KF_OVER_BM_MAX_RAD_S = 5.0


def log_uniform(low: float, high: float) -> st.SearchStrategy[float]:
    return st.floats(math.log(low), math.log(high)).map(math.exp)


@st.composite
def realistic_plants(draw, elastic: bool | None = None, noise_max: float = 10e-3) -> PlantParameters:
    """A plant of the realistic class above; ``elastic`` None draws either kind."""
    if elastic is None:
        elastic = draw(st.booleans())
    jm = draw(log_uniform(1e-4, 1e-3))
    i = draw(st.sampled_from([1.0, 2.0, 3.0, 5.0, 8.0, 10.0]))
    ratio = draw(log_uniform(0.3, 10.0))
    jl = ratio * i**2 * jm
    jtot = jm + jl / i**2
    tp = draw(log_uniform(0.01, 0.1))
    bm = jtot / tp
    params = dict(
        Jm=jm, JL=jl, i=i, Bm=bm,
        Kf=min(draw(log_uniform(0.3, KF_OVER_BM_MAX_RAD_S)) * bm, 0.02 * TORQUE_LIMIT_NM),
        te=draw(st.floats(1e-4, 5e-4)),
        noise=draw(st.floats(0.0, noise_max)),
    )
    if elastic:
        w_low = max(50.0, 5.0 / tp)
        w_high = RESONANCE_MAX_RAD_S / math.sqrt(1.0 + ratio)
        if w_low >= w_high:
            w_low = 0.9 * w_high
        w_a = draw(log_uniform(w_low, w_high))
        zeta = draw(st.floats(0.02, 0.15))
        k = jl * w_a**2
        params.update(K=k, C=2.0 * zeta * math.sqrt(k * jl))
        plant = PlantParameters(**params)
        # a resonance worth a filter: well above 6 dB from dip to peak (at the undamped
        # frequencies, close to the true extrema); shallow ones are outside the class
        h = np.abs(frf(plant, np.array([w_a, w_a * math.sqrt(1.0 + ratio)])))
        assume(h[1] / h[0] > 2.5)
        return plant
    return PlantParameters(**params)


# --- the class against the truth --------------------------------------------------------
@given(realistic_plants())
@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_every_plant_is_valid_and_in_class(plant):
    assert 1e-4 <= plant.Jm <= 1e-3
    assert 0.3 - 1e-9 <= plant.JL / (plant.i**2 * plant.Jm) <= 10.0 + 1e-9
    assert 0.01 * (1 - 1e-9) <= time_constant(plant) <= 0.1 * (1 + 1e-9)
    assert math.isclose(dc_gain(plant), 1.0 / plant.Bm)
    assert plant.breakaway_torque <= 0.02 * TORQUE_LIMIT_NM * (1 + 1e-9)
    assert plant.Kf / plant.Bm <= KF_OVER_BM_MAX_RAD_S * (1 + 1e-9)
    assert plant.noise <= 10e-3
    # the low-frequency FRF is the first-order model k / (tp s + 1) the method fits
    low = frf(plant, np.array([OMEGA_MIN_RAD_S]))[0]
    assert abs(abs(low) - dc_gain(plant)) < 0.01 * dc_gain(plant)


@given(realistic_plants(elastic=True))
@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_elastic_plants_have_one_visible_resonance_inside_the_grid(plant):
    pairs = frf_extrema(plant, omega_min=1.0, omega_max=2000.0)
    assert len(pairs) == 1
    dip, peak = pairs[0]
    assert OMEGA_MIN_RAD_S < dip < peak < 0.9 * OMEGA_MAX_RAD_S
    h = np.abs(frf(plant, np.array([dip, peak])))
    assert h[1] / h[0] > 2.0  # at least 6 dB from dip to peak: a resonance worth a filter
    # the dip sits near the undamped anti-resonance sqrt(K/JL)
    assert abs(dip / math.sqrt(plant.K / plant.JL) - 1.0) < 0.1


@given(realistic_plants(elastic=False))
@settings(max_examples=15, deadline=None, derandomize=True, database=None)
def test_rigid_plants_have_no_resonance(plant):
    assert frf_extrema(plant, omega_min=1.0, omega_max=2000.0) == []
