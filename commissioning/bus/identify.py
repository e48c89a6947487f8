"""Finding the drive (CiA 301): the first SDO answer at its node id, the identity 0x1018 and
the drive profile it chooses, then what the profile needs read of it (the heartbeat period, the
objects its units rest on, the supported modes); :class:`DriveInfo`, what the session's connect
found."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from canopen.sdo.exceptions import SdoAbortedError

from ..errors import CommunicationTimeoutError, DriveNotFoundError
from .limits import DriveLimits
from .sdo import SdoAccess

#: 0x1018's sub-indices, by the name :attr:`DriveInfo.identity` gives them.
IDENTITY = ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial"))


@dataclass(frozen=True)
class DriveInfo:
    """What :meth:`DriveSession.connect` found.

    Attributes
    ----------
    identity : dict
        0x1018: ``vendor_id``, ``product_code``, ``revision``, ``serial`` (ints; absent when the
        drive refuses the sub-index).
    device_name : str
        0x1008 ("" when the drive has none).
    nmt_state : str
        From the heartbeat ("PRE-OPERATIONAL", "OPERATIONAL", ...; "UNKNOWN" without heartbeat).
    state : str
        CiA 402 state from 0x6041 (:class:`~commissioning.bus.cia402.State` value).
    limits : DriveLimits
    sample_time_s : float
        The cycle (0x1006, or 0x60C2 where the profile says) in s.
    profile : str
        Name of the drive profile in use.
    resolutions : dict
        SI per count of the torque the tool commands, the velocity and the position
        (``torque_nm``, ``velocity_rad_s``, ``position_rad``).
    supported_modes : int or None
        0x6502 as the drive answers it (CiA 402: bit 7 cyclic synchronous position, bit 8
        velocity, bit 9 torque); None where the dictionary has none or the drive refuses it.
    """

    identity: dict
    device_name: str
    nmt_state: str
    state: str
    limits: DriveLimits
    sample_time_s: float
    profile: str = ""
    resolutions: dict = field(default_factory=dict)
    supported_modes: int | None = None


def wait_for_node(sdo: SdoAccess, heartbeat_seen, timeout_s: float) -> float:
    """Ask 0x1000 by SDO (raw: the dictionary may not be known yet) until the node answers (an
    abort is an answer too); returns the deadline (``time.monotonic()``) for what follows.

    Raises
    ------
    DriveNotFoundError
        No answer within ``timeout_s``; the message says whether a heartbeat came
        (``heartbeat_seen()``).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            sdo.upload(0x1000, 0)
            return deadline
        except SdoAbortedError:
            return deadline
        except CommunicationTimeoutError:
            if time.monotonic() >= deadline:
                what = "a heartbeat but no SDO answer" if heartbeat_seen() else "no heartbeat, no SDO answer"
                raise DriveNotFoundError(
                    f"no drive at node {sdo.node_id} ({what} within {timeout_s:g} s)") from None


def read_identity(sdo: SdoAccess) -> dict:
    """0x1018 by SDO (raw): ``{"vendor_id": ..., ...}`` without the sub-indices the drive refuses."""
    identity = {}
    for sub, key in IDENTITY:
        try:
            identity[key] = int.from_bytes(sdo.upload(0x1018, sub)[:4], "little")
        except SdoAbortedError:
            pass
    return identity


def choose_profile(identity: dict):
    """(profile, how) for a drive of ``identity``: a shipped profile whose ``match`` fits
    ("identity"), else ``cia402`` ("default")."""
    from ..profiles import find_profile, load_profile

    profile = find_profile(identity)
    if profile is None:
        return load_profile("cia402"), "default"
    return profile, "identity"


def read_heartbeat_period_s(sdo: SdoAccess, profile) -> float | None:
    """The drive's heartbeat producer time (the profile's object, 0x1017 in ms), s; None when
    it produces none or the profile names no such object."""
    ref = profile.heartbeat
    ms = (sdo.read_ref(ref) or 0) if ref is not None else 0
    return ms / 1000.0 if ms else None


def read_units(sdo: SdoAccess, profile, overrides: dict):
    """The profile's units on this drive (:func:`~commissioning.profiles.resolve_units`): the
    objects they rest on read by SDO (those the drive has), with the operator's ``overrides``
    (``rated_torque_nm``, ...); UsageError for a unit neither gives."""
    from ..profiles import objects_to_read, resolve_units

    values = {}
    for ref in objects_to_read(profile):
        value = sdo.read_ref(ref)
        if value is not None:
            values[ref.key] = value
    return resolve_units(profile, values, **overrides)


def read_supported_modes(sdo: SdoAccess) -> int | None:
    """0x6502 as the drive answers it (:attr:`DriveInfo.supported_modes`); None where the
    dictionary has none or the drive refuses it."""
    modes = sdo.read_optional(0x6502) if sdo.has(0x6502) else None
    return modes if isinstance(modes, int) else None
