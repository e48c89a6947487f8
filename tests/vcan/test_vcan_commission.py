"""sim-drive and commission as separate processes on a real SocketCAN interface.

Runs where vcan0 exists (a Linux host with vcan, or the VM of tests/vcan/run-in-vm); skipped
elsewhere with the reason. One process serves the simulated drive, one commissions it, a third
process reads the tuned parameters back by SDO.

- lockstep, the elastic plant (paper mode: a notch/peak pair on the bus): candump captures the
  bus and the log decodes with our DBC;
- realtime, the rigid plant, against ``sim-drive --clock realtime`` (the drive on its own clock):
  the finest cycle of :data:`REALTIME_LADDER_S` that holds on this machine, said in
  $VCAN_OUT/realtime-cycle.txt with each rung's figures.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.vcan.buslog import check_bus_log

VCAN_CHANNEL = os.environ.get("VCAN_CHANNEL", "vcan0")

pytestmark = pytest.mark.vcan
HERE = Path(__file__).parent
PASS_THROUGH = [1.0, 0.0, 0.0, 0.0, 0.0]
#: sim-drive on vcan0; its SYNC watchdog at 5 s, not 1: the guest stalls for up to 1.2 s under
#: a loaded host (the akd case's drive faulted on it, EMCY 0x8130, at a host load average of 16)
DRIVE_BUS = ["--interface", "socketcan", "--channel", VCAN_CHANNEL, "--sync-watchdog", "5"]
COMMON = ["--interface", "socketcan", "--channel", VCAN_CHANNEL, "--node-id", "1",
          "--motor-inertia", "2.8e-4", "--position-limit", "500", "--yes"]

#: Realtime: the cycles tried, finest first, against the drive on its own clock; the test
#: takes the first that holds and says which in realtime-cycle.txt. A cycle does not hold when
#: the tool stops on the bus's timing: the drive's heartbeat lost (exit 3), a TPDO or SDO answer
#: missing (5), the drive faulted on its SYNC watchdog or did not confirm a transition in time
#: (6), the timing refusal (8: the bus timing spoiled the record), or the step response missing
#: its prediction (9: the old tuning is written back). Each of these was seen under emulation
#: (CI rehearsals: 5/8 at 1-2 ms; with SCHED_FIFO on both sides, 3 at 4 ms; without it, 6 at
#: 1 ms). A limit trip (7), a usage refusal (2), a write failure (10) or an internal error (1)
#: is no timing figure: it fails the test.
#:
#: 8 ms is there for the emulated machine, where nothing finer held on 2026-12-15 (host load 7-9
#: on 2 cores): the drive's cycle alone took 1 ms of the guest's CPU (50 times the host's; both
#: guest CPUs share one host thread), the kernel's periodic SYNC for 8 ms came every 14 ms (p50;
#: p99 75 ms), and the drive answered 34 ms after it (p50): at 4 ms 2,616 lost and 946 late of
#: 3,579 cycles, at 8 ms 1,743 lost and 2,814 late of 5,396.
REALTIME_LADDER_S = (1e-3, 2e-3, 4e-3, 8e-3)
NOT_HOLDING = (3, 5, 6, 8, 9)
#: The cycle threads' priority in the VM (timing.PRIORITY_ENV): off. Under emulation both
#: processes' cycle threads take most of the one host thread anyway; at SCHED_FIFO they starve
#: the threads left at normal priority (an earlier rehearsal lost the heartbeat at 4 ms, exit 3);
#: at 4 ms on and off ended alike here (exit 5, the drive silent for 0.5 s).
REALTIME_PRIORITY_IN_VM = "off"


def _keep(path: Path, name: str | None = None) -> None:
    """Copy an artefact to $VCAN_OUT (the VM's writable share) for a person to look at."""
    out = os.environ.get("VCAN_OUT")
    if out and path.exists():
        dest = Path(out) / (name or path.name)
        if path.is_dir():
            shutil.copytree(path, dest, dirs_exist_ok=True)
        else:
            shutil.copy(path, dest)


def _commission(args: list[str], out: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(["commission", *COMMON, *args, "--out", str(out)], capture_output=True, text=True,
                          timeout=600, check=False, env=env)


def _read_tuning() -> dict:
    read = subprocess.run([sys.executable, str(HERE / "read_tuning.py"), "--channel", VCAN_CHANNEL],
                          capture_output=True, text=True, timeout=120, check=False)
    assert read.returncode == 0, read.stderr
    return json.loads(read.stdout)


def _check_tuning(result: dict) -> dict:
    """The tuning a third process reads back is the result's; the drive is not left enabled."""
    tuning = _read_tuning()
    assert tuning["kp"] == result["pi"]["kp"]
    assert tuning["ti"] == result["pi"]["ti"]
    written = [[b[k] for k in ("b0", "b1", "b2", "a1", "a2")] for b in result["biquads"]]
    assert tuning["biquads"] == written + [PASS_THROUGH] * (4 - len(written))
    assert tuning["statusword"] & 0x6F != 0x27  # not left in OPERATION ENABLED
    return {"written": written}


def test_lockstep_commissioning_over_vcan0(tmp_path, processes):
    if shutil.which("candump") is None:
        pytest.skip("candump (can-utils) is not installed")
    run_dir = tmp_path / "elastic-lockstep"
    run_dir.mkdir()
    drive = processes.start(["sim-drive", *DRIVE_BUS, "--node-id", "1",
                             "--plant", "elastic", "--store", str(run_dir / "store.json")],
                            run_dir / "sim-drive.txt")
    dump = processes.start(["candump", "-l", VCAN_CHANNEL], run_dir / "candump.txt", cwd=run_dir)
    out = run_dir / "out"
    try:
        time.sleep(3.0)  # python starts slowly under emulation; commission also waits for the heartbeat
        assert drive.poll() is None, (run_dir / "sim-drive.txt").read_text()
        # the default leaves this plant without filters: eqs. 6-9 put real ones on the bus
        done = _commission(["--pacing", "lockstep", "--sample-time", "0.001", "--paper-mode"], out)
        (run_dir / "commission.txt").write_text(done.stdout + done.stderr)
        assert done.returncode == 0, done.stdout + done.stderr
        result = json.loads((out / "result.json").read_text())
        assert len(_check_tuning(result)["written"]) == 2  # the notch/peak pair of eqs. 6-9 (paper mode)
    finally:
        processes.stop(dump)
        processes.stop(drive)
        for name in ("commission.txt", "sim-drive.txt"):
            _keep(run_dir / name, f"lockstep-{name}")
    logs = sorted(run_dir.glob("candump-*.log"))
    assert logs, "candump -l wrote no log"
    _keep(logs[0])
    from dbc import DBC_PATH

    # every cyclic frame of the experiment was captured and decodes with our DBC
    check_bus_log(logs[0], DBC_PATH, (0x80, 0x181, 0x201, 0x281))


def test_realtime_over_vcan0_at_the_finest_cycle_that_holds(tmp_path, processes):
    """Realtime against the drive on its own clock in its own process: the ladder's cycles,
    finest first, by realtime_ladder.py (the tool's API in one process: each import of the tool
    costs a minute under emulation), one drive (an NMT reset node between the cycles tried)."""
    run_dir = tmp_path / "rigid-realtime"
    run_dir.mkdir()
    env = {**os.environ, "COMMISSION_REALTIME_PRIORITY": REALTIME_PRIORITY_IN_VM}
    drive = processes.start(["sim-drive", *DRIVE_BUS, "--node-id", "1",
                             "--plant", "rigid", "--store", str(run_dir / "store.json"), "--clock", "realtime"],
                            run_dir / "sim-drive.txt", env=env)
    tried: list[dict] = []
    try:
        time.sleep(3.0)  # python starts slowly under emulation; the tool also waits for the heartbeat
        assert drive.poll() is None, (run_dir / "sim-drive.txt").read_text()
        ladder = subprocess.run([sys.executable, str(HERE / "realtime_ladder.py"), "--channel", VCAN_CHANNEL,
                                 "--out", str(run_dir), "--not-holding", ",".join(map(str, NOT_HOLDING)),
                                 *map(str, REALTIME_LADDER_S)],
                                capture_output=True, text=True, timeout=1200, check=False, env=env)
        tried = [json.loads(line) for line in ladder.stdout.splitlines() if line.startswith("{")]
        assert ladder.returncode == 0 and tried, ladder.stdout + ladder.stderr
        last = tried[-1]
        assert [t["cycle_ms"] for t in tried] == [ts * 1e3 for ts in REALTIME_LADDER_S[:len(tried)]]
        assert all(t["exit"] in NOT_HOLDING for t in tried[:-1]), tried
        if last["exit"] in NOT_HOLDING:
            # no cycle of the ladder holds on this machine: the tool must have refused (the drive
            # left disabled, nothing stored) rather than tuned on a spoiled record; that is the
            # figure the run reports (realtime-cycle.txt)
            assert len(tried) == len(REALTIME_LADDER_S)
            if last["exit"] == 8:
                assert "the bus timing" in last["message"], last
            assert _read_tuning()["statusword"] & 0x6F != 0x27  # not left enabled
            return
        assert last["exit"] == 0, last
        out = run_dir / f"out-{last['cycle_ms']:g}ms"
        result = json.loads((out / "result.json").read_text())
        t = result["timing"]
        assert t["pacing"] == "realtime" and t["sample_time_ms"] == pytest.approx(last["cycle_ms"])
        assert t["priority"] == f"normal (COMMISSION_REALTIME_PRIORITY={REALTIME_PRIORITY_IN_VM})"
        _check_tuning(result)
    finally:
        processes.stop(drive)
        summary = [f"{t['cycle_ms']:g} ms: {'held' if t['exit'] == 0 else 'did not hold'} (exit {t['exit']}, "
                   f"{t['seconds']:g} s; {t['cycles']} cycles, {t['lost']} lost, {t['late']} late); "
                   f"{t['message']}" + (f"\n    timing {json.dumps(t['timing'])}" if t["timing"] else "")
                   for t in tried]
        (run_dir / "realtime-cycle.txt").write_text("\n".join(summary) + "\n")
        print("realtime cycles tried:", *summary, sep="\n  ")
        _keep(run_dir / "realtime-cycle.txt")
        _keep(run_dir / "sim-drive.txt", "realtime-sim-drive.txt")
        for path in run_dir.glob("commission-*.txt"):
            _keep(path, f"realtime-{path.name}")
        for path in run_dir.glob("out-*/*"):
            if path.suffix in (".json", ".csv"):
                _keep(path, f"realtime-{path.parent.name}-{path.name}")
