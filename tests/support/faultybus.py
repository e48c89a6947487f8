"""A python-can bus that wraps a real one and misbehaves at the link layer, for the fault tests.

:class:`FaultyBus` is a :class:`can.BusABC` around another bus (by default a new ``virtual``
bus on ``channel``). It knows frames only by their arbitration id; it can be handed to anything
that takes a python-can bus (the simulated drive, *drive side*, or the tool's ``DriveSession``,
*master side*), and it then:

- loses, delays, duplicates or corrupts frames at set rates (:class:`FaultRates`, optionally
  only frames of given ids), with a seeded random generator per direction, so a run is
  reproducible frame for frame;
- goes silent for given frame ids from a moment on (``silent_ids``, ``silent_at``; the ids of
  one CANopen node are :func:`tests.support.canopen_faults.frames_from_node`);
- closes under its user at a moment (``close_at``; every later ``send``/``recv`` raises
  :class:`can.CanOperationError`).

Moments are :class:`Trigger`: after a time, or after a count of frames of one id (the SYNC
id counts cycles: a deterministic clock of the experiment).

Protocol-level misbehaviour (an SDO abort, a corrupted read-back, a refused CiA 402
transition, a drive trip) is not this class's: it comes from *hooks*
(:mod:`tests.support.canopen_faults`), small objects called with every frame that may
rewrite it, drop it, or answer it through :meth:`FaultyBus.deliver` / :meth:`FaultyBus.transmit`.

Delays use wall-clock time (a frame is held ``delay_s``, then sent or delivered); everything
else is decided per frame, so tests can assert on counts (:attr:`FaultyBus.stats`) rather than
on timing. :func:`register_interface` makes ``can.Bus(interface="faulty", ...)`` open one
(``commission --interface faulty``, options as JSON in ``CAN_CONFIG``).
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
import threading
import time
from collections import Counter, deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import can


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

    Frames are counted in both directions through the bus, only those with arbitration id
    ``frame_id`` when it is given. Time counts from the bus's creation or from
    :meth:`FaultyBus.arm`. A trigger with neither condition never fires;
    ``Trigger(after_frames=0)`` fires at once.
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
        if (self.after_frames is not None and self._count >= self.after_frames
                or self.after_s is not None and elapsed_s >= self.after_s):
            self._fired = True
        return self._fired

    @property
    def fired(self) -> bool:
        return self._fired

    @property
    def count(self) -> int:
        return self._count


def as_trigger(value: Trigger | Mapping | None) -> Trigger | None:
    """A :class:`Trigger` from itself or from a mapping of its fields (JSON), or None."""
    if value is None or isinstance(value, Trigger):
        return value
    if isinstance(value, Mapping):
        return Trigger(**value)
    raise TypeError(f"expected a Trigger or a mapping of its fields, got {value!r}")


class Hook(Protocol):
    """Protocol-level misbehaviour: called with every frame, under the bus's lock."""

    def __call__(self, msg: can.Message, direction: str, bus: FaultyBus) -> can.Message | None:
        """The frame to pass on (``msg``, or a rewritten copy), or None to drop it.
        ``direction`` is ``"tx"`` (our user sends it) or ``"rx"`` (our user receives it)."""


