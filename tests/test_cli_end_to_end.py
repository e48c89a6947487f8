"""END-TO-END: `commission` over a python-can virtual bus against the simulated drive.

Each test serves a SimulatedDrive on its own virtual channel, runs `commission` through click's
test runner, and checks afterwards with a separate SDO client (a canopen RemoteNode on a second
python-can Bus on the same channel) what was written into the drive.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from click.testing import CliRunner

from commissioning.cli import main
from tests.support.cli import one_line_error


PASS_THROUGH = [1.0, 0.0, 0.0, 0.0, 0.0]
JM = 2.8e-4


def _channel(tag: str) -> str:
    return f"e2e-{tag}-{uuid.uuid4().hex[:8]}"


class _drive:
    """A SimulatedDrive on ``channel`` set up like a machine: software position limits +-500 rad
    (0x607D, written by SDO from a separate client; the simulated drive ships with them off)."""

    def __init__(self, channel: str, plant: str = "elastic", travel_rad: float | None = 500.0):
        from sim.drive import SimulatedDrive
        from sim.plant import load_plant

        self.sim = SimulatedDrive(interface="virtual", channel=channel, node_id=1,
                                  plant=load_plant(plant), seed=1)
        if travel_rad is not None:
            _sdo(channel, lambda node: (node.sdo[0x607D][1].__setattr__("raw", round(-travel_rad * 1e5)),
                                        node.sdo[0x607D][2].__setattr__("raw", round(travel_rad * 1e5))))

    def __enter__(self):
        return self.sim

    def __exit__(self, *exc):
        self.sim.close()


def _sdo(channel: str, fn, node_id: int = 1):
    """Run ``fn(node)`` with a canopen RemoteNode on a second Bus of ``channel``."""
    import canopen

    from sim import EDS_PATH

    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    try:
        return fn(network.add_node(node_id, str(EDS_PATH)))
    finally:
        network.disconnect()


def _read_drive(channel: str, node_id: int = 1) -> dict:
    """The tuning and the statusword, read by a separate SDO client on its own Bus."""
    return _sdo(channel, lambda node: {
        "kp": node.sdo[0x2100][1].raw,
        "ti": node.sdo[0x2100][2].raw,
        "biquads": [[node.sdo[i][s].raw for s in range(1, 6)] for i in range(0x2101, 0x2105)],
        "setpoint_biquads": [[node.sdo[i][s].raw for s in range(1, 6)] for i in (0x2105, 0x2106)],
        "statusword": node.sdo[0x6041].raw,
        "torque_setpoint_fine": node.sdo[0x2010].raw,
    }, node_id)


def _commission(args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    return r


def _bus_args(channel: str):
    return ["--interface", "virtual", "--channel", channel, "--motor-inertia", JM]


def _assert_written(result: dict, tuning: dict):
    assert tuning["kp"] == result["pi"]["kp"]
    assert tuning["ti"] == result["pi"]["ti"]
    written = [[b[k] for k in ("b0", "b1", "b2", "a1", "a2")] for b in result["biquads"]]
    assert tuning["biquads"] == written + [PASS_THROUGH] * (4 - len(written))
    sp = [[b[k] for k in ("b0", "b1", "b2", "a1", "a2")]
          for b in (result.get("setpoint_filter") or {}).get("biquads", [])]
    assert tuning["setpoint_biquads"] == sp + [PASS_THROUGH] * (2 - len(sp))


def _assert_safe(tuning: dict):
    # disabled: SWITCH ON DISABLED (xxxx xxxx x1xx 0000), no torque commanded
    assert tuning["statusword"] & 0x4F == 0x40, hex(tuning["statusword"])
    assert tuning["torque_setpoint_fine"] == 0


def _assert_within_limits(out: Path, result: dict):
    from commissioning.trace_io import read_trace

    trace, _ = read_trace(out / "trace.csv")
    a = trace.arrays()
    lim = result["limits"]
    assert max(abs(x) for x in a["torque_nm"]) <= lim["torque_nm"] * (1 + 1e-9)
    assert max(abs(x) for x in a["velocity_rad_s"]) <= lim["speed_rad_s"]
    assert max(abs(x - a["position_rad"][0]) for x in a["position_rad"]) <= lim["position_rad"]


OUTPUT_FILES = {"result.json", "trace.csv", "frf.csv", "parameters.dcf", "parameters.txt",
                "bode.png", "traces.png", "verification.png", "verification.csv"}


@pytest.fixture(scope="module")
def elastic_run(tmp_path_factory):
    """One full elastic run shared by the tests that only read its outputs or the drive."""
    channel = _channel("elastic")
    out = tmp_path_factory.mktemp("elastic") / "out"
    log = out.parent / "bus.log"
    with _drive(channel, "elastic"):
        r = _commission(_bus_args(channel) + ["--yes", "--out", out, "--log-file", log])
        tuning = _read_drive(channel)
    return r, out, tuning, log


def test_elastic_end_to_end(elastic_run):
    r, out, tuning, _log = elastic_run
    assert r.exit_code == 0, r.output
    result = json.loads((out / "result.json").read_text())
    assert OUTPUT_FILES <= {p.name for p in out.iterdir()}
    _assert_written(result, tuning)
    _assert_safe(tuning)
    # the default's stiff PI: a phase lead designed with it lets it drop less under a load
    # torque (a notch on the resonance where that helps too), and the set-point filter (a lag
    # and a notch on the load's closed-loop mode) keeps the largest step within the torque;
    # both written and read back by a separate client
    assert result["pi"]["rule"] == "stiff"
    kinds = [b["kind"] for b in result["biquads"]]
    assert kinds[-1] == "lead" and set(kinds[:-1]) <= {"notch", "pole-shift"}, kinds
    assert [b["kind"] for b in result["setpoint_filter"]["biquads"]] == ["setpoint-lag", "setpoint-notch"]
    assert result["margins"]["gain_margin_db"] >= 10 and result["margins"]["sensitivity_peak"] <= 1.6
    assert "Set-point filter lag" in r.stdout
    assert result["verification"]["passed"] is True
    assert result["verification"]["measured"]["peak_torque_nm"] < result["limits"]["torque_nm"]
    # the load-torque step (a braking torque offset in CSV, over the virtual bus): the speed
    # drop and the recovery as predicted, within 10 %
    dist = result["verification"]["disturbance"]
    assert dist["passed"] is True and dist["offset_nm"] < 0
    assert dist["measured"]["peak_drop_rad_s"] == pytest.approx(dist["predicted"]["peak_drop_rad_s"], rel=0.1)
    assert "Load-torque step PASSED" in r.stdout
    for key in ("kf",):
        assert math.isfinite(result["friction"][key])
    for lv in result["excitation"]["levels"]:
        assert lv["t_tot"] > 0 and 0 < lv["alpha"] < 0.5
    assert result["resonances"][0]["omega_a"] < result["resonances"][0]["omega_r"]
    _assert_within_limits(out, result)
    assert "Verification    PASSED" in r.stdout


def test_paper_mode_writes_the_eqs_6_to_9_biquads(tmp_path):
    channel = _channel("paper")
    out = tmp_path / "out"
    with _drive(channel, "elastic"):
        r = _commission(_bus_args(channel) + ["--paper-mode", "--yes", "--out", out])
        tuning = _read_drive(channel)
    assert r.exit_code == 0, r.output
    result = json.loads((out / "result.json").read_text())
    assert [b["kind"] for b in result["biquads"]] == ["notch", "peak"]
    _assert_written(result, tuning)  # the coefficients, read back by a separate SDO client
    _assert_safe(tuning)
    assert result["verification"]["passed"] is True


def test_rigid_end_to_end_with_a_separate_sdo_client(tmp_path):
    channel = _channel("rigid")
    out = tmp_path / "out"
    with _drive(channel, "rigid"):
        r = _commission(_bus_args(channel) + ["--yes", "--out", out, "--max-step", 200])
        tuning = _read_drive(channel)
    assert r.exit_code == 0, r.output
    result = json.loads((out / "result.json").read_text())
    _assert_written(result, tuning)
    _assert_safe(tuning)
    assert result["model"]["k"] == pytest.approx(1 / 0.032, rel=0.1)  # 1/Bm
    # the stiff PI, its largest step kept within the torque by the set-point filter
    assert result["pi"]["rule"] == "stiff" and result["pi"]["kp"] > 2 * 10 / 200
    assert [b["kind"] for b in result["setpoint_filter"]["biquads"]] == ["setpoint-lag"]
    assert result["verification"]["passed"] is True
    assert OUTPUT_FILES <= {p.name for p in out.iterdir()}


def test_analyze_reproduces_the_run(elastic_run, tmp_path):
    r, out, _tuning, _log = elastic_run
    assert r.exit_code == 0, r.output
    before = json.loads((out / "result.json").read_text())
    again = _commission(["analyze", out, "--out", tmp_path / "again"])
    assert again.exit_code == 0, again.output
    after = json.loads((tmp_path / "again" / "result.json").read_text())
    for part, key in (("pi", "kp"), ("pi", "ti"), ("model", "k"), ("model", "tp")):
        assert after[part][key] == pytest.approx(before[part][key], rel=1e-9), (part, key)
    assert len(after["biquads"]) == len(before["biquads"])
    assert "Reproduced" in again.stdout
    assert {"result.json", "trace.csv", "frf.csv", "parameters.dcf", "parameters.txt", "bode.png",
            "traces.png"} <= {p.name for p in (tmp_path / "again").iterdir()}


@pytest.mark.parametrize("profile", ["akd", "copley"])
def test_analyze_designs_for_the_given_profile_s_filter_slots(elastic_run, tmp_path, profile):
    """``analyze --profile NAME``: the filters go into that profile's slots (AKD-like: anti-
    resonance filters, no command slot, so no set-point filter; Copley-like: one output and one
    command biquad), not the simulator's (four forward, two command) the trace was recorded with."""
    from commissioning.profiles import load_profile

    _r, out, _tuning, _log = elastic_run
    before = json.loads((out / "result.json").read_text())
    assert len(before["setpoint_filter"]["biquads"]) == 2  # the sim's two command slots
    again = _commission(["analyze", out, "--profile", profile, "--out", tmp_path / profile])
    assert again.exit_code == 0, again.output
    assert f"filter slots of drive profile {profile!r}" in again.stdout
    after = json.loads((tmp_path / profile / "result.json").read_text())
    p = load_profile(profile)
    placement = after["filter_placement"]
    forward = [x["slot"] for x in placement["forward"]["placed"]]
    assert 1 <= len(forward) == len(after["biquads"]) <= len(p.slots("forward"))
    assert set(forward) <= {slot.name for slot in p.slots("forward")}
    assert {x["form"] for x in placement["forward"]["placed"]} == {p.slots("forward")[0].form}
    command = p.slots("command")
    if not command:
        assert after["setpoint_filter"] == {}
        assert "no command" in placement["command"]["not_placed"][0]["reason"]
    else:
        placed = [x["slot"] for x in placement["command"]["placed"]]
        assert len(after["setpoint_filter"]["biquads"]) == len(placed) == len(command)
        assert placed == [slot.name for slot in command]
    # the model is the trace's, whatever the drive's slots
    assert after["model"]["k"] == pytest.approx(before["model"]["k"], rel=1e-9)


