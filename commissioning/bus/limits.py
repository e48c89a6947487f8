"""The drive's limits: read in SI, and the max torque 0x6072 and the travel 0x607D narrowed for the session.

:func:`read_limits` reads 0x6072 (per mille of 0x6076), 0x6080 and 0x607D. :class:`TorqueCap`
lowers 0x6072 to the operator's torque limit while the tool runs, so the drive's own loop and
torque mode clip there in every phase, and writes the drive's own value back afterwards.
:class:`TravelCap` sets the software position limits 0x607D around the start position, the
operator's travel either way (within the drive's own window), so the drive itself trips should
the tool's supervisor ever fail, and writes the drive's own window back afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from canopen.sdo.exceptions import SdoAbortedError

from ..errors import CommissioningError, ParameterWriteError, UsageError
from .sdo import SdoAccess, abort_text, od_name


#: 0x6064 and 0x607D count in 1e-5 rad (the contract, docs/drive-interface.md).
POSITION_RAD_PER_COUNT = 1e-5
_INT32 = (-(2**31), 2**31 - 1)


@dataclass(frozen=True)
class DriveLimits:
    """Limits the drive reports, SI.

    Attributes
    ----------
    torque_nm : float
        0x6072 (per mille of 0x6076) in Nm.
    speed_rad_s : float
        0x6080 (rpm) in rad/s.
    position_min_rad, position_max_rad : float or None
        0x607D sub 1 and 2 in rad; ``None`` when the drive's software limits are off (min >= max).
    """

    torque_nm: float
    speed_rad_s: float
    position_min_rad: float | None
    position_max_rad: float | None


def read_limits(sdo: SdoAccess) -> DriveLimits:
    """0x6072 (with 0x6076), 0x6080, 0x607D in SI (see :class:`DriveLimits`)."""
    max_torque_permille = sdo.read(0x6072)
    rated_mnm = sdo.read(0x6076)
    max_rpm = sdo.read(0x6080)
    pmin = sdo.read_optional(0x607D, 1)
    pmax = sdo.read_optional(0x607D, 2)
    if pmin is None or pmax is None or pmin >= pmax:
        pmin_rad = pmax_rad = None
    else:
        pmin_rad, pmax_rad = pmin * POSITION_RAD_PER_COUNT, pmax * POSITION_RAD_PER_COUNT
    return DriveLimits(torque_nm=max_torque_permille / 1000.0 * rated_mnm * 1e-3,
                       speed_rad_s=max_rpm * 2.0 * math.pi / 60.0,
                       position_min_rad=pmin_rad, position_max_rad=pmax_rad)


class TorqueCap:
    """0x6072 lowered to the operator's limit for the session, and written back."""

    def __init__(self, sdo: SdoAccess):
        self.sdo = sdo
        self.own: int | None = None  # 0x6072 before lower(), to restore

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
        if not (isinstance(torque_nm, (int, float)) and math.isfinite(torque_nm) and torque_nm > 0):
            raise UsageError(f"torque limit must be a positive number of Nm, got {torque_nm!r}")
        own = int(self.sdo.read(0x6072)) if self.own is None else self.own
        rated_mnm = self.sdo.read(0x6076)
        permille = min(own, math.floor(torque_nm / (rated_mnm * 1e-6) + 1e-9))
        if permille < 1:
            raise UsageError(f"torque limit {torque_nm:g} Nm is below the drive's resolution "
                             f"(0.1 % of the rated torque {rated_mnm * 1e-3:g} Nm)")
        if self.own is None:
            self.own = own
        self._write_checked(0x6072, permille)
        return permille * rated_mnm * 1e-6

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
        self._write_checked(0x6072, own)
        self.own = None

    def _write_checked(self, index: int, value: int) -> None:
        try:
            self.sdo.write(index, None, value)
            got = self.sdo.read(index)
        except SdoAbortedError as e:
            raise ParameterWriteError(f"the drive refused {od_name(index, None)} = {value}: SDO abort "
                                      f"0x{e.code:08X} ({abort_text(e)})", abort_code=e.code) from e
        except CommissioningError as e:
            raise ParameterWriteError(f"writing {od_name(index, None)} = {value} failed: {e}") from e
        if got != value:
            raise ParameterWriteError(f"read-back of {od_name(index, None)} gives {got}, written {value}")


class TravelCap:
    """0x607D narrowed to the operator's travel around the start position, and written back."""

    def __init__(self, sdo: SdoAccess):
        self.sdo = sdo
        self.own: tuple[int, int] | None = None  # 0x607D:1, :2 before narrow(), to restore

    def narrow(self, travel_rad: float) -> tuple[float, float] | None:
        """Set 0x607D to the position now (0x6064) +- ``travel_rad``, within the drive's own
        window when it has one; never wider.

        Returns
        -------
        (float, float) or None
            The window now set, rad; None when the drive has no 0x607D (the supervisor alone
            keeps the travel then).

        Raises
        ------
        ParameterWriteError
            The drive refused a write, or it does not read back.
        """
        if not (isinstance(travel_rad, (int, float)) and math.isfinite(travel_rad) and travel_rad > 0):
            raise UsageError(f"travel limit must be a positive number of rad, got {travel_rad!r}")
        own = self.own
        if own is None:
            low, high = self.sdo.read_optional(0x607D, 1), self.sdo.read_optional(0x607D, 2)
            if low is None or high is None:
                return None
            own = (int(low), int(high))
        here = int(self.sdo.read(0x6064))
        span = math.floor(travel_rad / POSITION_RAD_PER_COUNT + 1e-6)  # 2.0 / 1e-5 is 199999.99...
        low, high = max(here - span, _INT32[0]), min(here + span, _INT32[1])
        if own[0] < own[1]:  # the drive's own window is on: stay inside it
            low, high = max(low, own[0]), min(high, own[1])
        if low >= high:
            raise UsageError(f"the axis is at {here * POSITION_RAD_PER_COUNT:g} rad, outside the drive's "
                             f"software position limits 0x607D ({own[0] * POSITION_RAD_PER_COUNT:g}, "
                             f"{own[1] * POSITION_RAD_PER_COUNT:g}) rad")
        self.own = own
        self._write_window(low, high)
        return low * POSITION_RAD_PER_COUNT, high * POSITION_RAD_PER_COUNT

    def restore(self) -> None:
        """Write back the drive's own 0x607D after :meth:`narrow`, read it back; safe twice."""
        own = self.own
        if own is None:
            return
        self._write_window(*own)
        self.own = None

    def _write_window(self, low: int, high: int) -> None:
        for sub, value in ((1, low), (2, high)):
            try:
                self.sdo.write(0x607D, sub, value)
                got = self.sdo.read(0x607D, sub)
            except SdoAbortedError as e:
                raise ParameterWriteError(f"the drive refused {od_name(0x607D, sub)} = {value}: SDO abort "
                                          f"0x{e.code:08X} ({abort_text(e)})", abort_code=e.code) from e
            except CommissioningError as e:
                raise ParameterWriteError(f"writing {od_name(0x607D, sub)} = {value} failed: {e}") from e
            if got != value:
                raise ParameterWriteError(f"read-back of {od_name(0x607D, sub)} gives {got}, written {value}")
