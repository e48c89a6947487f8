"""SIGINT and SIGTERM in every phase of `commission --simulate`, in a subprocess.

The simulated drive lives inside the signalled process (``--simulate``), so what can be checked
is what the process did: its exit code (130), its one-line reason (the axis stopped and
disabled, where the data went), the partial trace it left on disk, readable, with no sample
beyond the limits, and no parameters claimed written unless the write phase was reached.
The signal is sent when the process announces the phase (stderr progress, stdout report).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from campaign import assert_trace_within, read_partial_trace

LIMITS = dict(torque_nm=10.0, speed_rad_s=300.0, position_rad=500.0)
WAIT_S = 120  # bounds a hung process only

# (phase id, stream, text announcing it)
PHASES = [
    ("connect", "stderr", "connecting to node"),
    ("noise", "stderr", "(i) velocity noise"),
    ("friction", "stderr", "(i) static friction, positive"),
    ("excitation-full", "stderr", "(ii) torque steps, full torque, out"),
    ("excitation-half", "stderr", "(ii) torque steps, half torque, back"),
    ("analysis", "stderr", "(ii-iv) FRF"),
    ("verification", "stdout", "Written and read back"),
]


def run_and_signal(out: Path, signum: int, stream: str, text: str):
    cmd = [sys.executable, "-m", "commissioning.cli", "--simulate", "--plant", "rigid",
           "--speed-limit", "300", "--position-limit", "500", "--max-step", "200",
           "--out", str(out), "--yes"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=Path(__file__).resolve().parents[2])
    seen = []
    watched = proc.stderr if stream == "stderr" else proc.stdout
    try:
        for line in watched:
            seen.append(line)
            if text in line:
                proc.send_signal(signum)
                break
        else:
            pytest.fail(f"the process never announced {text!r}: {''.join(seen)}")
        rest_out, rest_err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if stream == "stderr":
        return proc.returncode, rest_out, "".join(seen) + rest_err
    return proc.returncode, "".join(seen) + rest_out, rest_err


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("phase,stream,text", PHASES,
                         ids=[p.values[0] if hasattr(p, "values") else p[0] for p in PHASES])
def test_signal_in_phase(tmp_path, signum, phase, stream, text):
    out = tmp_path / "out"
    code, stdout, stderr = run_and_signal(out, signum, stream, text)
    if code == 0 and phase == "verification":
        pytest.skip("the verification step ended before the signal came")  # not a failure
    assert code == 130, (code, stdout, stderr)
    errors = [line for line in stderr.splitlines() if line.startswith("commission: ")]
    assert len(errors) == 1, stderr
    assert "Traceback" not in stderr and "Traceback" not in stdout
    line = errors[0]
    assert "interrupt" in line and "stopped" in line, line
    if str(out) in line:  # the reason names the folder: the data must be there
        assert (out / "trace.csv").is_file(), f"{line!r} but {out} holds {sorted(out.glob('*'))}"
    else:  # before the first sample: the reason says so, and no trace is claimed or left
        assert "nothing was recorded" in line, line
        assert not (out / "trace.csv").exists(), line
    if phase == "connect" or (phase == "noise" and str(out) not in line):
        return  # the signal came before the first sample: nothing to read
    assert str(out) in line, line
    trace = read_partial_trace(out)
    assert_trace_within(trace, **LIMITS)
    # the analysis lasts ~30 ms: its signal may land after the write, which is then safe too
    if phase not in ("verification", "analysis"):
        assert "Written" not in stdout  # no write was claimed before the write phase
