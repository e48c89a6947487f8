"""The pure numerics against references and properties: grid, FRF estimators, biquads, fit,
PI, margins, the drive's loop and the result's JSON."""

import math

import numpy as np
import pytest
from scipy import signal

from commissioning.errors import IdentificationError
from commissioning.method import frf, margins, model, pi, resonance, response
from sim.plant import frf as true_frf
from sim.plant import frf_extrema, load_plant

TS = 1e-3


def test_grid_eqs_3_to_5():
    w = frf.frequency_grid(0.1, math.pi / (5 * TS), 200)
    assert w.size == 201
    assert w[0] == pytest.approx(0.1) and w[-1] == pytest.approx(math.pi / 5e-3)
    d = np.diff(np.log10(w))
    assert np.allclose(d, d[0])  # the same resolution over the whole log scale


def _records(rng, n_records=4, n=1500, noise=0.0):
    """Random torque bursts through a known discrete filter (records start and end at rest)."""
    b, a = [0.0, 0.02, 0.01], [1.0, -1.6, 0.7]
    out = []
    for _ in range(n_records):
        u = np.zeros(n)
        u[:200] = rng.standard_normal(200)
        y = signal.lfilter(b, a, u) + noise * rng.standard_normal(n)
        out.append((u, y))
    return out, (b, a)


def test_estimators_exact_without_noise():
    rng = np.random.default_rng(0)
    recs, (b, a) = _records(rng)
    w = np.geomspace(0.5, 2000.0, 50)
    est = frf.estimate(recs, w, TS)
    _, h = signal.freqz(b, a, worN=w * TS)
    for x in (est.hv, est.h1, est.h2):
        np.testing.assert_allclose(x, h, rtol=1e-8)
    np.testing.assert_allclose(est.coherence, 1.0, rtol=1e-9)


def test_h1_hv_h2_order_with_noise_and_coherence():
    rng = np.random.default_rng(1)
    recs, _ = _records(rng, noise=0.05)
    est = frf.estimate(recs, np.geomspace(1.0, 3000.0, 80), TS, noise_rms_rad_s=0.05)
    a1, av, a2 = np.abs(est.h1), np.abs(est.hv), np.abs(est.h2)
    assert np.all(a1 <= av * (1 + 1e-12)) and np.all(av <= a2 * (1 + 1e-12))
    assert np.all((est.coherence > 0) & (est.coherence <= 1 + 1e-12))
    assert est.coherence.min() < 0.99  # the noise shows


def test_phasors_match_exp():
    w = np.geomspace(0.1, 3000.0, 30)
    t = frf.phasors(w, 5000, TS)
    np.testing.assert_allclose(t, np.exp(-1j * np.outer(w * TS, np.arange(5000))), atol=1e-11)


def test_friction_compensation():
    tau = np.array([0.0, 1.0, 1.0, -1.0, 0.5])
    v = np.array([0.0, 2.0, -3.0, -1.0, 0.001])
    u = frf.compensate_friction(tau, v, kf_nm=0.1, load_nm=0.02, threshold_rad_s=0.01)
    np.testing.assert_allclose(u, [0.0, 0.88, 1.08, -0.92, 0.0])


def test_bilinear_prewarp_matches_at_the_frequency():
    for w0 in (50.0, 200.0, 1500.0):
        num, den = (1.0, 0.3 * w0, w0 * w0), (1.0, 2.0 * w0, w0 * w0)
        b, a = resonance.bilinear_prewarped(num, den, w0, TS)
        _, hd = signal.freqz(b, a, worN=[w0 * TS])
        s = 1j * w0
        hc = np.polyval(num, s) / np.polyval(den, s)
        assert hd[0] == pytest.approx(hc, rel=1e-10)
        bs, as_ = signal.bilinear(num, den, fs=1 / TS)  # no pre-warp: differs at w0
        _, hs = signal.freqz(bs, as_, worN=[w0 * TS])
        if w0 > 1000:
            assert abs(hs[0] - hc) > 1e-3


