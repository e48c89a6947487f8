"""END-TO-END over a virtual bus: commissioning a vendor-modelled profile (akd: frequency/Q
anti-resonance filters, Kp in A/(rad/s), Ki in Hz, no command filter slot; copley: coefficient
biquads, integer Vp/Vi, one output and one command slot) writes the tuning through the profile's
tuning map in the drive's own units.

The drive is the simulator presenting the profile's dictionary (exported to an EDS for the tool
and for a separate canopen master), on the paper's elastic plant; it runs the loop its tuning
objects say. Checked: the run exits normally (stored); a separate RemoteNode reads the gains and
filters back in the drive's units and they convert back to the designed values; the filters the
profile has no slot for are named in result.json and left out of the prediction; and the
verification step as measured matches the prediction within 2 % of the step (the issue's
target), all along the step.
"""

from __future__ import annotations

import csv
import math
import uuid

import can
import canopen
import numpy as np
import pytest
from canopen.objectdictionary import ODVariable, export_od

from commissioning import commission
from commissioning.bus import open_bus
from commissioning.profiles import load_profile
from commissioning.profiles.tuning import (
    integral_from_drive,
    kp_from_drive,
    slot_filter,
)
from sim.drive import SimulatedDrive
from sim.plant import load_plant

NODE_ID = 2
TS = 1e-3
KT_NM_PER_A = 1.0  # the simulated drive's default torque constant
LIMITS = {"torque_nm": 10.0, "speed_rad_s": 300.0, "position_rad": 500.0, "motor_inertia_kg_m2": 2.8e-4}


def _read(node, ref):
    if isinstance(node.object_dictionary[ref.index], ODVariable):
        return node.sdo[ref.index].raw
    return node.sdo[ref.index][ref.subindex].raw


@pytest.fixture(scope="module", params=["akd", "copley"])
def commissioned(request, tmp_path_factory):
    """(profile, result, out dir, {object key: value} read back by a separate master)."""
    name = request.param
    tmp_path = tmp_path_factory.mktemp(name)
    channel = f"vendor-tuning-{uuid.uuid4().hex[:8]}"
    drive = SimulatedDrive(load_plant("elastic"), channel, interface="virtual", node_id=NODE_ID, seed=7,
                           profile=name)
    eds = tmp_path / f"{name}.eds"
    export_od(drive.od, str(eds))  # the dictionary the drive presents (the profile ships none)
    bus = open_bus(interface="virtual", channel=channel)
    try:
        result = commission(bus=bus, node_id=NODE_ID, eds=eds, profile=name, limits=LIMITS, write=True,
                            sample_time_s=TS, out=tmp_path / "out", tpdo_timeout_s=1.0,
                            torque_constant_nm_per_a=KT_NM_PER_A)
    finally:
        bus.shutdown()
    master = canopen.Network(can.Bus(interface="virtual", channel=channel))
    master.NOTIFIER_CYCLE = 0.05
    master.connect()
    try:
        node = master.add_node(NODE_ID, str(eds))
        node.sdo.RESPONSE_TIMEOUT = 2.0
        profile = load_profile(name)
        values = {ref.key: _read(node, ref) for ref in profile.tuning_objects()}
    finally:
        master.disconnect()
        drive.close()
    return profile, result, tmp_path / "out", values


