"""Issue 16, first half: the operator's limits in every phase, write-verify-store, the stop path.

Each case runs `commission` (click's test runner, in-process) against the campaign's simulated
drive (campaign.Rig) and checks, as the rest of the campaign does: the exit code and the one
line; the drive afterwards, read by a separate SDO client (disabled, zero torque, its own max
torque 0x6072 back, which tuning it holds and whether anything was stored); and, from the
recorded data (trace.csv and verification.csv), that no sample passed the operator's limits.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from campaign import JM, assert_trace_within, read_partial_trace
from tests.support.cli import one_line_error
from click.testing import CliRunner

from commissioning.cli import main
from commissioning.method import Limits
from commissioning.method.supervisor import Supervisor

DRIVE_SPEED_RAD_S = 3000 * 2 * math.pi / 60
DRIVE_MAX_TORQUE_PERMILLE = 1000  # the simulated drive's own 0x6072
DRIVE_POSITION_WINDOW = (0, 0)  # its own 0x607D: off


def assert_own_limits(report) -> None:
    """The session's 0x6072 and 0x607D were written back: the drive's own values again."""
    assert report.max_torque_permille == DRIVE_MAX_TORQUE_PERMILLE, report.max_torque_permille
    assert report.position_window == DRIVE_POSITION_WINDOW, report.position_window


@pytest.fixture(autouse=True)
def _patient(patient_session):
    """Every case runs the tool with the patient session (conftest.py)."""


def verification_rows(out: Path) -> dict[str, np.ndarray]:
    """verification.csv as arrays (it must be there)."""
    path = out / "verification.csv"
    assert path.is_file(), f"no verification.csv in {out}: {sorted(p.name for p in out.glob('*'))}"
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def assert_step_within(step: dict[str, np.ndarray], torque_nm: float, speed_rad_s: float,
                       position_rad: float, start_rad: float) -> None:
    assert np.max(np.abs(step["torque_nm"])) <= torque_nm * (1 + 1e-9), np.max(np.abs(step["torque_nm"]))
    assert np.max(np.abs(step["velocity_rad_s"])) <= speed_rad_s
    assert np.max(np.abs(step["position_rad"] - start_rad)) <= position_rad


def tuning_of(result: dict) -> dict[tuple[int, int], float]:
    """The drive's tuning objects as the result writes them (unused biquads pass-through)."""
    values = {(0x2100, 1): result["pi"]["kp"], (0x2100, 2): result["pi"]["ti"]}
    quads = [(b["b0"], b["b1"], b["b2"], b["a1"], b["a2"]) for b in result.get("biquads") or []]
    quads += [(1.0, 0.0, 0.0, 0.0, 0.0)] * (4 - len(quads))
    for index, quad in zip(range(0x2101, 0x2105), quads):
        for sub, c in enumerate(quad, start=1):
            values[(index, sub)] = c
    return values


# --- 1: the torque limit holds in the verification step (0x6072 lowered, then restored) -----
@pytest.mark.parametrize("plant", ["rigid", pytest.param("elastic", marks=pytest.mark.slow)])
def test_torque_limit_holds_in_the_verification_step(rig_factory, plant):
    """Was: 6.75 Nm in the verification step with --torque-limit 5 (5.47 Nm with --max-step 150), exit 9."""
    rig = rig_factory(plant)
    result = rig.commission("--torque-limit", "5", "--max-step", "150", "--yes")
    assert result.exit_code in (0, 9), (result.exit_code, result.output)
    trace = read_partial_trace(rig.out)
    assert_trace_within(trace, 5.0, DRIVE_SPEED_RAD_S, 500.0)
    step = verification_rows(rig.out)
    assert np.max(np.abs(step["torque_nm"])) <= 5.0 * (1 + 1e-9)  # the old code: 5.47 Nm
    assert np.max(np.abs(step["torque_nm"])) > 4.5  # the step does ask for the limit: it is clipped there
    assert_step_within(step, 5.0, DRIVE_SPEED_RAD_S, 500.0, trace.position_rad[0])
    assert "0x6072 lowered to 5 Nm" in result.output
    report = rig.assert_safe()
    assert_own_limits(report)  # the drive's own 0x6072 and 0x607D back
    data = json.loads((rig.out / "result.json").read_text())
    if result.exit_code == 0:
        assert report.stored and report.tuning == tuning_of(data)
    else:
        rig.assert_untouched(report)


