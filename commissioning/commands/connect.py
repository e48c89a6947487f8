"""Opening the drive a command works on: a real one over python-can, or a simulated one on a
virtual bus (``--simulate``); what it can do (its CiA 402 modes) and its cycle time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from ..config import Settings
from ..errors import ParameterWriteError, UsageError
from ._common import Console
from .simulate import start_simulator

#: TPDO timeout on a python-can virtual bus, s: the drive there is simulated in this process, where
#: a loaded machine can delay its thread well past the bridge's default for a real bus.
VIRTUAL_TPDO_TIMEOUT_S = 1.0


@dataclasses.dataclass(frozen=True)
class Connection:
    """Which drive to open and how.

    Either the built-in simulated drive on a private virtual bus (``plant`` given: a preset
    name, a plant file or a ``sim.plant.PlantParameters``), or a drive on a python-can bus:
    ``bus`` (open, the caller's: it is not shut down here) or one opened from ``interface``,
    ``channel`` and ``bitrate`` (python-can's own configuration fills what is not given).
    ``session_options`` go to :class:`commissioning.bus.DriveSession` as they are.
    """

    interface: str | None = None
    channel: Any = None
    bitrate: int | None = None
    node_id: int = 1
    bus: Any = None
    plant: Any = None
    pacing: str | None = None
    tpdo_timeout_s: float | None = None
    log_file: str | Path | None = None
    session_options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    plant_option: str = "plant"  # how the caller names the plant, for the messages
    eds: str | Path | None = None  # the drive's EDS/DCF (None: the profile's own)
    profile: Any = None  # drive profile name, TOML path or DriveProfile (None: by identity 0x1018)

    @property
    def simulated(self) -> bool:
        return self.plant is not None

    @classmethod
    def from_settings(cls, s: Settings) -> Connection:
        """The connection ``commission`` options describe (``--simulate`` serves ``--plant``)."""
        session = {k: v for k, v in (("store_pdo_mapping", s.store_pdo_mapping or None),
                                     ("rated_torque_nm", s.rated_torque),
                                     ("increments_per_rev", s.increments_per_rev),
                                     ("torque_constant_nm_per_a", s.torque_constant)) if v is not None}
        return cls(interface=s.interface, channel=s.channel, bitrate=s.bitrate, node_id=s.node_id,
                   plant=s.plant if s.simulated else None, pacing=s.pacing,
                   tpdo_timeout_s=s.tpdo_timeout, log_file=s.log_file, plant_option="--plant",
                   eds=s.eds, profile=s.profile, session_options=session)


@dataclasses.dataclass
class OpenDrive:
    """A connected drive session and what was learnt on connecting."""

    drive: Any  # commissioning.bus.DriveSession
    info: Any  # commissioning.bus.DriveInfo
    plant_motor_inertia: float | None  # Jm of the simulated plant, None on a real drive
    description: str


@contextlib.contextmanager
def open_drive(c: Connection, console: Console) -> Iterator[OpenDrive]:
    """Start the simulated drive when asked, open the bus, connect to the drive at ``c.node_id``.

    The session is closed (drive left disabled, bus shut down unless it is the caller's)
    however the block ends.
    """
    from ..bus import DriveSession, open_bus

    with contextlib.ExitStack() as stack:
        plant_jm = None
        interface = c.interface
        if c.simulated:
            if c.bus is not None:
                raise UsageError(f"{c.plant_option}: the simulated drive opens its own virtual bus; "
                                 "give no bus with it")
            if c.interface not in (None, "virtual"):
                raise UsageError(f"the simulated drive runs on a virtual bus; it cannot use interface "
                                 f"{c.interface}")
            channel = c.channel or f"commission-sim-{uuid.uuid4().hex[:8]}"
            plant_jm, plant_name = start_simulator(c, channel, stack)
            interface = "virtual"
            where = f"simulated drive ({plant_name} plant) on virtual bus {channel!r}"
        elif c.bus is not None:
            bus = c.bus
            where = f"{getattr(bus, 'channel_info', None) or type(bus).__name__} bus"
        else:
            # python-can's environment (CAN_INTERFACE, ...) and config files fill what is not
            # given; socketcan when they name no interface either
            if interface is None and not _python_can_configures("interface"):
                interface = "socketcan"
            channel = c.channel
            name = interface or "configured"
            where = f"{name} bus {channel!r}" if channel else f"{name} bus"
        if c.simulated or c.bus is None:
            bus = open_bus(interface, channel, c.bitrate)
            stack.callback(_shutdown, bus)
        log_file = str(c.log_file) if c.log_file is not None else None
        extra = dict(c.session_options)
        if c.tpdo_timeout_s is not None:
            extra["tpdo_timeout_s"] = c.tpdo_timeout_s
        elif _is_virtual(bus, interface):
            # an in-process drive on a virtual bus: a late TPDO means a busy CPU, not a lost drive
            extra.setdefault("tpdo_timeout_s", VIRTUAL_TPDO_TIMEOUT_S)
        sessions: list[Any] = []  # the session, once made (for the note after the close)
        stack.callback(lambda: sessions and _say_limits_left(sessions[0], console))  # after the close
        drive = stack.enter_context(DriveSession(bus, node_id=c.node_id, pacing=c.pacing, log_file=log_file,
                                                 eds_path=c.eds, profile=c.profile, **extra))
        sessions.append(drive)
        console.note(f"connecting to node {c.node_id} on the {where} ({drive.pacing} pacing)")
        info = drive.connect()
        yield OpenDrive(drive, info, plant_jm, where)


def _say_limits_left(drive: Any, console: Console) -> None:
    """Say so when the session could not write back the drive's own limits on closing."""
    left = getattr(drive, "limits_left", None)
    if left:
        console.note(f"warning: {left}")


def _is_virtual(bus: Any, interface: str | None) -> bool:
    """A python-can virtual bus: named so, or the caller's own (not a test wrapper around one)."""
    import can

    return interface == "virtual" or isinstance(bus, can.interfaces.virtual.VirtualBus)


def _python_can_configures(key: str) -> bool:
    """True when python-can's environment variables or config files set ``key``."""
    import can.util

    try:
        return bool(can.util.load_environment_config().get(key) or can.util.load_file_config().get(key))
    except Exception:  # a broken config file: let python-can report it when the bus opens
        return True


def _shutdown(bus: Any) -> None:
    shutdown = getattr(bus, "shutdown", None)
    if shutdown is not None:
        shutdown()


#: CiA 402 0x6502 "supported drive modes": bit 7 cyclic synchronous position, bit 8 velocity,
#: bit 9 torque (bit k is mode k + 1 of 0x6060).
CSV_MODE_BIT, CST_MODE_BIT = 1 << 8, 1 << 9


def check_drive_modes(info: Any, verifies: bool, dry_run: str = "--dry-run") -> None:
    """Refuse, before anything moves or is written, a drive whose 0x6502 names no cyclic
    synchronous torque (the experiment's mode) or, when the tuning is to be written and checked
    (``verifies``), no cyclic synchronous velocity (the verification step's). A drive that
    gives no 0x6502 (or 0: a CiA 402 drive that names no mode at all says nothing) is taken
    at its profile's word."""
    modes = getattr(info, "supported_modes", None)
    if not modes:
        return
    if not modes & CST_MODE_BIT:
        raise UsageError(f"0x6502 = 0x{modes:08X}: the drive names no cyclic synchronous torque (bit 9), "
                         "the mode the experiment runs in; it cannot be commissioned with this tool")
    if verifies and not modes & CSV_MODE_BIT:
        raise UsageError(f"0x6502 = 0x{modes:08X}: the drive names no cyclic synchronous velocity (bit 8), "
                         "the mode the verification step runs in, so nothing written could be checked: "
                         f"give {dry_run} (the parameters are in the outputs)")


def set_sample_time(opened: OpenDrive, want: float | None) -> float:
    """Set the drive's cycle (0x1006) to ``want`` s (None: leave it); return the cycle in use."""
    current = float(opened.info.sample_time_s)
    if want is None or math.isclose(want, current, rel_tol=1e-9, abs_tol=1e-9):
        return current
    try:
        opened.drive.set_sample_time(want)
    except ParameterWriteError as exc:
        raise UsageError(f"the drive does not accept a sample time of {want:g} s "
                         f"({exc})") from exc
    return float(want)
