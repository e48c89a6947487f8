"""The drive's process data on the bus, a part of :class:`sim.drive.SimulatedDrive`: the RPDOs
it listens to (those valid in its PDO engine now), taken at the next SYNC or, when event-driven,
on arrival; on SYNC one cycle, then the TPDOs due (:mod:`sim.pdo`). Only in NMT OPERATIONAL.
On its own clock (``clock="realtime"``, :mod:`sim.clock`) the SYNC only latches the RPDOs and
asks for the TPDOs; the next tick applies them, runs the cycle and sends the TPDOs.
"""

from __future__ import annotations

import time

from .pdo import EVENT_TYPES, PdoLengthError

EMCY_PDO_LENGTH = 0x8210
ERROR_REGISTER_COMMUNICATION = 0x10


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
            self._latch_at_sync()
            return
        with self._lock:
            operational = self.nmt_state == "OPERATIONAL"
            if operational:
                pending, self._pending = self._pending, {}
                self._apply_process_data(pending)
            self.cycle()
            self._syncs += 1
            frames = self.pdo.tpdo_frames(self._syncs) if operational else []
        for cob_id, payload in frames:
            self.network.send_message(cob_id, payload)

    def _latch_at_sync(self) -> None:
        """Own clock: latch the synchronous RPDOs for the next tick, which sends the TPDOs."""
        now = time.perf_counter()
        with self._lock:
            if self.nmt_state == "OPERATIONAL":
                self._latched.update(self._pending)
                self._pending = {}
                self._syncs += 1
                self._tpdo_due = self._syncs
            self._last_cycle = time.monotonic()  # the watchdog counts SYNCs, not ticks
        self.clock.sync(now)

    def _tick(self) -> None:
        """Own clock: one tick: the latched RPDOs, the cycle, the TPDOs a SYNC asked for."""
        with self._lock:
            if self._closed:
                return
            operational = self.nmt_state == "OPERATIONAL"
            if operational and self._latched:
                latched, self._latched = self._latched, {}
                self._apply_process_data(latched)
            self.cycle()
            due, self._tpdo_due = self._tpdo_due, None
            frames = self.pdo.tpdo_frames(due) if operational and due is not None else []
        for cob_id, payload in frames:
            self.network.send_message(cob_id, payload)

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

