"""The cycle timing of a run: SYNC dates, late commands, lost TPDOs, overruns.

:class:`CycleTiming` is fed by :class:`~.cyclic.CyclicExchange` once per cycle (when the RPDOs
and the SYNC went out, whether the cycle's TPDOs came). :meth:`CycleTiming.summary`
is the ``timing`` section of result.json and the terminal's timing line.

A cycle is flagged (the trace's ``cycle`` column, :data:`commissioning.axis.CYCLE_LATE` /
:data:`~commissioning.axis.CYCLE_LOST`):

late
    the cycle's RPDOs went out after the date of the SYNC they belonged to (the drive held the
    previous torque another cycle: the trace records that one), or the SYNC went out more than
    half a cycle after its date (the drive on its own clock ticked once more with the old
    torque, unrecorded);
lost
    the cycle's TPDOs did not come before the next SYNC date: its measurement is a hole (the
    values are the previous cycle's).
"""

from __future__ import annotations

import logging
import os
import sys
import threading
from collections.abc import Iterable

import numpy as np

from ..errors import UsageError

logger = logging.getLogger(__name__)

#: A SYNC this much of a cycle after its date is late (the drive ticked without it).
LATE_SYNC_FRACTION = 0.5


#: SCHED_FIFO priority of the realtime cycle's threads (Linux, where the process may: root or
#: CAP_SYS_NICE): the lowest band of the real-time priorities, above every normal process, so a
#: CPU-bound process on the same cores does not delay the cycle. The kernel's real-time
#: throttling (95 % of each second by default) still leaves the rest of the machine its share.
REALTIME_PRIORITY = 10
#: Environment variable that sets that priority for ``commission`` and ``sim-drive`` alike:
#: 1..99, or ``off`` (also ``0``) to leave the threads at normal priority. Off suits a machine
#: where the cycle's threads take most of a core anyway (an emulated one: two processes at
#: SCHED_FIFO there starve the rest, their own heartbeat and SDO threads among it).
PRIORITY_ENV = "COMMISSION_REALTIME_PRIORITY"
_OFF = ("off", "0", "no", "false")


def realtime_priority() -> int | None:
    """The SCHED_FIFO priority of the realtime cycle's threads: :data:`PRIORITY_ENV`, else
    :data:`REALTIME_PRIORITY`; None for off. :class:`~commissioning.errors.UsageError` (one
    line) for a value that is neither."""
    raw = os.environ.get(PRIORITY_ENV, "").strip().lower()
    if not raw:
        return REALTIME_PRIORITY
    if raw in _OFF:
        return None
    if raw.isdigit() and 1 <= int(raw) <= 99:
        return int(raw)
    raise UsageError(f"{PRIORITY_ENV}={os.environ[PRIORITY_ENV]!r}: give off or a SCHED_FIFO priority 1-99")
#: The interpreter's switch interval while the realtime cycle's threads are raised, s.
REALTIME_SWITCH_INTERVAL_S = 2e-4