def test_pair_biquads_eqs_6_to_9():
    p = resonance.Pair(omega_a=118.1, omega_r=198.1, mag_a=7.0, mag_r=14.9, rise_db=0.0)
    assert p.R == pytest.approx(118.1 / 198.1 + 198.1 / 118.1)
    assert p.F == pytest.approx(14.9 / 7.0)
    notch, peak = resonance.pair_biquads(p, TS)
    assert notch.kind == "notch" and peak.kind == "peak"
    for bq in (notch, peak):
        assert resonance.biquad_stable(bq)
        assert resonance.cascade_response([bq], [1e-3], TS)[0] == pytest.approx(1.0, abs=1e-4)  # unity at DC
    # depth of the notch at omega_r: 1/(F R); gain of the peak at omega_a: R F (exact: pre-warped)
    assert abs(resonance.cascade_response([notch], [198.1], TS)[0]) == pytest.approx(1 / (p.F * p.R), rel=1e-9)
    assert abs(resonance.cascade_response([peak], [118.1], TS)[0]) == pytest.approx(p.F * p.R, rel=1e-9)


def _sigma(h):
    return np.full(h.shape, 0.05)  # dB


def test_detection_finds_the_true_elastic_pair_and_nothing_on_rigid():
    w = frf.frequency_grid(0.1, math.pi / 5e-3, 200)
    el = true_frf(load_plant("elastic"), w)
    pairs = resonance.find_pairs(w, el, _sigma(el))
    assert len(pairs) == 1
    (wa, wr), = frf_extrema(load_plant("elastic"))
    i_dip, i_peak = pairs[0]
    assert abs(math.log(w[i_dip] / wa)) < 0.05 and abs(math.log(w[i_peak] / wr)) < 0.05
    rig = true_frf(load_plant("rigid"), w)  # te lag bends it down: no pair
    assert resonance.find_pairs(w, rig, _sigma(rig)) == []


def test_detection_ignores_noise_wiggles():
    rng = np.random.default_rng(3)
    w = frf.frequency_grid(0.1, math.pi / 5e-3, 200)
    h = true_frf(load_plant("rigid"), w) * (1 + 0.02 * rng.standard_normal(w.size))
    sigma = np.full(w.size, 20 * math.log10(1.02))
    assert resonance.find_pairs(w, h, sigma) == []


def test_refine_finds_the_extremum_between_grid_points():
    pl = load_plant("elastic")
    (wa, wr), = frf_extrema(pl)
    ev = lambda om: true_frf(pl, om)
    got_a, _ = resonance.refine_extremum(ev, wa * 0.93, wa * 1.04, "min")
    got_r, _ = resonance.refine_extremum(ev, wr * 0.95, wr * 1.06, "max")
    assert got_a == pytest.approx(wa, rel=2e-3) and got_r == pytest.approx(wr, rel=2e-3)


def test_first_order_fit_interpolates_between_grid_points():
    w = frf.frequency_grid(0.1, math.pi / 5e-3, 200)
    k, tp = 31.25, 0.0175
    h = k / (1j * w * tp + 1)
    kk, tt, wp = model.first_order_fit(w, h)
    assert kk == pytest.approx(k, rel=1e-4)
    assert tt == pytest.approx(tp, rel=1e-3)  # the raw grid point is ~4 % off
    i = np.flatnonzero(np.abs(h) < kk / math.sqrt(2))[0]
    assert abs(1 / w[i] - tp) / tp > 0.01


def test_first_order_fit_raises_without_crossing():
    w = frf.frequency_grid(0.1, 10.0, 50)
    with pytest.raises(IdentificationError, match="-3 dB"):
        model.first_order_fit(w, 31.25 / (1j * w * 0.0175 + 1))


def test_low_frequency_fit_of_a_first_order():
    w = frf.frequency_grid(0.1, 600.0, 200)
    k, tp = model.low_frequency_fit(w, 2.0 / (1j * w * 0.05 + 1), 5.0)
    assert k == pytest.approx(2.0, rel=1e-3) and tp == pytest.approx(0.05, rel=1e-3)


def test_pi_discrete_is_the_drives_recursion():
    kp, ti = 0.05, 0.0175
    b, a = pi.pi_discrete(kp, ti, TS)
    e = np.random.default_rng(4).standard_normal(50)
    loop = response.DriveLoop(kp, ti, [], 1e9, TS)
    u = [loop.step(x, 0.0) for x in e]
    np.testing.assert_allclose(u, signal.lfilter(b, a, e), rtol=1e-12)
    w = np.array([10.0, 100.0])
    np.testing.assert_allclose(pi.pi_response(kp, ti, w, TS), signal.freqz(b, a, worN=w * TS)[1])


