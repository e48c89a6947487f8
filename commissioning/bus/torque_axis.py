"""The drive as the method's :class:`~commissioning.axis.Axis`: CiA 402 cyclic synchronous
torque (mode 10), one :meth:`~commissioning.axis.Axis.apply` a SYNC cycle."""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from ..axis import CYCLE_LATE, CYCLE_LOST, CYCLE_OK, Axis
from ..errors import CommissioningError, UsageError
from .cia402 import Command, Mode

if TYPE_CHECKING:
    from .session import DriveSession


class CanTorqueAxis(Axis):
    """The drive in cyclic synchronous torque over CAN: one :meth:`apply` is one SYNC cycle.

    Made by :meth:`DriveSession.torque_axis`. A failure inside :meth:`apply` has already
    stopped the drive safely when it is raised; :attr:`trace` keeps every completed cycle.
    """

    def __init__(self, session: DriveSession):
        super().__init__(session.sample_time_s)
        self._session = session
        self._previous_nm = 0.0  # the torque the drive holds (enabled at zero torque)
        #: SI per count of the torque commanded, the velocity and the position (the method
        #: keeps its torque steps whole counts and takes a finer velocity from the position).
        self.resolutions = dict(session.units.resolutions()) if session.units is not None else {}

    def _apply(self, torque_nm: float) -> tuple[float, float]:
        """One CST cycle: RPDO1 (enable operation, mode 10, the torque), SYNC, the TPDOs;
        returns (rad/s, rad)."""
        s = self._session
        if s.power.mode is not Mode.CYCLIC_SYNCHRONOUS_TORQUE:
            raise UsageError("the torque axis is no longer enabled (safe stop, fault or another mode since)")
        cyclic = s.cyclic
        try:
            cyclic.set_command(Command.ENABLE_OPERATION, Mode.CYCLIC_SYNCHRONOUS_TORQUE,
                               cyclic.torque_counts(torque_nm))
        except struct.error:
            s.safe_stop()
            raise CommissioningError(f"torque command {torque_nm!r} Nm does not fit the PDO") from None
        s._cycle(Mode.CYCLIC_SYNCHRONOUS_TORQUE, False)
        return cyclic.velocity_rad_s, cyclic.position_rad

    def _unrecorded(self, torque_nm: float) -> list[tuple[float, tuple[float, float] | None]]:
        """Realtime: the SYNCs the drive answered since the last set we took, that no row has
        (a stall longer than a cycle): the torque each held, the previous one before the SYNC
        the RPDOs belonged to, ``torque_nm`` from it (:attr:`.cyclic.CyclicExchange.unseen`),
        and its measurement when its set came while we were not waiting (else None: a hole)."""
        s = self._session
        if s.pacing != "realtime" or s.cyclic.unseen == (0, 0):
            return []
        before, after = s.cyclic.unseen
        return list(zip([self._previous_nm] * before + [torque_nm] * after, s.cyclic.unseen_samples))

    def _cycle_record(self, torque_nm: float) -> tuple[float, str]:
        """In realtime the cycle's flag (see :mod:`.timing`): lost when its TPDOs were; late when
        its RPDO went out after the SYNC date (the drive held the previous torque, which the
        trace then records) or its SYNC came late (the drive ticked once more unrecorded)."""
        s = self._session
        cyclic = s.cyclic
        previous = self._previous_nm
        self._previous_nm = torque_nm
        if s.pacing != "realtime":
            return torque_nm, CYCLE_OK
        if cyclic.lost:
            return torque_nm, CYCLE_LOST
        if cyclic.rpdo_late:
            self._previous_nm = previous  # still held
            return previous, CYCLE_LATE
        return torque_nm, CYCLE_LATE if cyclic.sync_late else CYCLE_OK

    def safe_stop(self) -> None:
        self._session.safe_stop()