# --- 2, 3: limits within which nothing can proceed are refused before anything moves --------
@pytest.mark.parametrize("option,value,words", [
    ("--speed-limit", "5", "speed limit 5 rad/s is too low"),
    ("--speed-limit", "1", "speed limit 1 rad/s is too low"),
    ("--position-limit", "0.01", "travel limit 0.01 rad is too short"),
    ("--position-limit", "0.2", "travel limit 0.2 rad is too short"),
])
def test_limits_too_tight_to_proceed_are_refused_before_moving(rig_factory, option, value, words):
    """Was: 100 s (5 rad/s) or 500 s (1 rad/s) at zero torque, then -10 Nm at -5.43 rad/s;
    at 0.01 rad -10 Nm on a resting axis, 0.0213 rad of travel (0.2004 rad at 0.2)."""
    rig = rig_factory("rigid")
    result = rig.commission(option, value, "--yes")
    line = one_line_error(result, 2)
    assert words in line and "give" in line, line  # the figure and what would do
    assert not (rig.out / "trace.csv").exists()  # not one cycle ran
    report = rig.assert_safe()
    rig.assert_untouched(report)
    assert_own_limits(report)


def _limits(**kw) -> Limits:
    base = dict(torque_nm=10.0, speed_rad_s=300.0, position_rad=500.0, max_step_rad_s=200.0,
                motor_inertia_kg_m2=JM)
    return Limits(**dict(base, **kw))


def test_supervisor_never_brakes_a_resting_axis():
    """At rest (|v| within the noise) the sign of the noise is no direction: a push whose reach
    passes the travel margin is cut, not answered by full torque the other way."""
    sup = Supervisor(_limits(position_rad=0.2), 1e-3, rest_speed_rad_s=0.01)
    sup.new_move("excitation1+")
    for noise in (+0.004, -0.004):
        tau = sup.command(10.0, 1.0, noise, 0.0, 0.0)
        assert 0.0 <= tau < 10.0, tau  # cut along the push; the old code gave -10 Nm for +0.004
    # braking that finds the axis at rest stops (a noise sample of the braked sign is no motion)
    sup = Supervisor(_limits(position_rad=0.5), 1e-3, rest_speed_rad_s=0.01)
    sup.new_move("excitation1+")
    sup.braking = 1.0
    assert sup.command(0.0, 1.0, 0.004, 0.0, -10.0) == 0.0  # the old code: -10 Nm
    # a brake never asks more than stops the move's inertia within a cycle
    sup = Supervisor(_limits(), 1e-3, rest_speed_rad_s=0.01)
    sup.new_move("excitation1+")
    sup.braking = 1.0
    assert sup.command(0.0, 1.0, 2.0, 0.0, -10.0) == pytest.approx(-JM * 2.0 / 1e-3)


def test_speed_guard_acts_from_rest_whatever_the_noise_sign():
    """From rest a push is guarded along its own direction (was: only when the noise had its sign)."""
    lim = _limits(speed_rad_s=30.0, max_step_rad_s=20.0)
    sup = Supervisor(lim, 1e-3, rest_speed_rad_s=0.01)
    sup.new_move("excitation1+")
    tau = sup.command(10.0, 1.0, -0.003, 0.0, 0.0)
    allowed = sup.speed_margin * lim.speed_rad_s * JM / (sup.speed_cycles * 1e-3)
    assert 0.0 < tau <= allowed + 1e-12  # one cycle of 10 Nm would give 35 rad/s on Jm


# --- 4: write, verify, then store; a failed verification writes the previous ones back -------
@pytest.fixture(scope="module")
def rigid_result(tmp_path_factory) -> dict:
    """A result made on the simulated rigid axis (nothing written)."""
    out = tmp_path_factory.mktemp("made") / "r"
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    r = CliRunner().invoke(main, ["--simulate", "--plant", "rigid", "--position-limit", "500",
                                  "--dry-run", "--out", str(out)], env=env)
    assert r.exit_code == 0, r.output
    return json.loads((out / "result.json").read_text())


def _result_dir(tmp_path: Path, data: dict) -> Path:
    folder = tmp_path / "made"
    folder.mkdir()
    (folder / "result.json").write_text(json.dumps(data))
    return folder


def apply(rig, folder: Path, *args: str):
    """``commission apply FOLDER`` against the rig's drive."""
    return CliRunner().invoke(main, ["apply", str(folder)] + rig.bus_args() + list(args))


