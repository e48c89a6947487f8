"""Cyclic process data: RPDOs, SYNC, the TPDOs of that cycle, and the one per-cycle check.

Per cycle :meth:`CyclicExchange.exchange` sends the RPDOs (those with the controlword and the
torque every cycle, the others where they change), then SYNC, then waits for every TPDO of
that cycle: the TPDO callbacks (canopen's Notifier thread) release a lock when the set is
complete. The frames are those the tool mapped (:mod:`.pdo`). :meth:`CyclicExchange.cycle` is that
exchange plus the check every cyclic caller makes (the torque axis, the velocity step): the
TPDOs came, no EMCY or non-OPERATIONAL heartbeat, the statusword says OPERATION ENABLED, the
mode display is the commanded mode, the heartbeat is not overdue. A failed check raises
:class:`CycleFailure`; the session stops the drive and turns it into the tool's error with
:func:`cycle_error`.

Pacing: ``"lockstep"`` sends the next SYNC as soon as the last cycle's TPDOs are in;
``"realtime"`` sends the RPDOs in the window after the last cycle's TPDOs, then SYNC at its date
on a grid of Ts by the clock. It records the SYNC dates and counts late SYNCs, late RPDOs (the
RPDOs went out after the SYNC date they belonged to), lost TPDOs (not in within
:data:`LOST_TPDO_CYCLES` cycles: the cycle goes on with the last values, flagged) and overruns
(the grid moved) in :attr:`CyclicExchange.timing` (:mod:`.timing`). A drive that sends no TPDO
for the cycle timeout still fails the cycle.
"""

from __future__ import annotations

import collections
import gc
import struct
import threading
import time

import can

import logging

from ..errors import BusError, CommunicationTimeoutError, DriveFaultError, DriveNotFoundError, IdentificationError
from . import cia402
from .cia402 import SW_OPERATION_ENABLED, SW_OPERATION_ENABLED_MASK, Mode
from .pdo import TPDO_ROLES, ProcessData
from .timing import LATE_SYNC_FRACTION, CycleTiming, ThreadPriority
from .watch import NMT_OPERATIONAL, NodeWatch, describe_emcy, nmt_state_name

logger = logging.getLogger(__name__)

PACINGS = ("lockstep", "realtime")

#: In realtime, the TPDOs of a cycle not in this many cycles after its SYNC are lost.
LOST_TPDO_CYCLES = 3
#: Realtime: once this many cycles have run, more than :data:`HOPELESS_SHARE` of them late or
#: lost means the master and the bus do not keep this cycle: the session stops then
#: (:class:`CycleFailure` "timing") rather than record an experiment the identification would
#: refuse at its end (it takes 0.3 % late and 0.2 % lost). Seen under emulation: at 1-8 ms half
#: to nearly all the cycles late or lost from the start, the kernel's SYNC at 14 ms for 8 ms.
HOPELESS_AFTER_CYCLES = 250
HOPELESS_SHARE = 0.5
#: With a periodic SYNC: how long after its SYNC a drive's TPDO set comes at the earliest, in
#: cycles (the grid's origin is the earliest answer less this; a set answers the last SYNC of
#: the grid before it).
ANSWER_DELAY_CYCLES = 0.15


class CollectorPause:
    """The garbage collector kept out of the cyclic phase: :meth:`pause` freezes every object
    made so far (``gc.freeze``: no later collection scans them) and stops the automatic
    collections (``gc.disable``); :meth:`resume` puts back what was. A full collection of a
    process that has loaded numpy, scipy and canopen takes tens of ms (27 ms measured here): in
    realtime that many lost cycles, in lockstep that much longer. The cycles allocate little
    that is cyclic garbage, so memory does not grow meanwhile. Pausing twice is pausing once."""

    def __init__(self) -> None:
        self._was_enabled: bool | None = None

    def pause(self) -> None:
        if self._was_enabled is None:
            self._was_enabled = gc.isenabled()
            gc.freeze()
            gc.disable()

    def resume(self) -> None:
        was, self._was_enabled = self._was_enabled, None
        if was is not None:
            gc.unfreeze()
            if was:
                gc.enable()