class ThreadPriority:
    """Threads raised to SCHED_FIFO :func:`realtime_priority` for a while, then put back.

    :meth:`raise_threads` (given threads) and :meth:`raise_process` (every thread of the
    process: they share one interpreter lock, so one left at normal priority and preempted while
    it holds the lock would stall the raised ones) record each thread's policy before raising
    it (threads started meanwhile inherit it: the periodic SYNC's, which ends with the grid).
    :meth:`restore` puts them back. A thread at SCHED_FIFO already is left to whoever raised it
    (the simulated drive raises its own). ``state`` says what the cycle ran at (for result.json's
    timing): ``"SCHED_FIFO 10"``, or ``"normal (...)"`` with the reason when it was not raised
    (turned off by :data:`PRIORITY_ENV`, not Linux, not permitted).
    """

    def __init__(self) -> None:
        self._saved: dict[int, tuple[int, os.sched_param]] = {}
        self._switch_interval_s: float | None = None
        self.priority = realtime_priority()
        self.state = "normal" if self.priority is not None else f"normal ({PRIORITY_ENV}=off)"

    def raise_threads(self, threads: Iterable[threading.Thread | None]) -> None:
        """Raise each thread (None: the caller's) that is not raised yet; never raises."""
        self._raise(threading.get_native_id() if t is None else t.native_id for t in threads)

    def raise_process(self) -> None:
        """Raise every thread of this process, and shorten the interpreter's switch interval to
        :data:`REALTIME_SWITCH_INTERVAL_S` (a thread waiting for the interpreter lock gets it
        that soon, not 5 ms later); never raises."""
        self._raise(_thread_ids())
        if self._switch_interval_s is None and self._saved:
            self._switch_interval_s = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch_interval_s, REALTIME_SWITCH_INTERVAL_S))

    def _raise(self, tids: Iterable[int | None]) -> None:
        if self.priority is None:  # off: the state says so already
            return
        if not hasattr(os, "sched_setscheduler"):
            self.state = "normal (no real-time scheduling on this system)"
            return
        for tid in tids:
            if tid is None or tid in self._saved:
                continue
            try:
                saved = (os.sched_getscheduler(tid), os.sched_getparam(tid))
                if saved[0] == os.SCHED_FIFO:  # raised already (by whom raised it: it puts it back)
                    continue
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.priority))
            except OSError as e:  # EPERM without the right, ESRCH for a thread that ended
                if not self._saved:
                    self.state = f"normal (SCHED_FIFO not permitted: {e.strerror or e})"
                continue
            self._saved[tid] = saved
            self.state = f"SCHED_FIFO {self.priority}"

    def restore(self) -> None:
        """Every raised thread back to its own policy (one that ended meanwhile is skipped)."""
        saved, self._saved = self._saved, {}
        interval, self._switch_interval_s = self._switch_interval_s, None
        if interval is not None:
            sys.setswitchinterval(interval)
        for tid, (policy, param) in saved.items():
            try:
                os.sched_setscheduler(tid, policy, param)
            except OSError as e:
                logger.debug("thread %d: scheduling not put back: %s", tid, e)


def _thread_ids() -> list[int]:
    """The kernel's ids of this process's threads (Linux: /proc/self/task; else the Python threads)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [t.native_id for t in threading.enumerate() if t.native_id is not None]


class CycleTiming:
    """Per-cycle dates and counters of one session (see the module docstring)."""

    def __init__(self) -> None:
        #: What the realtime cycle's threads ran at (:class:`ThreadPriority`).
        self.priority = "normal"
        self.sync_dates_s: list[float] = []
        self.late_syncs = 0
        self.late_rpdos = 0
        self.lost_tpdos = 0
        self.overruns = 0

    def summary(self, pacing: str, sample_time_s: float | None) -> dict:
        """The ``timing`` section: SYNC period p50/p99/max (ms), counts of the late and lost cycles."""
        d = np.diff(np.asarray(self.sync_dates_s, float)) * 1e3
        period = ({"p50": float(np.percentile(d, 50)), "p99": float(np.percentile(d, 99)),
                   "max": float(d.max())} if d.size else {"p50": None, "p99": None, "max": None})
        return {"pacing": pacing, "sample_time_ms": sample_time_s * 1e3 if sample_time_s else None,
                "cycles": len(self.sync_dates_s), "sync_period_ms": period,
                "late_syncs": self.late_syncs, "late_rpdos": self.late_rpdos,
                "lost_tpdos": self.lost_tpdos, "overruns": self.overruns,
                "priority": self.priority if pacing == "realtime" else None}


def describe(timing: dict) -> str:
    """One line for the terminal."""
    p = timing.get("sync_period_ms") or {}
    if p.get("p50") is None:
        per = "no SYNC period"
    else:
        per = f"SYNC period p50 {p['p50']:.3f} ms, p99 {p['p99']:.3f} ms, max {p['max']:.3f} ms"
    return (f"{timing.get('pacing')}: {per}; {timing.get('late_rpdos', 0)} late RPDO, "
            f"{timing.get('late_syncs', 0)} late SYNC, {timing.get('lost_tpdos', 0)} lost TPDO, "
            f"{timing.get('overruns', 0)} overruns")