def test_written_gains_and_filters_read_back_in_drive_units_give_the_designed_loop(commissioned):
    profile, result, _, values = commissioned
    loop = profile.velocity_loop
    assert result.verification.passed
    # the gains, in the drive's own units, convert back to the designed Kp and Ti
    kp_raw = values[loop.kp.object.key]
    kp = kp_from_drive(loop.kp, kp_raw, KT_NM_PER_A)
    quantum = loop.kp.scale / KT_NM_PER_A if loop.kp.integer else 0.0  # Copley's Vp is an integer
    assert abs(kp - result.pi.kp) <= max(2e-7 * result.pi.kp, quantum / 2 * 1.0001), (kp_raw, kp, result.pi.kp)
    ki = loop.ki
    ti = integral_from_drive(ki, values[ki.object.key], kp, KT_NM_PER_A, True)
    assert ti == pytest.approx(result.pi.ti, rel=2e-3)  # Vi integer steps of 0.01 A/rad
    if profile.name == "akd":  # VL.KP in A/(rad/s) through Kt, VL.KI the PI's corner in Hz
        assert kp_raw == pytest.approx(result.pi.kp / KT_NM_PER_A, rel=1e-6)
        assert values[ki.object.key] == pytest.approx(1 / (2 * math.pi * result.pi.ti), rel=1e-6)
    # the filters each slot now runs are the result's (placed) filters
    placement = result.extra["filter_placement"]
    forward = [slot_filter(s, values, TS) for s in profile.slots("forward")]
    placed = {p["slot"]: p for p in placement["forward"]["placed"]}
    assert len(placed) == len(result.biquads) >= 1
    for slot, run in zip(profile.slots("forward"), forward):
        if slot.name in placed:
            for field, v in placed[slot.name]["values"].items():  # Fz Qz Fp Qp, or b0..a2
                assert values[slot.objects[field].key] == pytest.approx(v, rel=1e-6, abs=1e-7)
            assert run == pytest.approx(tuple(placed[slot.name]["realised"]), rel=1e-5, abs=1e-6)
        else:
            assert run == pytest.approx((1.0, 0.0, 0.0, 0.0, 0.0), abs=1e-6)  # an empty slot
    designed = [p for p in placed.values() if p["form"] == "frequency_q"]
    for p, bq in zip(designed, result.biquads):  # AKD: the designed filter's poles, in Hz
        assert p["values"]["fp"] == pytest.approx(math.sqrt(bq.den_s[2] / bq.den_s[0]) / (2 * math.pi), rel=1e-9)
    # the set-point filter: into the command slot where there is one, else named as not placed
    command = placement.get("command", {"placed": [], "not_placed": []})
    sp = result.setpoint_filter
    if not profile.slots("command"):
        assert sp is None
        if result.pi.rule == "stiff":
            assert "no command" in command["not_placed"][0]["reason"]
            assert any("not placed (command)" in w for w in result.warnings)
    else:
        assert sp is not None and len(sp.biquads) == len(command["placed"]) <= len(profile.slots("command"))
        for slot, bq in zip(profile.slots("command"), sp.biquads):
            assert slot_filter(slot, values, TS) == pytest.approx((bq.b0, bq.b1, bq.b2, bq.a1, bq.a2), rel=1e-6)


def test_the_measured_step_matches_the_prediction_within_two_percent(commissioned):
    _, result, out, _ = commissioned
    with open(out / "verification.csv") as f:
        rows = list(csv.DictReader(f))
    sp = np.array([float(r["setpoint_rad_s"]) for r in rows])
    v = np.array([float(r["velocity_rad_s"]) for r in rows])
    pred = result.prediction
    step = float(pred.step_rad_s)
    onset = int(np.flatnonzero(np.sign(step) * sp >= abs(step) / 2)[0])
    predicted = np.asarray(pred.velocity_rad_s, float)[:-2]  # the set-point drops at the end
    measured = v[onset:onset + predicted.size]
    assert measured.size == predicted.size
    assert np.max(np.abs(measured - predicted)) <= 0.02 * abs(step)