def _failing(data: dict) -> dict:
    """The same result with a prediction three times slower: its verification must fail."""
    data = json.loads(json.dumps(data))
    data["prediction"]["time_constant_s"] = 3.0 * data["prediction"]["time_constant_s"]
    return data


def test_failed_verification_writes_the_previous_parameters_back(rig_factory, rigid_result, tmp_path):
    """Was: written, stored, then checked: exit 9 with the new parameters left stored."""
    rig = rig_factory("rigid")
    result = apply(rig, _result_dir(tmp_path, _failing(rigid_result)), "--yes")
    line = one_line_error(result, 9)
    assert "previous parameters" in line and "nothing was stored" in line, line
    assert "Stored" not in result.output
    data = json.loads((rig.out / "result.json").read_text())
    assert data["verification"]["passed"] is False
    step = verification_rows(rig.out)
    assert_step_within(step, rigid_result["limits"]["torque_nm"], DRIVE_SPEED_RAD_S, 500.0,
                       step["position_rad"][0])
    report = rig.assert_safe()
    rig.assert_untouched(report)  # the tuning the drive had, read back; nothing stored
    assert_own_limits(report)


def test_keep_on_failure_stores_on_the_operators_word(rig_factory, rigid_result, tmp_path):
    rig = rig_factory("rigid")
    result = apply(rig, _result_dir(tmp_path, _failing(rigid_result)), "--yes",
                            "--keep-on-failure")
    line = one_line_error(result, 9)
    assert "stored although the verification failed" in line, line
    report = rig.assert_safe()
    assert report.stored and report.tuning == tuning_of(rigid_result)
    assert_own_limits(report)  # not the session's 0x6072 and 0x607D


def test_passed_verification_is_stored(rig_factory, rigid_result, tmp_path):
    """The positive control of the two above."""
    rig = rig_factory("rigid")
    result = apply(rig, _result_dir(tmp_path, rigid_result), "--yes")
    assert result.exit_code == 0, result.output
    assert result.output.index("Written and read back") < result.output.index("Verification    PASSED") \
        < result.output.index("Stored (0x1010)")
    report = rig.assert_safe()
    assert report.stored and report.tuning == tuning_of(rigid_result)
    assert_own_limits(report)


@pytest.mark.parametrize("change", ["missing", "huge-step", "empty-time", "past-speed-limit"])
def test_apply_checks_the_prediction_before_writing(rig_factory, rigid_result, tmp_path, change):
    """Was: stored first, then exit 1 or 2 (an IndexError once) on a bad prediction."""
    data = json.loads(json.dumps(rigid_result))
    extra = []
    if change == "missing":
        del data["prediction"]
    elif change == "huge-step":
        data["prediction"]["step_rad_s"] = 1e6
    elif change == "empty-time":
        data["prediction"]["time_s"] = []
    else:  # a valid prediction whose peak (plus the overshoot tolerance) passes a lower speed limit
        pred = data["prediction"]
        extra = ["--speed-limit", str(max(max(map(abs, pred["velocity_rad_s"])), pred["step_rad_s"]) + 1.0)]
    rig = rig_factory("rigid")
    result = apply(rig, _result_dir(tmp_path, data), "--yes", *extra)
    line = one_line_error(result, 2)
    assert ("predicted to reach" in line) if change == "past-speed-limit" else ("prediction" in line), line
    report = rig.assert_safe()
    rig.assert_untouched(report)
    assert_own_limits(report)


# --- 11: whatever fails mid-run, the partial trace is written ------------------------------
def test_any_exception_mid_run_leaves_the_partial_trace(rig_factory, monkeypatch):
    """Was: a MemoryError after the friction phases left the output folder empty."""
    from commissioning.method import excitation

    def no_memory(*args, **kwargs):
        raise MemoryError()

    monkeypatch.setattr(excitation, "law_samples", no_memory)  # phase (ii): after the friction phases
    rig = rig_factory("rigid")
    result = rig.commission("--yes")
    assert result.exit_code == 1, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("commission: ")]
    assert len(lines) == 1 and "MemoryError" in lines[0] and str(rig.out) in lines[0], lines
    trace = read_partial_trace(rig.out)
    assert {"friction+", "friction-"} <= set(trace.phase)
    assert_trace_within(trace, 10.0, DRIVE_SPEED_RAD_S, 500.0)
    report = rig.assert_safe()
    rig.assert_untouched(report)
    assert_own_limits(report)


