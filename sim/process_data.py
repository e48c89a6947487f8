"""The drive's process data on the bus, a part of :class:`sim.drive.SimulatedDrive`: the RPDOs
it listens to (those valid in its PDO engine now), taken at the next SYNC or, when event-driven,
on arrival; on SYNC one cycle, then the TPDOs due (:mod:`sim.pdo`). Only in NMT OPERATIONAL.
"""

from __future__ import annotations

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