class CyclicFrame(can.Message):
    """A frame the exchange sends every cycle (an RPDO, SYNC): a python-can Message whose deep
    copy is a new Message of its fields with a copy of its data. python-can's virtual bus copies
    every frame it sends for each receiver with ``copy.deepcopy``; Message's own goes through
    the generic machinery for the data and the channel (about 4 us a frame here, two a cycle),
    this one only copies the bytes (the channel is a name or None, never mutated)."""

    __slots__ = ()

    def __deepcopy__(self, memo) -> can.Message:
        return can.Message(timestamp=self.timestamp, arbitration_id=self.arbitration_id,
                           is_extended_id=self.is_extended_id, is_remote_frame=self.is_remote_frame,
                           is_error_frame=self.is_error_frame, channel=self.channel, dlc=self.dlc,
                           data=bytearray(self.data), is_fd=self.is_fd, is_rx=self.is_rx,
                           bitrate_switch=self.bitrate_switch,
                           error_state_indicator=self.error_state_indicator, check=False)


class NoTpdo(Exception):
    """The TPDOs of a cycle did not come in time."""


class CycleFailure(Exception):
    """A cycle's check failed; ``kind`` is "timeout", "bus", "state", "heartbeat" or "timing"
    (see :func:`cycle_error`).

    ``snapshot`` holds what the drive last reported (statusword, mode display, EMCY, NMT state,
    missing TPDOs, heartbeat age), taken before the safe stop changes it.
    """

    def __init__(self, kind: str, snapshot: dict, cause: BaseException | None = None):
        super().__init__(kind)
        self.kind = kind
        self.snapshot = snapshot
        self.cause = cause


