"""The drive's process data on the bus, a part of :class:`sim.drive.SimulatedDrive`: the RPDOs
it listens to (those valid in its PDO engine now), taken at the next SYNC or, when event-driven,
on arrival; on SYNC one cycle, then the TPDOs due (:mod:`sim.pdo`). Only in NMT OPERATIONAL.
On its own clock (``clock="realtime"``, :mod:`sim.clock`) the SYNC, by the bus's date of it, only
latches the RPDOs and asks for the TPDOs; the SYNC's cycle applies them, runs the physics and sends
the TPDOs, dated by the drive's timer (:class:`DatedVirtualBus` on the virtual bus).

In lockstep on the virtual bus the drive takes each frame in the thread that sent it
(:class:`SenderThreadDelivery`): the drive's answer to a SYNC is in the master's queue when the
master's ``send`` returns, as if the drive answered at once.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time

import can
import can.interfaces.virtual
from can.interfaces.virtual import VirtualBus

from .pdo import EVENT_TYPES, PdoLengthError

logger = logging.getLogger(__name__)

EMCY_PDO_LENGTH = 0x8210
ERROR_REGISTER_COMMUNICATION = 0x10


class SenderThreadDelivery:
    """The receive queue of the drive's virtual bus, replaced: a frame another bus of the channel
    puts here is handed to the drive's listeners (canopen's, as its Notifier would) at once, in
    the sending thread, instead of waiting for the drive's Notifier thread to wake up.

    In lockstep the drive's time only moves on SYNC, so nothing is lost by answering at once;
    what is saved is a thread hand-over per frame (a wake-up of the drive's thread, then of the
    master's: on a loaded machine each costs up to a scheduler time slice), and the queue's
    locking. Frames are delivered one at a time, in the order they came: one put while another
    thread delivers (or by a listener, from inside a delivery) waits in a FIFO and is delivered
    by the thread delivering, before it returns; so no sender blocks on another, and a
    listener's frame that comes back to this drive does not re-enter it. A listener's exception
    is logged, as python-can's Notifier would; the sender does not see it.

    The drive's Notifier thread still reads this "queue" (canopen starts it); :meth:`get` only
    waits until the bus closes, with the Notifier's timeout.
    """

    def __init__(self, listeners) -> None:
        self._listeners = listeners
        self._waiting: collections.deque = collections.deque()
        self._delivering = threading.Lock()
        self._closed = threading.Event()

    def put(self, msg: can.Message, block: bool = True, timeout: float | None = None) -> None:
        waiting = self._waiting
        waiting.append(msg)
        while waiting:
            if not self._delivering.acquire(False):
                return  # the thread delivering takes it (it looks again after releasing)
            try:
                while waiting:
                    frame = waiting.popleft()
                    for listener in self._listeners:
                        try:
                            listener(frame)
                        except Exception:  # the sender's send must not fail for the drive's bug
                            logger.exception("simulated drive: a listener failed on 0x%X", frame.arbitration_id)
            finally:
                self._delivering.release()

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        """Nothing ever waits here: wait ``timeout`` (or until closed), then ``queue.Empty``."""
        if block:
            self._closed.wait(timeout)
        raise queue.Empty

    def close(self) -> None:
        self._closed.set()


class DatedVirtualBus(VirtualBus):
    """python-can's virtual bus, as the simulated drive's own: a frame sent with a timestamp
    keeps it (the drive on its own clock dates its TPDOs by its timer, when a real drive would
    have sent them, not by when this process got round to sending them; frames without one are
    stamped now, as on :class:`~can.interfaces.virtual.VirtualBus`), and each receiver gets a new
    :class:`can.Message` of the frame's fields rather than a ``deepcopy`` (16 us a frame, most of
    the drive's cost of a cycle in lockstep)."""

    def __init__(self, channel=None, **kwargs):
        kwargs["preserve_timestamps"] = True
        super().__init__(channel=channel, **kwargs)

    def deliver_in_sender(self, listeners) -> None:
        """From now on the frames the other buses send are handed to ``listeners`` in the
        sending thread (:class:`SenderThreadDelivery`); those that came before are delivered
        first, in order."""
        delivery = SenderThreadDelivery(listeners)
        with can.interfaces.virtual.channels_lock:
            old, self.queue = self.queue, delivery
            self.channel[self.channel.index(old)] = delivery
        while True:
            try:
                delivery.put(old.get_nowait())
            except queue.Empty:
                break

    def shutdown(self) -> None:
        closing = self.queue
        super().shutdown()
        if isinstance(closing, SenderThreadDelivery):
            closing.close()

    def send_frame(self, cob_id: int, data: bytes, timestamp: float = 0.0) -> None:
        """A standard data frame of ``data`` at ``cob_id`` (``timestamp``: its date, epoch s;
        0: now) to every other bus of the channel."""
        self._check_if_open()
        timestamp = timestamp or time.time()
        data = bytes(data)
        own, echo = self.queue, self.receive_own_messages
        for bus_queue in self.channel:
            if bus_queue is not own or echo:
                bus_queue.put(can.Message(timestamp=timestamp, arbitration_id=cob_id, is_extended_id=False,
                                          channel=self.channel_id, data=data, is_rx=bus_queue is not own,
                                          check=False))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp or time.time()
        data = bytes(msg.data)
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            frame = can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id,
                                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                                is_error_frame=msg.is_error_frame, channel=self.channel_id, dlc=msg.dlc,
                                data=data, is_fd=msg.is_fd, is_rx=bus_queue is not self.queue,
                                bitrate_switch=msg.bitrate_switch,
                                error_state_indicator=msg.error_state_indicator, check=False)
            try:
                bus_queue.put(frame, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


class ProcessDataExchange:
    """Mixed into the drive; uses its ``pdo`` (PdoEngine), ``network``, ``node``, ``_lock``,
    ``_values``, ``_pending``, ``_modes``, ``_tuning_keys`` and its cycle and state methods."""

    def _subscribe_rpdos(self) -> None:
        """Listen to the COB-IDs of the valid RPDOs (they change when a master remaps)."""
        if not hasattr(self, "network"):
            return
        ids = set(self.pdo.rpdos())
        for cob_id in self._rpdo_ids - ids:
            self.network.unsubscribe(cob_id, self._on_rpdo)
        for cob_id in ids - self._rpdo_ids:
            self.network.subscribe(cob_id, self._on_rpdo)
        self._rpdo_ids = ids

    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self.nmt_state != "OPERATIONAL":
            return
        with self._lock:
            try:
                received = self.pdo.decode_rpdo(can_id, data)
            except PdoLengthError:
                # CiA 301: "PDO not processed due to length error", error register bit 4
                self.node.emcy.send(EMCY_PDO_LENGTH, ERROR_REGISTER_COMMUNICATION)
                return
            if received is None:
                return
            pdo, values = received
            if pdo.transmission_type in EVENT_TYPES:
                self._apply_process_data(values)  # event-driven: takes effect on arrival
            else:
                self._pending.update(values)  # synchronous: at the next SYNC

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self.clock is not None:
            self.clock.sync(self._frame_date(timestamp), self._latch_at_sync)
            return
        with self._lock:
            operational = self.nmt_state == "OPERATIONAL"
            if operational:
                pending, self._pending = self._pending, {}
                self._apply_process_data(pending)
            self.cycle()
            self._syncs += 1
            frames = self.pdo.tpdo_frames(self._syncs) if operational else []
        if frames:
            self._send_tpdos(frames, 0.0)

    def _send_tpdos(self, frames, stamp: float) -> None:
        """The TPDOs on the drive's bus (``stamp``: their date on the epoch clock, 0: now)."""
        network = self.network
        bus = network.bus
        # ours: no Message made twice (a wrapper around it, a test's fault layer, gets send)
        send_frame = bus.send_frame if isinstance(bus, DatedVirtualBus) else None
        with network.send_lock:
            for cob_id, payload in frames:
                if send_frame is not None:
                    send_frame(cob_id, payload, stamp)
                else:
                    bus.send(can.Message(arbitration_id=cob_id, data=payload, is_extended_id=False,
                                         timestamp=stamp, check=False))

    def _frame_date(self, timestamp: float) -> float:
        """A received frame's date on this process's perf_counter: the bus's timestamp (the
        epoch clock, python-can's virtual bus and SocketCAN) when it is one, else now."""
        now = time.perf_counter()
        date = timestamp - self._epoch_offset_s
        return date if now - 1.0 < date <= now else now

    def _latch_at_sync(self) -> None:
        """Own clock, at a SYNC (:meth:`sim.clock.DriveClock.sync`): the synchronous RPDOs
        received so far become the next cycle's, which sends the TPDOs."""
        with self._lock:
            if self.nmt_state == "OPERATIONAL":
                self._latched.update(self._pending)
                self._pending = {}
                self._syncs += 1
                self._tpdo_due = self._syncs
            self._last_cycle = time.monotonic()  # the watchdog counts SYNCs, not cycles

    def _tick(self, sync: bool, date: float) -> None:
        """Own clock: one cycle; a SYNC's applies the latched RPDOs and sends the TPDOs it asked
        for, dated ``date`` (perf_counter s: when the drive's timer ran it)."""
        with self._lock:
            if self._closed:
                return
            operational = self.nmt_state == "OPERATIONAL"
            if sync and operational and self._latched:
                latched, self._latched = self._latched, {}
                self._apply_process_data(latched)
            self.cycle()
            due = None
            if sync:
                due, self._tpdo_due = self._tpdo_due, None
            frames = self.pdo.tpdo_frames(due) if operational and due is not None else []
        if frames:
            self._send_tpdos(frames, date + self._epoch_offset_s)

    def _apply_process_data(self, values: dict) -> None:
        values = dict(values)
        controlword = values.pop((0x6040, 0), None)
        mode = values.get((0x6060, 0))
        if mode is not None and mode not in self._modes:
            values.pop((0x6060, 0))  # an unsupported mode by PDO is ignored, like by SDO
        self._values.update(values)
        if (0x6060, 0) in values:
            self._apply_mode()
        if self._tuning_keys & values.keys():
            self._sync_loop_parameters()
        if controlword is not None:
            self._values[(0x6040, 0)] = controlword
            self._apply_controlword(controlword)

