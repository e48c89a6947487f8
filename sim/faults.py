"""Fault injection at the frame level: a python-can bus that wraps a real one and misbehaves.

:class:`FaultyBus` is a :class:`can.BusABC` around another bus (by default a new ``virtual``
bus on ``channel``). It can be handed to anything that takes a python-can bus, the simulated
drive (``SimulatedDrive(bus=...)``, *drive side*) or the commissioning tool's session
(``DriveSession(bus, ...)``, *master side*), and it then:

- loses, delays, duplicates or corrupts frames at set rates (:class:`FaultRates`), with a
  seeded random generator per direction, so a run is reproducible frame for frame;
- goes silent for a node's frames (its TPDOs, SDO answers, EMCY and heartbeat: the drive
  "dies") from a given time or frame count (:class:`Trigger`);
- closes under its user (every later ``send``/``recv`` raises :class:`can.CanOperationError`);
- plays a misbehaving drive at the protocol level, without any option of the drive itself:
  answers an SDO download of given objects with an abort frame (``sdo_aborts``, e.g. the
  store command 0x1010 failing), corrupts the answer to an SDO upload of given objects
  (``corrupt_uploads``: a read-back mismatch), refuses CiA 402 transitions by rewriting the
  controlword on its way to the drive (``refuse_transitions``), and makes the drive trip at a
  given moment by sending it, as a second master would, an SDO write of 0x6080 (max speed)
  = 0 (``fault_drive``: the drive's own over-speed trip, a real EMCY and FAULT state).

Which frames belong to whom follows the CANopen predefined connection set: a frame whose
COB-ID has function code EMCY, TPDO1-4, SDO server-to-client or heartbeat comes *from* node
``cob_id & 0x7F``; SDO client-to-server (0x600 + n) and RPDO1-4 go *to* it.

Delays use wall-clock time (a frame is held ``delay_s``, then sent or delivered); everything
else is decided per frame, so tests can assert on counts (:attr:`FaultyBus.stats`) rather than
on timing.
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import can

# --- CANopen frame classification -------------------------------------------------------
SYNC_ID = 0x080
NMT_ID = 0x000
_FROM_NODE_FUNCTIONS = {0x1, 0x3, 0x5, 0x7, 0x9, 0xB, 0xE}  # EMCY, TPDO1-4, SDO tx, heartbeat
SDO_RESPONSE_BASE = 0x580
SDO_REQUEST_BASE = 0x600
RPDO1_BASE = 0x200

#: CiA 402 commands a test may refuse, with the controlword bit whose clearing turns the
#: command into the one that keeps the drive where it is.
REFUSABLE = {
    "shutdown": 0x02,  # 0x06 -> 0x04 (disable voltage: stays SWITCH ON DISABLED)
    "switch_on": 0x01,  # 0x07 -> 0x06 (shutdown: stays READY TO SWITCH ON)
    "enable_operation": 0x08,  # 0x0F -> 0x07 (switch on: stays SWITCHED ON)
}

#: SDO abort codes used by the campaign (CiA 301).
ABORT_HARDWARE = 0x06060000  # access failed due to a hardware error
ABORT_CANNOT_STORE = 0x08000020  # data cannot be transferred or stored
ABORT_VALUE_RANGE = 0x06090030  # value range of parameter exceeded


def frame_node(cob_id: int) -> int | None:
    """Node id a frame comes from (EMCY, TPDO, SDO answer, heartbeat), else None."""
    if cob_id == SYNC_ID or cob_id > 0x7FF:
        return None
    node = cob_id & 0x7F
    if node and (cob_id >> 7) in _FROM_NODE_FUNCTIONS:
        return node
    return None


def _command_of(controlword: int) -> str | None:
    if controlword & 0x80:
        return None  # fault reset
    if controlword & 0x87 == 0x06:
        return "shutdown"
    if controlword & 0x8F == 0x07:
        return "switch_on"
    if controlword & 0x8F == 0x0F:
        return "enable_operation"
    return None


# --- configuration ----------------------------------------------------------------------
@dataclass(frozen=True)
class FaultRates:
    """Probabilities (0..1) that one frame is lost, delayed, duplicated or corrupted.

    Parameters
    ----------
    loss, delay, duplicate, corrupt : float
        Per-frame probabilities, drawn independently (a lost frame is neither of the others).
    delay_s : float
        How long a delayed frame is held, s.
    ids : iterable of int or None
        Only frames with these arbitration ids are subject to the rates; None means all.
    """

    loss: float = 0.0
    delay: float = 0.0
    duplicate: float = 0.0
    corrupt: float = 0.0
    delay_s: float = 0.005
    ids: frozenset[int] | None = None

    def __post_init__(self) -> None:
        for name in ("loss", "delay", "duplicate", "corrupt"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"fault rate {name} must be in [0, 1], got {value!r}")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError(f"delay_s must be a non-negative number of seconds, got {self.delay_s!r}")
        if self.ids is not None and not isinstance(self.ids, frozenset):
            object.__setattr__(self, "ids", frozenset(self.ids))

    @property
    def active(self) -> bool:
        return bool(self.loss or self.delay or self.duplicate or self.corrupt)

    def applies(self, cob_id: int) -> bool:
        return self.ids is None or cob_id in self.ids


@dataclass
class Trigger:
    """A moment in a run: after ``after_s`` seconds or ``after_frames`` frames, whichever first.

    Frames are counted in both directions through the wrapper, only those with arbitration id
    ``frame_id`` when it is given (``frame_id=SYNC_ID`` counts cycles: a deterministic clock
    of the experiment). Time counts from the wrapper's creation or from :meth:`FaultyBus.arm`.
    A trigger with neither condition never fires; ``Trigger(after_frames=0)`` fires at once.
    """

    after_s: float | None = None
    after_frames: int | None = None
    frame_id: int | None = None
    _count: int = field(default=0, init=False, repr=False)
    _fired: bool = field(default=False, init=False, repr=False)

    def observe(self, cob_id: int, elapsed_s: float) -> bool:
        """Count one frame; return True once the trigger has fired (and from then on)."""
        if self._fired:
            return True
        if self.frame_id is None or cob_id == self.frame_id:
            self._count += 1
        if self.after_frames is not None and self._count >= self.after_frames or self.after_s is not None and elapsed_s >= self.after_s:
            self._fired = True
        return self._fired

    @property
    def fired(self) -> bool:
        return self._fired

    @property
    def count(self) -> int:
        return self._count


def _as_trigger(value) -> Trigger | None:
    if value is None or isinstance(value, Trigger):
        return value
    if isinstance(value, Mapping):
        return Trigger(**value)
    raise TypeError(f"expected a Trigger or a mapping of its fields, got {value!r}")


# --- the bus ----------------------------------------------------------------------------
class FaultyBus(can.BusABC):
    """A python-can bus wrapping ``bus`` (or a new one) that injects faults.

    Parameters
    ----------
    channel : str, optional
        Channel of the wrapped bus when ``bus`` is not given.
    bus : can.BusABC, optional
        An open bus to wrap; the wrapper owns it (``shutdown`` shuts it down).
    interface : str
        Interface of the wrapped bus when ``bus`` is not given (default ``"virtual"``).
    rates : FaultRates, optional
        Random faults; also settable as flat keywords ``loss``, ``delay``, ``duplicate``,
        ``corrupt``, ``delay_s``, ``ids`` (handy in a ``CAN_CONFIG`` JSON).
    directions : {"both", "tx", "rx"}
        Where the random faults apply: frames this bus sends, receives, or both.
    seed : int
        Seed of the per-direction random generators.
    silent_node : int, optional
        Node whose frames are dropped (both directions) once ``silent_at`` has fired.
    silent_at : Trigger or mapping, optional
    silent_ids : iterable of int, optional
        Only these frames of the silent node go missing (e.g. ``{0x701}``: its heartbeat
        alone is lost while its process data still flow); default every frame from it.
    close_at : Trigger or mapping, optional
        When the wrapper closes itself under its user.
    sdo_aborts : mapping {(index, subindex) or index: abort code or (abort code, occurrences)}
        SDO downloads (writes) of these objects are answered with an abort frame and never
        reach the drive: every write, or only the given writes of each object (1 = its first
        write through this bus).
    corrupt_uploads : iterable of (index, subindex), or mapping {(index, subindex): occurrences}
        The answer to an SDO upload (read) of these objects has one bit flipped: for a REAL64
        the exponent's lowest bit (the value read is doubled or halved), for an expedited
        value the lowest bit. With a mapping, only the given reads of each object (1 = its
        first read through this bus) are corrupted; with an iterable, every read.
    refuse_transitions : iterable of str
        CiA 402 commands (keys of :data:`REFUSABLE`) the "drive" ignores: the controlword,
        in RPDO1 or an SDO write of 0x6040, is rewritten on its way so the drive stays put.
    fault_drive : (Trigger or mapping, node_id), optional
        At the trigger, send node ``node_id`` an SDO write 0x6080 = 0 rpm (as a second
        master would) so it trips over-speed on its own: EMCY 0x8400 and FAULT. Its SDO answer
        is swallowed. On the drive side the request reaches the drive directly; on the master
        side it goes out on the bus.
    """

    def __init__(
        self,
        channel: str | None = None,
        *,
        bus: can.BusABC | None = None,
        interface: str = "virtual",
        rates: FaultRates | None = None,
        directions: str = "both",
        seed: int = 0,
        silent_node: int | None = None,
        silent_at: Trigger | Mapping | None = None,
        silent_ids: Iterable[int] | None = None,
        close_at: Trigger | Mapping | None = None,
        sdo_aborts: Mapping | None = None,
        corrupt_uploads: Iterable | None = None,
        refuse_transitions: Iterable[str] = (),
        fault_drive: tuple | None = None,
        can_filters=None,
        loss: float = 0.0,
        delay: float = 0.0,
        duplicate: float = 0.0,
        corrupt: float = 0.0,
        delay_s: float = 0.005,
        ids: Iterable[int] | None = None,
        **kwargs,
    ):
        if directions not in ("both", "tx", "rx"):
            raise ValueError(f"directions must be 'both', 'tx' or 'rx', got {directions!r}")
        if rates is None:
            rates = FaultRates(loss=loss, delay=delay, duplicate=duplicate, corrupt=corrupt,
                               delay_s=delay_s, ids=None if ids is None else frozenset(ids))
        self.rates = rates
        self.directions = directions
        self.silent_node = silent_node
        self.silent_at = _as_trigger(silent_at)
        if silent_node is not None and self.silent_at is None:
            self.silent_at = Trigger(after_frames=0)
        self.silent_ids = None if silent_ids is None else frozenset(silent_ids)
        self.close_at = _as_trigger(close_at)
        self.sdo_aborts = {}
        for key, code in dict(sdo_aborts or {}).items():
            if isinstance(key, str):  # from JSON: "0x1010:1" or "0x1010"
                parts = key.split(":")
                key = (int(parts[0], 0), int(parts[1], 0)) if len(parts) > 1 else int(parts[0], 0)
            if isinstance(code, (list, tuple)):
                code, occurrences = int(code[0]), frozenset(code[1])
            else:
                code, occurrences = int(code), None
            self.sdo_aborts[tuple(key) if isinstance(key, (list, tuple)) else int(key)] = (code, occurrences)
        self._download_count: Counter = Counter()
        if isinstance(corrupt_uploads, Mapping):
            self.corrupt_uploads = {tuple(k): frozenset(v) for k, v in corrupt_uploads.items()}
        else:
            self.corrupt_uploads = {tuple(k): None for k in (corrupt_uploads or ())}
        self._upload_count: Counter[tuple[int, int]] = Counter()
        unknown = set(refuse_transitions) - set(REFUSABLE)
        if unknown:
            raise ValueError(f"cannot refuse {sorted(unknown)}; known: {sorted(REFUSABLE)}")
        self.refuse_transitions = frozenset(refuse_transitions)
        self._fault_drive = None
        if fault_drive is not None:
            trig, node = fault_drive
            self._fault_drive = (_as_trigger(trig), int(node))
        self._fault_drive_done = False

        self.stats: Counter[str] = Counter()
        self._rng = {"tx": random.Random(f"{seed}-tx"), "rx": random.Random(f"{seed}-rx")}
        self._lock = threading.RLock()
        self._ready: deque[can.Message] = deque()  # frames to deliver to our user at once
        self._rx_held: list = []  # heap of (due, seq, msg) to deliver later
        self._tx_held: list = []  # heap of (due, seq, msg) to send later
        self._seq = itertools.count()
        self._tx_cond = threading.Condition(self._lock)
        self._tx_thread: threading.Thread | None = None
        self._upload_target: dict[int, tuple[int, int] | None] = {}  # node -> object read
        self._swallow_response: Counter[int] = Counter()  # node -> SDO answers to drop
        self._closed_reason: str | None = None
        self._t0 = time.monotonic()

        self._owns_inner = True
        self._inner = bus if bus is not None else can.Bus(interface=interface, channel=channel, **kwargs)
        self.channel_info = f"FaultyBus({self._inner.channel_info})"
        super().__init__(channel=channel, can_filters=can_filters)

    # --- control from tests --------------------------------------------------------
    def arm(self) -> None:
        """Restart the clock of the time triggers."""
        self._t0 = time.monotonic()

    def close_under(self, reason: str = "closed under its user (fault injection)") -> None:
        """Close the wrapped bus: every later send or receive raises CanOperationError."""
        with self._lock:
            if self._closed_reason is None:
                self._closed_reason = reason
                self.stats["closed"] += 1
                self._tx_held.clear()
                self._tx_cond.notify_all()
        self._inner.shutdown()

    def heal(self) -> None:
        """Stop every fault (rates, silence, protocol tricks) so a checker can talk to the drive."""
        with self._lock:
            self.rates = FaultRates()
            self.silent_node = None
            self.sdo_aborts = {}
            self.corrupt_uploads = {}
            self.refuse_transitions = frozenset()
            self._fault_drive = None

    @property
    def closed(self) -> bool:
        return self._closed_reason is not None

    # --- BusABC ------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_open()
        out = self._process(msg, "tx")
        for frame, delay_s in out:
            if delay_s:
                self._hold_tx(frame, delay_s)
            else:
                self._inner_send(frame, timeout)

    def _recv_internal(self, timeout: float | None):
        slice_s = 0.05 if timeout is None else min(timeout, 0.05)
        msg = self._pop_rx()
        if msg is not None:
            return msg, False
        self._check_open()
        with self._lock:
            if self._rx_held:
                slice_s = max(0.0, min(slice_s, self._rx_held[0][0] - time.monotonic()))
        try:
            raw = self._inner.recv(timeout=slice_s)
        except can.CanError:
            self._check_open()
            raise
        if raw is not None:
            for frame, delay_s in self._process(raw, "rx"):
                if delay_s:
                    with self._lock:
                        heapq.heappush(self._rx_held, (time.monotonic() + delay_s, next(self._seq), frame))
                else:
                    with self._lock:
                        self._ready.append(frame)
        return self._pop_rx(), False

    def shutdown(self) -> None:
        with self._lock:
            if self._closed_reason is None:
                self._closed_reason = "shut down"
            self._tx_held.clear()
            self._tx_cond.notify_all()
        super().shutdown()
        if self._owns_inner:
            self._inner.shutdown()
        thread = self._tx_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=1.0)

    @property
    def state(self):
        return self._inner.state

    # --- internals ---------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed_reason is not None:
            raise can.CanOperationError(f"bus {self._inner.channel_info}: {self._closed_reason}")

    def _inner_send(self, frame: can.Message, timeout: float | None) -> None:
        try:
            self._inner.send(frame, timeout)
        except can.CanError:
            self._check_open()
            raise

    def _pop_rx(self) -> can.Message | None:
        with self._lock:
            if self._rx_held and self._rx_held[0][0] <= time.monotonic():
                self._ready.append(heapq.heappop(self._rx_held)[2])
            if self._ready:
                return self._ready.popleft()
        return None

    def _hold_tx(self, frame: can.Message, delay_s: float) -> None:
        with self._lock:
            heapq.heappush(self._tx_held, (time.monotonic() + delay_s, next(self._seq), frame))
            if self._tx_thread is None:
                self._tx_thread = threading.Thread(target=self._tx_worker, name="FaultyBus-tx",
                                                   daemon=True)
                self._tx_thread.start()
            self._tx_cond.notify_all()

    def _tx_worker(self) -> None:
        with self._lock:
            while self._closed_reason is None:
                if not self._tx_held:
                    self._tx_cond.wait()
                    continue
                wait = self._tx_held[0][0] - time.monotonic()
                if wait > 0:
                    self._tx_cond.wait(wait)
                    continue
                frame = heapq.heappop(self._tx_held)[2]
                try:
                    self._inner.send(frame)
                except can.CanError:
                    return

    def _process(self, msg: can.Message, direction: str) -> list[tuple[can.Message, float]]:
        """Apply every fault to one frame; return the frames to pass on with their delays."""
        cob_id = msg.arbitration_id
        with self._lock:
            elapsed = time.monotonic() - self._t0
            self.stats[f"{direction}_frames"] += 1
            if self.close_at is not None and self.close_at.observe(cob_id, elapsed):
                closing = True
            else:
                closing = False
            if self._fault_drive is not None and not self._fault_drive_done:
                trig, node = self._fault_drive
                if trig.observe(cob_id, elapsed):
                    self._fault_drive_done = True
                    self._inject_drive_fault(node)
            silenced = (self.silent_node is not None and self.silent_at is not None
                        and self.silent_at.observe(cob_id, elapsed))
        if closing:
            self.close_under("closed under its user (fault injection)")
            self._check_open()

        msg = self._protocol(msg, direction)
        if msg is None:
            return []
        if silenced and frame_node(cob_id) == self.silent_node and (
                self.silent_ids is None or cob_id in self.silent_ids):
            self.stats["silenced"] += 1
            return []

        rates = self.rates
        if not rates.active or self.directions not in ("both", direction) or not rates.applies(cob_id):
            return [(msg, 0.0)]
        with self._lock:
            rng = self._rng[direction]
            # Always four draws per frame, so one outcome does not shift the others' sequence.
            u_loss, u_dup, u_delay, u_corrupt = (rng.random() for _ in range(4))
            bit = rng.randrange(1 << 16)
        if u_loss < rates.loss:
            self.stats[f"{direction}_lost"] += 1
            return []
        if u_corrupt < rates.corrupt and msg.dlc:
            msg = _copy(msg)
            pos = bit % (8 * msg.dlc)
            msg.data[pos // 8] ^= 1 << (pos % 8)
            self.stats[f"{direction}_corrupted"] += 1
        delay_s = 0.0
        if u_delay < rates.delay:
            delay_s = rates.delay_s
            self.stats[f"{direction}_delayed"] += 1
        out = [(msg, delay_s)]
        if u_dup < rates.duplicate:
            out.append((_copy(msg), delay_s))
            self.stats[f"{direction}_duplicated"] += 1
        return out

    def _protocol(self, msg: can.Message, direction: str) -> can.Message | None:
        """The misbehaving drive: SDO aborts, corrupted uploads, refused transitions."""
        cob_id = msg.arbitration_id
        if SDO_REQUEST_BASE < cob_id < SDO_REQUEST_BASE + 0x80 and msg.dlc == 8:
            node = cob_id - SDO_REQUEST_BASE
            ccs = msg.data[0] >> 5
            index, sub = struct.unpack_from("<HB", msg.data, 1)
            if ccs == 1:  # initiate download (a write)
                key = (index, sub) if (index, sub) in self.sdo_aborts else index
                rule = self.sdo_aborts.get(key)
                with self._lock:
                    self._download_count[(index, sub)] += 1
                    nth = self._download_count[(index, sub)]
                if rule is not None and (rule[1] is None or nth in rule[1]):
                    code = rule[0]
                    self.stats["sdo_aborted"] += 1
                    self._answer(node, bytes([0x80]) + struct.pack("<HBI", index, sub, code), direction)
                    return None
                if index == 0x6040 and sub == 0 and self.refuse_transitions and msg.data[0] & 0x02:
                    cw = struct.unpack_from("<H", msg.data, 4)[0]
                    new = self._refuse(cw)
                    if new != cw:
                        msg = _copy(msg)
                        struct.pack_into("<H", msg.data, 4, new)
            elif ccs == 2:  # initiate upload (a read)
                with self._lock:
                    key = (index, sub)
                    self._upload_count[key] += 1
                    hit = key in self.corrupt_uploads and (
                        self.corrupt_uploads[key] is None
                        or self._upload_count[key] in self.corrupt_uploads[key])
                    self._upload_target[node] = key if hit else None
            return msg
        if SDO_RESPONSE_BASE < cob_id < SDO_RESPONSE_BASE + 0x80 and msg.dlc == 8:
            node = cob_id - SDO_RESPONSE_BASE
            with self._lock:
                if self._swallow_response[node]:
                    self._swallow_response[node] -= 1
                    self.stats["sdo_swallowed"] += 1
                    return None
                target = self._upload_target.get(node)
            if target is None:
                return msg
            scs = msg.data[0] >> 5
            if scs == 2 and msg.data[0] & 0x02:  # expedited upload answer: value in bytes 4..7
                msg = _copy(msg)
                msg.data[4] ^= 0x01
            elif scs == 0:  # first segment: bytes 1..7 carry the value's bytes 0..6
                msg = _copy(msg)
                msg.data[7] ^= 0x10  # REAL64 byte 6, bit 4: lowest exponent bit
            else:
                return msg
            with self._lock:
                self._upload_target[node] = None
            self.stats["upload_corrupted"] += 1
            return msg
        if RPDO1_BASE < cob_id < RPDO1_BASE + 0x80 and msg.dlc >= 2 and self.refuse_transitions:
            cw = struct.unpack_from("<H", msg.data, 0)[0]
            new = self._refuse(cw)
            if new != cw:
                msg = _copy(msg)
                struct.pack_into("<H", msg.data, 0, new)
        return msg

    def _refuse(self, controlword: int) -> int:
        command = _command_of(controlword)
        if command in self.refuse_transitions:
            self.stats[f"refused_{command}"] += 1
            return controlword & ~REFUSABLE[command]
        return controlword

    def _answer(self, node: int, data: bytes, request_direction: str) -> None:
        """Answer an SDO request in place of the drive."""
        frame = can.Message(arbitration_id=SDO_RESPONSE_BASE + node, data=data, is_extended_id=False)
        if request_direction == "tx":  # our user is the client: deliver the answer to it
            with self._lock:
                self._ready.append(frame)
        else:  # our user is the drive: the client is on the bus
            self._inner_send(frame, None)

    def _inject_drive_fault(self, node: int) -> None:
        request = can.Message(arbitration_id=SDO_REQUEST_BASE + node, is_extended_id=False,
                              data=bytes([0x23]) + struct.pack("<HBI", 0x6080, 0, 0))
        self._swallow_response[node] += 1
        self.stats["drive_fault_injected"] += 1
        self._ready.append(request)  # drive side: reaches the drive through its own receive
        try:  # master side: reaches the drive over the bus
            self._inner.send(request)
        except can.CanError:
            pass


def _copy(msg: can.Message) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame, channel=msg.channel, dlc=msg.dlc,
        data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=msg.is_rx,
        bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
    )


def register_interface(name: str = "faulty") -> None:
    """Make ``can.Bus(interface=name, channel=..., **fault options)`` open a :class:`FaultyBus`.

    For running a tool that opens its own bus (``commission --interface faulty``) with faults:
    the options can come from ``CAN_CONFIG`` as JSON. Modifies python-can's interface tables
    in this process only.
    """
    import can.interfaces
    import can.util

    can.interfaces.BACKENDS[name] = (__name__, "FaultyBus")
    valid = frozenset(can.interfaces.BACKENDS)
    can.interfaces.VALID_INTERFACES = valid
    can.util.VALID_INTERFACES = valid