def test_drive_loop_biquads_df2t_and_clip():
    p = resonance.Pair(118.1, 198.1, 7.0, 14.9, 0.0)
    bqs = [(q.b0, q.b1, q.b2, q.a1, q.a2) for q in resonance.pair_biquads(p, TS)]
    loop = response.DriveLoop(1.0, 0.0, bqs, 1e9, TS)
    x = np.random.default_rng(5).standard_normal(100)
    y = [loop.step(v, 0.0) for v in x]
    ref = x
    for b0, b1, b2, a1, a2 in bqs:
        ref = signal.lfilter([b0, b1, b2], [1, a1, a2], ref)
    np.testing.assert_allclose(y, ref, rtol=1e-10, atol=1e-12)
    clip = response.DriveLoop(1.0, 0.01, [], 2.0, TS)
    assert clip.step(10.0, 0.0) == 2.0
    assert clip.integral == 0.0  # anti-windup undid the increment


def test_margins_of_an_integrator_with_delay():
    """L = K/(j w) e^{-j w d}: crossover K, phase margin 90 - K d (deg), -180 at pi/(2 d)."""
    K, d = 50.0, 0.002
    w = np.geomspace(1.0, 3000.0, 4000)
    m = margins.margins(w, K / (1j * w) * np.exp(-1j * w * d), d)
    assert m.crossover_rad_s == pytest.approx(K, rel=1e-4)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(K * d), abs=0.01)
    assert m.phase_crossover_rad_s == pytest.approx(math.pi / (2 * d), rel=1e-4)
    assert m.gain_margin_db == pytest.approx(-20 * math.log10(K / (math.pi / (2 * d))), abs=0.01)


def test_first_order_plant_discretisation_mean_speed():
    p = response.FirstOrderPlant(2.0, 0.01, TS)
    v = [p.step(1.0) for _ in range(3)]
    t = np.linspace(0, 3 * TS, 30001)
    x = 2.0 * (1 - np.exp(-t / 0.01))
    for k in range(3):
        sel = (t >= k * TS) & (t <= (k + 1) * TS)
        assert v[k] == pytest.approx(np.trapezoid(x[sel], t[sel]) / TS, rel=1e-6)


def test_step_metrics():
    t = np.arange(1, 2001) * 1e-4
    v = 200 * (1 - np.exp(-t / 0.01))
    tc, os_ = response.step_metrics(t, v, 200.0)
    assert tc == pytest.approx(0.01, rel=1e-3) and os_ == 0.0


def test_design_from_frf_on_the_true_models():
    from commissioning.method.design import design_from_frf
    from sim.plant import time_constant

    w = frf.frequency_grid(0.1, math.pi / 5e-3, 200)
    for name, n_pairs in (("rigid", 0), ("elastic", 1)):
        pl = load_plant(name)
        h = true_frf(pl, w)
        d = design_from_frf(w, h, np.full(w.size, 0.01), TS, 10.0, 200.0,
                            evaluate=lambda om, pl=pl: true_frf(pl, om))
        assert len(d.pairs) == n_pairs
        assert d.kp == pytest.approx(0.05) and d.ti == d.tp
        # the rigid-body time constant Jtot/Bm, the lag te fitted apart (was +1.4 % with it)
        assert d.tp == pytest.approx(time_constant(pl), rel=0.005 if name == "rigid" else 0.001)
        assert all(b.kind in ("notch", "pole-shift") for b in d.biquads) and len(d.biquads) <= n_pairs
        p = design_from_frf(w, h, np.full(w.size, 0.01), TS, 10.0, 200.0, paper_mode=True)
        assert len(p.biquads) == 2 * n_pairs
        assert p.tp == pytest.approx(0.0175 if name == "rigid" else 0.0197, rel=0.01)


