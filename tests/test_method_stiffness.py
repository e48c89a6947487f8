"""The stiff PI (issue 13): the margins it keeps, checked on the TRUE plants (the exact response
of the sampled axis from sim/plant.py's parameters, not the tool's own figures), the set-point
filter on the simulated plant, and the disturbance check's verdicts."""

import functools
import math

import numpy as np
import pytest

from benchmarks.closed_loop import sampled_frf
from benchmarks.plants import by_name
from commissioning.method import (
    Limits,
    TuningOptions,
    margins,
    pi,
    resonance,
    response,
    run_procedure,
)
from commissioning.verification import verify_disturbance
from sim.axis import SimulatedAxis
from sim.physics import PlantSimulator

LIMITS = Limits(10.0, 300.0, 500.0, 200.0, 2.8e-4)


@functools.cache
def tuned(name, seed, robustness="normal"):
    bp = by_name(name)
    return run_procedure(SimulatedAxis(bp.plant, bp.sample_time_s, seed=seed), LIMITS,
                         TuningOptions(robustness=robustness))


@functools.cache
def tuned_paper(name, seed=1):
    bp = by_name(name)
    return run_procedure(SimulatedAxis(bp.plant, bp.sample_time_s, seed=seed), LIMITS,
                         TuningOptions(pi_rule="paper"))


def true_drop(name, r):
    """The measured speed's largest deviation per Nm of a load-torque step on the true sampled
    plant with the result's PI and biquads (the discrete loop's response, by the inverse DTFT)."""
    bp = by_name(name)
    ts = bp.sample_time_s
    w = np.geomspace(0.1, 0.98 * math.pi / ts, 3000)
    loop0 = sampled_frf(bp.plant, w, ts) * np.exp(-1j * w * ts)
    return pi.LoadStep(w, loop0, resonance.cascade_response(list(r.biquads), w, ts), ts).peak_drop(r.pi.kp, r.pi.ti)


def true_margins(name, r):
    """The drive's loop with the result's PI and biquads on the true sampled plant, one cycle of
    delay, 0.1 rad/s to 0.98 of Nyquist."""
    bp = by_name(name)
    ts = bp.sample_time_s
    w = np.geomspace(0.1, 0.98 * math.pi / ts, 3000)
    quads = list(r.biquads)
    loop = margins.loop_gain(w, sampled_frf(bp.plant, w, ts), pi.pi_response(r.pi.kp, r.pi.ti, w, ts),
                             resonance.cascade_response(quads, w, ts), ts)
    return margins.margins(w, loop, ts)


@pytest.mark.parametrize("name", ["rigid", "elastic", "heavy", "light", "stiff", "flexible", "three-mass"])
def test_the_margins_hold_on_the_true_plant(name):
    r = tuned(name, 1)
    assert r.pi.rule == "stiff"
    mg = true_margins(name, r)
    assert mg.gain_margin_db >= 10.0 and mg.phase_margin_deg >= 45.0 and mg.sensitivity_peak <= 1.6, mg
    # and it is stiffer than eq. 13 under a load torque on the true plant: a smaller peak drop
    # (0.4-0.7 of eq. 13's on rigid, elastic, light; 0.87 on flexible, whose dip sits at the
    # mechanical pole) and a larger integral gain
    paper = tuned_paper(name)
    share = {"rigid": 0.4, "light": 0.4, "elastic": 0.75}.get(name, 0.95)
    assert true_drop(name, r) <= share * true_drop(name, paper)
    assert r.pi.kp / r.pi.ti > 1.5 * paper.pi.kp / paper.pi.ti


@pytest.mark.parametrize("name", ["rigid", "light"])
def test_the_lead_is_designed_with_the_pi(name):
    """Issue 13's drop target, 1/2.5 of eq. 13's, on the true plant (above) takes the phase lead
    the design chose with the PI; the same PI without it, as a drive that cannot place the lead
    would run it, keeps neither the margins nor that drop."""
    import dataclasses

    r = tuned(name, 1)
    assert [b.kind for b in r.biquads] == ["lead"]
    bare = dataclasses.replace(r, biquads=[])
    mg = true_margins(name, bare)
    assert not (mg.gain_margin_db >= 10.0 and mg.phase_margin_deg >= 45.0 and mg.sensitivity_peak <= 1.6), mg


