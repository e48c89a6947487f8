"""The whole procedure on the simulated plants (preset noise, several seeds): the targets of
issue 3, the supervisor, the load torque, faults and re-analysis from the trace alone."""

import json

import numpy as np
import pytest

from commissioning.axis import Trace
from commissioning.errors import IdentificationError, LimitTripError
from commissioning.method import (
    Limits,
    Result,
    TuningOptions,
    analyze_trace,
    run_experiment,
    run_procedure,
)
from sim.axis import SimulatedAxis
from sim.plant import (
    PRESETS,
    dc_gain,
    frf_extrema,
    linear_model,
    load_plant,
    time_constant,
)
from tests.support.procedure import LIMITS, TS, progress_of, tuned

SEEDS = range(5)
# tuned(plant, seed, ...): run_procedure on the preset at LIMITS (Table 1's, step 200 rad/s),
# Ts = TS, run once per session (other modules assert on the same runs)


@pytest.mark.parametrize("seed", SEEDS)
def test_rigid_targets(seed):
    r = tuned("rigid", seed)
    p = load_plant("rigid")
    # no resonance, no filter for one: at most the stiff PI's phase lead
    assert r.resonances == [] and all(b.kind == "lead" for b in r.biquads)
    assert r.model.k == pytest.approx(dc_gain(p), rel=0.003)
    assert r.model.tp == pytest.approx(time_constant(p), rel=0.005)
    assert r.friction.kf == pytest.approx(p.Kf, rel=0.02)
    assert abs(r.friction.load_torque_nm) < 0.02 * p.Kf
    # the stiff PI: the asked margins on the measured loop, several times eq. 13's integral gain
    assert r.pi.rule == "stiff"
    assert r.margins.phase_margin_deg >= 45 and r.margins.gain_margin_db >= 10
    assert r.margins.sensitivity_peak <= 1.6
    assert r.pi.integral_gain_nm_rad > 5 * 0.05 / time_constant(p)
    assert not r.supervisor.acted
    assert r.peaks.speed_rad_s < LIMITS.speed_rad_s and r.peaks.travel_rad < LIMITS.position_rad


@pytest.mark.parametrize("seed", range(2))
def test_rigid_paper_rule(seed):
    """--pi-rule paper: eq. 13 (Kp = tau_bar / step, Ti = tp), no set-point filter."""
    r = tuned("rigid", seed, pi_rule="paper")
    assert r.pi.rule == "paper" and r.setpoint_filter is None
    assert r.pi.kp == pytest.approx(0.05) and r.pi.ti == r.model.tp
    assert r.margins.phase_margin_deg > 60 and r.margins.gain_margin_db > 10


@pytest.mark.parametrize("seed", range(8))
def test_paper_mode_reproduces_kf_0052(seed):
    r = tuned("rigid", seed, paper_mode=True)
    assert r.friction.kf == r.friction.kf_paper
    # detection late by the time the speed needs to exceed 1.5 x noise: 0.052 +- one 0.5 mNm step
    assert 0.0515 <= r.friction.kf <= 0.053


def test_paper_mode_median_is_0052():
    assert round(float(np.median([tuned("rigid", s, paper_mode=True).friction.kf for s in range(8)])), 3) == 0.052


@pytest.mark.parametrize("seed", SEEDS)
def test_elastic_targets(seed):
    r = tuned("elastic", seed, pi_rule="paper")  # the filter choice at eq. 13's gain
    p = load_plant("elastic")
    (wa, wr), = frf_extrema(p)
    assert len(r.resonances) == 1
    assert r.resonances[0].omega_a == pytest.approx(wa, rel=0.01)
    assert r.resonances[0].omega_r == pytest.approx(wr, rel=0.01)
    # the compensated fit: the two-mass factor divided out, te fitted apart (measured +0.1 %
    # on k, +0.2 .. +0.33 % on tp over these seeds; the issue asks 2 %)
    assert r.model.k == pytest.approx(dc_gain(p), rel=0.01)
    assert r.model.tp == pytest.approx(time_constant(p), rel=0.01)
    assert r.model.rational_fit.te == pytest.approx(p.te, rel=0.1)
    # the modes themselves: the coupled pole (157 rad/s, zeta 0.43) lies well below the peak
    a, _, _, _ = linear_model(p)
    pole = [x for x in np.linalg.eigvals(a) if x.imag > 1][0]
    assert r.resonances[0].omega_pole == pytest.approx(abs(pole), rel=0.01)
    assert r.resonances[0].zeta_pole == pytest.approx(-pole.real / abs(pole), rel=0.05)
    assert r.model.tp_raw == pytest.approx(0.0196, rel=0.03)  # the paper's own elastic fit
    # filters only when the predicted ringing drops by a fifth at the margins allowed: on this
    # plant every candidate rings more than no filter (the best, a pole shift of 1.4, +9 %)
    f = r.filters
    assert r.biquads == [] and f["factors"] == [None]
    best = min(t["ringing_rad_s"] for t in f["tried"] if t["acceptable"])
    assert best > 0.8 * f["without_filters_rad_s"]


