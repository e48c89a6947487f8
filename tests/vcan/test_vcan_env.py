"""Checks of the vcan test environment itself (tests/vcan/run-in-vm, vcan0).

The ``vcan`` tests are skipped on hosts without a vcan0 interface; run them in
the VM with

    tests/vcan/run-in-vm --share OUT -- python -m pytest tests/vcan -m vcan
"""

from __future__ import annotations

import glob
import json
import os
import pathlib
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
RUN_IN_VM = os.path.join(HERE, "run-in-vm")


@pytest.mark.vcan
def test_python_can_two_buses_roundtrip(requires_vcan):
    can = pytest.importorskip("can")
    with can.Bus(interface="socketcan", channel=requires_vcan) as a, \
            can.Bus(interface="socketcan", channel=requires_vcan) as b:
        a.send(can.Message(arbitration_id=0x601, data=b"\x40\x41\x60\x00\x00\x00\x00\x00", is_extended_id=False))
        got = b.recv(timeout=5)
        assert got is not None, "bus B received nothing"
        assert got.arbitration_id == 0x601 and bytes(got.data) == b"\x40\x41\x60\x00\x00\x00\x00\x00"
        b.send(can.Message(arbitration_id=0x581, data=b"\x4b\x41\x60\x00\x37\x02\x00\x00", is_extended_id=False))
        back = a.recv(timeout=5)
        assert back is not None and back.arbitration_id == 0x581


@pytest.mark.vcan
def test_smoke_script_with_candump(requires_vcan, tmp_path):
    proc = subprocess.run(
        [sys.executable, os.path.join(HERE, "smoke.py"), "--channel", requires_vcan, "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads((tmp_path / "smoke-result.json").read_text())
    assert result["ok"], result
    logs = glob.glob(str(tmp_path / "candump-*.log"))
    assert logs and f"{requires_vcan} 123#DEADBEEF" in pathlib.Path(logs[0]).read_text()


def test_run_in_vm_usage():
    """Host-side: the script parses its arguments without booting anything."""
    assert os.access(RUN_IN_VM, os.X_OK)
    ok = subprocess.run([RUN_IN_VM, "--help"], capture_output=True, text=True, timeout=30, check=False)
    assert ok.returncode == 0 and "--share DIR" in ok.stdout
    bad = subprocess.run([RUN_IN_VM, "--timeout", "5"], capture_output=True, text=True, timeout=30, check=False)
    assert bad.returncode == 125 and "no command given" in bad.stderr