def test_analyze_with_an_unknown_profile_is_a_usage_error(elastic_run, tmp_path):
    _r, out, _tuning, _log = elastic_run
    again = _commission(["analyze", out, "--profile", "no-such-drive", "--out", tmp_path / "x"])
    assert again.exit_code == 2
    assert "no drive profile 'no-such-drive'" in again.stderr
    assert not (tmp_path / "x").exists()


def test_analyze_with_the_paper_rule(elastic_run, tmp_path):
    """``--pi-rule paper``: eq. 13's PI (torque limit / largest step) and no set-point filter."""
    _r, out, _tuning, _log = elastic_run
    again = _commission(["analyze", out, "--pi-rule", "paper", "--out", tmp_path / "paper"])
    assert again.exit_code == 0, again.output
    after = json.loads((tmp_path / "paper" / "result.json").read_text())
    lim = after["limits"]
    assert after["pi"]["rule"] == "paper"
    assert after["pi"]["kp"] == pytest.approx(lim["torque_nm"] / lim["max_step_rad_s"])
    assert after["options"]["pi_rule"] == "paper" and after["setpoint_filter"] == {}
    assert "(eq. 13)" in again.stdout


def test_analyze_a_bare_csv_with_limits_given(elastic_run, tmp_path):
    r, out, _tuning, _log = elastic_run
    before = json.loads((out / "result.json").read_text())
    lim = before["limits"]
    csv_path = tmp_path / "recorded.csv"
    csv_path.write_text((out / "trace.csv").read_text())
    missing = _commission(["analyze", csv_path, "--out", tmp_path / "x"])
    assert missing.exit_code == 2 and "give --torque-limit" in missing.stderr
    again = _commission(["analyze", csv_path, "--out", tmp_path / "y",
                         "--torque-limit", lim["torque_nm"], "--speed-limit", lim["speed_rad_s"],
                         "--position-limit", lim["position_rad"], "--max-step", lim["max_step_rad_s"],
                         "--motor-inertia", lim["motor_inertia_kg_m2"],
                         "--sample-time", before["sample_time_s"]])
    assert again.exit_code == 0, again.output
    after = json.loads((tmp_path / "y" / "result.json").read_text())
    assert after["pi"]["kp"] == pytest.approx(before["pi"]["kp"], rel=1e-9)
    assert after["pi"]["ti"] == pytest.approx(before["pi"]["ti"], rel=1e-9)


