"""The simulated drive's own timer: its cycle runs every Ts by the clock, not on the SYNC.

``SimulatedDrive(clock="lockstep")`` (the default) runs one cycle per SYNC, so the master's
timing never shows. With ``clock="realtime"`` a :class:`DriveClock` thread ticks every Ts
(0x1006 or 0x60C2, read at every tick) as a real drive's timer does, locked to the SYNC: a SYNC
re-phases it so that the next tick comes :data:`TICK_AFTER_SYNC` of a cycle after the SYNC; without
SYNC it runs on by itself. The drive latches its synchronous RPDOs at the SYNC and applies them at
the next tick; the TPDOs of a SYNC carry the measurement of that tick. So, as on a real drive:

* an RPDO that comes after its SYNC is applied one SYNC later: the old torque is held another cycle;
* a SYNC that comes late or not at all lets the drive tick with the old command (no TPDO then);
* the SYNC watchdog counts from the last SYNC, not from the last tick.

``ticks``, ``overruns`` (ticks that came more than a cycle late: the physics fell behind the
clock) are counters for tests and the benchmark.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

logger = logging.getLogger(__name__)

CLOCKS = ("lockstep", "realtime")

#: Where a SYNC puts the next tick, in cycles after it (the drive's latch-to-apply delay).
TICK_AFTER_SYNC = 0.1


class DriveClock:
    """A thread calling ``tick()`` every ``period_s()`` seconds until :meth:`stop`.

    Parameters
    ----------
    tick : callable
        The drive's cycle (called in this thread, never concurrently with itself).
    period_s : callable
        The cycle time now, s.
    name : str
        The thread's name.
    """

    def __init__(self, tick: Callable[[], None], period_s: Callable[[], float], name: str):
        self._tick = tick
        self._period_s = period_s
        self._wake = threading.Event()
        self._stop = False
        self._lock = threading.Lock()
        self._next: float | None = None
        self.ticks = 0
        self.overruns = 0
        self._thread = threading.Thread(target=self._run, daemon=True, name=name)
        self._thread.start()

    def sync(self, now: float | None = None) -> None:
        """A SYNC came (at ``now``, perf_counter s): the next tick :data:`TICK_AFTER_SYNC` cycles on."""
        now = time.perf_counter() if now is None else now
        with self._lock:
            self._next = now + TICK_AFTER_SYNC * self._period_s()
        self._wake.set()

    def stop(self) -> None:
        self._stop = True
        self._wake.set()
        if self._thread is not threading.current_thread():
            self._thread.join()

    def _run(self) -> None:
        wake = self._wake
        while not self._stop:
            with self._lock:
                if self._next is None:
                    self._next = time.perf_counter() + self._period_s()
                due = self._next
            delay = due - time.perf_counter()
            if delay > 0:
                if wake.wait(delay):  # re-phased by a SYNC (or stopped): recompute the date
                    wake.clear()
                    continue
            if self._stop:
                return
            ts = self._period_s()
            with self._lock:
                if self._next != due:  # a SYNC re-phased it meanwhile
                    continue
                now = time.perf_counter()
                if now - due > ts:
                    self.overruns += 1
                    self._next = now + ts  # fell behind: a new grid
                else:
                    self._next = due + ts
            try:
                self._tick()
            except Exception:  # the drive's own bus failed under a TPDO; keep ticking
                logger.exception("simulated drive clock")
            self.ticks += 1
