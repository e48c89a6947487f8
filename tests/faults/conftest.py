"""Fixtures of the fault campaign; the rig and the helpers are in campaign.py."""

from __future__ import annotations

from typing import Any

import pytest
from campaign import Rig

import commissioning.bus


@pytest.fixture
def rig_factory(tmp_path):
    """``rig_factory(plant=..., faults=..., ...)`` -> :class:`Rig`; closed at the end of the test."""
    rigs: list[Rig] = []

    def make(plant: Any = "elastic", **kw) -> Rig:
        sub = tmp_path / f"rig{len(rigs)}"
        sub.mkdir()
        rig = Rig(sub, plant, **kw)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


@pytest.fixture(scope="session")
def heavy_run(tmp_path_factory):
    """A real output folder, made once: ``commission --plant heavy --dry-run`` (a result with a filter)."""
    from benchmarks.fuzz_inputs import base_run

    return base_run(tmp_path_factory.mktemp("heavy-run"))


@pytest.fixture(autouse=True)
def _no_leaked_virtual_channels():
    """Like python-can's own test suite: every case closes the buses it opened."""
    from can.interfaces import virtual

    before = set(virtual.channels)
    yield
    leaked = set(virtual.channels) - before
    assert not leaked, f"virtual channels left open: {sorted(leaked)}"


@pytest.fixture
def patient_session(monkeypatch):
    """The tool's DriveSession with wall-clock timeouts of 1 s instead of 0.1-0.5 s.

    The cases are about faults, not about a loaded CI machine missing a 100 ms deadline in
    lockstep pacing (where the deadline has no physical meaning). The class is the real one;
    only its timeouts (attributes and arguments meant to be tuned) change.
    """
    base = commissioning.bus.DriveSession

    class PatientSession(base):
        heartbeat_timeout_min_s = 1.0

        def __init__(self, *args, tpdo_timeout_s=1.0, sdo_timeout_s=1.0, **kwargs):
            super().__init__(*args, tpdo_timeout_s=tpdo_timeout_s, sdo_timeout_s=sdo_timeout_s, **kwargs)

    monkeypatch.setattr(commissioning.bus, "DriveSession", PatientSession)
    return PatientSession
