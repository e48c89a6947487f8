"""pytest support for tests that need a SocketCAN vcan interface.

Tests below tests/vcan/ that need vcan0 either take the ``requires_vcan``
fixture (it returns the channel name) or carry the ``vcan`` (or
``requires_vcan``) marker.  Where the interface is missing they are skipped,
with the reason and the command that runs them in a VM:

    tests/vcan/run-in-vm --share OUT -- python -m pytest tests/vcan -m vcan

Nothing here imports python-can or needs CAN support, so the project's plain
``pytest`` run collects this folder on any host.

The channel is vcan0, or $VCAN_CHANNEL.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
from pathlib import Path

import pytest

VCAN_CHANNEL = os.environ.get("VCAN_CHANNEL", "vcan0")
_MARKERS = {
    "vcan": "needs a SocketCAN vcan0 interface (skipped where there is none)",
    "requires_vcan": "same as vcan: skip unless a SocketCAN vcan0 interface exists",
}
_HINT = "run tests/vcan/run-in-vm --share OUT -- python -m pytest tests/vcan -m vcan"


def vcan_unavailable_reason(channel: str = VCAN_CHANNEL) -> str | None:
    """None when ``channel`` can be used with CAN_RAW sockets, else why not."""
    if not hasattr(socket, "AF_CAN"):
        why = "this Python has no socket.AF_CAN"
    elif not os.path.exists(f"/sys/class/net/{channel}"):
        why = f"no interface /sys/class/net/{channel}"
    else:
        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
            return None
        except OSError as exc:  # kernel without CAN (AF_CAN missing: EAFNOSUPPORT)
            why = f"cannot open a CAN_RAW socket ({exc.strerror or exc})"
    return f"{channel} not available: {_HINT} ({why})"


def pytest_configure(config: pytest.Config) -> None:
    known = {line.split(":", 1)[0].strip() for line in config.getini("markers")}
    for name, doc in _MARKERS.items():
        if name not in known:
            config.addinivalue_line("markers", f"{name}: {doc}")


def pytest_runtest_setup(item: pytest.Item) -> None:
    # Only items below this folder reach this conftest's hook.
    if any(item.get_closest_marker(name) for name in _MARKERS):
        reason = vcan_unavailable_reason()
        if reason:
            pytest.skip(reason)


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    """Name of the vcan interface the tests use (vcan0 or $VCAN_CHANNEL)."""
    return VCAN_CHANNEL


@pytest.fixture
def requires_vcan(vcan_channel: str) -> str:
    """Skip the test unless the vcan interface is usable; returns its name."""
    reason = vcan_unavailable_reason(vcan_channel)
    if reason:
        pytest.skip(reason)
    return vcan_channel



class Processes:
    """The background processes of one test (sim-drive, candump): :meth:`start` one, its stdout
    and stderr into a log file; :meth:`stop` it (SIGINT, on which sim-drive and candump stop
    cleanly; SIGKILL after 20 s). Those still running when the test ends are stopped then."""

    def __init__(self) -> None:
        self._running: list[subprocess.Popen] = []

    def start(self, cmd: list[str], log: Path, cwd: Path | None = None, env: dict | None = None) -> subprocess.Popen:
        with log.open("w") as out:
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=cwd, env=env)
        self._running.append(proc)
        return proc

    def stop(self, proc: subprocess.Popen) -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proc in self._running:
            self._running.remove(proc)

    def stop_all(self) -> None:
        for proc in reversed(self._running[:]):
            self.stop(proc)


@pytest.fixture
def processes():
    """:class:`Processes` of the test; whatever still runs at its end is stopped."""
    procs = Processes()
    yield procs
    procs.stop_all()
