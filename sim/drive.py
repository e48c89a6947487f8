"""The simulated CiA 402 servo drive on a CAN bus: a canopen ``LocalNode`` around the plant physics.

It follows docs/drive-interface.md: on every SYNC it latches the RPDOs received since the last
SYNC, runs its CiA 402 state machine and its mode (cyclic synchronous torque or velocity),
advances the physics by one cycle (0x1006) and sends TPDO1 then TPDO2, once each. PDOs only
flow in NMT OPERATIONAL. It faults by itself (zero torque, FAULT, EMCY) on over-speed, on the
software position limit and, in OPERATION ENABLED, on its SYNC watchdog: no SYNC (no cycle) for
longer than ``sync_watchdog_s`` (default 1 s), e.g. because the master's bus is gone (EMCY
0x8130). It refuses tuning values it cannot run (SDO abort 0x06090030).

canopen's ``LocalNode`` gives the SDO server, the NMT slave, the heartbeat and the EMCY
producer; it does not latch RPDOs, answer SYNC or gate PDOs by NMT state, so this class does
(docs/drive-interface.md). The PDOs are coded with dbc/drive.dbc (cantools); the EDS carries the
same mapping for masters that read it by SDO (tests/test_sim_parts.py checks they agree).
Every callback runs in the one Notifier thread of the drive's bus; a lock guards the state for
callers in other threads.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import can
import canopen
import cantools
from canopen.sdo import SdoAbortedError

from dbc import load_database

from . import EDS_PATH
from . import objects as obj
from .cia402 import State, decode_command, next_state, statusword
from .loop import Biquad, VelocityLoop, biquad_is_stable
from .physics import Measurement, PlantSimulator
from .plant import PlantParameters

logger = logging.getLogger(__name__)

ABORT_VALUE_RANGE = 0x06090030  # value range of parameter exceeded
ABORT_DEVICE_STATE = 0x08000022  # data cannot be transferred because of the present device state
ABORT_CANNOT_STORE = 0x08000020  # data cannot be transferred or stored (wrong signature)

EMCY_PDO_LENGTH = 0x8210
EMCY_OVER_SPEED = 0x8400
EMCY_POSITION_LIMIT = 0x8612
EMCY_SYNC_WATCHDOG = 0x8130  # CiA 301: life guard error or heartbeat error
TRIP_OVER_SPEED = 1  # EMCY byte 3
TRIP_POSITION_LIMIT = 2
TRIP_SYNC_WATCHDOG = 3
ERROR_REGISTER_GENERIC = 0x01
ERROR_REGISTER_COMMUNICATION = 0x10

_RAD_S_PER_RPM = 2.0 * math.pi / 60.0
_I32 = (-(1 << 31), (1 << 31) - 1)
_I16 = (-(1 << 15), (1 << 15) - 1)
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82
NMT_ENTER_PRE_OPERATIONAL = 0x80


@functools.lru_cache(maxsize=1)
def _database():
    return load_database()


def _clip_int(value: float, bounds: tuple[int, int]) -> int:
    return int(min(max(round(value), bounds[0]), bounds[1]))


def _wrap_i32(value: float) -> int:
    """Position counts wrap around like a real drive's 32-bit position register."""
    return (round(value) + (1 << 31)) % (1 << 32) - (1 << 31)


