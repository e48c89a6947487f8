"""One exception root for the tool; the CLI turns each into a one-line reason and an exit code.

Each subclass also inherits the builtin it resembles, so callers can catch either. Foreign
errors (python-can, canopen, cantools) are wrapped with ``raise ... from``.
"""

from __future__ import annotations

import math
from typing import Any


class CommissioningError(Exception):
    """Root of every error the tool reports to its user."""

    exit_code = 1


class UsageError(CommissioningError, ValueError):
    """Bad input from the operator: an option, a limit, a file."""

    exit_code = 2


class DriveNotFoundError(CommissioningError, ConnectionError):
    """No drive answered at the node id (no heartbeat, no SDO answer)."""

    exit_code = 3


class BusError(CommissioningError, ConnectionError):
    """The CAN bus failed or closed under us."""

    exit_code = 4


class CommunicationTimeoutError(CommissioningError, TimeoutError):
    """A process-data frame or an SDO answer did not come in time."""

    exit_code = 5


class DriveFaultError(CommissioningError, RuntimeError):
    """The drive reported a fault (EMCY, statusword fault bit) or refused a transition."""

    exit_code = 6

    def __init__(self, message: str, emcy_code: int | None = None):
        super().__init__(message)
        self.emcy_code = emcy_code


class LimitTripError(CommissioningError, RuntimeError):
    """The axis reached a torque, speed or travel limit that stopped the experiment."""

    exit_code = 7


class IdentificationError(CommissioningError, RuntimeError):
    """The measured data do not give a trustworthy model (the tool says so, never guesses)."""

    exit_code = 8


class VerificationFailedError(CommissioningError, RuntimeError):
    """The closed-loop check after writing did not match the prediction."""

    exit_code = 9


class ParameterWriteError(CommissioningError, RuntimeError):
    """Writing, reading back or storing the tuned parameters failed."""

    exit_code = 10

    def __init__(self, message: str, abort_code: int | None = None):
        super().__init__(message)
        self.abort_code = abort_code


class InterruptedByOperator(CommissioningError):
    """SIGINT or SIGTERM: the axis was brought to a safe state."""

    exit_code = 130


def require_positive(name: str, value: Any, unit: str) -> float:
    """``value`` as a float when it is a positive finite number (not a bool), else a
    :class:`UsageError` of one line naming ``name`` and its ``unit``."""
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise UsageError(f"{name} must be a positive finite number of {unit}, got {value!r}")
    return float(value)
