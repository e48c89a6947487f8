"""The axis the procedure drives: apply a torque for one cycle, get velocity and position back.

The procedure (``commissioning.method``) only calls :meth:`Axis.apply`; back ends implement
:meth:`Axis._apply`. The same procedure thus runs on the simulated physics directly (fast
tests; ``sim.axis.SimulatedAxis``), over CAN (``commissioning.bus``) and on recorded traces (:class:`ReplayAxis`).
Every applied cycle is recorded in :attr:`Axis.trace`, so a fault mid-experiment keeps the
data recorded so far.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import CommissioningError, UsageError


@dataclass(frozen=True)
class AxisSample:
    """One cycle: the torque commanded during it and the measurements at its end (SI)."""

    time_s: float
    torque_nm: float
    velocity_rad_s: float
    position_rad: float


#: The trace's ``cycle`` flag of a sample (see commissioning.bus.timing): "" a cycle as planned;
#: CYCLE_LATE the drive applied another torque than the one commanded (the trace holds the one
#: it reports it applied) or ticked once more unrecorded; CYCLE_LOST its measurement is a hole.
CYCLE_OK, CYCLE_LATE, CYCLE_LOST = "", "late", "lost"


@dataclass
class Trace:
    """The recorded experiment, sample by sample, with the phase each sample belongs to and its
    ``cycle`` flag (:data:`CYCLE_LATE`, :data:`CYCLE_LOST`; all "" on lockstep and simulated axes)."""

    time_s: list[float] = field(default_factory=list)
    torque_nm: list[float] = field(default_factory=list)
    velocity_rad_s: list[float] = field(default_factory=list)
    position_rad: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    cycle: list[str] = field(default_factory=list)

    COLUMNS = ("time_s", "torque_nm", "velocity_rad_s", "position_rad", "phase")
    #: Written and read when present (older traces have none: every cycle as planned).
    OPTIONAL_COLUMNS = ("cycle",)

    def append(self, sample: AxisSample, phase: str, cycle: str = CYCLE_OK) -> None:
        self.time_s.append(sample.time_s)
        self.torque_nm.append(sample.torque_nm)
        self.velocity_rad_s.append(sample.velocity_rad_s)
        self.position_rad.append(sample.position_rad)
        self.phase.append(phase)
        self.cycle.append(cycle)

    def cycle_flags(self) -> list[str]:
        """The ``cycle`` column, "" for every sample of a trace recorded without it."""
        return self.cycle if len(self.cycle) == len(self.time_s) else [CYCLE_OK] * len(self.time_s)

    def __len__(self) -> int:
        return len(self.time_s)

    def arrays(self, phase: str | None = None) -> dict[str, np.ndarray]:
        """Numeric columns as arrays, optionally only the samples of one phase."""
        sel = slice(None) if phase is None else np.array([p == phase for p in self.phase], bool)
        return {k: np.asarray(getattr(self, k), dtype=float)[sel] for k in self.COLUMNS[:-1]}


class Axis(abc.ABC):
    """A drive in torque mode, advanced one cycle at a time.

    Parameters
    ----------
    sample_time_s : float
        Cycle time Ts, s.
    """

    def __init__(self, sample_time_s: float):
        if not (math.isfinite(sample_time_s) and sample_time_s > 0):
            raise UsageError(f"sample time must be a positive number of seconds, got {sample_time_s!r}")
        self.sample_time_s = float(sample_time_s)
        self.trace = Trace()
        self.phase = "idle"
        self._cycles = 0

    def apply(self, torque_nm: float) -> AxisSample:
        """Command ``torque_nm`` for one cycle; return the measurement at its end."""
        if not math.isfinite(torque_nm):
            raise CommissioningError(f"refusing a non-finite torque command {torque_nm!r}")
        velocity, position = self._apply(float(torque_nm))
        for held, measured in self._unrecorded(float(torque_nm)):  # cycles the drive ran unseen
            self._cycles += 1
            if measured is None:  # a hole, on the time axis
                self.trace.append(AxisSample(self._cycles * self.sample_time_s, held, float(velocity),
                                             float(position)), self.phase, CYCLE_LOST)
            else:  # its measurement came, unawaited: as the drive ran it, flagged
                self.trace.append(AxisSample(self._cycles * self.sample_time_s, held, float(measured[0]),
                                             float(measured[1])), self.phase, CYCLE_LATE)
        self._cycles += 1
        sample = AxisSample(self._cycles * self.sample_time_s, float(torque_nm),
                            float(velocity), float(position))
        applied, cycle = self._cycle_record(sample.torque_nm)
        if cycle == CYCLE_OK:
            self.trace.append(sample, self.phase)
        else:
            self.trace.append(AxisSample(sample.time_s, applied, sample.velocity_rad_s, sample.position_rad),
                              self.phase, cycle)
        return sample

    def _unrecorded(self, torque_nm: float) -> list[tuple[float, tuple[float, float] | None]]:
        """The cycles the drive ran since the last one that the back end did not take (a
        real-time bus: SYNCs answered while it was not waiting), oldest first: the torque each
        held (``torque_nm`` the one commanded now) and its (velocity, position) if it came, else
        None. Each gets a row, flagged :data:`CYCLE_LATE` (its measurement as the drive sent it)
        or :data:`CYCLE_LOST` (a hole), so the time axis keeps every cycle."""
        return []

    def _cycle_record(self, torque_nm: float) -> tuple[float, str]:
        """What the trace records of the last cycle: the torque applied and its ``cycle`` flag.
        A back end on a real-time bus overrides it (the torque the drive reports it applied)."""
        return torque_nm, CYCLE_OK

    @abc.abstractmethod
    def _apply(self, torque_nm: float) -> tuple[float, float]:
        """Back end: command the torque for one cycle, return (velocity rad/s, position rad)."""

    def safe_stop(self) -> None:
        """Bring the axis to zero torque (and, on a drive, disabled). Safe to call twice."""


class ReplayAxis(Axis):
    """Plays back a recorded trace: each apply returns the next recorded measurement.

    Used to re-run the analysis on recorded data; the torque asked for is checked against the
    recorded one (within ``torque_tolerance_nm``) so a replay that diverges says so.
    """

    def __init__(self, trace: Trace, sample_time_s: float, torque_tolerance_nm: float = 1e-6):
        super().__init__(sample_time_s)
        self._recorded = trace
        self._index = 0
        self._tolerance = torque_tolerance_nm

    def _apply(self, torque_nm: float) -> tuple[float, float]:
        k = self._index
        if k >= len(self._recorded):
            raise CommissioningError("the recorded trace ended before the procedure did")
        # a late cycle recorded the torque the drive applied, not the one asked
        late = self._recorded.cycle_flags()[k] == CYCLE_LATE
        if not late and abs(self._recorded.torque_nm[k] - torque_nm) > self._tolerance:
            raise CommissioningError(
                f"replay diverged at sample {k}: recorded {self._recorded.torque_nm[k]:.6g} Nm, "
                f"asked {torque_nm:.6g} Nm")
        self._index += 1
        return self._recorded.velocity_rad_s[k], self._recorded.position_rad[k]