class SimulatedDrive:
    """A CiA 402 drive at ``node_id`` on its own python-can bus, simulating ``plant``.

    Parameters
    ----------
    plant : PlantParameters
        The axis behind the drive.
    channel : str or None
        python-can channel (a virtual channel name in tests, ``vcan0`` with SocketCAN).
    interface : str
        python-can interface; pass it explicitly so the environment cannot change it.
    bus : can.BusABC or None
        A bus to use instead of opening ``interface``/``channel`` (e.g. a fault-injecting
        wrapper). The drive owns it from then on: :meth:`close` shuts it down.
    node_id : int
        CANopen node id, 1..127.
    seed : int or None
        Seed of the velocity measurement noise.
    store_path : path or None
        JSON file that keeps the values saved with 0x1010 across runs; None keeps them in
        memory only (they still survive an NMT reset node).
    sample_time_s : float or None
        Cycle time at power-on (and at every reset node), s, one of 0x1006's supported
        cycles (250 us .. 4 ms), over a stored one; None: the stored 0x1006, else 1 ms.
    sync_watchdog_s : float or None
        Communication watchdog, s: in OPERATION ENABLED, no SYNC (no :meth:`cycle`) for
        longer than this faults the drive (zero torque, FAULT, EMCY 0x8130), so a drive whose
        master is gone stays safe. Counted only while OPERATION ENABLED (from entering it or
        from the last cycle, whichever is later). Generous by default: a loaded test machine
        can stall a lockstep master for several hundred ms. None or 0 disables it.
    **bus_kwargs
        Passed to :class:`can.Bus` (bitrate, receive_own_messages, ...).

    The drive boots on construction (boot-up frame, then PRE-OPERATIONAL with its heartbeat).
    Call :meth:`close` (or use it as a context manager) to stop it; that shuts its bus down.
    """

    #: Receive poll of the drive's Notifier, s: bounds how long :meth:`close` waits for it.
    NOTIFIER_CYCLE_S = 0.05

    def __init__(self, plant: PlantParameters, channel: str | None = None, *,
                 interface: str = "virtual", bus: can.BusABC | None = None, node_id: int = 1,
                 seed: int | None = None, store_path: str | Path | None = None,
                 sample_time_s: float | None = None, sync_watchdog_s: float | None = 1.0,
                 **bus_kwargs: Any):
        if bus is None and channel is None:
            raise ValueError("give a channel (with its interface) or a bus")
        if not 1 <= int(node_id) <= 127:
            raise ValueError(f"node id must be in 1..127, got {node_id!r}")
        self.plant = plant
        self.node_id = int(node_id)
        self._seed = seed
        self._store_path = Path(store_path) if store_path is not None else None
        self._lock = threading.RLock()
        self._closed = False
        if sync_watchdog_s is not None and not (math.isfinite(sync_watchdog_s) and sync_watchdog_s >= 0):
            raise ValueError(f"sync watchdog must be a time >= 0 s or None, got {sync_watchdog_s!r}")
        self._sync_watchdog_s = float(sync_watchdog_s) if sync_watchdog_s else None
        self._last_cycle = time.monotonic()
        self._watchdog_stop = threading.Event()
        self._watchdog: threading.Thread | None = None

        self.od = canopen.import_od(str(EDS_PATH), self.node_id)
        self._defaults = self._od_defaults()
        self._cycle_us: int | None = None
        if sample_time_s is not None:
            self._cycle_us = round(sample_time_s * 1e6)
            if (self._cycle_us not in obj.SUPPORTED_CYCLES_US
                    or abs(self._cycle_us * 1e-6 - sample_time_s) > 1e-12):
                raise ValueError(f"sample time must be one of {obj.SUPPORTED_CYCLES_US} us, "
                                 f"got {sample_time_s!r} s")
        self._stored: dict[tuple[int, int], Any] = self._read_store()
        self._values: dict[tuple[int, int], Any] = {}
        self._pending: dict[tuple[int, int], Any] = {}
        self.state = State.NOT_READY_TO_SWITCH_ON
        self._power_on()

        if bus is None:
            bus = can.Bus(interface=interface, channel=channel, **bus_kwargs)
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = self.NOTIFIER_CYCLE_S
        self.node = canopen.LocalNode(self.node_id, self.od)
        self.network.add_node(self.node)
        self.node.add_read_callback(self._on_sdo_read)
        self.node.add_write_callback(self._on_sdo_write)
        self.network.connect()
        # PDOs are encoded and decoded with the DBC (ids for node 1, offset by n - 1).
        offset = self.node_id - 1
        db = _database()
        self._rpdos = {db.get_message_by_name(name).frame_id + offset: db.get_message_by_name(name)
                       for name in ("RPDO1", "RPDO2")}
        self._tpdos = [(db.get_message_by_name(name).frame_id + offset, db.get_message_by_name(name))
                       for name in ("TPDO1", "TPDO2")]
        for cob_id in self._rpdos:
            self.network.subscribe(cob_id, self._on_rpdo)
        self.network.subscribe(self._values[(0x1005, 0)] & 0x7FF, self._on_sync)
        self.network.subscribe(0, self._on_nmt)
        # Boot-up frame, then PRE-OPERATIONAL, which starts the heartbeat (0x1017).
        self.node.nmt.send_command(NMT_RESET_NODE)
        self.node.nmt.send_command(NMT_ENTER_PRE_OPERATIONAL)
        if self._sync_watchdog_s is not None:
            self._watchdog = threading.Thread(target=self._watch_sync, daemon=True,
                                              name=f"sim-drive-{self.node_id}-sync-watchdog")
            self._watchdog.start()

    # --- life cycle ----------------------------------------------------------------------
    def close(self) -> None:
        """Stop the heartbeat and the drive, shut its bus down. Safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._watchdog_stop.set()
        if self._watchdog is not None and self._watchdog is not threading.current_thread():
            self._watchdog.join()
        self.node.nmt.stop_heartbeat()
        self.network.disconnect()

    def __enter__(self) -> SimulatedDrive:  # noqa: PYI034 - typing.Self needs Python 3.11
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _power_on(self) -> None:
        """Application reset: defaults, then stored values; SWITCH ON DISABLED.

        The mechanics do not reset with the firmware: after an NMT reset node the axis is
        where it was (if 0x1006 changed, the next cycle rebuilds the physics, keeping its state).
        """
        self._values = dict(self._defaults)
        self._values.update(self._stored)
        if self._cycle_us is not None:
            self._values[(0x1006, 0)] = self._cycle_us
        self._pending.clear()
        self.cycles = 0
        self.time_s = 0.0
        self.loop = VelocityLoop(biquads=[Biquad() for _ in obj.BIQUAD_INDICES],
                                 setpoint_biquads=[Biquad() for _ in obj.SETPOINT_BIQUAD_INDICES])
        self._sync_loop_parameters()
        if getattr(self, "simulator", None) is None:  # power-on, not a reset node
            self.simulator = PlantSimulator(self.plant, self.sample_time_s, seed=self._seed)
            self._measurement = Measurement(0.0, 0.0, 0.0)
        self._controlword = 0
        self.torque_demand_nm = 0.0
        self._clipped = False
        # transition 1 (NOT READY TO SWITCH ON -> SWITCH ON DISABLED) is automatic
        self._set_state(State.SWITCH_ON_DISABLED)
        self._publish()

    # --- object values -------------------------------------------------------------------
    def _od_defaults(self) -> dict[tuple[int, int], Any]:
        values = {}
        for entry in self.od.values():
            members = [entry] if isinstance(entry, canopen.objectdictionary.ODVariable) else entry.values()
            for var in members:
                if var.default is not None:
                    values[(var.index, var.subindex)] = var.default
        return values

    def value(self, index: int, subindex: int = 0) -> Any:
        """Current value of an object (the number the SDO server would answer, in bus units)."""
        with self._lock:
            return self._values[(index, subindex)]

    @property
    def sample_time_s(self) -> float:
        """Cycle time Ts, s (0x1006)."""
        return self._values[(0x1006, 0)] * 1e-6

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    @property
    def rated_torque_nm(self) -> float:
        return self._values[(0x6076, 0)] * 1e-3

    @property
    def max_torque_nm(self) -> float:
        """Tmax, Nm: 0x6072 (per mille of the rated torque 0x6076)."""
        return self._values[(0x6072, 0)] * 1e-3 * self.rated_torque_nm

    def _sync_loop_parameters(self) -> None:
        v = self._values
        self.loop.kp = v[(0x2100, 1)]
        self.loop.ti = v[(0x2100, 2)]
        self.loop.sample_time_s = self.sample_time_s
        for bq, index in zip(self.loop.biquads + self.loop.setpoint_biquads,
                             obj.BIQUAD_INDICES + obj.SETPOINT_BIQUAD_INDICES):
            bq.b0, bq.b1, bq.b2, bq.a1, bq.a2 = (v[(index, s)] for s in range(1, 6))

    # --- SDO -----------------------------------------------------------------------------
    def _on_sdo_read(self, index: int, subindex: int, od) -> Any:
        with self._lock:
            return self._values.get((index, subindex))

    def _on_sdo_write(self, index: int, subindex: int, od, data: bytes) -> None:
        value = od.decode_raw(data)
        with self._lock:
            self._check_write(index, subindex, value)
            key = (index, subindex)
            self._values[key] = value
            if index == 0x1010 and subindex == 1:
                self._save()
            elif index == 0x1011 and subindex == 1:
                self._restore_defaults()
            elif index == 0x6040:
                self._apply_controlword(value)
            elif index == 0x6060:
                self._apply_mode()
            elif index == 0x2100 or index in obj.BIQUAD_INDICES + obj.SETPOINT_BIQUAD_INDICES:
                self._sync_loop_parameters()

    def _check_write(self, index: int, subindex: int, value: Any) -> None:
        """Raise SdoAbortedError for a value the drive cannot take."""
        if isinstance(value, float) and not math.isfinite(value):
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if index == 0x2100 and value < 0.0:
            raise SdoAbortedError(ABORT_VALUE_RANGE)  # negative Kp or Ti
        if index in obj.BIQUAD_INDICES + obj.SETPOINT_BIQUAD_INDICES and subindex in (4, 5):
            a1 = value if subindex == 4 else self._values[(index, 4)]
            a2 = value if subindex == 5 else self._values[(index, 5)]
            if not biquad_is_stable(a1, a2):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
        if index == 0x1006:
            if value not in obj.SUPPORTED_CYCLES_US:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            if self.state.torque_enabled:
                raise SdoAbortedError(ABORT_DEVICE_STATE)
        if index == 0x6060 and value not in obj.SUPPORTED_MODES:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if index == 0x1010 and subindex == 1 and value != obj.SAVE_SIGNATURE:
            raise SdoAbortedError(ABORT_CANNOT_STORE)
        if index == 0x1011 and subindex == 1 and value != obj.LOAD_SIGNATURE:
            raise SdoAbortedError(ABORT_CANNOT_STORE)

    def _save(self) -> None:
        self._values[(0x1010, 1)] = 1  # reads back as "saves on command"
        self._stored = {key: self._values[key] for key in obj.STORED_OBJECTS}
        if self._store_path is not None:
            rows = [[i, s, v] for (i, s), v in self._stored.items()]
            self._store_path.write_text(json.dumps(rows, indent=1))

    def _restore_defaults(self) -> None:
        """CiA 301: the defaults take effect at the next reset node (or power-on)."""
        self._values[(0x1011, 1)] = 1
        self._stored = {}
        if self._store_path is not None and self._store_path.exists():
            self._store_path.unlink()

    def _read_store(self) -> dict[tuple[int, int], Any]:
        if self._store_path is None or not self._store_path.exists():
            return {}
        rows = json.loads(self._store_path.read_text())
        return {(int(i), int(s)): v for i, s, v in rows}

    def _change_cycle_time(self) -> None:
        """New physics at Ts = 0x1006 with the state of the old one.

        Done by the next cycle, not in the SDO write: building the tables can take a while
        (sim.physics caches them), and the SDO answer must not wait for it.
        """
        state = self.simulator.state.copy()
        self.simulator = PlantSimulator(self.plant, self.sample_time_s, seed=self._seed)
        self.simulator.reset(state)
        self.loop.sample_time_s = self.sample_time_s

    # --- NMT -----------------------------------------------------------------------------
    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        # Runs after canopen's NmtSlave has taken the state change.
        command, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        with self._lock:
            if command == NMT_RESET_NODE:
                self._power_on()
            if command in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
                self.node.nmt.send_command(NMT_RESET_NODE)  # boot-up frame
                self.node.nmt.send_command(NMT_ENTER_PRE_OPERATIONAL)
            if self.nmt_state != "OPERATIONAL" and self.state in (
                    State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
                self._set_state(State.SWITCH_ON_DISABLED)  # lost the process data: disable

    # --- process data --------------------------------------------------------------------
    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        if self.nmt_state != "OPERATIONAL":
            return
        try:
            raw = self._rpdos[can_id].decode(bytes(data), decode_choices=False, scaling=False)
        except cantools.database.DecodeError:
            # CiA 301: "PDO not processed due to length error", error register bit 4
            self.node.emcy.send(EMCY_PDO_LENGTH, ERROR_REGISTER_COMMUNICATION)
            return
        with self._lock:
            for name, value in raw.items():
                self._pending[obj.PDO_SIGNALS[name]] = value

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self._lock:
            operational = self.nmt_state == "OPERATIONAL"
            if operational:
                self._latch()
            self.cycle()
            frames = [(cob_id, self._encode(msg)) for cob_id, msg in self._tpdos] if operational else []
        for cob_id, payload in frames:
            self.network.send_message(cob_id, payload)

    def _latch(self) -> None:
        pending, self._pending = self._pending, {}
        controlword = pending.pop((0x6040, 0), None)
        mode = pending.get((0x6060, 0))
        if mode is not None and mode not in obj.SUPPORTED_MODES:
            pending.pop((0x6060, 0))  # an unsupported mode by PDO is ignored, like by SDO
        self._values.update(pending)
        if (0x6060, 0) in pending:
            self._apply_mode()
        if controlword is not None:
            self._values[(0x6040, 0)] = controlword
            self._apply_controlword(controlword)

    def _encode(self, message) -> bytes:
        v = self._values
        # strict=False: _publish already clips every value to its signal's range (2x faster)
        return message.encode({s.name: v[obj.PDO_SIGNALS[s.name]] for s in message.signals},
                              scaling=False, strict=False)

    # --- the drive's cycle -----------------------------------------------------------------
    def cycle(self) -> Measurement:
        """One cycle Ts: torque demand of the mode, physics, limits; return the measurement.

        Called on every SYNC (after latching the RPDOs); public so a test or a script without
        a bus master can clock the drive itself.
        """
        with self._lock:
            if self.simulator.sample_time_s != self.sample_time_s:
                self._change_cycle_time()
            tau = self._torque_demand()
            self.torque_demand_nm = tau
            self._measurement = self.simulator.step(tau)
            self.cycles += 1
            self._last_cycle = time.monotonic()
            self.time_s += self.sample_time_s
            if self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
                self._check_limits()
            if self.state is State.QUICK_STOP_ACTIVE and self.simulator.stuck:
                self._set_state(State.SWITCH_ON_DISABLED)  # quick stop option 2: stopped
            self._publish()
            return self._measurement

    def _watch_sync(self) -> None:
        """Watchdog thread: fault when OPERATION ENABLED sees no cycle for ``sync_watchdog_s``.

        Sleeps on an Event until the earliest moment the watchdog could expire (at most one
        watchdog time while the drive is in another state), so it costs nothing between.
        """
        limit = self._sync_watchdog_s
        timeout = limit
        while not self._watchdog_stop.wait(timeout):
            timeout = limit
            try:
                with self._lock:
                    if self._closed or self.state is not State.OPERATION_ENABLED:
                        continue
                    late = time.monotonic() - self._last_cycle
                    if late <= limit:
                        timeout = limit - late + 1e-3
                        continue
                    logger.warning("drive %d: no SYNC for %.3f s in OPERATION ENABLED: fault",
                                   self.node_id, late)
                    self.fault(EMCY_SYNC_WATCHDOG, TRIP_SYNC_WATCHDOG)
            except Exception:  # e.g. the drive's own bus failed under the EMCY; keep watching
                logger.exception("drive %d: sync watchdog", self.node_id)

    def _torque_demand(self) -> float:
        """Torque held over this cycle, Nm, clipped to +-Tmax; zero unless OPERATION ENABLED."""
        self._clipped = False
        if not self.state.torque_enabled:
            return 0.0
        v = self._values
        mode = v[(0x6061, 0)]
        t_max = self.max_torque_nm
        if mode == obj.MODE_CST:
            tau = v[(0x6071, 0)] * 1e-3 * self.rated_torque_nm + v[(0x2010, 0)] * 1e-6
            clipped = min(max(tau, -t_max), t_max)
            self._clipped = clipped != tau
            return clipped
        if mode == obj.MODE_CSV:
            w_ref = v[(0x60FF, 0)] * 1e-6
            tau, self._clipped = self.loop.step(w_ref, self._measurement.velocity_rad_s, t_max)
            return tau
        return 0.0

    def _check_limits(self) -> None:
        m = self._measurement
        v = self._values
        if abs(m.velocity_rad_s) > v[(0x6080, 0)] * _RAD_S_PER_RPM:
            self.fault(EMCY_OVER_SPEED, TRIP_OVER_SPEED)
            return
        low, high = v[(0x607D, 1)], v[(0x607D, 2)]
        if low < high and not low <= m.position_rad * 1e5 <= high:
            self.fault(EMCY_POSITION_LIMIT, TRIP_POSITION_LIMIT)

    def fault(self, emcy_code: int, trip: int = 0) -> None:
        """Fault reaction: zero torque from now on, state FAULT, EMCY ``emcy_code``."""
        with self._lock:
            self._values[(0x603F, 0)] = emcy_code
            self._values[(0x1001, 0)] = ERROR_REGISTER_GENERIC
            # transitions 13 and 14 at once: the reaction (zero torque) takes no time here
            self._set_state(State.FAULT)
            logger.info("drive %d fault 0x%04X", self.node_id, emcy_code)
            self.node.emcy.send(emcy_code, ERROR_REGISTER_GENERIC, bytes([trip, 0, 0, 0, 0]))

    def _apply_controlword(self, controlword: int) -> None:
        command = decode_command(controlword, self._controlword, self.state)
        self._controlword = controlword
        new = next_state(self.state, command)
        if new is self.state:
            return
        if self.state is State.FAULT:  # transition 15: fault reset
            self._values[(0x603F, 0)] = 0
            self._values[(0x1001, 0)] = 0
            self.node.emcy.reset()
        if new is State.OPERATION_ENABLED:
            self.loop.reset()
        self._set_state(new)

    def _apply_mode(self) -> None:
        mode = self._values[(0x6060, 0)]
        if mode != self._values[(0x6061, 0)]:
            self.loop.reset()
        self._values[(0x6061, 0)] = mode

    def _set_state(self, state: State) -> None:
        if state is State.OPERATION_ENABLED and self.state is not State.OPERATION_ENABLED:
            self._last_cycle = time.monotonic()  # the watchdog counts from entering it
        self.state = state
        self._values[(0x6041, 0)] = statusword(state, internal_limit=self._clipped)

    def _publish(self) -> None:
        """Measured values into the objects the TPDOs and the SDO server read."""
        m = self._measurement
        v = self._values
        v[(0x6041, 0)] = statusword(self.state, internal_limit=self._clipped)
        v[(0x606C, 0)] = _clip_int(m.velocity_rad_s * 1e6, _I32)
        v[(0x6064, 0)] = _wrap_i32(m.position_rad * 1e5)
        v[(0x2011, 0)] = _clip_int(m.torque_nm * 1e6, _I32)
        rated = self.rated_torque_nm
        v[(0x6077, 0)] = _clip_int(m.torque_nm / rated * 1e3, _I16) if rated > 0 else 0