class CyclicExchange:
    """The process data of one node over an open bus (see the module docstring).

    Parameters
    ----------
    bus : can.BusABC
        The bus frames are sent on.
    pd : ProcessData
        The PDOs compiled for our node.
    watch : NodeWatch
        The node's heartbeat and EMCY.
    pacing : {"lockstep", "realtime"}
    traffic_log : TrafficLog or None
        Our sent frames are logged there.
    """

    def __init__(self, bus: can.BusABC, pd: ProcessData, watch: NodeWatch, pacing: str, traffic_log=None,
                 periodic_sync: bool = True):
        self.pd = pd
        self._bus = bus
        #: Realtime: SYNC by ``bus.send_periodic`` (on SocketCAN the kernel's broadcast manager,
        #: elsewhere python-can's timer thread) when the interface has it, else by this thread.
        self.periodic_sync = periodic_sync
        self._sync_task = None
        self._sync_start = 0.0
        self._last_sync_n = -1
        self.watch = watch
        self.pacing = pacing
        self._log = traffic_log
        self._bus_send = bus.send
        self.sample_time_s: float | None = None
        #: Counters: SYNCs sent, TPDOs received (by name), TPDOs that came unasked
        #: (late/duplicate) or with a wrong length.
        self.stats = {"sync": 0, **{c.name.lower(): 0 for c in pd.tpdos}, "unexpected_tpdo": 0, "bad_tpdo": 0}
        self.timing = CycleTiming()
        #: Realtime: the process's threads (this one, the Notifier's, the periodic SYNC's, ...)
        #: at real-time priority while the SYNC grid runs (:class:`~.timing.ThreadPriority`).
        self.priority = ThreadPriority()
        #: Whether the last realtime cycle's RPDOs went out after its SYNC date, its SYNC more
        #: than half a cycle after it, its TPDOs were lost (see :mod:`.timing`).
        self.rpdo_late = self.sync_late = self.lost = False
        #: Periodic SYNC: the SYNCs the drive answered before the last set's, since the set
        #: before, that no cycle of ours took (a stall), as (before the SYNC the RPDOs belonged
        #: to: the torque held, from it: the new one); the trace gives each a row (a hole).
        self.unseen = (0, 0)
        #: For each of those SYNCs, oldest first: its set's (velocity rad/s, position rad) when it
        #: came while we were not waiting for it (:attr:`_sets`), else None (a hole).
        self.unseen_samples: list[tuple[float, float] | None] = []
        self._lost_rows = 0  # cycles recorded lost since the last set taken
        self._lost_since: float | None = None
        self._next_sync = None
        #: Heartbeat supervision while cyclic, s (0: not monitored).
        self.heartbeat_timeout_s = 0.0
        #: Realtime cycles run and those of them late or lost, for :data:`HOPELESS_SHARE`.
        self.judged = self.flagged = 0

        # RPDOs: one message and one list of raw values each; a role is (frame, position)
        self._rx = []
        self._rx_role: dict[str, tuple[list, int]] = {}
        for codec in pd.rpdos:
            values = [0] * len(codec.entries)
            msg = CyclicFrame(arbitration_id=codec.cob_id, is_extended_id=False, data=bytearray(codec.dlc))
            self._rx.append((msg, codec.struct.pack_into, values))
            for i, role in enumerate(codec.roles):
                if role is not None:
                    self._rx_role[role] = (values, i)
        #: RPDOs sent every cycle (they carry the controlword, the mode or the torque); the
        #: others only in cycles that ask for all (velocity mode, enabling, stopping).
        self._rx_every = [f for f, c in zip(self._rx, pd.rpdos)
                          if c.has("controlword") or c.has("mode") or c.has("torque")]
        self.sync = CyclicFrame(arbitration_id=pd.sync_cob_id, is_extended_id=False, data=bytearray())
        self.rpdo1 = self._rx[0][0]
        self.torque_scale = pd.frame_of("torque").scale("torque")
        #: False for a drive without a target velocity in its RPDOs (no velocity step then).
        self.has_target_velocity = "target_velocity" in self._rx_role
        self.velocity_target_scale = (pd.frame_of("target_velocity").scale("target_velocity")
                                      if self.has_target_velocity else None)
        #: False for a drive without a torque offset (0x60B2) in its RPDOs.
        self.has_torque_offset = "torque_offset" in self._rx_role
        self.torque_offset_scale = (pd.frame_of("torque_offset").scale("torque_offset")
                                    if self.has_torque_offset else None)
        self.torque_actual_scale = pd.frame_of("torque_actual").scale("torque_actual")
        self._velocity_scale = pd.frame_of("velocity").scale("velocity")
        self._position_scale = pd.frame_of("position").scale("position")

        # state shared with the Notifier thread (written there, read here after the release)
        self._raw = dict.fromkeys(TPDO_ROLES, 0)
        self._want = 0  # bit k: TPDO k of this cycle awaited
        self._all = (1 << len(pd.tpdos)) - 1
        # held while a cycle's TPDOs are awaited, released by the callback that completes the
        # set (a bare Lock is cheaper than an Event here)
        self._rx_done = threading.Lock()
        self._rx_done.acquire()
        #: The last TPDO sets as they came, awaited or not: (bus timestamp, velocity and
        #: position counts), so a SYNC answered while we were not waiting keeps its measurement.
        self._sets: collections.deque = collections.deque(maxlen=64)
        #: The bus's timestamp of the frame that completed the last TPDO set (epoch s), and the
        #: epoch clock less perf_counter: when the set came, not when this thread woke up.
        self._set_stamp = 0.0
        self._epoch_offset_s = time.time() - time.perf_counter()
        self._callbacks = [self._tpdo_callback(k, c) for k, c in enumerate(pd.tpdos)]

    # ------------------------------------------------------------------ frames
    def set_command(self, controlword: int, mode: int, torque_raw: int = 0) -> None:
        """Controlword, mode of operation, torque (counts); struct.error if it does not fit."""
        role = self._rx_role
        values, i = role["controlword"]
        values[i] = controlword
        values, i = role["mode"]
        values[i] = mode
        values, i = role["torque"]
        values[i] = torque_raw
        self._pack(self._rx_every)  # every role set here sits in one of these

    def set_target_velocity(self, velocity_raw: int = 0) -> None:
        """Target velocity (counts); struct.error if it does not fit. Without a mapped target
        velocity only 0 is taken (nothing to send)."""
        if not self.has_target_velocity:
            if velocity_raw:
                raise struct.error("no target velocity is mapped")
            return
        values, i = self._rx_role["target_velocity"]
        values[i] = velocity_raw
        self._pack(self._rx)

    def set_torque_offset(self, offset_raw: int = 0) -> None:
        """Torque offset (counts); struct.error if it does not fit. Without a mapped torque
        offset only 0 is taken (nothing to send)."""
        if not self.has_torque_offset:
            if offset_raw:
                raise struct.error("no torque offset is mapped")
            return
        values, i = self._rx_role["torque_offset"]
        values[i] = offset_raw
        self._pack(self._rx)

    @staticmethod
    def _pack(frames) -> None:
        for msg, pack_into, values in frames:
            pack_into(msg.data, 0, *values)

    def torque_counts(self, torque_nm: float) -> int:
        return round(torque_nm / self.torque_scale)

    def velocity_counts(self, velocity_rad_s: float) -> int:
        return round(velocity_rad_s / self.velocity_target_scale)

    @property
    def statusword(self) -> int:
        return self._raw["statusword"]

    @property
    def mode_display(self) -> int:
        return self._raw["mode_display"]

    @property
    def velocity_rad_s(self) -> float:
        return self._raw["velocity"] * self._velocity_scale

    @property
    def position_rad(self) -> float:
        return self._raw["position"] * self._position_scale

    @property
    def torque_actual_nm(self) -> float:
        return self._raw["torque_actual"] * self.torque_actual_scale

    def subscribe(self, network) -> None:
        for codec, callback in zip(self.pd.tpdos, self._callbacks):
            network.subscribe(codec.cob_id, callback)

    def unsubscribe(self, network) -> None:
        for codec in self.pd.tpdos:
            network.subscribers.pop(codec.cob_id, None)

    # ------------------------------------------------------------------ Notifier-thread callbacks
    def _tpdo_callback(self, k: int, codec):
        unpack = codec.struct.unpack
        fields = [(i, role) for i, role in enumerate(codec.roles) if role is not None]
        raw, stats, bit, name = self._raw, self.stats, 1 << k, codec.name.lower()
        sets, last = self._sets, k == len(self.pd.tpdos) - 1

        def on_tpdo(can_id, data, timestamp) -> None:
            try:
                values = unpack(data)
            except struct.error:
                stats["bad_tpdo"] += 1
                return
            for i, role in fields:
                raw[role] = values[i]
            stats[name] += 1
            if last:  # a drive sends a SYNC's TPDOs in order: the set is whole
                sets.append((timestamp, raw["velocity"], raw["position"]))
            want = self._want
            if want & bit:
                want &= ~bit
                self._want = want
                if not want:
                    self._set_stamp = timestamp
                    self._release()
            else:
                stats["unexpected_tpdo"] += 1

        return on_tpdo

    def _release(self) -> None:
        try:
            self._rx_done.release()
        except RuntimeError:  # already released (cannot happen with the _want bookkeeping)
            pass

    # ------------------------------------------------------------------ one cycle
    def send(self, msg: can.Message) -> None:
        try:
            self._bus_send(msg)
        except can.CanError as e:
            raise BusError(f"CAN bus failed on send: {e}") from e
        if self._log is not None:
            self._log.tx(msg)

    def send_without_waiting(self) -> None:
        """Every RPDO, then SYNC, not waiting for an answer (a drive that no longer answers)."""
        for msg, _, _ in self._rx:
            self.send(msg)
        self.send(self.sync)

    @property
    def overruns(self) -> int:
        """Realtime cycles whose SYNC date had passed by more than a cycle (the grid moved)."""
        return self.timing.overruns

    def restart_clock(self) -> None:
        """Realtime pacing starts a new SYNC grid at the next cycle (a periodic SYNC stops)."""
        self._next_sync = None
        self.stop_sync()

    def _raise_priority(self) -> None:
        """The process's threads to real-time priority while the SYNC grid runs (see
        :attr:`priority`; the periodic SYNC's thread, started after, inherits it)."""
        self.priority.raise_process()
        self.timing.priority = self.priority.state

    def stop_sync(self) -> None:
        """Stop the periodic SYNC, if one runs; the cycle's threads back to their priority."""
        self.priority.restore()
        task, self._sync_task = self._sync_task, None
        if task is not None:
            try:
                task.stop()
            except can.CanError as e:
                logger.error("stopping the periodic SYNC failed: %s", e)

    def exchange(self, all_rpdos: bool, timeout_s: float) -> None:
        """The RPDOs (those of every cycle, or all), SYNC, wait for every TPDO (:class:`NoTpdo` if not)."""
        done = self._rx_done
        send = self.send
        frames = self._rx if all_rpdos else self._rx_every
        if self.pacing == "realtime":
            if self.periodic_sync and self._periodic_exchange(frames, timeout_s):
                return
            self._realtime_exchange(frames, timeout_s)
            return
        done.acquire(False)  # re-take it if a late set of a timed-out cycle released it
        self._want = self._all
        for msg, _, _ in frames:
            send(msg)
        send(self.sync)
        self.stats["sync"] += 1
        self.timing.sync_dates_s.append(time.perf_counter())
        if not done.acquire(True, timeout_s):
            raise NoTpdo()

    def _periodic_exchange(self, frames, timeout_s: float) -> bool:
        """The RPDOs now, then the TPDO set of the next SYNC of the periodic task (False: the
        interface has no periodic send; the caller times the SYNC itself).

        The SYNC dates are the task's grid, ``start + n Ts``; a set is the answer to the last
        SYNC before it came. The RPDOs belong to the first SYNC after they went out: a set that
        answers an earlier one reports the torque held (late RPDO); a set more than one SYNC
        after the last one means the drive ran SYNCs whose answers we did not take (late SYNC
        for the trace: it ticked unrecorded).
        """
        ts = self.sample_time_s
        timing = self.timing
        done = self._rx_done
        send = self.send
        done.acquire(False)
        self._want = self._all
        for msg, _, _ in frames:
            send(msg)
        sent = time.perf_counter()
        if self._sync_task is None:
            self._raise_priority()
            try:
                self._sync_task = self._bus.send_periodic(self.sync, ts)
            except (NotImplementedError, can.CanError) as e:
                logger.info("no periodic SYNC on this interface (%s): timing it here", e)
                self.periodic_sync = False
                return False
            self._sync_start = None  # the grid's origin: from the first answer
            self._last_sync_n = -1
            self._lost_rows = 0
            belongs = 0
        elif self._sync_start is None:  # no answer yet since the task started: no grid yet
            belongs = 0
        else:
            belongs = int((sent - self._sync_start) // ts) + 1
        if not done.acquire(True, LOST_TPDO_CYCLES * ts):
            if self._lost_since is None:
                self._lost_since = sent
            if time.perf_counter() - self._lost_since >= timeout_s:
                raise NoTpdo()
            timing.lost_tpdos += 1
            self.lost = True
            self.rpdo_late = self.sync_late = False
            self.unseen = (0, 0)
            self._lost_rows += 1
            return True
        got = self._arrival(sent - (LOST_TPDO_CYCLES + 2) * ts)
        if self._sync_start is None:
            self._sync_start = got - ANSWER_DELAY_CYCLES * ts
        n = max(int((got - self._sync_start) // ts), self._last_sync_n + 1)
        # the origin follows the earliest answer seen (the first may have come late)
        self._sync_start = min(self._sync_start, got - (n + ANSWER_DELAY_CYCLES) * ts)
        self.stats["sync"] = n + 1
        timing.sync_dates_s.append(got)
        self.rpdo_late = n < belongs  # answers a SYNC before the one the RPDOs belong to
        # late: SYNCs answered unseen since the last set, or this set came so late in its cycle
        # that its SYNC was more than half a cycle late (the drive ran that cycle without it)
        phase = (got - self._sync_start) / ts - n
        self.sync_late = ((n > self._last_sync_n + 1 and self._last_sync_n >= 0)
                          or phase > ANSWER_DELAY_CYCLES + LATE_SYNC_FRACTION)
        timing.late_rpdos += self.rpdo_late
        timing.late_syncs += self.sync_late
        timing.overruns += max(0, n - self._last_sync_n - 1) if self._last_sync_n >= 0 else 0
        # the SYNCs between the last set taken and this one that no row has (a lost cycle's row
        # stands for one of them): rows for them keep the time axis whole
        unseen = max(0, n - self._last_sync_n - 1 - self._lost_rows) if self._last_sync_n >= 0 else 0
        new = min(unseen, max(0, n - belongs))  # those from the SYNC the RPDOs belonged to
        self.unseen = (unseen - new, new)
        self.unseen_samples = self._samples_of(range(n - unseen, n), ts) if unseen else []
        self._lost_rows = 0
        self._last_sync_n = n
        self.lost = self._lost_since is not None
        self._lost_since = None
        return True

    def _samples_of(self, syncs: range, ts: float) -> list[tuple[float, float] | None]:
        """The measurement of each SYNC in ``syncs`` from the sets that came (by their bus
        timestamps on the SYNC grid), None for one that did not come or has no usable stamp."""
        found: dict[int, tuple[float, float]] = {}
        now, start = time.perf_counter(), self._sync_start
        # a copy: the Notifier thread appends to the deque meanwhile (iterating it directly gave
        # "deque mutated during iteration" in the VM at 4 ms); copying it runs in C, under the GIL
        for stamp, velocity, position in tuple(self._sets):
            date = stamp - self._epoch_offset_s
            if now - 1.0 <= date <= now:
                m = int((date - start) // ts)
                if m in syncs and m not in found:
                    found[m] = (velocity * self._velocity_scale, position * self._position_scale)
        return [found.get(m) for m in syncs]

    def _arrival(self, earliest: float) -> float:
        """When the last TPDO set came (perf_counter s): the bus's timestamp of its last frame
        when it is one (python-can's virtual bus and SocketCAN stamp on the epoch clock) and
        falls between ``earliest`` and now, so that the Notifier's or this thread's late wake-up
        does not move it to a later SYNC; else (another clock: a hardware timestamp) now."""
        now = time.perf_counter()
        date = self._set_stamp - self._epoch_offset_s
        return date if earliest <= date <= now else now

    def _realtime_exchange(self, frames, timeout_s: float) -> None:
        """RPDOs now (the window after the last TPDOs), SYNC at its date, the TPDOs within
        :data:`LOST_TPDO_CYCLES` cycles (else the cycle is lost; :class:`NoTpdo` once none came
        for ``timeout_s``)."""
        ts = self.sample_time_s
        timing = self.timing
        done = self._rx_done
        send = self.send
        now = time.perf_counter()
        if self._next_sync is None:
            self._raise_priority()
            self._next_sync = now + ts
        date = self._next_sync
        for msg, _, _ in frames:
            send(msg)
        # we send this SYNC ourselves, after the RPDOs: the drive latches them whenever they went
        # out, and a late SYNC is what shows (a kernel-timed SYNC would make the RPDO late instead)
        rpdo_late = False
        delay = date - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        done.acquire(False)
        self._want = self._all
        sent = time.perf_counter()
        send(self.sync)
        self.stats["sync"] += 1
        timing.sync_dates_s.append(sent)
        sync_late = sent - date > LATE_SYNC_FRACTION * ts
        if sent - date > ts:
            timing.overruns += 1
            self._next_sync = sent + ts  # a new grid from here
        else:
            self._next_sync = date + ts
        timing.late_rpdos += rpdo_late
        timing.late_syncs += sync_late
        self.rpdo_late, self.sync_late = rpdo_late, sync_late
        if done.acquire(True, LOST_TPDO_CYCLES * ts):
            # the cycle after a lost one is flagged too: its set may hold the late frames
            self.lost = self._lost_since is not None
            self._lost_since = None
            return
        # a hole: go on with the last values unless the drive has been silent for the timeout
        if self._lost_since is None:
            self._lost_since = sent
        if time.perf_counter() - self._lost_since >= timeout_s:
            raise NoTpdo()
        timing.lost_tpdos += 1
        self.lost = True

    def missing(self) -> list[str]:
        """The TPDOs the last cycle still waits for."""
        return [c.name for k, c in enumerate(self.pd.tpdos) if self._want & (1 << k)]

    def cycle(self, mode: Mode, all_rpdos: bool, timeout_s: float) -> None:
        """One cycle and its check (the only one): :class:`CycleFailure` when it fails."""
        try:
            self.exchange(all_rpdos, timeout_s)
        except NoTpdo:
            raise CycleFailure("timeout", self.snapshot()) from None
        except BusError as e:
            raise CycleFailure("bus", self.snapshot(), e) from None
        watch = self.watch
        if (watch.alarm or (self.statusword & SW_OPERATION_ENABLED_MASK) != SW_OPERATION_ENABLED
                or self.mode_display != mode):
            raise CycleFailure("state", self.snapshot())
        if self.heartbeat_timeout_s and watch.age_s() > self.heartbeat_timeout_s:
            raise CycleFailure("heartbeat", self.snapshot())
        if self.pacing == "realtime":
            self.judged += 1
            self.flagged += self.lost or self.rpdo_late or self.sync_late
            if self.judged >= HOPELESS_AFTER_CYCLES and self.flagged > HOPELESS_SHARE * self.judged:
                raise CycleFailure("timing", self.snapshot())

    def snapshot(self) -> dict:
        return {"statusword": self.statusword, "mode_display": self.mode_display, "emcy": self.watch.emcy,
                "nmt_state": self.watch.state, "missing": self.missing(), "sync": self.stats["sync"],
                "heartbeat_age_s": self.watch.age_s(), "judged": self.judged, "flagged": self.flagged,
                "timing": self.timing.summary(self.pacing, self.sample_time_s)}


def cycle_error(failure: CycleFailure, node_id: int, stop_note: str, *, timeout_s: float,
                heartbeat_period_s: float | None, notifier_exception=None, read_error_code=None):
    """The tool's exception for a failed cycle (raised by the caller after the safe stop).

    Parameters
    ----------
    failure : CycleFailure
    node_id : int
    stop_note : str
        Whether the drive confirmed the safe stop, for the message.
    timeout_s : float
        The TPDO wait of the cycle, s.
    heartbeat_period_s : float or None
        0x1017, s.
    notifier_exception : BaseException or None
        Why canopen's Notifier stopped receiving, if it did.
    read_error_code : callable or None
        Reads 0x603F (the drive's error code) when no EMCY said it.
    """
    s = failure.snapshot
    if failure.kind == "bus":
        return failure.cause
    if failure.kind == "timeout":
        if notifier_exception is not None:
            err = BusError(f"CAN reception stopped: {notifier_exception}")
            err.__cause__ = notifier_exception
            return err
        return CommunicationTimeoutError(
            f"{' and '.join(s['missing']) or 'TPDO'} of node {node_id} missing {timeout_s * 1e3:g} ms "
            f"after SYNC {s['sync']}; {stop_note}")
    if failure.kind == "timing":
        p = s["timing"]["sync_period_ms"]
        period = f"; SYNC period p50 {p['p50']:.3g} ms, p99 {p['p99']:.3g} ms" if p["p50"] is not None else ""
        return IdentificationError(
            f"the bus timing does not keep the cycle of {s['timing']['sample_time_ms']:g} ms: {s['flagged']} of "
            f"the first {s['judged']} cycles late or lost{period} (the record would be refused): a slower "
            f"cycle or a less loaded master; {stop_note}")
    if failure.kind == "heartbeat":
        return DriveNotFoundError(
            f"heartbeat of node {node_id} lost (none for {s['heartbeat_age_s']:.2f} s, expected every "
            f"{heartbeat_period_s:g} s); {stop_note}")
    sw, emcy, hb_state = s["statusword"], s["emcy"], s["nmt_state"]
    try:
        state = cia402.decode_state(sw).value
    except cia402.UnknownStatusword:
        state = f"unknown (statusword 0x{sw:04X})"
    if emcy is not None or sw & cia402.SW_FAULT:
        code = emcy.code if emcy is not None else (read_error_code() if read_error_code else None)
        what = describe_emcy(emcy) if emcy is not None else _code_text(code)
        return DriveFaultError(f"drive fault: {what}; state {state}; {stop_note}", emcy_code=code)
    if hb_state is not None and hb_state != NMT_OPERATIONAL:
        return DriveFaultError(f"the drive left NMT OPERATIONAL (heartbeat says "
                               f"{nmt_state_name(hb_state)}); {stop_note}")
    if (sw & SW_OPERATION_ENABLED_MASK) != SW_OPERATION_ENABLED:
        return DriveFaultError(f"the drive left OPERATION ENABLED (now {state}); {stop_note}")
    return DriveFaultError(f"the drive left the commanded mode (mode display {s['mode_display']}); {stop_note}")


def _code_text(code: int | None) -> str:
    return "statusword fault bit set" + (f" (error code 0x{code:04X})" if code is not None else "")
