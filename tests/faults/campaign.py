"""The fault campaign's rig (fixtures in conftest.py): a simulated drive behind a FaultyBus, a separate SDO checker.

A :class:`Rig` serves a :class:`sim.drive.SimulatedDrive` on its own virtual channel, with the
faults of the case injected by a :class:`tests.support.faultybus.FaultyBus` on the drive side (or on the
master side, for the session-level cases that build their own :class:`DriveSession`). After
the case, :meth:`Rig.check` heals the faults and reads, with a *separate* canopen SDO client
(a ``RemoteNode`` from the EDS on its own virtual ``Bus`` of the same channel), what the drive
holds: its CiA 402 state, its torque, its tuning objects and whether they were stored.

The drive only lives while SYNCs come (it is clocked by the bus); the checker sends a few
SYNCs first, as the world's time would go on, so the torque actual (after the drive's
electrical lag) has settled to what the drive is really doing.
"""

from __future__ import annotations

import math
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import canopen
from click.testing import CliRunner

from commissioning.cli import main
from commissioning.trace_io import read_trace
from sim import EDS_PATH
from sim.drive import SimulatedDrive
from sim.plant import load_plant
from tests.support.faultybus import FaultyBus

TUNING = [(0x2100, 1), (0x2100, 2)] + [(i, s) for i in range(0x2101, 0x2105) for s in range(1, 6)]
OPERATION_ENABLED = 0x27  # statusword & 0x6F
SETTLE_SYNCS = 10  # drive cycles given to the torque lag before reading the torque actual

JM = 2.8e-4  # Table 1's motor inertia: the nameplate the operator gives


@dataclass
class DriveReport:
    """What the separate SDO client read from the drive after a case."""

    statusword: int
    torque_actual_fine: int  # 0x2011, uNm
    torque_actual_permille: int  # 0x6077
    torque_setpoint_fine: int  # 0x2010, uNm
    error_code: int  # 0x603F
    tuning: dict[tuple[int, int], float]
    stored: bool  # the drive's store file exists
    max_torque_permille: int  # 0x6072
    position_window: tuple[int, int]  # 0x607D:1, :2

    @property
    def operation_enabled(self) -> bool:
        return self.statusword & 0x6F == OPERATION_ENABLED

    @property
    def fault(self) -> bool:
        return bool(self.statusword & 0x08)


class Rig:
    """One simulated drive for one case (see the module docstring)."""

    def __init__(self, tmp_path: Path, plant: Any = "elastic", *, faults: dict | None = None,
                 seed: int = 1, node_id: int = 1, tag: str = "case"):
        self.tmp_path = tmp_path
        self.channel = f"fault-{tag}-{uuid.uuid4().hex[:10]}"
        self.node_id = node_id
        self.store_path = tmp_path / "drive-store.json"
        self.out = tmp_path / "out"
        self.faulty = FaultyBus(self.channel, **(faults or {}))
        self.plant = load_plant(plant) if isinstance(plant, (str, Path, dict)) else plant
        self.drive = SimulatedDrive(self.plant, bus=self.faulty, node_id=node_id, seed=seed,
                                    store_path=self.store_path)
        self.tuning_before = {key: self.drive.value(*key) for key in TUNING}
        self._closed = False

    # --- running the tool -------------------------------------------------------------
    def bus_args(self) -> list[str]:
        return ["--interface", "virtual", "--channel", self.channel, "--node-id", str(self.node_id),
                "--motor-inertia", str(JM), "--position-limit", "500", "--out", str(self.out)]

    def commission(self, *args: Any, env: dict | None = None):
        """``commission`` in-process through click's test runner, against this drive."""
        return CliRunner().invoke(main, self.bus_args() + [str(a) for a in args], env=env)

    # --- checking the drive ---------------------------------------------------------------
    def check(self) -> DriveReport:
        """Heal the faults, give the drive a few cycles, read its state by a separate client."""
        self.faulty.heal()
        bus = can.Bus(interface="virtual", channel=self.channel)
        network = canopen.Network(bus)
        network.NOTIFIER_CYCLE = 0.05
        network.connect()
        try:
            node = canopen.RemoteNode(self.node_id, str(EDS_PATH))
            network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = 2.0
            for _ in range(SETTLE_SYNCS):
                network.send_message(0x080, b"")
            return DriveReport(
                statusword=node.sdo[0x6041].raw,
                torque_actual_fine=node.sdo[0x2011].raw,
                torque_actual_permille=node.sdo[0x6077].raw,
                torque_setpoint_fine=node.sdo[0x2010].raw,
                error_code=node.sdo[0x603F].raw,
                tuning={(i, s): node.sdo[i][s].raw for i, s in TUNING},
                stored=self.store_path.exists(),
                max_torque_permille=node.sdo[0x6072].raw,
                position_window=(node.sdo[0x607D][1].raw, node.sdo[0x607D][2].raw),
            )
        finally:
            network.disconnect()

    def assert_safe(self, report: DriveReport | None = None) -> DriveReport:
        """Disabled (not OPERATION ENABLED) and at zero torque."""
        r = report or self.check()
        assert not r.operation_enabled, f"drive left OPERATION ENABLED (statusword 0x{r.statusword:04X})"
        assert r.torque_actual_fine == 0 and r.torque_actual_permille == 0, r
        return r

    def assert_untouched(self, report: DriveReport) -> None:
        """No tuning object changed, nothing stored."""
        changed = {k: (self.tuning_before[k], v) for k, v in report.tuning.items()
                   if not _same(self.tuning_before[k], v)}
        assert not changed, f"tuning objects changed without an approved success: {changed}"
        assert not report.stored, "the drive stored parameters"

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.drive.close()


def _same(a: float, b: float) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def read_partial_trace(out: Path):
    """The trace the failed run left on disk (it must be there and readable)."""
    path = out / "trace.csv"
    assert path.is_file(), f"no partial trace in {out}: {sorted(p.name for p in out.glob('*'))}"
    trace, _ = read_trace(path)
    assert len(trace) > 0
    return trace


def assert_trace_within(trace, torque_nm: float, speed_rad_s: float, position_rad: float) -> None:
    """No sample of the trace beyond the limits (travel from the first sample)."""
    a = trace.arrays()
    assert max(abs(a["torque_nm"])) <= torque_nm * (1 + 1e-9)
    assert max(abs(a["velocity_rad_s"])) <= speed_rad_s
    p0 = a["position_rad"][0]
    assert max(abs(a["position_rad"] - p0)) <= position_rad