def test_paper_mode_keeps_eqs_6_to_9():
    r = tuned("elastic", 0, paper_mode=True)
    assert [b.kind for b in r.biquads] == ["notch", "peak"]
    assert r.model.tp == r.model.tp_raw == pytest.approx(0.0196, rel=0.03)


def test_friction_detection_ignores_a_single_spike():
    r = tuned("rigid", 0)
    assert r.friction.kf_positive == pytest.approx(0.05, rel=0.02)
    assert r.friction.kf_negative == pytest.approx(0.05, rel=0.02)


@pytest.mark.parametrize("plant,load", [("rigid", 0.03), ("rigid", -0.04), ("elastic", 0.02)])
def test_constant_load_torque_is_separated_and_compensated(plant, load):
    r = tuned(plant, 1, extra=(("tau_load", load),))
    p = load_plant(dict(PRESETS[plant], tau_load=load))
    assert r.friction.kf_positive == pytest.approx(p.Kf + load, abs=0.002)
    assert r.friction.kf_negative == pytest.approx(p.Kf - load, abs=0.002)
    assert r.friction.load_torque_nm == pytest.approx(load, abs=0.001)
    assert r.friction.kf == pytest.approx(p.Kf, rel=0.02)
    assert r.model.k == pytest.approx(dc_gain(p), rel=0.01)
    assert r.model.tp == pytest.approx(time_constant(p), rel=0.05 if plant == "elastic" else 0.01)


NO_LOAD = dict(PRESETS["rigid"], JL=0.0, Kf=0.005, Bm=0.0005)


@pytest.mark.parametrize("seed", range(3))
def test_supervisor_keeps_the_limits_on_a_no_load_plant(seed):
    """Jtot = Jm, half what the plan assumes: alone the plan would reach ~600 rad/s."""
    ax = SimulatedAxis(load_plant(NO_LOAD), TS, seed=seed)
    r = run_procedure(ax, LIMITS)
    v = np.abs(ax.trace.arrays()["velocity_rad_s"])
    assert v.max() < LIMITS.speed_rad_s
    assert r.peaks.speed_rad_s < LIMITS.speed_rad_s
    assert r.peaks.travel_rad < LIMITS.position_rad
    assert r.supervisor.acted and {e["kind"] for e in r.supervisor.events} >= {"speed"}
    assert any("supervisor" in w for w in r.warnings)
    # the identification still uses the data
    assert r.model.k == pytest.approx(1 / NO_LOAD["Bm"], rel=0.02)
    assert r.model.tp == pytest.approx(NO_LOAD["Jm"] / NO_LOAD["Bm"], rel=0.02)


def test_supervisor_brakes_before_the_travel_limit():
    """Almost no viscous friction: the coast would carry the axis past the travel limit."""
    p = dict(NO_LOAD, Bm=0.00002)
    ax = SimulatedAxis(load_plant(p), TS, seed=1)
    lim = Limits(10.0, 300.0, 200.0, 200.0, 2.8e-4)
    try:
        run_procedure(ax, lim)
    except IdentificationError:
        pass  # an almost pure integrator may have no -3 dB crossing on the grid: said, not guessed
    a = ax.trace.arrays()
    assert np.max(np.abs(a["position_rad"] - a["position_rad"][0])) < lim.position_rad
    assert np.max(np.abs(a["velocity_rad_s"])) < lim.speed_rad_s
    # it braked: full reverse torque while moving, in an excitation phase
    moving_braking = (a["torque_nm"] * a["velocity_rad_s"] < 0) & (np.abs(a["torque_nm"]) == 10.0)
    assert moving_braking.any()


def test_experiment_labels_and_reanalysis_from_trace_alone():
    ax = SimulatedAxis(load_plant("elastic"), TS, seed=2)
    trace, info = run_experiment(ax, LIMITS, TuningOptions())
    labels = list(dict.fromkeys(trace.phase))
    assert labels == ["noise", "friction+", "friction-", "probe", "excitation1+", "excitation1-",
                      "excitation2+", "excitation2-"]
    assert 7.0 < len(trace) * TS < 12.0
    a = analyze_trace(trace, TS, LIMITS, TuningOptions(), info)
    # rebuilt from the columns only (as from trace.csv)
    copy = Trace()
    for c in Trace.COLUMNS:
        setattr(copy, c, list(getattr(trace, c)))
    b = analyze_trace(copy, TS, LIMITS)
    assert b.pi == a.pi and b.biquads == a.biquads and b.model == a.model
    assert b.supervisor.acted is False
    # the measured plan, re-read from the probe in the trace, is the plan that was run
    assert [lv.to_dict() for lv in b.excitation.levels] == info["levels"]


