"""NMT and the drive's own reports: heartbeat, EMCY, NMT start (canopen's NMT tables).

:class:`NodeWatch` takes canopen's heartbeat and EMCY callbacks (Notifier thread) for one node
and keeps what the cyclic check needs: an alarm flag, the first EMCY since the alarm was
cleared, the last heartbeat's NMT state and time. It also sends the NMT start of that node
only (never a broadcast: other nodes on the bus are not ours).
"""

from __future__ import annotations

import math
import threading
import time

import can
from canopen.nmt import NMT_COMMANDS, NMT_STATES

from ..errors import BusError

#: NMT state number of OPERATIONAL in the heartbeat (canopen's table).
NMT_OPERATIONAL = next(code for code, name in NMT_STATES.items() if name == "OPERATIONAL")

#: Byte 3 of the drive's limit-trip EMCY (docs/drive-interface.md, "Drive-side limits").
EMCY_LIMIT_TRIPS = {1: "over-speed", 2: "software position limit", 3: "SYNC watchdog"}


def nmt_state_name(state: int | None) -> str:
    """canopen's name of an NMT state number ("UNKNOWN" for None, the number if canopen has no name)."""
    return "UNKNOWN" if state is None else NMT_STATES.get(state, str(state))


def describe_emcy(entry) -> str:
    """One line for an EMCY: code, description, the contract's limit-trip byte."""
    text = f"EMCY 0x{entry.code:04X}"
    desc = entry.get_desc()
    if desc:
        text += f" ({desc})"
    data = bytes(entry.data or b"")
    if data and data[0] in EMCY_LIMIT_TRIPS:
        text += f", {EMCY_LIMIT_TRIPS[data[0]]} trip"
    return text


class NodeWatch:
    """Heartbeat and EMCY of one ``canopen.RemoteNode``; the NMT start of that node.

    Attributes
    ----------
    alarm : bool
        Set by an EMCY with an error code, or by a heartbeat that is not OPERATIONAL while
        :attr:`armed` (past :attr:`grace_s` after our NMT start).
    emcy : canopen.emcy.EmcyError or None
        First EMCY since :meth:`clear`.
    emcy_log : list
        Every EMCY received.
    state : int or None
        NMT state of the last heartbeat (None: none seen).
    last_time : float
        ``time.monotonic()`` of the last heartbeat.
    """

    def __init__(self, node, grace_s: float):
        self.node = node
        self.grace_s = grace_s
        self.alarm = False
        self.emcy = None
        self.emcy_log: list = []
        self.event = threading.Event()
        self.state: int | None = None
        self.last_time = 0.0
        self.armed = False  # True while we hold the drive in a cyclic mode
        #: True once our NMT start took the node out of the state it was in (see :meth:`release`).
        self.started = False
        self._start_time = -math.inf
        node.emcy.add_callback(self._on_emcy)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)

    # Notifier-thread callbacks
    def _on_emcy(self, entry) -> None:
        self.emcy_log.append(entry)
        if entry.code & 0xFF00:  # 0x00xx is "error reset / no error"
            if self.emcy is None:
                self.emcy = entry
            self.alarm = True

    def _on_heartbeat(self, state: int) -> None:
        self.last_time = time.monotonic()
        self.state = state
        if state != NMT_OPERATIONAL and self.armed and self.last_time - self._start_time > self.grace_s:
            self.alarm = True  # not a heartbeat sent before our NMT start took effect
        self.event.set()

    def clear(self) -> None:
        """Forget the alarm and the EMCY (before enabling)."""
        self.alarm = False
        self.emcy = None

    @property
    def seen(self) -> bool:
        """A heartbeat came since the last :meth:`start_operational` (or ever)."""
        return self.event.is_set()

    @property
    def state_name(self) -> str:
        return nmt_state_name(self.state) if self.seen else "UNKNOWN"

    def wait_first_heartbeat(self, period_s: float | None, deadline: float) -> None:
        """Wait for a first heartbeat, up to 2.5 producer periods ``period_s`` and at most until
        ``deadline`` (``time.monotonic()``); nothing when one came or the drive produces none."""
        if not self.seen and period_s:
            self.event.wait(min(max(deadline - time.monotonic(), 0.0), 2.5 * period_s))

    def age_s(self) -> float:
        """Time since the last heartbeat, s."""
        return time.monotonic() - self.last_time

    def start_operational(self, wait_s: float = 0.0) -> None:
        """NMT start of our node unless its heartbeat says OPERATIONAL already.

        With ``wait_s`` > 0 (a real drive, which may take a while to start its PDOs) then wait
        up to that long for a heartbeat saying OPERATIONAL.
        """
        if self.state == NMT_OPERATIONAL:
            return
        self.event.clear()
        try:
            self._start_time = time.monotonic()
            self.node.nmt.send_command(NMT_COMMANDS["OPERATIONAL"])  # addressed to our node id only
        except can.CanError as e:
            raise BusError(f"CAN bus failed sending NMT start: {e}") from e
        self.started = True
        if wait_s > 0:
            until = time.monotonic() + wait_s
            while self.state != NMT_OPERATIONAL and time.monotonic() < until:
                self.event.wait(max(until - time.monotonic(), 0.0))
                self.event.clear()

    def release(self) -> None:
        """Back to NMT PRE-OPERATIONAL after our start (addressed to our node only): the drive
        then answers no SYNC with PDOs, as before the tool came; nothing if we never started it."""
        if not self.started:
            return
        try:
            self.node.nmt.send_command(NMT_COMMANDS["PRE-OPERATIONAL"])
        except can.CanError as e:
            raise BusError(f"CAN bus failed sending NMT enter pre-operational: {e}") from e
        self.started = False
        self.state = None
