"""The python-can bus, the canopen network on it, and the bus-traffic log.

:func:`open_bus` opens a python-can bus the way python-can configures one (explicit arguments
merged with ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``, ``CAN_CONFIG`` and its config
files). :class:`TrafficLog` writes every frame of the bus, both directions, with
``can.Logger`` (a python-can bus does not receive its own frames, so transmitted frames are
logged at send). :class:`LoggingNetwork` is canopen's ``Network`` with its transmissions
(SDO requests, NMT) passed to the log as well.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import can
import can.interfaces.virtual
import canopen

from ..errors import BusError, UsageError

logger = logging.getLogger(__name__)


def open_bus(interface: str | None = None, channel=None, bitrate: int | None = None, **kwargs) -> can.BusABC:
    """Open a python-can bus; arguments not given come from python-can's configuration.

    Parameters
    ----------
    interface : str or None
        python-can interface name (``"socketcan"``, ``"virtual"``, ...).
    channel : str, int or None
        Channel of that interface (``"can0"``, ``"vcan0"``, a virtual channel name).
    bitrate : int or None
        Bit rate, bit/s.
    **kwargs
        Further interface options passed to ``can.Bus``.

    Returns
    -------
    can.BusABC
        The open bus; the caller shuts it down (``bus.shutdown()`` or ``with``).

    Raises
    ------
    BusError
        python-can could not open the bus (no interface configured, no such channel, ...).
    """
    args = {k: v for k, v in (("interface", interface), ("channel", channel), ("bitrate", bitrate)) if v is not None}
    args.update(kwargs)
    try:
        return can.Bus(**args)
    except (can.CanError, ValueError, OSError, ImportError, NotImplementedError) as e:
        what = ", ".join(f"{k}={v!r}" for k, v in args.items()) or "python-can's configuration"
        raise BusError(f"cannot open the CAN bus ({what}): {e}") from e


def bus_channel_name(bus: can.BusABC):
    """The channel name received frames carry on this bus (for logging our own frames alike)."""
    name = getattr(bus, "channel_id", None)  # virtual bus
    if name is None:
        name = getattr(bus, "channel", None)
    return name if isinstance(name, (str, int)) else None


def is_virtual(bus: can.BusABC) -> bool:
    """True for python-can's in-process virtual bus (also behind a wrapper with ``_inner``)."""
    for _ in range(4):  # unwrap wrappers such as the tests' FaultyBus
        if isinstance(bus, can.interfaces.virtual.VirtualBus):
            return True
        bus = getattr(bus, "_inner", None)
        if bus is None:
            return False
    return False


class TrafficLog(can.Listener):
    """Both directions of the bus traffic into one ``can.Logger`` file.

    Received frames arrive through the Notifier (this object is one of its listeners); our own
    frames are passed to :meth:`tx` when sent. The writer is shared by the Notifier thread and
    the sending thread, so writes are serialised by a lock.

    Parameters
    ----------
    path : path-like
        Log file; the format follows the suffix (.log candump, .asc, .blf, .csv, .trc, ...).
    channel : str, int or None
        Channel name written for our transmitted frames (that of the received ones).
    """

    def __init__(self, path, channel=None):
        try:
            self._writer = can.Logger(str(path))
        except (ValueError, OSError) as e:
            raise UsageError(f"cannot write the bus log {path}: {e}") from e
        self.path = Path(path)
        self._channel = channel
        self._lock = threading.Lock()
        self._closed = False

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if not self._closed:
                self._writer.on_message_received(msg)

    def tx(self, msg: can.Message) -> None:
        """Log a frame we sent (its timestamp set to now, direction "T")."""
        msg.timestamp = time.time()
        msg.is_rx = False
        if msg.channel is None:
            msg.channel = self._channel
        with self._lock:
            if not self._closed:
                self._writer.on_message_received(msg)

    def stop(self) -> None:
        """Flush and close the file; safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.stop()
            except Exception:  # closing a log must not hide the error that ended the run
                logger.exception("closing the bus log %s failed", self.path)


class LoggingNetwork(canopen.Network):
    """canopen's Network whose own transmissions (SDO, NMT) also go to a :class:`TrafficLog`.

    The receive side (one Notifier, canopen's) is unchanged; ``disconnect`` is not used by the
    session because it shuts down a bus that belongs to the caller.
    """

    #: Notifier receive timeout, s: bounds the time ``close`` waits for its thread.
    NOTIFIER_CYCLE = 0.05

    def __init__(self, bus: can.BusABC, traffic_log: TrafficLog | None = None):
        super().__init__(bus)
        self.traffic_log = traffic_log
        if traffic_log is not None:
            self.listeners.append(traffic_log)

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        msg = can.Message(is_extended_id=can_id > 0x7FF, arbitration_id=can_id, data=data,
                          is_remote_frame=remote)
        with self.send_lock:
            self.bus.send(msg)
        if self.traffic_log is not None:
            self.traffic_log.tx(msg)
        self.check()

    def stop_notifier(self) -> None:
        """Stop canopen's Notifier (and so its listeners, the traffic log among them)."""
        if self.notifier is not None:
            self.notifier.stop(self.NOTIFIER_CYCLE * 20)
            self.notifier = None
