"""The simulated drive's own timer: its cycle runs every Ts by the clock, not on the SYNC.

``SimulatedDrive(clock="lockstep")`` (the default) runs one cycle per SYNC, so the master's
timing never shows. With ``clock="realtime"`` a :class:`DriveClock` runs the cycle every Ts
(0x1006 or 0x60C2, read at every cycle) as a real drive's timer does, locked to the SYNC: the
cycle of a SYNC comes :data:`TICK_AFTER_SYNC` of a cycle after it; a SYNC later than
:data:`SYNC_WINDOW` of a cycle past its date is missed, and the drive runs that cycle on its own
(the old command, no TPDO); without SYNC it runs on by itself. The drive latches its synchronous
RPDOs at the SYNC and applies them at the SYNC's cycle; the TPDOs of a SYNC carry the
measurement of that cycle. So, as on a real drive:

* an RPDO that comes after its SYNC is applied one SYNC later: the old torque is held another cycle;
* a SYNC that comes late or not at all lets the drive run a cycle with the old command (no TPDO then);
* the SYNC watchdog counts from the last SYNC, not from the last cycle.

The dates are the frames' (the bus's timestamps, :meth:`DriveClock.sync`), not the moments this
process gets round to them: the simulator shares its process, and so its interpreter and its
cores, with whatever else runs there (in the tests the master itself), and a real drive's
timer does not wait for that. A cycle whose date has passed when the drive learns of it runs at
once, and its TPDOs carry its date (:attr:`DriveClock.late` counts the SYNCs' cycles run more than
a cycle after their date: the simulator's own lateness, which a real drive does not have). Without any SYNC the timer's own
cycles run :data:`FREE_RUN_LAG_S` behind the clock, so that a SYNC still on its way through
this process is not taken for a missing one.

``ticks``, ``free_ticks`` (cycles run without their SYNC), ``late`` and ``overruns`` (the
physics fell more than :data:`FREE_RUN_LAG_S` behind the clock: a new grid) are counters for
tests and the benchmark.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

logger = logging.getLogger(__name__)

CLOCKS = ("lockstep", "realtime")

#: Where a SYNC puts its cycle, in cycles after it (the drive's latch-to-apply delay).
TICK_AFTER_SYNC = 0.1
#: A SYNC this much of a cycle after its date (a cycle after the last SYNC) is missed: the drive
#: ran that cycle on its own. A little more than the half cycle after which the master counts a
#: SYNC late (``commissioning.bus.timing.LATE_SYNC_FRACTION``), so that every cycle the drive
#: runs without its SYNC is one the master flagged.
SYNC_WINDOW = 0.6
#: Without SYNC, the timer's own cycles run this far behind the clock, s.
FREE_RUN_LAG_S = 0.02


class DriveClock:
    """The drive's cycles by date: those of the SYNCs and its own (see the module docstring).

    Parameters
    ----------
    tick : callable
        ``tick(sync, date)``: the drive's cycle; ``sync`` True for the cycle of a SYNC (apply
        the latched RPDOs, send the TPDOs, dated ``date``, perf_counter s), False for one the
        timer runs on its own. Called with this clock's lock held, never concurrently.
    period_s : callable
        The cycle time now, s.
    name : str
        The thread's name.
    """

    def __init__(self, tick: Callable[[bool, float], None], period_s: Callable[[], float], name: str):
        self._tick = tick
        self._period_s = period_s
        self._wake = threading.Event()
        self._stop = False
        self._lock = threading.RLock()
        self._last: float | None = None  # date of the last cycle run, perf_counter s
        self._due: float | None = None  # date of the cycle a SYNC asked for, not run yet
        self.ticks = 0
        self.free_ticks = 0
        self.late = 0
        self.overruns = 0
        self._thread = threading.Thread(target=self._run, daemon=True, name=name)
        self._thread.start()

    @property
    def thread(self) -> threading.Thread:
        """The clock's thread (the drive raises its priority)."""
        return self._thread

    def sync(self, date: float, latch: Callable[[], None]) -> None:
        """A SYNC dated ``date`` (perf_counter s): the cycles it missed, ``latch()``, its cycle.

        First the SYNC cycle still pending (the previous SYNC's) and the timer's own cycles whose
        SYNC window this SYNC missed; then ``latch()`` (the RPDOs received so far become the
        next cycle's); then this SYNC's cycle, at once when its date has passed, else in the
        clock's thread at its date.
        """
        with self._lock:
            if self._stop:
                return
            ts = self._period_s()
            self._run_due()
            if self._last is not None:
                free = (date - self._last - (1.0 - TICK_AFTER_SYNC + SYNC_WINDOW) * ts) // ts + 1
                if free > 1000:  # no SYNC for a long while (the master stopped): a new grid
                    self.overruns += 1
                    self._last = date - ts
                for _ in range(max(0, int(min(free, 1000)))):
                    self._cycle(False, self._last + ts)
            latch()
            self._due = date + TICK_AFTER_SYNC * ts
            if self._due <= time.perf_counter():
                self._run_due()
                return
        self._wake.set()

    def stop(self) -> None:
        self._stop = True
        self._wake.set()
        if self._thread is not threading.current_thread():
            self._thread.join()

    def _cycle(self, sync: bool, date: float) -> None:
        if sync and time.perf_counter() - date > self._period_s():
            self.late += 1
        self._last = date
        try:
            self._tick(sync, date)
        except Exception:  # the drive's own bus failed under a TPDO; keep ticking
            logger.exception("simulated drive clock")
        self.ticks += 1
        self.free_ticks += not sync

    def _run_due(self) -> None:
        due, self._due = self._due, None
        if due is not None:
            self._cycle(True, due)

    def _run(self) -> None:
        wake = self._wake
        while not self._stop:
            with self._lock:
                ts = self._period_s()
                now = time.perf_counter()
                if self._due is not None:
                    wait = self._due - now
                    if wait <= 0:
                        self._run_due()
                        continue
                else:
                    if self._last is None:
                        self._last = now - ts
                    date = self._last + ts
                    if now - date > FREE_RUN_LAG_S + ts:  # fell behind the clock: a new grid
                        self.overruns += 1
                        self._last = date = now - FREE_RUN_LAG_S
                    wait = date + FREE_RUN_LAG_S - now
                    if wait <= 0:
                        self._cycle(False, date)
                        continue
            if wake.wait(wait):  # a SYNC (or stop) meanwhile: look again
                wake.clear()
