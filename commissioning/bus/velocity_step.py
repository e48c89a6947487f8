"""The closed-loop velocity step: CiA 402 cyclic synchronous velocity (mode 9) with the drive's
own loop, a set-point step in the target velocity of RPDO2, an optional load-torque step.

:class:`StepPlan` turns the request into cycles and counts (and refuses what the drive's PDOs
cannot carry) before anything is sent; :func:`run_velocity_step` runs it on a connected
:class:`~.session.DriveSession` and always ends in the safe stop.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from ..errors import UsageError
from .cia402 import Command, Mode


def check_step(step_rad_s: float, duration_s: float) -> None:
    """UsageError unless the step and its duration are finite numbers, the duration positive."""
    for name, value in (("step_rad_s", step_rad_s), ("duration_s", duration_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise UsageError(f"{name} must be a finite number, got {value!r}")
    if duration_s <= 0:
        raise UsageError(f"duration_s must be positive, got {duration_s!r}")


@dataclass(frozen=True)
class StepPlan:
    """One velocity step in cycles and the drive's counts.

    Cycles 0 .. ``n_hold - 1`` at zero set-point, ``n_hold`` .. ``n_step - 1`` at ``step_raw``,
    then zero to ``n_total``; the torque offset ``offset_raw`` from cycle ``n_offset`` until
    ``n_step`` (``n_offset == n_step``: none), in the fine torque of RPDO1 (``via_command``)
    or in the mapped torque offset 0x60B2.
    """

    sample_time_s: float
    n_hold: int
    n_step: int
    n_total: int
    step_raw: int
    n_offset: int
    offset_raw: int
    offset_nm: float  # as applied: whole counts
    via_command: bool
    step_rad_s: float
    asked_offset_nm: float

    @classmethod
    def make(cls, session, step_rad_s: float, duration_s: float, *, hold_s: float | None = None,
             return_s: float | None = None, offset_nm: float = 0.0, offset_from_s: float | None = None
             ) -> StepPlan:
        """The plan on ``session``'s drive (its cycle, profile and process data); see
        :meth:`.session.DriveSession.velocity_step` for the arguments.

        Raises
        ------
        UsageError
            Not numbers, a step or offset the PDOs cannot carry, or a profile that maps no
            target velocity (or no torque CSV adds, for an offset).
        """
        check_step(step_rad_s, duration_s)
        ts = session.sample_time_s
        n_hold = max(1, round((0.1 * duration_s if hold_s is None else hold_s) / ts))
        n_step = n_hold + max(1, round(duration_s / ts))
        n_total = n_step + max(0, round((duration_s if return_s is None else return_s) / ts))
        cyclic = session.cyclic
        profile = session.profile
        if not cyclic.has_target_velocity:
            raise UsageError(f"the drive profile {profile.name!r} maps no target velocity: no "
                             "closed-loop velocity step on this drive")
        step_raw = cyclic.velocity_counts(step_rad_s)
        n_offset = n_step if offset_from_s is None else min(n_step, n_hold + max(0, round(offset_from_s / ts)))
        if not (isinstance(offset_nm, (int, float)) and math.isfinite(offset_nm)):
            raise UsageError(f"offset_nm must be a finite number, got {offset_nm!r}")
        # the offset rides in the fine torque (which CSV adds), else in the mapped 0x60B2
        via_command = profile.torque.fine_target is not None
        if n_offset < n_step and not (via_command or cyclic.has_torque_offset):
            raise UsageError(f"the drive profile {profile.name!r} maps no torque that CSV adds to "
                             "its loop (a fine torque or 0x60B2): no load-torque step on this drive")
        offset_scale = cyclic.torque_scale if via_command else cyclic.torque_offset_scale
        offset_raw = round(offset_nm / offset_scale) if n_offset < n_step else 0
        if not -2**31 <= offset_raw < 2**31:  # the fine torque is an INTEGER32
            raise UsageError(f"torque offset {offset_nm!r} Nm does not fit the PDO")
        return cls(ts, n_hold, n_step, n_total, step_raw, n_offset, offset_raw,
                   offset_raw * offset_scale if offset_raw else 0.0, via_command, step_rad_s, offset_nm)


def run_velocity_step(session, plan: StepPlan) -> dict[str, np.ndarray]:
    """Enable CSV, run ``plan`` cycle by cycle, safe stop; the record of
    :meth:`.session.DriveSession.velocity_step`. On any failure (or Ctrl-C) the drive is
    stopped safely and the exception's ``record`` holds the cycles so far."""
    cyclic = session.cyclic
    n_total, ts = plan.n_total, plan.sample_time_s
    off = np.zeros(n_total)
    vel = np.empty(n_total)
    tq = np.empty(n_total)
    sp = np.empty(n_total)
    pos = np.empty(n_total)
    k = 0
    mode = Mode.CYCLIC_SYNCHRONOUS_VELOCITY
    try:
        try:
            cyclic.set_target_velocity(plan.step_raw)
        except struct.error:
            raise UsageError(f"velocity step {plan.step_rad_s!r} rad/s does not fit the PDO") from None
        session._enable(mode)
        cyclic.set_command(Command.ENABLE_OPERATION, mode, 0)
        scale = cyclic.velocity_target_scale
        for k in range(n_total):
            target = plan.step_raw if plan.n_hold <= k < plan.n_step else 0
            cyclic.set_target_velocity(target)
            if k == plan.n_offset or (k == plan.n_step and plan.n_offset < plan.n_step):
                raw = plan.offset_raw if k < plan.n_step else 0
                try:
                    if plan.via_command:
                        cyclic.set_command(Command.ENABLE_OPERATION, mode, raw)
                    else:
                        cyclic.set_torque_offset(raw)
                except struct.error:
                    raise UsageError(f"torque offset {plan.asked_offset_nm!r} Nm does not fit the PDO") from None
            off[k] = plan.offset_nm if plan.n_offset <= k < plan.n_step else 0.0
            session._cycle(mode, True)
            vel[k] = cyclic.velocity_rad_s
            tq[k] = cyclic.torque_actual_nm
            sp[k] = target * scale
            pos[k] = cyclic.position_rad
        k = n_total
    except BaseException as e:  # a fault, or Ctrl-C: the drive is stopped, the data kept
        e.record = step_record(vel, tq, sp, pos, k, ts, off)
        cyclic.set_torque_offset(0)  # no offset left in the RPDO for a later torque mode
        session.safe_stop()
        raise
    session.safe_stop()
    return step_record(vel, tq, sp, pos, n_total, ts, off)


def step_record(vel, tq, sp, pos, n, ts, off=None) -> dict[str, np.ndarray]:
    """The first ``n`` cycles of the arrays as the record (``offset_nm`` only when one was applied)."""
    out = {"time_s": np.arange(1, n + 1) * ts, "velocity_rad_s": vel[:n].copy(),
           "torque_nm": tq[:n].copy(), "setpoint_rad_s": sp[:n].copy(), "position_rad": pos[:n].copy()}
    if off is not None and np.any(off[:n]):
        out["offset_nm"] = off[:n].copy()
    return out