def test_the_lead_biquad():
    """A double zero and double pole: unit static gain, the phase lead 2 asin((r - 1)/(r + 1)),
    r = pole/zero, at sqrt(zero pole) (the bilinear transform pre-warped there), the continuous
    filter's gain r^2 far above the pole."""
    ts = 1e-3
    bq = resonance.lead_biquad(1000.0, 2000.0, ts)
    assert resonance.biquad_stable(bq)
    at = resonance.cascade_response([bq], np.array([1e-3, math.sqrt(2e6)]), ts)
    assert abs(at[0]) == pytest.approx(1.0, abs=1e-9)
    r = 2.0
    assert math.degrees(np.angle(at[1])) == pytest.approx(math.degrees(2 * math.asin((r - 1) / (r + 1))), abs=1e-6)
    num, den = np.array(bq.num_s), np.array(bq.den_s)
    assert num[0] / den[0] == pytest.approx(4.0) and num[2] / den[2] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        resonance.lead_biquad(2000.0, 1000.0, ts)


@pytest.mark.parametrize("name, profile, forward", [("heavy", "copley", 1), ("elastic", "epos4", 0)])
def test_a_drive_with_fewer_slots_gets_a_design_for_them(name, profile, forward):
    """A drive whose profile has one forward filter slot (Copley) or none (EPOS4) gets the PI and
    filters its slots hold, designed for them: nothing left out of the drive's parameters, and
    the margins on the true plant. Placed after the design (the design not told of the slots),
    heavy's pole shift took Copley's slot, its lead was left out and the PI designed behind it
    kept: true GM 9.97 dB, PM 44.9 deg, Ms 1.80; elastic on EPOS4 lost its lead: Ms 1.69."""
    from commissioning.profiles import ProfileSlots, load_profile

    bp = by_name(name)
    slots = ProfileSlots(load_profile(profile), 1.0)
    assert slots.count("forward") == forward
    r = run_procedure(SimulatedAxis(bp.plant, bp.sample_time_s, seed=1), LIMITS, TuningOptions(),
                      filter_slots=slots)
    assert r.pi.rule == "stiff" and len(r.biquads) <= forward
    assert not [w for w in r.warnings if w.startswith("filter not placed (forward)")], r.warnings
    mg = true_margins(name, r)
    assert mg.gain_margin_db >= 10.0 and mg.phase_margin_deg >= 45.0 and mg.sensitivity_peak <= 1.6, mg


def _campaign_plant(seed, index):
    from benchmarks import campaign

    rng = np.random.default_rng(seed)
    for _ in range(index + 1):
        plant = campaign.random_plant(rng)
    return plant


@pytest.mark.parametrize("seed, index", [(12345, 14), (12345, 89)])
def test_the_margins_hold_on_random_plants_once_unstable(seed, index):
    """Two random plants of the campaign's class whose stiff PI lost its margins on the true
    plant: #14 (a resonance above the grid, the FRF 20-40 % low there: true GM 8.7 dB, Ms 1.70
    where the FRF said 11.6 dB) and #89 (a three-mass axis whose loop phase touched -179.9 deg
    at a gain of 6.6 below its first mode: true GM -16.2 dB where the FRF said 10.7 dB). Judged
    on the exact sampled plant, independently of the tool's figures."""
    from benchmarks import campaign
    from benchmarks.alternatives.ours import _tuning
    from benchmarks.closed_loop import true_margins as bench_margins

    plant = _campaign_plant(seed, index)
    r = run_procedure(SimulatedAxis(plant, campaign.SAMPLE_TIME_S, seed=1000 * seed + index),
                      campaign.limits_for(plant), TuningOptions())
    assert r.pi.rule == "stiff"
    mg = bench_margins(plant, _tuning(r.to_dict()), campaign.SAMPLE_TIME_S)
    assert mg.gain_margin_db >= 10.0 and mg.phase_margin_deg >= 45.0 and mg.sensitivity_peak <= 1.6, mg
