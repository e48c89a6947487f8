"""The library end to end: ``commission``, ``analyze``, ``apply`` over a python-can virtual bus.

Each test serves the simulated drive with the package's pytest plugin (``sim_drive``: a
SimulatedDrive on a private virtual channel) and checks the drive afterwards through a separate
SDO client on its own bus (``sim_drive.read``).
"""

from __future__ import annotations

import json

import can
import pytest

import commissioning
from commissioning import Limits, Result, TuningOptions, analyze, apply, commission
from commissioning.errors import UsageError

PASS_THROUGH = [1.0, 0.0, 0.0, 0.0, 0.0]


def _tuning(sim_drive) -> dict:
    return {"kp": sim_drive.read(0x2100, 1), "ti": sim_drive.read(0x2100, 2),
            "biquads": [[sim_drive.read(i, s) for s in range(1, 6)] for i in range(0x2101, 0x2105)]}


def _limits(sim_drive, **extra) -> dict:
    return {"motor_inertia_kg_m2": sim_drive.plant.Jm, "position_rad": 100.0, **extra}


def test_the_package_exports_the_library():
    assert set(commissioning.__all__) >= {"commission", "analyze", "apply", "Limits", "TuningOptions", "Result"}
    assert commission is commissioning.api.commission and Result is commissioning.method.Result
    with pytest.raises(AttributeError):
        commissioning.no_such_name  # noqa: B018


@pytest.mark.sim_drive(plant="rigid")
def test_commission_writes_and_verifies_quietly(sim_drive, tmp_path, capsys):
    """write=True: the gains are in the drive, verified; nothing printed; the outputs on disk."""
    seen = []
    result = commission(**sim_drive.bus_options, limits=_limits(sim_drive), write=True,
                        out=tmp_path / "out", progress=lambda phase, fraction: seen.append(phase))
    assert isinstance(result, Result)
    assert capsys.readouterr() == ("", "")
    assert result.model.k == pytest.approx(1.0 / sim_drive.plant.Bm, rel=0.02)
    assert result.verification.passed is True
    assert result.drive.node_id == sim_drive.node_id
    assert {"noise", "friction+", "excitation1+", "analysis"} <= set(seen)
    tuning = _tuning(sim_drive)
    assert (tuning["kp"], tuning["ti"]) == (result.pi.kp, result.pi.ti)
    # the drive holds the result's filters in its slots, the rest pass through; rigid: no
    # resonance, so no filter but the stiff PI's phase lead
    held = [[q.b0, q.b1, q.b2, q.a1, q.a2] for q in result.biquads]
    assert tuning["biquads"] == held + [PASS_THROUGH] * (4 - len(held))
    assert {q.kind for q in result.biquads} <= {"lead"}
    on_disk = json.loads((tmp_path / "out" / "result.json").read_text())
    assert on_disk["pi"] == result.to_dict()["pi"] and on_disk["verification"]["passed"] is True
    # the same analysis offline, from the folder: the same gains
    again = analyze(tmp_path / "out")
    assert again.pi.kp == result.pi.kp and again.pi.ti == pytest.approx(result.pi.ti, rel=1e-9)


@pytest.mark.sim_drive(plant="rigid", node_id=5, travel_rad=200.0)
def test_commission_on_an_open_bus_without_writing(sim_drive):
    """An open python-can bus of the caller's: used, left open; write=False writes nothing;
    limits not given come from the drive (its 0x607D travel here); report gets the lines."""
    lines = []
    with can.Bus(interface="virtual", channel=sim_drive.channel) as bus:
        result = commission(bus=bus, node_id=5, limits=Limits(
            torque_nm=8.0, speed_rad_s=250.0, position_rad=150.0, max_step_rad_s=120.0,
            motor_inertia_kg_m2=sim_drive.plant.Jm), options=TuningOptions(n_grid=120), report=lines.append)
        bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))  # still open
    assert result.verification is None
    assert result.limits.torque_nm == 8.0 and result.options.n_grid == 120
    assert any(line.startswith("Gains") for line in lines) and "Not written: write=False." in lines
    assert _tuning(sim_drive)["kp"] == 0.0  # the drive's default: nothing written
    with can.Bus(interface="virtual", channel=sim_drive.channel) as bus:
        result = commission(bus=bus, node_id=5, limits={"motor_inertia_kg_m2": sim_drive.plant.Jm})
    assert result.limits.position_rad == pytest.approx(200.0)  # 0x607D
    assert result.limits.max_step_rad_s == pytest.approx(2 / 3 * result.limits.speed_rad_s)


def test_limit_errors_name_the_api_arguments(sim_drive):
    """Errors speak of limits.torque_nm, not --torque-limit; bad values fail before the bus."""
    with pytest.raises(UsageError, match=r"limits\.torque_nm 20 Nm is looser than the drive's own torque"):
        commission(**sim_drive.bus_options, limits=_limits(sim_drive, torque_nm=20.0))
    with pytest.raises(UsageError, match=r"the drive reports no travel .*: give limits\.position_rad"):
        commission(**sim_drive.bus_options, limits={"motor_inertia_kg_m2": 2.8e-4})
    with pytest.raises(UsageError, match=r"limits\.motor_inertia_kg_m2 is required for a real drive"):
        commission(**sim_drive.bus_options, limits={"position_rad": 100.0})
    for bad, fragment in [({"speed_rad_s": -1.0}, r"limits\.speed_rad_s must be a positive"),
                          ({"torque": 1.0}, "unknown limit 'torque'")]:
        with pytest.raises(UsageError, match=fragment):
            commission(interface="no-such-interface", limits=bad)
    with pytest.raises(UsageError, match="unknown option 'bogus'"):
        commission(interface="no-such-interface", options={"bogus": 1})
    assert sim_drive.read(0x2100, 1) == 0.0


def test_analyze_a_trace_needs_the_limits(tmp_path):
    from commissioning.axis import Trace

    with pytest.raises(UsageError, match=r"give limits\.torque_nm limits\.speed_rad_s"):
        analyze(Trace(time_s=[0.001], torque_nm=[0.0], velocity_rad_s=[0.0], position_rad=[0.0],
                      phase=["noise"]), limits={"position_rad": 1.0, "max_step_rad_s": 1.0,
                                                "motor_inertia_kg_m2": 1e-4})


def test_apply_an_earlier_result_to_an_identical_drive(sim_drive_factory, tmp_path):
    """commission on one drive, apply the Result to a second: the same gains there, verified."""
    first = sim_drive_factory(plant="elastic")
    result = commission(**first.bus_options, limits=_limits(first), out=tmp_path / "first")
    second = sim_drive_factory(plant="elastic", node_id=2)
    with pytest.raises(UsageError, match=r"limits\.torque_nm 5 differs from the 10"):
        apply(result, **second.bus_options, limits=_limits(second, torque_nm=5.0))
    with pytest.raises(UsageError, match="sample_time_s 0.002 s differs"):
        apply(result, **second.bus_options, limits=_limits(second), sample_time_s=0.002)
    applied = apply(tmp_path / "first", **second.bus_options, limits=_limits(second), write=True)
    assert applied.verification.passed is True and applied.drive.node_id == 2
    tuning = _tuning(second)
    assert (tuning["kp"], tuning["ti"]) == (result.pi.kp, result.pi.ti)
    written = [[b.b0, b.b1, b.b2, b.a1, b.a2] for b in result.biquads]
    assert tuning["biquads"] == written + [PASS_THROUGH] * (4 - len(written))
    assert _tuning(first)["kp"] == 0.0  # write=False on the first: nothing there
