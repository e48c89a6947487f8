"""The drive's limits: read in SI, and the max torque 0x6072 lowered for the session.

:func:`read_limits` reads the profile's max torque (0x6072, per mille), max speed (0x6080) and
software position limits (0x607D) in the drive's units, and refuses values that are no limit
(absent, zero, a file default such as 50000 per mille). :class:`TorqueCap`
lowers 0x6072 to the operator's torque limit while the tool runs, so the drive's own loop and
torque mode clip there in every phase, and writes the drive's own value back afterwards.
:class:`TravelCap` sets the software position limits (0x607D) around the start position, the
operator's travel either way (inside the drive's own window), so the drive itself trips should
the tool's supervisor ever fail, and writes the drive's own window back afterwards.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from canopen.sdo.exceptions import SdoAbortedError

from ..errors import CommissioningError, ParameterWriteError, UsageError, require_positive
from ..profiles.model import ObjectRef
from .sdo import SdoAccess, abort_text

logger = logging.getLogger(__name__)


#: A max torque above this many per mille (ten times the reference) is a file's default, not a
#: limit (the Elmo DCF ships 50000); 0 and 0xFFFF are no limit either.
MAX_PLAUSIBLE_TORQUE_PERMILLE = 10000
#: A max speed above this, rad/s (100 000 rpm), is no limit (0xFFFFFFFF rpm in the Elmo DCF).
MAX_PLAUSIBLE_SPEED_RAD_S = 100000 * 2.0 * math.pi / 60.0
_INT32_EXTREMES = (-(1 << 31), (1 << 31) - 1)


@dataclass(frozen=True)
class DriveLimits:
    """Limits the drive reports, SI; None where it gives none that can be trusted.

    Attributes
    ----------
    torque_nm : float or None
        The max torque (0x6072, per mille of the reference) in Nm.
    speed_rad_s : float or None
        The max speed (0x6080) in rad/s.
    position_min_rad, position_max_rad : float or None
        0x607D sub 1 and 2 in rad; ``None`` when the drive's software limits are off (min >= max).
    untrusted : dict
        For each limit the tool did not take (key as the attribute: ``torque_nm``,
        ``speed_rad_s``, ``position_rad``, ``heartbeat``), one line naming the object and its
        value, e.g. ``"0x6072 = 50000 per mille (500 Nm) is no limit"``.
    """

    torque_nm: float | None
    speed_rad_s: float | None
    position_min_rad: float | None
    position_max_rad: float | None
    untrusted: dict = field(default_factory=dict)


def read_limits(sdo: SdoAccess, profile, units) -> DriveLimits:
    """The profile's max torque, max speed and software position limits, in SI.

    A value that is absent, zero, or a file default rather than a limit (see
    :data:`MAX_PLAUSIBLE_TORQUE_PERMILLE`, :data:`MAX_PLAUSIBLE_SPEED_RAD_S`) is not taken: it
    is None, and :attr:`DriveLimits.untrusted` says why.
    """
    untrusted: dict[str, str] = {}
    t, v, x = profile.torque, profile.velocity, profile.position

    torque = None
    raw = sdo.read_ref(t.max) if t.max is not None else None
    if raw is None:
        untrusted["torque_nm"] = f"the drive has no max torque ({t.max or '0x6072'} absent)"
    else:
        nm = raw * units.torque_nm_per_count
        if raw <= 0 or raw == 0xFFFF or raw > MAX_PLAUSIBLE_TORQUE_PERMILLE:
            untrusted["torque_nm"] = f"{t.max} = {raw} per mille ({nm:g} Nm) is no limit"
        else:
            torque = nm

    speed = None
    raw = sdo.read_ref(v.max) if v.max is not None else None
    if raw is None:
        untrusted["speed_rad_s"] = f"the drive has no max speed ({v.max or '0x6080'} absent)"
    else:
        rad_s = raw * units.max_speed_rad_s_per_count
        if raw <= 0 or raw >= 0x7FFFFFFF or rad_s > MAX_PLAUSIBLE_SPEED_RAD_S:
            untrusted["speed_rad_s"] = f"{v.max} = 0x{raw:X} ({rad_s:g} rad/s) is no limit"
        else:
            speed = rad_s

    pmin_rad = pmax_rad = None
    if x.limits is not None:
        lim = x.limits.index
        pmin = sdo.read_ref(type(x.limits)(lim, 1))
        pmax = sdo.read_ref(type(x.limits)(lim, 2))
        if pmin is None or pmax is None:
            untrusted["position_rad"] = f"the drive has no software position limits (0x{lim:04X} absent)"
        elif pmin >= pmax:
            untrusted["position_rad"] = f"0x{lim:04X} is off (min {pmin} >= max {pmax})"
        elif pmin in _INT32_EXTREMES or pmax in _INT32_EXTREMES:
            untrusted["position_rad"] = f"0x{lim:04X} = {pmin}..{pmax} is the whole range, no limit"
        else:
            pmin_rad, pmax_rad = pmin * units.position_rad_per_count, pmax * units.position_rad_per_count
    if profile.heartbeat is not None and not sdo.read_ref(profile.heartbeat):
        untrusted["heartbeat"] = (f"{profile.heartbeat} = 0: the drive sends no heartbeat; it is "
                                  "supervised by its TPDOs and by SDO only")
    return DriveLimits(torque_nm=torque, speed_rad_s=speed, position_min_rad=pmin_rad,
                       position_max_rad=pmax_rad, untrusted=untrusted)


class TorqueCap:
    """The max torque (0x6072) lowered to the operator's limit for the session, and written back."""

    def __init__(self, sdo: SdoAccess):
        self.sdo = sdo
        self.own: int | None = None  # the max torque before lower(), to restore
        self.ref = ObjectRef(0x6072)
        self.nm_per_count: float | None = None  # None: read 0x6076 (mNm) at lower()

    def configure(self, ref: ObjectRef | None, nm_per_count: float) -> None:
        """The profile's max torque object (None: the drive has none) and its Nm per count."""
        self.ref = ref if ref is not None and self.sdo.has_ref(ref) else None
        self.nm_per_count = nm_per_count

    def lower(self, torque_nm: float) -> float:
        """Lower the drive's max torque 0x6072 to at most ``torque_nm``; never raise it.

        Returns
        -------
        float
            The torque the drive now clips at, Nm (0x6072 is in whole per mille of 0x6076, so
            it is rounded down).

        Raises
        ------
        ParameterWriteError
            The drive refused the write, or it does not read back.
        """
        require_positive("torque limit", torque_nm, "Nm")
        if self.ref is None:
            logger.warning("the drive has no max torque object: its own loop is not capped at %g Nm", torque_nm)
            return float(torque_nm)
        own = int(self.sdo.read_ref(self.ref, required=True)) if self.own is None else self.own
        per_count = self.nm_per_count if self.nm_per_count is not None else self.sdo.read(0x6076) * 1e-6
        counts = math.floor(torque_nm / per_count + 1e-9)
        permille = counts if own <= 0 or own > MAX_PLAUSIBLE_TORQUE_PERMILLE else min(own, counts)
        if permille < 1:
            raise UsageError(f"torque limit {torque_nm:g} Nm is below the drive's resolution "
                             f"(0.1 % of the rated torque {per_count * 1e3:g} Nm)")
        if self.own is None:
            self.own = own
        write_checked(self.sdo, self.ref, permille)
        return permille * per_count

    def restore(self) -> None:
        """Write back the drive's own 0x6072 after :meth:`lower`, read it back; safe twice.

        Raises
        ------
        ParameterWriteError
            The write was refused or does not read back (the message gives both values).
        """
        own = self.own
        if own is None:
            return
        write_checked(self.sdo, self.ref, own)
        self.own = None



