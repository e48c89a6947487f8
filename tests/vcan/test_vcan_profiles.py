"""Drive profiles other than the simulator's over a real SocketCAN interface, as separate processes.

Runs where vcan0 exists (a Linux host with vcan, or the VM of tests/vcan/run-in-vm); skipped
elsewhere with the reason. One process serves the simulated drive presenting a profile (a
vendor EDS with ``cia402``; the AKD-like profile's own dictionary), one commissions it through
that EDS and profile, candump captures the bus, a third process reads objects back by SDO.

- ``cia402`` on the ZeroErr eDriver EDS (tests/data/eds): per-mille torque, rpm velocity and
  2^16 increments; the PDOs mapped by SDO and, when the tool is done, the drive's own
  event-driven mapping back; the bus log decodes with the generated process-data.dbc.
- ``akd``: the tuning written in the drive's own units (VL.KP in A/(rad/s), VL.KI in Hz) and
  read back by a separate master; the verification's load-torque step through 0x60B2.
"""

from __future__ import annotations

import json
import math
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
ZEROERR = HERE.parent / "data" / "eds" / "ZeroErr_eDriver_V1.5.eds"
KT_NM_PER_A = 1.0  # sim-drive's default torque constant
#: sim-drive on vcan0; its SYNC watchdog at 5 s, not 1 (see test_vcan_commission.py)
DRIVE_BUS = ["--interface", "socketcan", "--channel", VCAN_CHANNEL, "--sync-watchdog", "5"]
COMMON = ["--interface", "socketcan", "--channel", VCAN_CHANNEL, "--node-id", "1", "--pacing", "lockstep",
          "--sample-time", "0.001", "--motor-inertia", "2.8e-4", "--position-limit", "500"]


def _keep(path: Path, prefix: str) -> None:
    """Copy an artefact to $VCAN_OUT (the VM's writable share) for a person to look at."""
    out = os.environ.get("VCAN_OUT")
    if out and path.exists():
        shutil.copy(path, Path(out) / f"{prefix}-{path.name}")


def _read(eds: Path, *objects: str) -> dict:
    read = subprocess.run([sys.executable, str(HERE / "read_objects.py"), "--channel", VCAN_CHANNEL,
                           "--node-id", "1", "--eds", str(eds), *objects],
                          capture_output=True, text=True, timeout=120, check=False)
    assert read.returncode == 0, read.stderr
    return json.loads(read.stdout)


def _akd_eds(path: Path) -> Path:
    """The dictionary sim-drive --profile akd presents, as an EDS for the tool and the reader
    (the profile ships none)."""
    from canopen.objectdictionary import export_od

    from sim.dictionary import as_profile, load_dictionary

    export_od(load_dictionary(None, as_profile("akd"), 1), str(path))
    return path


@pytest.mark.parametrize("case", ["zeroerr-cia402", "akd"])
def test_a_profile_over_vcan0(tmp_path, processes, case):
    if shutil.which("candump") is None:
        pytest.skip("candump (can-utils) is not installed")
    run_dir = tmp_path / case
    run_dir.mkdir()
    out = run_dir / "out"
    if case == "akd":
        eds = _akd_eds(run_dir / "akd.eds")
        drive_args = ["--profile", "akd", "--torque-constant", str(KT_NM_PER_A)]
        tool_args = ["--eds", str(eds), "--profile", "akd", "--torque-constant", str(KT_NM_PER_A), "--yes"]
    else:
        eds = ZEROERR
        drive_args = ["--eds", str(eds), "--profile", "cia402"]
        # the file has no 0x608F, 0x6072, nor a value of 0x6080: the operator gives them
        tool_args = ["--eds", str(eds), "--profile", "cia402", "--increments-per-rev", "65536",
                     "--torque-limit", "10", "--speed-limit", "300", "--dry-run"]
    drive = processes.start(["sim-drive", *DRIVE_BUS, "--node-id", "1",
                    "--plant", "elastic", "--store", str(run_dir / "store.json"), *drive_args],
                   run_dir / "sim-drive.txt")
    dump = processes.start(["candump", "-l", VCAN_CHANNEL], run_dir / "candump.txt", cwd=run_dir)
    try:
        time.sleep(3.0)  # python starts slowly under emulation; commission also waits for the heartbeat
        assert drive.poll() is None, (run_dir / "sim-drive.txt").read_text()
        done = subprocess.run(["commission", *COMMON, *tool_args, "--out", str(out)],
                              capture_output=True, text=True, timeout=900, check=False)
        (run_dir / "commission.txt").write_text(done.stdout + done.stderr)
        assert done.returncode == 0, done.stdout + done.stderr
        result = json.loads((out / "result.json").read_text())
        assert result["drive"]["profile"] == case.split("-")[-1]
        if case == "akd":
            assert result["verification"]["passed"] is True
            dist = result["verification"]["disturbance"]  # the load-torque step, through 0x60B2
            assert dist["passed"] is True and dist["offset_nm"] < 0
            got = _read(eds, "0x3548", "0x354D", "0x6041")
            # VL.KP in A/(rad/s) through the torque constant, VL.KI the PI's corner in Hz
            assert got["0x3548:00"] == pytest.approx(result["pi"]["kp"] / KT_NM_PER_A, rel=1e-6)
            assert got["0x354D:00"] == pytest.approx(1 / (2 * math.pi * result["pi"]["ti"]), rel=1e-6)
            assert got["0x6041:00"] & 0x6F != 0x27  # not left in OPERATION ENABLED
        else:
            res = result["drive"]["resolutions"]
            assert res["torque_nm"] == pytest.approx(0.01)  # per mille of 10 Nm
            assert res["velocity_rad_s"] == pytest.approx(2 * math.pi / 60)  # rpm
            assert res["position_rad"] == pytest.approx(2 * math.pi / 2**16)
            assert "nothing vendor-specific is written" in done.stdout
            # the drive's own (event-driven) mapping is back, as the file ships it
            got = _read(eds, "0x1A00:0", "0x1A00:1", "0x1800:2", "0x1801:1", "0x1600:0", "0x1600:1", "0x6041")
            assert got["0x1A00:00"] == 1 and got["0x1A00:01"] == 0x60410010
            assert got["0x1800:02"] == 255 and got["0x1801:01"] & 0x80000000  # TPDO2 not valid
            assert got["0x1600:00"] == 1 and got["0x1600:01"] == 0x60400010
            assert got["0x6041:00"] & 0x6F != 0x27
    finally:
        processes.stop(dump)
        processes.stop(drive)
        for name in ("commission.txt", "sim-drive.txt"):
            _keep(run_dir / name, case)

    dbc = out / "process-data.dbc"  # generated from the mapping the tool set up
    logs = sorted(run_dir.glob("candump-*.log"))
    assert logs, "candump -l wrote no log"
    _keep(logs[0], case)
    _keep(dbc, case)
    # the cyclic frames of the experiment were captured and decode with the generated DBC
    cyclic = (0x80, 0x181, 0x201, 0x281) + ((0x301,) if case == "akd" else ())  # RPDO2: 0x60FF, 0x60B2
    check_bus_log(logs[0], dbc, cyclic)
