"""The gate between the FRF and the tuning (model_checks._check_model): good data with one grid
point on a spectral zero of the excitation are tuned, spoiled data are refused.

Why the old gate (coherence >= 0.9 at every point of the band) refused the benchmark's light,
flexible and three-mass plants: both levels of the three-traits law have their spectral zeros at
multiples of 2 pi speed/travel = 3.770 rad/s (Table 1's limits), and grid point 83 of the
paper's grid is at 3.769 rad/s. Its input power is 2e-5 of its neighbours' on every plant; what
is left there is the residual of the friction compensation, which differs between the four
records, so the coherence is 0.65-0.95 where every other point has 0.99+.
"""

import copy
import functools
import math
import re

import numpy as np
import pytest

from benchmarks.plants import by_name
from commissioning.errors import IdentificationError
from commissioning.method import (
    Limits,
    TuningOptions,
    analyze_trace,
    frf,
    run_experiment,
    run_procedure,
)
from sim.axis import SimulatedAxis
from sim.plant import dc_gain, time_constant

LIMITS = Limits(10.0, 300.0, 500.0, 200.0, 2.8e-4)
SEEDS = (1, 2)
NOTCH_RAD_S = 2 * math.pi * LIMITS.speed_rad_s / LIMITS.position_rad  # 3.770
# the gate's refusals, and the time-domain replay's (which runs first)
REFUSED = re.compile("trustworthy model|does not explain the recorded motion")
NO_REPLAY = TuningOptions(max_replay_error=1e6)


def tune(name, seed):
    bp = by_name(name)
    return bp, run_procedure(SimulatedAxis(bp.plant, bp.sample_time_s, seed=seed), LIMITS, TuningOptions())


def assert_true_model(bp, r):
    assert r.model.k == pytest.approx(dc_gain(bp.plant), rel=0.02)
    assert r.model.tp == pytest.approx(time_constant(bp.plant), rel=0.05)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", ["light", "three-mass"])
def test_tuned_despite_the_excitation_notch(name, seed):
    bp, r = tune(name, seed)
    assert_true_model(bp, r)
    # the point the old gate stopped at is still there, and it is the notch: the only point
    # near it whose coherence may fall below 0.9 (it sees as input only what the friction
    # compensation left; with the breakaways refitted on the model that is often clean)
    w = np.array(r.frf.omega_rad_s)
    c = np.array(r.frf.coherence)
    i = int(np.argmin(np.abs(w - NOTCH_RAD_S)))
    assert abs(w[i] / NOTCH_RAD_S - 1) < 1e-3
    assert np.flatnonzero(c[w <= 2 * NOTCH_RAD_S] < 0.9).tolist() in ([], [i])


@pytest.mark.parametrize("seed", SEEDS)
def test_flexible_is_tuned_by_the_rational_fit(seed):
    """The flexible plant's dip (53 rad/s) is next to its mechanical pole (57 rad/s). The
    least-squares fit of 1/H below 4.66 rad/s (the default before the rational fit) took the
    notch point at face value and gave tp 25-33 % high, which the gate refused (the reliable
    points alone say +2 %). The two-mass rational fit, weighted by each point's uncertainty,
    gets tp within 1 %."""
    bp = by_name("flexible")
    _, r = tune("flexible", seed)
    assert_true_model(bp, r)
    assert r.model.tp == pytest.approx(time_constant(bp.plant), rel=0.01)


def spoiled(trace, label, seed):
    """``trace`` with the torque column of one excitation record replaced by white noise of the
    same RMS (the velocity is the real response: the torque no longer explains it)."""
    t = copy.deepcopy(trace)
    idx = [i for i, p in enumerate(t.phase) if p == label]
    tau = np.array([t.torque_nm[i] for i in idx])
    noise = np.random.default_rng(seed).normal(0.0, np.sqrt(np.mean(tau**2)), tau.size)
    for i, v in zip(idx, noise):
        t.torque_nm[i] = float(v)
    return t


@functools.cache
def intact_record(name, seed):
    """The experiment on a benchmark plant, and the check that its intact trace is tuned; once
    for the records of both labels below (the same experiment: spoiling copies the trace)."""
    bp = by_name(name)
    trace, info = run_experiment(SimulatedAxis(bp.plant, bp.sample_time_s, seed=seed), LIMITS)
    analyze_trace(trace, bp.sample_time_s, LIMITS, TuningOptions(), info)  # the intact trace is tuned
    return bp, trace, info


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("label", ["excitation1+", "excitation2-"])
@pytest.mark.parametrize("name", ["rigid", "light", "three-mass"])
def test_a_record_with_a_noise_torque_is_refused(name, label, seed):
    bp, trace, info = intact_record(name, seed)
    bad = spoiled(trace, label, seed)
    with pytest.raises(IdentificationError, match=REFUSED):
        analyze_trace(bad, bp.sample_time_s, LIMITS, TuningOptions(), info)
    # and by the FRF gate alone, without the time-domain replay
    with pytest.raises(IdentificationError, match="trustworthy model"):
        analyze_trace(bad, bp.sample_time_s, LIMITS, NO_REPLAY, info)