def write_checked(sdo: SdoAccess, ref: ObjectRef, value: int) -> None:
    """Write an integer object by SDO and read it back.

    Raises
    ------
    ParameterWriteError
        The drive refused the write (``abort_code`` set), the transfer failed, or the value
        does not read back.
    """
    try:
        sdo.write_ref(ref, value)
        got = sdo.read_ref(ref, required=True)
    except SdoAbortedError as e:
        raise ParameterWriteError(f"the drive refused {ref} = {value}: SDO abort "
                                  f"0x{e.code:08X} ({abort_text(e)})", abort_code=e.code) from e
    except CommissioningError as e:
        raise ParameterWriteError(f"writing {ref} = {value} failed: {e}") from e
    if got != value:
        raise ParameterWriteError(f"read-back of {ref} gives {got}, written {value}")


class TravelCap:
    """The software position limits (0x607D) narrowed to the operator's travel around the start
    position for the session, and written back."""

    def __init__(self, sdo: SdoAccess):
        self.sdo = sdo
        self.own: tuple[int, int] | None = None  # sub 1, sub 2 before narrow(), to restore
        self.limits_ref: ObjectRef | None = ObjectRef(0x607D)
        self.actual_ref: ObjectRef = ObjectRef(0x6064)
        self.rad_per_count = 1e-5

    def configure(self, limits_ref: ObjectRef | None, actual_ref: ObjectRef, rad_per_count: float) -> None:
        """The profile's software position limits (None: the drive has none), its actual
        position, and rad per count of both."""
        self.limits_ref = limits_ref if limits_ref is not None and self.sdo.has_ref(limits_ref) else None
        self.actual_ref = actual_ref
        self.rad_per_count = rad_per_count

    def _sub(self, sub: int) -> ObjectRef:
        return type(self.limits_ref)(self.limits_ref.index, sub)

    def narrow(self, travel_rad: float) -> tuple[float, float] | None:
        """Set the limits to the actual position +- ``travel_rad``, inside the drive's own
        window when it has one; never wider.

        Returns
        -------
        (float, float) or None
            The window now set, rad; None when the drive has no software position limits (the
            supervisor alone keeps the travel then).

        Raises
        ------
        ParameterWriteError
            The drive refused a write, or it does not read back.
        """
        require_positive("travel limit", travel_rad, "rad")
        if self.limits_ref is None:
            return None
        own = self.own
        if own is None:
            low, high = self.sdo.read_ref(self._sub(1)), self.sdo.read_ref(self._sub(2))
            if low is None or high is None:
                return None
            own = (int(low), int(high))
        here = int(self.sdo.read_ref(self.actual_ref, required=True))
        span = math.floor(travel_rad / self.rad_per_count + 1e-6)  # 2.0 / 1e-5 is 199999.99...
        low, high = max(here - span, _INT32_EXTREMES[0]), min(here + span, _INT32_EXTREMES[1])
        if own[0] < own[1]:  # the drive's own window is on: stay inside it
            low, high = max(low, own[0]), min(high, own[1])
        if low >= high:
            raise UsageError(f"the axis is at {here * self.rad_per_count:g} rad, outside the drive's "
                             f"software position limits {self.limits_ref} ({own[0] * self.rad_per_count:g}, "
                             f"{own[1] * self.rad_per_count:g} rad)")
        self.own = own
        self._write_window(low, high)
        return low * self.rad_per_count, high * self.rad_per_count

    def restore(self) -> None:
        """Write back the drive's own window after :meth:`narrow`, read it back; safe twice."""
        own = self.own
        if own is None:
            return
        self._write_window(*own)
        self.own = None

    def _write_window(self, low: int, high: int) -> None:
        for sub, value in ((1, low), (2, high)):
            write_checked(self.sdo, self._sub(sub), value)