def test_rational_fit_recovers_the_elastic_modes():
    """On the true FRF the two-mass factor is exact: the fit returns the plant's own poles and
    zeros (from the eigenvalues of its linear model), k = 1/Bm, Jtot/Bm and te."""
    from sim.plant import linear_model, time_constant

    pl = load_plant("elastic")
    w = frf.frequency_grid(0.1, math.pi / 5e-3, 200)
    h = true_frf(pl, w)
    (wa, wr), = frf_extrema(pl)
    fit = model.rational_fit(w, h, np.full(w.size, 0.01), [resonance.Pair(wa, wr, 1.0, 1.0, 0.0)],
                             30.0, 0.02, TS)
    a, _, _, _ = linear_model(pl)
    pole = [x for x in np.linalg.eigvals(a) if x.imag > 1][0]
    zero = [x for x in np.linalg.eigvals(a[2:4, 2:4]) if x.imag > 1][0]  # motor held still
    m, = fit.modes
    assert m.omega_pole == pytest.approx(abs(pole), rel=1e-4)
    assert m.zeta_pole == pytest.approx(-pole.real / abs(pole), rel=1e-3)
    assert m.omega_zero == pytest.approx(abs(zero), rel=1e-4)
    assert m.zeta_zero == pytest.approx(-zero.real / abs(zero), rel=1e-3)
    assert fit.k == pytest.approx(1 / pl.Bm, rel=1e-4)
    assert fit.tp == pytest.approx(time_constant(pl), rel=1e-3)
    assert fit.te == pytest.approx(pl.te, rel=1e-2)
    assert fit.rms_error < 1e-3
    assert np.allclose(fit.response(w), h, rtol=1e-3)


def _two_mass_factor(s, wz, wp, zeta=0.05):
    return (wp / wz) ** 2 * (s * s + 2 * zeta * wz * s + wz * wz) / (s * s + 2 * zeta * wp * s + wp * wp)


def test_more_pairs_up_to_the_four_biquad_slots():
    from commissioning.method.design import design_from_frf

    w = frf.frequency_grid(0.1, math.pi / 5e-3, 200)
    s = 1j * w
    rigid = 31.25 / (0.0175 * s + 1)
    two = rigid * _two_mass_factor(s, 100.0, 160.0) * _two_mass_factor(s, 300.0, 420.0)
    d = design_from_frf(w, two, np.full(w.size, 0.01), TS, 10.0, 200.0)
    assert len(d.pairs) == 2
    assert d.pairs[0].omega_a < d.pairs[0].omega_r < d.pairs[1].omega_a < d.pairs[1].omega_r
    assert [round(m.omega_zero) for m in d.fit.modes] == [100, 300]
    assert [round(m.omega_pole) for m in d.fit.modes] == [160, 420]
    assert d.tp == pytest.approx(0.0175 + 2 * 0.05 * (1 / 160 - 1 / 100 + 1 / 420 - 1 / 300), rel=1e-3)
    p = design_from_frf(w, two, np.full(w.size, 0.01), TS, 10.0, 200.0, paper_mode=True)
    assert [b.kind for b in p.biquads] == ["notch", "peak"] * 2
    three = two * _two_mass_factor(s, 500.0, 560.0, zeta=0.1)
    d3 = design_from_frf(w, three, np.full(w.size, 0.01), TS, 10.0, 200.0, paper_mode=True)
    assert len(d3.pairs) == 2 and len(d3.biquads) == 4  # the drive has four slots: the two most prominent


def test_pole_shift_biquad_cancels_the_pole_and_keeps_the_static_gain():
    wp, zp = 157.0, 0.43
    for factor in (1.0, 1.4, 2.0):
        bq = resonance.pole_replacement_biquad(wp, zp, factor, TS)
        assert resonance.biquad_stable(bq)
        assert abs(resonance.cascade_response([bq], np.array([1e-3]), TS)[0]) == pytest.approx(1.0, rel=1e-6)
        z = np.roots([bq.b0, bq.b1, bq.b2])
        assert np.allclose(sorted(np.abs(np.log(z) / TS)), [wp, wp], rtol=0.02)  # the zeros sit on the pole
        p = np.log(np.roots([1.0, bq.a1, bq.a2])) / TS
        assert np.allclose(-p.real / np.abs(p), 0.7, rtol=0.05)  # its own poles well damped
    # a notch: unit gain far above too, and depth zeta_pole / 0.7 at the pole
    notch = resonance.pole_replacement_biquad(wp, zp, 1.0, TS)
    g = np.abs(resonance.cascade_response([notch], np.array([wp, 2500.0]), TS))
    assert g[0] == pytest.approx(zp / 0.7, rel=0.01) and g[1] == pytest.approx(1.0, rel=0.1)