class DisturbedAxis(SimulatedAxis):
    """A random torque disturbance (first-order low-pass white noise, ``rms`` Nm below
    ``corner`` rad/s) acting on the axis during the excitation, not in the recorded torque."""

    def __init__(self, *args, rms=0.2, corner=5.0, **kw):
        super().__init__(*args, **kw)
        self._rng = np.random.default_rng(123)
        self._a = math.exp(-corner * self.sample_time_s)
        self._g = rms * math.sqrt(1.0 - self._a**2)
        self._d = 0.0

    def _apply(self, torque_nm):
        if self.phase.startswith("excitation"):
            self._d = self._a * self._d + self._g * self._rng.normal()
        return super()._apply(torque_nm + self._d)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("rms", [0.05, 0.2])
@pytest.mark.parametrize("name", ["rigid", "light"])
def test_a_random_torque_disturbance_is_refused(name, rms, seed):
    bp = by_name(name)
    ax = DisturbedAxis(bp.plant, bp.sample_time_s, seed=seed, rms=rms)
    trace, info = run_experiment(ax, LIMITS)
    with pytest.raises(IdentificationError, match=REFUSED):
        analyze_trace(trace, bp.sample_time_s, LIMITS, TuningOptions(), info)
    with pytest.raises(IdentificationError, match="trustworthy model"):
        analyze_trace(trace, bp.sample_time_s, LIMITS, NO_REPLAY, info)


def test_reference_ignores_unreliable_points_and_weights_by_uncertainty():
    w = frf.frequency_grid(0.1, 628.0, 200)
    k, tp = 31.25, 0.0175
    h = k / (1 + 1j * w * tp)
    sigma = np.full(w.size, 1e-3)  # coherence 0.99999 over four records
    bad = h.copy()
    bad[83] *= 1.3  # a point off by 30 %
    reliable = np.ones(w.size, bool)
    reliable[83] = False
    ref = frf.rigid_body_reference(w, bad, sigma, reliable, 5.0)
    assert ref.k == pytest.approx(k, rel=1e-9) and ref.tp == pytest.approx(tp, rel=1e-9)
    assert ref.n_points == ref.n_band - 1
    assert 0 < ref.sigma_tp / ref.tp < 0.01
    # trusted, the bad point moves tp by per cents; an uncertain point hardly at all
    assert abs(frf.rigid_body_reference(w, bad, sigma, np.ones(w.size, bool), 5.0).tp / tp - 1) > 0.01
    sigma[83] = 1.0
    assert frf.rigid_body_reference(w, bad, sigma, np.ones(w.size, bool), 5.0).tp == pytest.approx(tp, rel=2e-3)
    # too few reliable points: no reference
    assert math.isnan(frf.rigid_body_reference(w, h, sigma, w < 0.105, 5.0).k)


def test_input_notches_finds_the_zero_of_the_three_traits_law():
    bp = by_name("rigid")
    # the paper's plan (its two levels share their zeros at 2 pi speed / travel)
    trace, info = run_experiment(SimulatedAxis(bp.plant, bp.sample_time_s, seed=0), LIMITS,
                                 TuningOptions(paper_mode=True))
    r = analyze_trace(trace, bp.sample_time_s, LIMITS, TuningOptions(), info)
    w = np.array(r.frf.omega_rad_s)
    # the input power is not in the result: recompute it from the records the way analyze does
    records = []
    for label in ("excitation1+", "excitation1-", "excitation2+", "excitation2-"):
        s = trace.arrays(label)
        u = frf.compensate_friction(s["torque_nm"], s["velocity_rad_s"], r.friction.kf,
                                    r.friction.load_torque_nm, r.noise.motion_threshold_rad_s)
        records.append((u, s["velocity_rad_s"], frf.busy_segments(u, s["velocity_rad_s"],
                                                                  r.noise.motion_threshold_rad_s)))
    est = frf.estimate(records, w, bp.sample_time_s)
    notch = frf.input_notches(est.input_power)
    assert notch[int(np.argmin(np.abs(w - NOTCH_RAD_S)))]
    assert np.count_nonzero(notch[w < 30]) <= 3  # 3.77 and 22.6 rad/s (6 x), nothing else