class FaultyBus(can.BusABC):
    """A python-can bus wrapping ``bus`` (or a new one) that injects link-layer faults.

    Parameters
    ----------
    channel : str, optional
        Channel of the wrapped bus when ``bus`` is not given.
    bus : can.BusABC, optional
        An open bus to wrap; the wrapper owns it (``shutdown`` shuts it down).
    interface : str
        Interface of the wrapped bus when ``bus`` is not given (default ``"virtual"``).
    rates : FaultRates or mapping of its fields, optional
        Random faults.
    directions : {"both", "tx", "rx"}
        Where the random faults apply: frames this bus sends, receives, or both.
    seed : int
        Seed of the per-direction random generators.
    silent_ids : iterable of int, optional
        Frames dropped (both directions) once ``silent_at`` has fired.
    silent_at : Trigger or mapping, optional
        When the silence starts (default at once).
    close_at : Trigger or mapping, optional
        When the wrapper closes itself under its user.
    hooks : sequence of Hook
        Protocol-level faults, applied in order before the link faults.
    """

    def __init__(self, channel: str | None = None, *, bus: can.BusABC | None = None,
                 interface: str = "virtual", rates: FaultRates | Mapping | None = None,
                 directions: str = "both", seed: int = 0, silent_ids: Iterable[int] | None = None,
                 silent_at: Trigger | Mapping | None = None,
                 close_at: Trigger | Mapping | None = None, hooks: Sequence[Hook] = (),
                 can_filters=None, **kwargs):
        if directions not in ("both", "tx", "rx"):
            raise ValueError(f"directions must be 'both', 'tx' or 'rx', got {directions!r}")
        self.rates = rates if isinstance(rates, FaultRates) else FaultRates(**dict(rates or {}))
        self.directions = directions
        self.silent_ids = None if silent_ids is None else frozenset(silent_ids)
        self.silent_at = as_trigger(silent_at) or Trigger(after_frames=0)
        self.close_at = as_trigger(close_at)
        self.hooks = list(hooks)

        self.stats: Counter[str] = Counter()
        self._rng = {"tx": random.Random(f"{seed}-tx"), "rx": random.Random(f"{seed}-rx")}
        self._lock = threading.RLock()
        self._ready: deque[can.Message] = deque()  # frames to deliver to our user at once
        self._rx_held: list = []  # heap of (due, seq, msg) to deliver later
        self._tx_held: list = []  # heap of (due, seq, msg) to send later
        self._seq = itertools.count()
        self._tx_cond = threading.Condition(self._lock)
        self._tx_thread: threading.Thread | None = None
        self._closed_reason: str | None = None
        self._t0 = time.monotonic()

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
        """Stop every fault (rates, silence, hooks) so a checker can talk to the other side."""
        with self._lock:
            self.rates = FaultRates()
            self.silent_ids = frozenset()
            self.hooks = []

    @property
    def closed(self) -> bool:
        return self._closed_reason is not None

    @property
    def elapsed_s(self) -> float:
        """Time since creation or :meth:`arm`, s (the clock of the triggers)."""
        return time.monotonic() - self._t0

    # --- for hooks -----------------------------------------------------------------
    def deliver(self, msg: can.Message) -> None:
        """Hand ``msg`` to our user as if it had come from the bus."""
        with self._lock:
            self._ready.append(msg)

    def transmit(self, msg: can.Message) -> None:
        """Put ``msg`` on the wrapped bus, past every fault."""
        self._inner_send(msg, None)

    # --- BusABC ------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_open()
        for frame, delay_s in self._process(msg, "tx"):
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
                with self._lock:
                    if delay_s:
                        heapq.heappush(self._rx_held, (time.monotonic() + delay_s, next(self._seq), frame))
                    else:
                        self._ready.append(frame)
        return self._pop_rx(), False

    def shutdown(self) -> None:
        with self._lock:
            if self._closed_reason is None:
                self._closed_reason = "shut down"
            self._tx_held.clear()
            self._tx_cond.notify_all()
        super().shutdown()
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
            elapsed = self.elapsed_s
            self.stats[f"{direction}_frames"] += 1
            closing = self.close_at is not None and self.close_at.observe(cob_id, elapsed)
            silenced = self.silent_at.observe(cob_id, elapsed)
            if not closing:
                for hook in list(self.hooks):
                    msg = hook(msg, direction, self)
                    if msg is None:
                        return []
        if closing:
            self.close_under("closed under its user (fault injection)")
            self._check_open()
        if silenced and self.silent_ids is not None and cob_id in self.silent_ids:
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
            msg = copy_frame(msg)
            pos = bit % (8 * msg.dlc)
            msg.data[pos // 8] ^= 1 << (pos % 8)
            self.stats[f"{direction}_corrupted"] += 1
        delay_s = 0.0
        if u_delay < rates.delay:
            delay_s = rates.delay_s
            self.stats[f"{direction}_delayed"] += 1
        out = [(msg, delay_s)]
        if u_dup < rates.duplicate:
            out.append((copy_frame(msg), delay_s))
            self.stats[f"{direction}_duplicated"] += 1
        return out


def copy_frame(msg: can.Message) -> can.Message:
    """A copy of ``msg`` whose data may be changed without touching the original."""
    return can.Message(
        timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame, channel=msg.channel, dlc=msg.dlc,
        data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=msg.is_rx,
        bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
    )


def register_interface(name: str = "faulty") -> None:
    """Make ``can.Bus(interface=name, channel=..., **options)`` open a :class:`FaultyBus`.

    For running a tool that opens its own bus (``commission --interface faulty``) with faults:
    the options (link faults only: ``rates``, ``silent_ids``, ``close_at``... as JSON) can come
    from ``CAN_CONFIG``. Modifies python-can's interface tables in this process only.
    """
    import can.interfaces
    import can.util

    can.interfaces.BACKENDS[name] = (__name__, "FaultyBus")
    valid = frozenset(can.interfaces.BACKENDS)
    can.interfaces.VALID_INTERFACES = valid
    can.util.VALID_INTERFACES = valid
