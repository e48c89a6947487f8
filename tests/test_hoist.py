"""Overhauling loads: a hoist whose gravity exceeds the stiction is held before the experiment.

Over the virtual bus through the CLI (`commission --simulate --plant FILE`): the load is held at
its holding torque, the experiment runs around it, the recorded trace stays within the limits,
and the fall before holding stays within the bound the tool named; a load beyond the torque
limit is refused early, with the figure. On the simulated physics directly: both directions,
a two-mass hoist.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from commissioning.cli import main
from commissioning.method import Limits, TuningOptions
from commissioning.method.experiment import run_experiment
from commissioning.trace_io import read_trace
from sim.axis import SimulatedAxis
from sim.plant import load_plant

# Table 1's rigid axis: Kf 0.05 Nm (the stiction too), torque limit 10 Nm
RIGID = dict(Jm=2.8e-4, JL=0.007, Kf=0.05, Bm=0.032, i=5.0, te=2.5e-4, noise=3e-3)
LIMITS = Limits(10.0, 300.0, 500.0, 200.0, 2.8e-4)


def _plant_file(tmp_path, **changes):
    path = tmp_path / "hoist.toml"
    path.write_text("".join(f"{k} = {v!r}\n" for k, v in dict(RIGID, **changes).items()))
    return path


def _commission(tmp_path, plant, out, *extra):
    return CliRunner().invoke(main, ["--simulate", "--plant", str(plant), "--out", str(out), *extra])


def _hold_phase(trace):
    a = trace.arrays()
    hold = np.array([p == "hold" for p in trace.phase])
    return a, hold


def test_hoist_beyond_the_stiction_is_held_and_tuned(tmp_path):
    load = 0.2  # 4 x the stiction
    out = tmp_path / "out"
    r = _commission(tmp_path, _plant_file(tmp_path, tau_load=load), out, "--yes")
    assert r.exit_code == 0, r.output
    assert "holding torque" in r.output
    result = json.loads((out / "result.json").read_text())
    hold = result["hold"]
    # held within the stiction band (load +- 0.05 Nm), its middle found within a fifth of it
    assert hold["holding_torque_nm"] == pytest.approx(load, abs=0.01)
    assert result["friction"]["load_torque_nm"] == pytest.approx(load, abs=0.005)
    assert result["friction"]["kf"] == pytest.approx(RIGID["Kf"], rel=0.03)
    assert result["model"]["k"] == pytest.approx(1 / RIGID["Bm"], rel=0.02)
    assert result["verification"]["passed"]
    trace, _ = read_trace(out / "trace.csv")
    a, in_hold = _hold_phase(trace)
    lim = result["limits"]
    assert np.max(np.abs(a["torque_nm"])) <= lim["torque_nm"] * (1 + 1e-9)
    assert np.max(np.abs(a["velocity_rad_s"])) <= lim["speed_rad_s"]
    assert np.max(np.abs(a["position_rad"] - a["position_rad"][0])) <= lim["position_rad"]
    # the whole hold phase (fall, catch, scan of the band) within the bound named at the detection
    assert trace.phase[0] == "hold" and in_hold.sum() > 10
    x = a["position_rad"][in_hold]
    bound = hold["bound"]
    assert np.max(np.abs(x - x[0])) <= bound["travel_rad"]
    assert np.max(np.abs(a["velocity_rad_s"][in_hold])) <= bound["speed_rad_s"]
    assert hold["fall_travel_rad"] <= bound["travel_rad"] and hold["fall_speed_rad_s"] <= bound["speed_rad_s"]
    # the experiment ran around the holding torque: the standstill was held there
    noise = np.array([p == "noise" for p in trace.phase])
    assert np.all(a["torque_nm"][noise] == pytest.approx(hold["holding_torque_nm"]))
    # `commission analyze` reads the holding torque and the plan back from the trace alone
    again = CliRunner().invoke(main, ["analyze", str(out), "--out", str(tmp_path / "again")])
    assert again.exit_code == 0, again.output
    after = json.loads((tmp_path / "again" / "result.json").read_text())
    assert after["hold"]["holding_torque_nm"] == pytest.approx(hold["holding_torque_nm"], rel=1e-12)
    assert after["excitation"]["levels"] == result["excitation"]["levels"]
    for part, key in (("pi", "kp"), ("pi", "ti"), ("model", "k"), ("friction", "load_torque_nm")):
        assert after[part][key] == pytest.approx(result[part][key], rel=1e-9), (part, key)


def test_hoist_too_heavy_for_the_torque_limit_is_refused_early(tmp_path):
    out = tmp_path / "out"
    r = _commission(tmp_path, _plant_file(tmp_path, tau_load=12.0), out, "--yes")
    assert r.exit_code == 8, r.output
    assert "too heavy for the 10 Nm torque limit" in r.output
    result = json.loads((out / "result.json").read_text())
    assert "too heavy" in result["refusal"]["reason"]
    assert result["hold"]["bound"]["travel_rad"] > 0
    trace, _ = read_trace(out / "trace.csv")
    assert set(trace.phase) <= {"noise", "hold"}
    assert len(trace) * 1e-3 < 0.2  # refused within a fifth of a second of the fall
    a = trace.arrays()
    assert np.max(np.abs(a["torque_nm"])) <= 10.0 * (1 + 1e-9)


@pytest.mark.parametrize("plant, load", [
    (dict(RIGID, JL=0.2), -0.5),  # a heavy axis (Jtot 30 Jm), the load pulling the other way
    ("elastic", 0.3),  # the two-mass preset: the motor pulled through the spring
])
def test_holding_torque_within_the_stiction_band(plant, load):
    p = (load_plant(plant) if isinstance(plant, str) else load_plant(plant)).replace(tau_load=load)
    axis = SimulatedAxis(p, 1e-3, seed=2)
    trace, info = run_experiment(axis, LIMITS, TuningOptions())
    hold = info["hold"]
    assert abs(hold["holding_torque_nm"] - load) <= 0.3 * p.Kf
    x = np.asarray(trace.position_rad)[[ph == "hold" for ph in trace.phase]]
    assert np.max(np.abs(x - x[0])) <= hold["bound"]["travel_rad"]


def test_no_hold_when_the_stiction_holds_the_load():
    axis = SimulatedAxis(load_plant("rigid").replace(tau_load=0.04), 1e-3, seed=1)
    trace, info = run_experiment(axis, LIMITS, TuningOptions())
    assert "hold" not in info and "hold" not in trace.phase


#: A three-mass hoist of the campaign's class (load 7 x its Coulomb friction): its catch once
#: stopped growing on a spring's swing (the fall then passed its bound), and once held, the
#: load swinging on its springs slipped the motor in the standstill
THREE_MASS_HOIST = dict(Jm=0.0008056276048198997, JL=0.03216139726953344, Kf=0.010682524123109587,
                        Bm=0.0651129608478071, i=4.0, te=0.00016392947764199241, K=66.1897916614192,
                        C=0.05799505121328, J2=0.023634068396143702, K2=1859.6819830865286,
                        C2=2.393103768834481, noise=0.009964358755396705, tau_load=0.07703307284286583)


def test_a_three_mass_hoist_is_held_and_settled_again_when_it_slips():
    p = load_plant(THREE_MASS_HOIST)
    axis = SimulatedAxis(p, 1e-3, seed=4)
    trace, info = run_experiment(axis, Limits(10.0, 300.0, 500.0, None, p.Jm), TuningOptions())
    hold = info["hold"]
    assert abs(hold["holding_torque_nm"] - p.tau_load) <= p.Kf
    assert hold["fall_travel_rad"] <= hold["bound"]["travel_rad"]
    assert hold["fall_speed_rad_s"] <= hold["bound"]["speed_rad_s"]
    assert {"noise", "excitation2-"} <= set(trace.phase)


#: A viscous three-mass hoist of the campaign's class (seed 2026, #51: Bm 1.65 Nm s/rad, tp 6 ms,
#: load 1.7 x its Coulomb friction): it creeps at about 0.01 rad/s, below the velocity noise;
#: the settling PI's integral, on the inertia, closed in Bm / ki (9 s), and the load was refused
#: as "not held within 30 s"
VISCOUS_HOIST = dict(Jm=0.000341190154492854, JL=0.006747725427145331, Kf=0.026750889903349246,
                     Bm=1.651265848789162, i=1.0, te=0.00047145815468451293, K=455.58068200379535,
                     C=0.8250740676468302, J2=0.0028930760989253138, K2=64.44226132929099,
                     C2=0.1073748517228449, noise=0.009523085496828213, tau_load=-0.04525440808760015)


def test_a_creeping_viscous_hoist_is_held_promptly():
    p = load_plant(VISCOUS_HOIST)
    axis = SimulatedAxis(p, 1e-3, seed=2026051)
    trace, info = run_experiment(axis, Limits(10.0, 300.0, 500.0, None, p.Jm), TuningOptions())
    hold = info["hold"]
    assert hold["duration_s"] < 3.0
    assert abs(hold["holding_torque_nm"] - p.tau_load) <= 0.3 * p.Kf
    assert hold["fall_travel_rad"] <= hold["bound"]["travel_rad"]
    x = np.asarray(trace.position_rad)[[ph == "hold" for ph in trace.phase]]
    assert np.max(np.abs(x - x[0])) <= hold["bound"]["travel_rad"]
    assert {"noise", "excitation2-"} <= set(trace.phase)


#: A soft-spring two-mass hoist of the campaign's class (seed 2026, #132: K 0.2 Nm/rad, load
#: -1.1 Nm, 3.9 x its Coulomb friction): the motor swinging on the spring ran against the fall,
#: pushed by the scan's torque, to 302 rad/s of the 300 rad/s limit before the hold refused
SOFT_SPRING_HOIST = dict(Jm=0.0002687500891638167, JL=0.00011388699416832718, Kf=0.2803696607964805,
                         Bm=6.605287523964467e-05, i=1.5, te=0.0001501900037409647, K=0.20314252228118948,
                         C=0.00010509554806760411, noise=0.003458340278600034, tau_load=-1.1047024166754136)


def test_a_hoist_swinging_on_a_soft_spring_keeps_the_speed_limit():
    p = load_plant(SOFT_SPRING_HOIST)
    axis = SimulatedAxis(p, 1e-3, seed=2026132)
    limits = Limits(10.0, 300.0, 500.0, None, p.Jm)
    trace, info = run_experiment(axis, limits, TuningOptions())
    assert np.max(np.abs(trace.velocity_rad_s)) <= limits.speed_rad_s
    assert np.max(np.abs(np.asarray(trace.position_rad) - trace.position_rad[0])) <= limits.position_rad
    assert "hold" in info and {"noise", "excitation2-"} <= set(trace.phase)