# --- 13: repeated signals -----------------------------------------------------------------
def test_three_sigints_stop_the_axis_and_write_the_data(rig_factory):
    """Three SIGINTs 50 ms apart once the experiment runs (in-process, so the drive can be read).

    Was: `commission: aborted`, no traces.png, no word on the axis; once exit 1 (RuntimeError).
    """
    rig = rig_factory("elastic")
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def interrupt():
        deadline = time.monotonic() + 60
        while not rig.drive.state.torque_enabled and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)  # well into the experiment
        for _ in range(3):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)

    shooter = threading.Thread(target=interrupt, daemon=True)
    shooter.start()
    try:
        result = rig.commission("--yes")
    finally:
        shooter.join(timeout=60)
        for s, h in handlers.items():
            signal.signal(s, h)
    line = one_line_error(result, 130)
    assert "interrupted: the axis was stopped and disabled; data so far in" in line, line
    assert (rig.out / "traces.png").is_file()
    assert_trace_within(read_partial_trace(rig.out), 10.0, DRIVE_SPEED_RAD_S, 500.0)
    report = rig.assert_safe()
    rig.assert_untouched(report)
    assert_own_limits(report)


@pytest.mark.slow
@pytest.mark.parametrize("announce", ["(i) static friction, positive", "(ii) torque steps, full torque, out"])
def test_three_sigints_in_a_process(tmp_path, announce):
    """The same from outside: exit 130, the one documented line, the trace and its plot."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "commissioning.cli", "--simulate", "--plant", "elastic", "--out", str(out), "--yes"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=Path(__file__).resolve().parents[2])
    seen = []
    try:
        for line in proc.stderr:
            seen.append(line)
            if announce in line:
                for _ in range(3):
                    proc.send_signal(signal.SIGINT)
                    time.sleep(0.05)
                break
        _, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = "".join(seen) + rest
    assert proc.returncode == 130, stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("commission: ")]
    assert lines == [f"commission: error: interrupted: the axis was stopped and disabled; data so far in {out}"], stderr
    assert "Traceback" not in stderr
    assert (out / "trace.csv").is_file() and (out / "traces.png").is_file()


def test_sigint_before_the_command_runs_prints_the_documented_line():
    """Was: `commission: aborted` for a SIGINT 0.3 s after the start."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    # the signal lands before the command's own handling (as while the modules still load)
    code = ("import os, signal; import commissioning.cli as c;"
            "c.main.commands['run'].callback = lambda **kw: os.kill(os.getpid(), signal.SIGINT);"
            "c.main(['--plant', 'rigid', '--dry-run'])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120,
                       cwd=Path(__file__).resolve().parents[2], check=False)
    assert r.returncode == 130, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("commission")]
    assert lines == ["commission: error: interrupted: no drive was enabled; nothing was recorded yet"], r.stderr


def test_limits_that_cannot_be_written_back_are_never_stored(rig_factory):
    """The drive refuses the write-back of its own 0x6072: nothing is stored (0x1010 would keep
    the session's 5 Nm), the previous tuning is written back, and the operator is told."""
    from tests.support.canopen_faults import ABORT_HARDWARE, SdoAborts

    rig = rig_factory("rigid", faults=dict(hooks=[SdoAborts({(0x6072, 0): (ABORT_HARDWARE, {2, 3})})]))
    result = rig.commission("--torque-limit", "5", "--max-step", "150", "--yes")
    line = one_line_error(result, 10)
    assert "0x6072" in line and "nothing was stored" in line and "written back" in line, line
    assert "warning: the drive's own max torque" in result.stderr  # the retry on closing failed too
    report = rig.assert_safe()
    rig.assert_untouched(report)
    assert report.max_torque_permille == 500  # what it holds now, as the warning says


# --- smaller ones ----------------------------------------------------------------------------
@pytest.mark.parametrize("args", [["--log-file", "{out}/trace.csv"], ["--log-file", "{out}/result.json"],
                                  ["--out", ""]])
def test_outputs_that_would_collide_are_refused(rig_factory, args):
    rig = rig_factory("rigid")
    args = [a.replace("{out}", str(rig.out)) for a in args]
    result = rig.commission(*args, "--yes")
    one_line_error(result, 2)
    assert not (rig.out / "trace.csv").exists()
    report = rig.assert_safe()
    rig.assert_untouched(report)

