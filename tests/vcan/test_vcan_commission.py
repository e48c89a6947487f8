"""sim-drive and commission as separate processes on a real SocketCAN interface.

Runs where vcan0 exists (a Linux host with vcan, or the VM of tests/vcan/run-in-vm); skipped
elsewhere with the reason. One process serves the simulated drive, one commissions it, candump
captures the bus, a third process reads the tuned parameters back by SDO.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

VCAN_CHANNEL = os.environ.get("VCAN_CHANNEL", "vcan0")

pytestmark = pytest.mark.vcan
HERE = Path(__file__).parent
PASS_THROUGH = [1.0, 0.0, 0.0, 0.0, 0.0]


def _start(cmd, log: Path, cwd: Path | None = None) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, cwd=cwd)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _keep(path: Path) -> None:
    """Copy an artefact to $VCAN_OUT (the VM's writable share) for a person to look at."""
    out = os.environ.get("VCAN_OUT")
    if out and path.exists():
        dest = Path(out) / path.name
        if path.is_dir():
            shutil.copytree(path, dest, dirs_exist_ok=True)
        else:
            shutil.copy(path, dest)


#: Realtime: the cycles tried, finest first, against the drive on its own clock; the test
#: takes the first that holds and says which in realtime-cycle.txt. A cycle does not hold when
#: the tool stops on the bus's timing: the drive's heartbeat lost (exit 3), a TPDO or SDO answer
#: missing (5), the drive faulted on its SYNC watchdog or did not confirm a transition in time
#: (6), the timing refusal (8: the bus timing spoiled the record), or the step response missing
#: its prediction (9: the old tuning is written back). Each of these was seen under emulation
#: (CI rehearsals: 5/8 at 1-2 ms; with SCHED_FIFO on both sides, 3 at 4 ms; without it, 6 at
#: 1 ms). A limit trip (7), a usage refusal (2), a write failure (10) or an internal error (1)
#: is no timing figure: it fails the test.
REALTIME_LADDER_S = (1e-3, 2e-3, 4e-3)
NOT_HOLDING = (3, 5, 6, 8, 9)


@pytest.mark.parametrize("plant,pacing,cycles_s", [
    ("elastic", "lockstep", (1e-3,)),
    ("rigid", "realtime", REALTIME_LADDER_S),
])
def test_commission_over_vcan0(tmp_path, plant, pacing, cycles_s):
    if shutil.which("candump") is None:
        pytest.skip("candump (can-utils) is not installed")
    run_dir = tmp_path / f"{plant}-{pacing}"
    run_dir.mkdir()
    # realtime: the drive on its own clock (its timer every Ts, locked to the SYNC), as a real one
    drive_cmd = (["sim-drive", "--interface", "socketcan", "--channel", VCAN_CHANNEL,
                  "--node-id", "1", "--plant", plant, "--store", str(run_dir / "store.json")]
                 + (["--clock", "realtime"] if pacing == "realtime" else []))
    drive = _start(drive_cmd, run_dir / "sim-drive.txt")
    dump = _start(["candump", "-l", VCAN_CHANNEL], run_dir / "candump.txt", cwd=run_dir)
    try:
        time.sleep(3.0)  # python starts slowly under emulation; commission also waits for the heartbeat
        assert drive.poll() is None, (run_dir / "sim-drive.txt").read_text()
        tried = []
        for rung, sample_time_s in enumerate(cycles_s):
            if rung:
                # a fresh drive for each rung: after a rung that did not hold, the drive keeps the
                # session's narrowed 0x607D window where it could not confirm the safe stop (as
                # the tool warns), and the next rung is then refused its travel (exit 2, seen in
                # the rehearsal at e7edb22)
                _stop(drive)
                drive = _start(drive_cmd, run_dir / f"sim-drive-{sample_time_s * 1e3:g}ms.txt")
                time.sleep(3.0)
                assert drive.poll() is None
            out = run_dir / f"out-{sample_time_s * 1e3:g}ms"
            done = subprocess.run(
                ["commission", "--interface", "socketcan", "--channel", VCAN_CHANNEL, "--node-id", "1",
                 "--pacing", pacing, "--sample-time", str(sample_time_s), "--motor-inertia", "2.8e-4",
                 "--position-limit", "500", "--yes", "--out", str(out)]
                # realtime under emulation: the guest stalls now and then for tens of ms
                + (["--tpdo-timeout", "0.5"] if pacing == "realtime" else [])
                # at 4 ms, 10 Nm on the bare motor passes 283 of its 314 rad/s within the two
                # cycles a brake needs: the tool refuses the limits (exit 2); 5 Nm fits every rung
                + (["--torque-limit", "5"] if pacing == "realtime" else [])
                # the default leaves this plant without filters: eqs. 6-9 put real ones on the bus
                + (["--paper-mode"] if plant == "elastic" else []),
                capture_output=True, text=True, timeout=600, check=False)
            (run_dir / "commission.txt").write_text(done.stdout + done.stderr)
            last = (done.stderr.strip() or done.stdout.strip()).splitlines()[-1:] or [""]
            tried.append(f"{sample_time_s * 1e3:g} ms: exit {done.returncode} {last[0][:200]}")
            if done.returncode not in NOT_HOLDING or sample_time_s == cycles_s[-1]:
                break
        if pacing == "realtime":
            (run_dir / "realtime-cycle.txt").write_text("\n".join(tried) + "\n")
            _keep(run_dir / "realtime-cycle.txt")
            print("realtime cycles tried:", *tried, sep="\n  ")
        if pacing == "realtime" and done.returncode in NOT_HOLDING:
            # no cycle of the ladder holds on this emulated machine: the tool must have refused
            # cleanly (one line, the drive left disabled, nothing stored) rather than tuned on a
            # spoiled record; that is the figure the run reports (realtime-cycle.txt)
            assert done.stderr.strip().splitlines()[-1].startswith("commission: error: "), done.stderr
            if done.returncode == 8:
                assert json.loads((out / "result.json").read_text())["timing"]["pacing"] == "realtime"
            read = subprocess.run([sys.executable, str(HERE / "read_tuning.py"), "--channel", VCAN_CHANNEL],
                                  capture_output=True, text=True, timeout=120, check=False)
            assert read.returncode == 0, read.stderr
            assert json.loads(read.stdout)["statusword"] & 0x6F != 0x27  # not left enabled
            return
        assert done.returncode == 0, done.stdout + done.stderr
        result = json.loads((out / "result.json").read_text())
        if pacing == "realtime":
            t = result["timing"]
            assert t["pacing"] == "realtime" and t["sample_time_ms"] == pytest.approx(sample_time_s * 1e3)
            print(f"realtime held at {sample_time_s * 1e3:g} ms: {json.dumps(t)}")
            _keep(out / "result.json")

        read = subprocess.run([sys.executable, str(HERE / "read_tuning.py"), "--channel", VCAN_CHANNEL],
                              capture_output=True, text=True, timeout=120, check=False)
        assert read.returncode == 0, read.stderr
        tuning = json.loads(read.stdout)
        assert tuning["kp"] == result["pi"]["kp"]
        assert tuning["ti"] == result["pi"]["ti"]
        written = [[b[k] for k in ("b0", "b1", "b2", "a1", "a2")] for b in result["biquads"]]
        assert tuning["biquads"] == written + [PASS_THROUGH] * (4 - len(written))
        if plant == "elastic":
            assert len(written) == 2  # the notch/peak pair of eqs. 6-9 (paper mode)
        assert tuning["statusword"] & 0x6F != 0x27  # not left in OPERATION ENABLED
    finally:
        _stop(dump)
        _stop(drive)
        for name in ("commission.txt", "sim-drive.txt"):
            _keep(run_dir / name)

    import cantools

    from dbc import DBC_PATH

    logs = sorted(run_dir.glob("candump-*.log"))
    assert logs, "candump -l wrote no log"
    _keep(logs[0])
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
                             stdin=logs[0].open(), capture_output=True, text=True, timeout=300, check=False)
    assert decoded.returncode == 0, decoded.stderr
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    names = {m.name for m in db.messages}
    # cantools prints each decoded frame as "NAME(" at the start of a line
    seen = {name for name in names if re.search(rf"^{re.escape(name)}\($", decoded.stdout, re.MULTILINE)}
    # every cyclic frame of the experiment was captured and decodes with our DBC
    assert {m.name for m in db.messages if m.frame_id in (0x80, 0x181, 0x201, 0x281)} <= seen