def test_result_json_round_trip():
    r = tuned("elastic", 0, paper_mode=True)  # with biquads
    text = r.to_json()
    d = json.loads(text)
    for key in ("schema", "sample_time_s", "limits", "options", "noise", "friction", "excitation", "frf",
                "resonances", "biquads", "filters", "model", "pi", "margins", "prediction", "supervisor",
                "peaks", "verification", "warnings"):
        assert key in d
    assert d["schema"] == 1 and d["verification"] is None
    assert set(d["friction"]) >= {"kf", "kf_paper", "kf_positive", "kf_negative", "load_torque_nm", "method"}
    assert set(d["excitation"]["levels"][0]) == {"amplitude_nm", "accel_bound_rad_s2", "t_tot", "alpha", "t_a"}
    assert len(d["frf"]["omega_rad_s"]) == 201 == len(d["frf"]["coherence"]) == len(d["frf"]["h2_im"])
    assert set(d["biquads"][0]) >= {"kind", "omega_rad_s", "num_s", "den_s", "b0", "b1", "b2", "a1", "a2"}
    assert set(d["prediction"]) >= {"step_rad_s", "time_s", "velocity_rad_s", "torque_nm",
                                    "time_constant_s", "overshoot", "peak_torque_nm"}
    back = Result.from_json(text)
    assert back.to_dict() == d
    default = tuned("elastic", 0)  # the rational fit and the filter choice survive too
    assert Result.from_json(default.to_json()).to_dict() == json.loads(default.to_json())
    assert set(default.to_dict()["model"]["rational_fit"]) >= {"k", "tp", "te", "modes", "rms_error"}
    with_trace = Result.from_json(r.to_json(include_trace=True))
    assert len(with_trace.trace) == len(r.trace)


class FaultyAxis(SimulatedAxis):
    def __init__(self, *a, fail_at=3000, **kw):
        super().__init__(*a, **kw)
        self.fail_at = fail_at
        self.stopped = 0

    def _apply(self, torque_nm):
        if self._cycles >= self.fail_at:
            raise ConnectionError("bus gone")
        return super()._apply(torque_nm)

    def safe_stop(self):
        self.stopped += 1


def test_fault_propagates_after_safe_stop_and_the_trace_stays():
    ax = FaultyAxis(load_plant("rigid"), TS, seed=0)
    with pytest.raises(ConnectionError):
        run_procedure(ax, LIMITS)
    assert ax.stopped == 1
    assert len(ax.trace) == 3000


def test_never_moves_is_an_identification_error():
    ax = FaultyAxis(load_plant(dict(PRESETS["rigid"], Kf=12.0)), TS, seed=0, fail_at=10**9)
    with pytest.raises(IdentificationError, match="stiction above the torque limit"):
        run_procedure(ax, LIMITS, TuningOptions(n_steps=200))
    assert ax.stopped == 1


def test_noisy_sensor_low_coherence_is_refused():
    ax = SimulatedAxis(load_plant(dict(PRESETS["rigid"], noise=30.0)), TS, seed=0)
    with pytest.raises(IdentificationError):
        run_procedure(ax, LIMITS)


def test_a_load_beyond_the_stiction_is_held():
    # stiction 0.05 Nm above a Coulomb friction of 0.01 Nm: the load falls at zero torque; it is
    # held (commissioning.method.hold) and the experiment runs around the holding torque. (This
    # plant's model is refused even without a load: its breakaway is not its sliding friction.)
    ax = FaultyAxis(load_plant(dict(PRESETS["rigid"], Ks=0.05, Kf=0.01, tau_load=0.2)), TS, seed=0,
                    fail_at=10**9)
    trace, info = run_experiment(ax, LIMITS, TuningOptions())
    assert 0.15 <= info["hold"]["holding_torque_nm"] <= 0.25  # within the stiction band
    assert info["load_online_nm"] == pytest.approx(0.2, abs=0.01)
    assert {"hold", "noise", "friction+", "friction-", "excitation2-"} <= set(trace.phase)
    assert ax.stopped == 0


class RunawayAxis(SimulatedAxis):
    """Speeds up by itself once the excitation starts, whatever the torque: no guard can help."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.stopped = 0
        self.extra = 0.0

    def _apply(self, torque_nm):
        v, x = super()._apply(torque_nm)
        if self.phase.startswith("excitation"):
            self.extra += 5.0
        return v + self.extra, x

    def safe_stop(self):
        self.stopped += 1


def test_limit_trip_when_the_guard_cannot_keep_the_speed():
    ax = RunawayAxis(load_plant("rigid"), TS, seed=0)
    with pytest.raises(LimitTripError, match="speed"):
        run_procedure(ax, LIMITS)
    assert ax.stopped == 1
    assert ax.trace.phase[-1] == "excitation1+"


def test_progress_callback():
    seen = progress_of("rigid", 0)  # the calls tuned("rigid", 0)'s run made to its callback
    phases = [p for p, _ in seen]
    assert phases[0] == "noise" and phases[-1] == "analysis"
    assert all(0.0 <= f <= 1.0 for _, f in seen)