def test_bus_log_decodes_with_our_dbc(elastic_run):
    _r, _out, _tuning, log = elastic_run
    assert log.is_file() and log.stat().st_size > 0
    from dbc import DBC_PATH

    with open(log) as fh:
        decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
                                 stdin=fh, capture_output=True, text=True, timeout=300, check=False)
    assert decoded.returncode == 0, decoded.stderr
    assert "SYNC" in decoded.stdout.upper()


def test_apply_onto_an_identical_machine(elastic_run, tmp_path):
    r, out, _tuning, _log = elastic_run
    assert r.exit_code == 0, r.output
    result = json.loads((out / "result.json").read_text())
    channel = _channel("apply")
    with _drive(channel, "elastic"):
        done = _commission(["apply", out] + _bus_args(channel) + ["--yes", "--out", tmp_path / "applied"])
        tuning = _read_drive(channel)
    assert done.exit_code == 0, done.output
    _assert_written(result, tuning)
    _assert_safe(tuning)
    applied = json.loads((tmp_path / "applied" / "result.json").read_text())
    assert applied["verification"]["passed"] is True


def test_dry_run_and_no_terminal_write_nothing(tmp_path):
    channel = _channel("dry")
    with _drive(channel, "rigid"):
        before = _read_drive(channel)
        dry = _commission(_bus_args(channel) + ["--dry-run", "--out", tmp_path / "dry"])
        ask = _commission(_bus_args(channel) + ["--out", tmp_path / "ask"])  # no TTY, no --yes
        after = _read_drive(channel)
    assert dry.exit_code == 0, dry.output
    assert "Not written: --dry-run, nothing written to the drive." in dry.stdout
    assert ask.exit_code == 0, ask.output
    assert "Not written: no terminal to ask on and no --yes" in ask.stdout
    assert after["kp"] == before["kp"] and after["biquads"] == before["biquads"]
    assert (tmp_path / "dry" / "result.json").is_file()
    assert json.loads((tmp_path / "dry" / "result.json").read_text())["verification"] is None