def test_no_pair_in_a_notch_of_the_excitation():
    """A sharp wiggle where the input has (almost) no power is the friction residue, not a pair
    (found by tests/test_property_method.py: a 'pair' at 3.76/3.77 rad/s, the first zero of the
    three-traits law's spectrum)."""
    w = frf.frequency_grid(0.1, math.pi / 5e-3, 200)
    h = 31.25 / (1j * w * 0.0175 + 1)
    i = int(np.argmin(np.abs(w - 3.77)))
    h[i] *= 0.1  # a 20 dB dip on one point, then the curve goes on
    h[i + 2] *= 2.0
    power = np.ones(w.size)
    sigma = np.full(w.size, 0.01)
    assert resonance.find_pairs(w, h, sigma) != []  # without the input power it would fire
    power[i] = 1e-6
    assert resonance.find_pairs(w, h, sigma, input_power=power) == []


def test_no_filter_where_the_bare_loop_does_not_ring():
    """The benchmark's stiff plant (peak 549 rad/s, far above the loop's crossover): a pair is
    found and fitted, but the loop without filters rings less than 0.1 % of the step, so none
    is written; the report says what was predicted."""
    from benchmarks.plants import by_name
    from commissioning.method.design import NEGLIGIBLE_RINGING, design_from_frf

    bp = by_name("stiff")
    w = frf.frequency_grid(0.1, math.pi / (5 * bp.sample_time_s), 200)
    h = true_frf(bp.plant, w)
    d = design_from_frf(w, h, np.full(w.size, 0.01), bp.sample_time_s, 10.0, 200.0,
                        evaluate=lambda om: true_frf(bp.plant, om))
    assert len(d.pairs) == 1 and d.fit is not None and d.biquads == []
    assert d.filter_choice["without_filters_rad_s"] < NEGLIGIBLE_RINGING * 200.0
    assert d.filter_choice["tried"]  # the candidates were evaluated, not skipped


def test_margins_meets_answers_as_the_full_margins_do():
    """The stiff PI's search asks ``margins.meets`` (worked out only as far as needed) instead of
    ``margins(...).meets``: on PI loops of the elastic plant and of a softer one (its pair
    near the crossover) from far too soft to unstable, both say the same for every target set."""
    from sim.plant import PlantParameters

    ts = 1e-3
    w = np.geomspace(1.0, 0.98 * math.pi / ts, 300)
    z1 = np.exp(-1j * w * ts)
    answers = set()
    elastic = load_plant("elastic")
    for name, plant in (("elastic", elastic), ("flexible", PlantParameters(**{**elastic.__dict__, "K": 20.0, "C": 0.06}))):
        h = true_frf(plant, w) * np.exp(-1j * w * ts)
        for kp in np.geomspace(0.01, 3.0, 25):
            for ti in (0.002, 0.01, 0.05):
                loop = kp * ((1.0 + ts / ti) - z1) / (1.0 - z1) * h
                full = margins.margins(w, loop, ts)
                for targets in margins.ROBUSTNESS.values():
                    got = margins.meets(w, loop, targets, log_omega=np.log(w))
                    assert got == full.meets(targets), (name, kp, ti, targets, full)
                    answers.add(got)
    assert answers == {True, False}  # both answers were exercised


def test_a_model_is_discretised_once_and_its_plants_step_apart():
    """The set-point filter's search predicts forty-odd steps on one model: the discretisation
    (a matrix exponential) is made once and shared, read-only; each plant keeps its own state."""
    num, den = [31.0], [0.0175, 1.0]
    a = response.StateSpacePlant(num, den, 1e-3)
    b = response.StateSpacePlant(np.array(num), np.array(den), 1e-3)
    assert a.ad is b.ad and a.bd is b.bd
    with pytest.raises(ValueError):
        a.ad[0, 0] = 1.0
    first = a.run([1.0] * 50)
    assert b.x.tolist() == [0.0] * (b.n + 1)  # untouched by a's steps
    assert np.array_equal(b.run([1.0] * 50), first)
    # a fresh discretisation of the same model gives the same numbers
    fresh = response.StateSpacePlant._discretise(num, den, 1e-3)
    assert np.array_equal(fresh[0], a.ad) and np.array_equal(fresh[1], a.bd)
    assert response.StateSpacePlant(num, den, 2e-3).ad is not a.ad  # another Ts, another one
