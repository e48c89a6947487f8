"""A drive played back from a candump log of a real run, for testing the session against frames
a drive we did not write sent.

:class:`Capture` reads the log with python-can's own reader (``can.LogReader``: candump's
``-l`` format, gzip-compressed or not) and splits it into what the master sent (NMT, SYNC,
RPDOs, SDO requests, in their order) and what the drive answered. :class:`ReplayDrive` is
that drive on a python-can virtual bus: it checks every frame the master sends against the
capture's next master frame, answers the k-th SDO request with the capture's k-th SDO
response and the k-th SYNC with the k-th frame of each TPDO, and sends the heartbeat every
period with the NMT state the captured drive showed at that point. It knows no object, no PDO
mapping, no CiA 402 state: everything it sends is a frame of the capture.

Answers are matched to requests by count, not by their place in the log: candump's order of
two processes' frames is not causal (an SDO response can be logged before its request), but
a drive answers SDO requests one by one and a synchronous TPDO once per SYNC.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import statistics
import threading
import time
from pathlib import Path

import can

NMT_ID, SYNC_ID = 0x000, 0x080


@dataclasses.dataclass
class Capture:
    """One node's side of a candump log: the master's frames and the drive's answers.

    Attributes
    ----------
    master : list of (cob_id, data)
        NMT, SYNC, RPDOs and SDO requests of the node, in the order the master sent them.
    sdo_responses : list of bytes
        The drive's SDO responses, in order (the k-th answers the k-th request).
    tpdos : dict cob_id -> list of bytes
        Each TPDO's frames in order (the k-th answers the k-th SYNC).
    heartbeats : list of (master frames sent before it, NMT state byte)
    heartbeat_period_s : float
        The median time between two heartbeats of the capture.
    """

    node_id: int
    master: list[tuple[int, bytes]]
    sdo_responses: list[bytes]
    tpdos: dict[int, list[bytes]]
    heartbeats: list[tuple[int, int]]
    heartbeat_period_s: float

    @classmethod
    def read(cls, path: str | Path, node_id: int = 1, stop_after: tuple[int, bytes] | None = None) -> Capture:
        """The capture of node ``node_id`` in ``path``, up to and including the master frame
        ``stop_after`` (cob_id, data) (None: all of it; another master may follow).

        Raises
        ------
        ValueError
            The log has an SDO request without its response or the other way round, or a SYNC
            the TPDOs did not answer once each (a capture the replay cannot play).
        """
        n = node_id
        rpdos = {0x200 + n, 0x300 + n, 0x400 + n, 0x500 + n}
        tpdo_ids = {0x180 + n, 0x280 + n, 0x380 + n, 0x480 + n}
        master: list[tuple[int, bytes]] = []
        responses: list[bytes] = []
        tpdos: dict[int, list[bytes]] = {}
        beats: list[tuple[int, int]] = []
        beat_times: list[float] = []
        with can.LogReader(str(path)) as reader:
            for msg in reader:
                cob, data = msg.arbitration_id, bytes(msg.data)
                if stop_after is not None and master and master[-1] == stop_after:
                    break
                if cob in (NMT_ID, SYNC_ID, 0x600 + n) or cob in rpdos:
                    if cob == NMT_ID and data[1:2] not in (b"\0", bytes([n])):
                        continue  # an NMT command for another node
                    master.append((cob, data))
                elif cob == 0x580 + n:
                    responses.append(data)
                elif cob in tpdo_ids:
                    tpdos.setdefault(cob, []).append(data)
                elif cob == 0x700 + n:
                    beats.append((len(master), data[0]))
                    beat_times.append(msg.timestamp)
        requests = sum(1 for cob, _ in master if cob == 0x600 + n)
        syncs = sum(1 for cob, _ in master if cob == SYNC_ID)
        if requests != len(responses):
            raise ValueError(f"{path}: {requests} SDO requests of node {n}, {len(responses)} responses")
        for cob, frames in tpdos.items():
            if len(frames) != syncs:
                raise ValueError(f"{path}: {syncs} SYNCs, {len(frames)} frames of TPDO 0x{cob:03X}")
        period = statistics.median(b - a for a, b in itertools.pairwise(beat_times)) if len(beat_times) > 1 else 0.1
        return cls(n, master, responses, tpdos, beats, period)

    def cycles(self) -> list[tuple[int, int]]:
        """[first, last) master-frame indices of each SYNC cycle: the RPDOs sent after the
        previous SYNC, and the SYNC."""
        n = self.node_id
        pdo = {SYNC_ID, 0x200 + n, 0x300 + n, 0x400 + n, 0x500 + n}
        out, start = [], None
        for i, (cob, _) in enumerate(self.master):
            if cob not in pdo:
                start = None
                continue
            if start is None:
                start = i
            if cob == SYNC_ID:
                out.append((start, i + 1))
                start = None
        return out

    def without_cycles(self, first: int, last: int) -> Capture:
        """The capture with SYNC cycles ``first`` .. ``last - 1`` (0-based, :meth:`cycles`)
        cut out: their master frames, their TPDO answers, the heartbeats sent meanwhile."""
        spans = self.cycles()
        a, b = spans[first][0], spans[last - 1][1]
        master = self.master[:a] + self.master[b:]
        tpdos = {cob: frames[:first] + frames[last:] for cob, frames in self.tpdos.items()}
        beats = [(k if k <= a else k - (b - a), s) for k, s in self.heartbeats if not a < k < b]
        return dataclasses.replace(self, master=master, tpdos=tpdos, heartbeats=beats)


class ReplayDrive(can.Listener):
    """The drive of a :class:`Capture` on ``channel`` of python-can's virtual bus; a context
    manager. :attr:`received` is every frame the master sent it (but the inserted ones);
    :attr:`mismatch` the index of the first one that differs from the capture (the drive then
    stops answering).

    ``inserted`` maps SDO requests the master makes now and did not make when the log was taken
    (``(cob_id, data)``) to the drive's answer (data): such a request, where the capture has
    another frame, is answered so and listed in :attr:`inserted`, and the replay goes on."""

    def __init__(self, capture: Capture, channel: str, inserted: dict[tuple[int, bytes], bytes] | None = None):
        self.capture = capture
        self._insertable = dict(inserted or {})
        self.inserted: list[tuple[int, bytes]] = []
        n = capture.node_id
        self._master_ids = {NMT_ID, SYNC_ID, 0x600 + n, 0x200 + n, 0x300 + n, 0x400 + n, 0x500 + n}
        self.received: list[tuple[int, bytes]] = []
        self.mismatch: int | None = None
        self._sdo = self._sync = 0
        self._beat_next, self._beat_time, self._state = 0, -math.inf, None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)
        with self._lock:
            self._beats_until(0)  # boot-up and the heartbeats before the master's first frame
        self._beat = threading.Thread(target=self._heartbeat, name="replay heartbeat", daemon=True)
        self._beat.start()

    def _send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def _beats_until(self, sent: int) -> None:
        """Send the capture's heartbeats logged before master frame ``sent``, in its order."""
        beats = self.capture.heartbeats
        while self._beat_next < len(beats) and beats[self._beat_next][0] <= sent:
            self._state = beats[self._beat_next][1]
            self._send(0x700 + self.capture.node_id, bytes([self._state]))
            self._beat_next += 1
            self._beat_time = time.monotonic()

    def _heartbeat(self) -> None:
        """Between the capture's heartbeats (the replay runs faster or slower than the run did),
        one with the last state every heartbeat period."""
        period = self.capture.heartbeat_period_s
        while not self._stop.wait(period / 4):
            with self._lock:
                if self.mismatch is None and time.monotonic() - self._beat_time >= period:
                    self._beats_until(len(self.received))
                    if time.monotonic() - self._beat_time >= period and self._state is not None:
                        self._send(0x700 + self.capture.node_id, bytes([self._state]))
                        self._beat_time = time.monotonic()

    def on_message_received(self, msg: can.Message) -> None:
        cob, data = msg.arbitration_id, bytes(msg.data)
        if cob not in self._master_ids or (cob == NMT_ID and data[1:2] not in (b"\0", bytes([self.capture.node_id]))):
            return
        with self._lock:
            k = len(self.received)
            expected = self.capture.master[k] if k < len(self.capture.master) else None
            if self.mismatch is None and expected != (cob, data) and (cob, data) in self._insertable:
                self.inserted.append((cob, data))
                self._send(0x580 + self.capture.node_id, self._insertable[(cob, data)])
                return
            self.received.append((cob, data))
            if self.mismatch is not None:
                return
            if expected != (cob, data):
                self.mismatch = k
                return
            if cob == 0x600 + self.capture.node_id:
                self._send(0x580 + self.capture.node_id, self.capture.sdo_responses[self._sdo])
                self._sdo += 1
            elif cob == SYNC_ID:
                for tpdo, frames in sorted(self.capture.tpdos.items()):
                    self._send(tpdo, frames[self._sync])
                self._sync += 1
            self._beats_until(k + 1)

    def difference(self, context: int = 3) -> str:
        """The first frame that differs from the capture, with its neighbours (for a message)."""
        k = self.mismatch if self.mismatch is not None else min(len(self.received), len(self.capture.master))
        show = lambda frames: " ".join(f"{c:03X}#{d.hex().upper()}" for c, d in frames)
        lo = max(0, k - context)
        return (f"master frame {k} of {len(self.capture.master)}: the capture has "
                f"[{show(self.capture.master[lo:k + context])}], the session sent "
                f"[{show(self.received[lo:k + context])}]")

    def close(self) -> None:
        self._stop.set()
        self._beat.join(timeout=1.0)
        self.notifier.stop()
        self.bus.shutdown()

    def __enter__(self) -> ReplayDrive:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
