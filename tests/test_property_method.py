"""Property: over random realistic plants the experiment keeps the limits and the answer is
either right (within the tolerances below of sim/plant.py's truth) or an IdentificationError,
and most plants are identified: at least ``MIN_IDENTIFIED`` of the ``N_PLANTS`` drawn (a method
that refused every plant would keep the first two promises and fail this one).

Never a silent wrong answer. The procedure runs on ``commissioning.axis.SimulatedAxis`` (the
plant's physics, no bus). The plant class and the operator's limits: test_property_plants.py.

Tolerances (relative to the truth of the linear model):

- DC gain k = 1/Bm: 10 %;  time constant tp = Jtot/Bm: 15 %;
- static friction Kf: 25 % + 5 mNm (the paper's rule detects late: +4 % on its plant);
- elastic plants: exactly one resonance found, anti-resonance and resonance within 10 % of the
  dip and peak of the true FRF (``sim.plant.frf_extrema``); rigid plants: none. Pairs whose
  two filters together change the gain by at most 1 dB anywhere are not counted (a ripple
  taken for a dip and a peak at the same frequency: the notch and the peak cancel).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_property_plants import (
    MAX_STEP_RAD_S,
    POSITION_LIMIT_RAD,
    SAMPLE_TIME_S,
    SPEED_LIMIT_RAD_S,
    TORQUE_LIMIT_NM,
    realistic_plants,
)

from commissioning import method
from commissioning.errors import IdentificationError
from sim.axis import SimulatedAxis
from sim.plant import PlantParameters, dc_gain, frf_extrema, load_plant, time_constant

K_TOL = 0.10
TP_TOL = 0.15
KF_TOL, KF_ABS_NM = 0.25, 5e-3
OMEGA_TOL = 0.10
NEGLIGIBLE_DB = 1.0
#: Plants drawn, and how many of them must be identified within the tolerances (the method
#: identified 20 of 20 of this draw, and 40 of 40 of a longer one, when the bound was set; a
#: refusal is allowed, not the rule).
N_PLANTS = 20
MIN_IDENTIFIED = 18


def pair_effect_db(res) -> float:
    """Largest |gain| in dB of the pair of filters Hr Ha (eqs. 6, 9) over 0.1..1e4 rad/s."""
    wa, wr, R, F = res["omega_a"], res["omega_r"], res["R"], res["F"]
    s = 1j * np.logspace(-1, 4, 4000)
    hr = (s**2 + wr / F * s + wr**2) / (s**2 + R * wr * s + wr**2)
    ha = (s**2 + R * wa * s + wa**2) / (s**2 + wa / F * s + wa**2)
    return float(np.max(np.abs(20 * np.log10(np.abs(hr * ha)))))


def limits_for(plant):
    """Table 1's limits; the set-point step no larger than half what the torque limit holds
    against the viscous friction (a larger one the tool refuses as the operator's mistake)."""
    step = min(MAX_STEP_RAD_S, 0.5 * dc_gain(plant) * TORQUE_LIMIT_NM)
    return method.Limits(torque_nm=TORQUE_LIMIT_NM, speed_rad_s=SPEED_LIMIT_RAD_S,
                         position_rad=POSITION_LIMIT_RAD, max_step_rad_s=step,
                         motor_inertia_kg_m2=plant.Jm)


def assert_within_limits(trace):
    a = trace.arrays()
    assert np.max(np.abs(a["torque_nm"])) <= TORQUE_LIMIT_NM * (1 + 1e-12)
    assert np.max(np.abs(a["velocity_rad_s"])) <= SPEED_LIMIT_RAD_S
    assert np.max(np.abs(a["position_rad"] - a["position_rad"][0])) <= POSITION_LIMIT_RAD


def rel(estimate, truth):
    return abs(estimate / truth - 1.0)


class Refused(str):
    """The reason an IdentificationError gave (what :func:`check` returns for a refusal)."""


def check(plant, seed):
    """The result's dict when the plant was identified within the tolerances (asserted), or
    :class:`Refused` with the reason when the method refused it; the limits kept either way."""
    axis = SimulatedAxis(plant, SAMPLE_TIME_S, seed=seed)
    try:
        result = method.run_procedure(axis, limits_for(plant), method.TuningOptions())
    except IdentificationError as exc:
        assert str(exc)  # the tool says why
        assert_within_limits(axis.trace)
        return Refused(str(exc))
    assert_within_limits(axis.trace)
    r = result.to_dict()
    k, tp = r["model"]["k"], r["model"]["tp"]
    assert rel(k, dc_gain(plant)) < K_TOL, (k, dc_gain(plant))
    assert rel(tp, time_constant(plant)) < TP_TOL, (tp, time_constant(plant))
    kf = r["friction"]["kf"]
    assert abs(kf - plant.Kf) <= KF_TOL * plant.Kf + KF_ABS_NM, (kf, plant.Kf)
    # Resonances: the true one found; any other pair only a negligible filter (F <= 1 dB),
    # like a ripple of a noisy FRF taken for a dip and a peak.
    real = [x for x in r["resonances"] if pair_effect_db(x) > NEGLIGIBLE_DB]
    found = [(x["omega_a"], x["omega_r"]) for x in real]
    if plant.elastic:
        (dip, peak), = frf_extrema(plant, omega_min=1.0, omega_max=2000.0)
        assert len(found) == 1, (r["resonances"], (dip, peak))
        assert rel(found[0][0], dip) < OMEGA_TOL and rel(found[0][1], peak) < OMEGA_TOL, (found, dip, peak)
    else:
        assert found == [], r["resonances"]
    pi = r["pi"]
    assert math.isfinite(pi["kp"]) and pi["kp"] > 0 and math.isfinite(pi["ti"]) and pi["ti"] > 0
    return r


@pytest.mark.slow  # 20 identifications, about 10-17 s
def test_limits_kept_identification_true_or_refused_and_mostly_identified():
    outcomes = []

    @given(plant=realistic_plants(), seed=st.integers(0, 2**16))
    @settings(max_examples=N_PLANTS, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
    def one_plant(plant, seed):
        r = check(plant, seed)
        outcomes.append((plant, r))
        event("refused (IdentificationError)" if isinstance(r, Refused) else
              f"identified, {'elastic' if plant.elastic else 'rigid'}")

    one_plant()
    refusals = [f"{plant}: {r}" for plant, r in outcomes if isinstance(r, Refused)]
    assert len(outcomes) >= N_PLANTS - 2  # hypothesis drew the plants asked for
    assert len(outcomes) - len(refusals) >= MIN_IDENTIFIED, (
        f"{len(outcomes) - len(refusals)} of {len(outcomes)} plants identified; refused:\n"
        + "\n".join(refusals))


@pytest.mark.parametrize("name", ["rigid", "elastic"])
def test_the_paper_plants_are_identified(name):
    """Anchors of the property: on the paper's own plants the answer is given, not refused."""
    r = check(load_plant(name), seed=1)
    assert not isinstance(r, Refused), r


#: Found by the property before the class was bounded by Kf / Bm <= 5 rad/s, where Coulomb
#: friction dominates viscous friction (Table 1 has Kf / Bm = 1.6 rad/s): tp 63 % low and no
#: IdentificationError (Kf / Bm = 61 rad/s).
FRICTION_DOMINATED = dict(Jm=1.234e-4, JL=1.234e-4, Kf=0.1832, Bm=0.003007, i=1.0, te=1e-4,
                          K=0.6065, C=0.002163)

#: Found by the property, fixed in the method since (kept as regression cases): resonances
#: missed without an IdentificationError.
MISSED_RESONANCES = [
    # Kf / Bm = 8.1: dip 101, peak 154 rad/s
    dict(Jm=6.0432e-4, JL=6.0432e-4, Kf=0.2, Bm=0.0246585, i=1.0, te=2.5543e-4, K=6.28844, C=0.0125015),
    # Kf / Bm = 1: dip 146, peak 225 rad/s
    dict(Jm=9.1188e-4, JL=9.1188e-4, Kf=0.0366313, Bm=0.0366313, i=1.0, te=1e-4, K=20.0855, C=0.0338338),
]


def test_friction_dominated_plant_is_right_or_refused():
    """Once a silent wrong answer (tp 63 % low): now refused, by the time-domain replay or by
    the FRF's reliable low band (tp 0.026 s there against 0.095 s)."""
    plant = PlantParameters(**FRICTION_DOMINATED)
    axis = SimulatedAxis(plant, SAMPLE_TIME_S, seed=0)
    with pytest.raises(IdentificationError, match="does not explain the recorded motion|trustworthy model"):
        method.run_procedure(axis, limits_for(plant), method.TuningOptions())
    assert_within_limits(axis.trace)


@pytest.mark.parametrize("params", MISSED_RESONANCES, ids=["friction-dominated", "kf-over-bm-1"])
def test_resonances_once_missed_are_found_or_refused(params):
    check(PlantParameters(**params), seed=0)