@pytest.mark.parametrize("args,fragment", [
    (["--torque-limit", "11"], "looser than the drive's own torque limit"),
    (["--speed-limit", "1000", "--max-step", "100"], "looser than the drive's own speed limit"),
    (["--position-limit", "1e6"], "looser than the drive's own travel"),
    (["--sample-time", "0.0003"], "sample time"),
])
def test_limits_looser_than_the_drive_and_unsupported_cycle(tmp_path, args, fragment):
    channel = _channel("loose")
    with _drive(channel, "rigid"):
        before = _read_drive(channel)
        r = _commission(_bus_args(channel) + args + ["--yes", "--out", tmp_path / "o"])
        after = _read_drive(channel)
    assert fragment in one_line_error(r, 2)
    assert (after["kp"], after["ti"], after["biquads"]) == (before["kp"], before["ti"], before["biquads"])
    _assert_safe(after)


def test_real_drive_without_position_limits_needs_a_travel_limit(tmp_path):
    channel = _channel("travel")
    with _drive(channel, "rigid", travel_rad=None):
        r = _commission(_bus_args(channel) + ["--out", tmp_path / "o"])
    assert r.exit_code == 2 and "give --position-limit" in r.stderr


def test_real_drive_needs_the_motor_inertia(tmp_path):
    channel = _channel("inertia")
    with _drive(channel, "rigid"):
        r = _commission(["--interface", "virtual", "--channel", channel, "--out", tmp_path / "o"])
    assert r.exit_code == 2 and "--motor-inertia" in r.stderr