def test_a_gain_in_current_without_the_torque_constant_is_refused_before_the_axis_moves(tmp_path):
    from click.testing import CliRunner

    from commissioning.cli import main

    channel = f"vendor-tuning-{uuid.uuid4().hex[:8]}"
    drive = SimulatedDrive(load_plant("rigid"), channel, interface="virtual", node_id=1, seed=1, profile="akd")
    eds = tmp_path / "akd.eds"
    export_od(drive.od, str(eds))
    drive.close()
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["run", "--simulate", "--plant", "rigid", "--channel", channel, "--profile", "akd",
                                  "--eds", str(eds), "--sample-time", "0.001", "--torque-limit", "10",
                                  "--speed-limit", "300", "--position-limit", "500", "--yes", "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "torque constant" in r.output and "--torque-constant" in r.output
    assert not (out / "trace.csv").exists()  # nothing was run


@pytest.mark.parametrize("commissioned", ["copley"], indirect=True)
def test_copley_s_integer_gains_are_what_the_design_predicts_with(commissioned):
    profile, result, _, values = commissioned
    assert profile.velocity_loop.kp.integer
    assert any("the drive holds Kp" in w for w in result.warnings)
    loop = profile.velocity_loop
    # the result's Kp and Kp/Ti are whole steps of Vp and Vi: the prediction's loop is the drive's
    assert result.pi.kp == pytest.approx(values[loop.kp.object.key] * loop.kp.scale * KT_NM_PER_A, rel=1e-12)
    assert result.pi.kp / result.pi.ti == pytest.approx(values[loop.ki.object.key] * loop.ki.scale * KT_NM_PER_A,
                                                        rel=1e-12)


def test_parameters_txt_lists_the_profile_s_objects_as_the_drive_holds_them(commissioned):
    profile, _, out, values = commissioned
    lines = [ln.split() for ln in (out / "parameters.txt").read_text().splitlines() if not ln.startswith("#")]
    listed = {ln[0]: float(ln[2]) for ln in lines if ln[1] != "communication_cycle_period"}
    by_name = {str(ref): ref.key for ref in profile.tuning_objects()}
    loop = profile.velocity_loop
    written = {str(g.object) for g in (loop.kp, loop.ti, loop.ki) if g is not None} | {
        str(ref) for slot in profile.slots("forward") + profile.slots("command") for ref in slot.objects.values()}
    assert set(listed) == written  # the profile's tuning objects it writes, not the simulator's 0x2100..
    for name, value in listed.items():
        assert value == pytest.approx(values[by_name[name]], rel=1e-6, abs=1e-9)


def test_a_refused_vendor_write_puts_the_previous_values_back(tmp_path):
    """The simulated Copley-like drive refuses an unstable biquad (SDO abort 0x06090030): the
    writer writes the drive's previous values back and reads them back, nothing is stored."""
    from commissioning.bus.sdo import SdoAccess
    from commissioning.bus.tuning import TuningWriter
    from commissioning.errors import ParameterWriteError
    from commissioning.method.resonance import Biquad
    from commissioning.profiles import resolve_units

    channel = f"vendor-tuning-{uuid.uuid4().hex[:8]}"
    drive = SimulatedDrive(load_plant("rigid"), channel, interface="virtual", node_id=NODE_ID, seed=1,
                           profile="copley")
    eds = tmp_path / "copley.eds"
    export_od(drive.od, str(eds))
    network = canopen.Network(can.Bus(interface="virtual", channel=channel))
    network.NOTIFIER_CYCLE = 0.05
    network.connect()
    try:
        node = network.add_node(NODE_ID, str(eds))
        profile = load_profile("copley")
        units = resolve_units(profile, {(0x6076, 0): 10_000}, increments_per_rev=1 << 16,
                              torque_constant_nm_per_a=KT_NM_PER_A)
        writer = TuningWriter(SdoAccess(node, 2.0, str(eds)), profile, units, TS)
        stable = Biquad("notch", 700.0, (1 / 700.0**2, 0.1 / 700.0, 1.0), (1 / 700.0**2, 1.0 / 700.0, 1.0),
                        0.9, -1.7, 0.85, -1.7, 0.75)
        writer.write(0.05, 0.004, [stable])
        before = writer.read()["profile_values"]
        unstable = Biquad("notch", 700.0, stable.num_s, stable.den_s, 1.0, 0.0, 0.0, -2.5, 1.2)
        with pytest.raises(ParameterWriteError, match="written back") as e:
            writer.write(0.08, 0.002, [unstable])
        assert e.value.abort_code == 0x06090030
        assert writer.read()["profile_values"] == before  # gains and filters as they were
        assert before[(0x2106, 2)] == pytest.approx(0.75, rel=1e-6)
    finally:
        network.disconnect()
        drive.close()


def test_the_load_torque_step_goes_through_0x60b2_and_matches_the_prediction(commissioned):
    """The vendor profiles map the torque offset 0x60B2 (what CSV adds to its loop's output) in
    RPDO2, so the verification's load-torque step runs on them too: measured against predicted,
    the speed drop and the recovery within 10 %."""
    import cantools

    profile, result, out, _ = commissioned
    rpdo2 = cantools.database.load_file(str(out / "process-data.dbc")).get_message_by_frame_id(0x300 + NODE_ID)
    assert [s.comment.split()[0] for s in rpdo2.signals] == ["0x60FF:00", "0x60B2:00"]
    d = result.verification.disturbance
    assert d is not None, f"{profile.name}: the load-torque step did not run"
    assert d.passed, d.reason
    assert d.offset_nm < 0  # a braking torque
    got, want = d.measured, d.predicted
    assert got.peak_drop_rad_s == pytest.approx(want.peak_drop_rad_s, rel=0.10)
    assert got.recovery_s == pytest.approx(want.recovery_s, rel=0.10)