def test_no_drive_at_the_node_id(tmp_path):
    channel = _channel("nodrive")
    with _drive(channel, "rigid"):
        r = _commission(_bus_args(channel) + ["--node-id", "5", "--out", tmp_path / "o"])
    assert r.exit_code == 3, r.output
    assert len([l for l in r.stderr.splitlines() if l.startswith("commission: error:")]) == 1


def test_simulate_is_the_default(tmp_path):
    """`commission` with no bus option: the built-in simulated drive (the README's first command)."""
    r = _commission(["--plant", "rigid", "--dry-run", "--out", tmp_path / "o"])
    assert r.exit_code == 0, r.output
    assert "simulated drive (rigid plant)" in r.stderr
    assert (tmp_path / "o" / "result.json").is_file()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_safely_and_keeps_the_data(tmp_path, signum):
    """SIGINT / SIGTERM mid-experiment (a subprocess): exit 130, one line, partial trace on disk."""
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "commissioning.cli", "--plant", "rigid", "--yes",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    for line in proc.stderr:  # wait for the experiment to be under way (no timed wait)
        if "(ii)" in line or "excitation" in line:
            break
    proc.send_signal(signum)
    _stdout, rest = proc.communicate(timeout=120)
    assert proc.returncode == 130, rest
    errors = [l for l in rest.splitlines() if l.startswith("commission: error:")]
    assert len(errors) == 1 and "interrupted" in errors[0]
    assert "Traceback" not in rest
    from commissioning.trace_io import read_trace

    trace, _ = read_trace(out / "trace.csv")
    assert len(trace) > 0


def test_failure_mid_experiment_keeps_the_partial_trace(tmp_path):
    """Stiction above the torque limit: the axis never moves; exit 8, one line, trace on disk."""
    plant = tmp_path / "stuck.toml"
    plant.write_text("Jm = 2.8e-4\nJL = 0.007\nKf = 20.0\nBm = 0.032\ni = 5.0\nte = 2.5e-4\nnoise = 3e-3\n")
    cfg = tmp_path / "fast.toml"  # a coarse staircase keeps the test fast; also checks [tuning]
    cfg.write_text(f'simulate = true\nplant = "{plant}"\nyes = true\n[tuning]\nn-steps = 200\n')
    out = tmp_path / "o"
    out.mkdir()
    (out / "result.json").write_text("{}")  # an earlier run's: must not survive beside the new trace
    (out / "notes.txt").write_text("mine")  # not ours: kept
    r = _commission(["--config", cfg, "--out", out, "--channel", _channel("stuck")])
    assert r.exit_code == 8, r.output
    errors = [l for l in r.stderr.splitlines() if l.startswith("commission: error:")]
    assert len(errors) == 1 and "never moved" in errors[0] and str(out) in errors[0]
    from commissioning.trace_io import read_trace

    trace, _ = read_trace(out / "trace.csv")
    assert len(trace) > 0 and max(abs(x) for x in trace.torque_nm) <= 10.0
    assert not (out / "result.json").exists()  # nothing invented, nothing stale
    assert (out / "notes.txt").read_text() == "mine"


def test_apply_refuses_another_drive_model(elastic_run, tmp_path):
    r, out, _tuning, _log = elastic_run
    assert r.exit_code == 0, r.output
    result = json.loads((out / "result.json").read_text())
    assert result["drive"]["identity"]["product_code"] == 0x402
    result["drive"]["identity"]["product_code"] = 0x999
    other = tmp_path / "other"
    other.mkdir()
    (other / "result.json").write_text(json.dumps(result))
    channel = _channel("model")
    with _drive(channel, "elastic"):
        before = _read_drive(channel)
        done = _commission(["apply", other] + _bus_args(channel) + ["--yes", "--out", tmp_path / "x"])
        after = _read_drive(channel)
    assert done.exit_code == 2 and "not an identical machine" in done.stderr
    assert after["kp"] == before["kp"]
