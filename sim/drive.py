"""The simulated CiA 402 servo drive on a CAN bus: a canopen ``LocalNode`` around the plant physics.

It follows docs/drive-interface.md: on every SYNC it latches the RPDOs received since the last
SYNC, runs its CiA 402 state machine and its mode (cyclic synchronous torque or velocity),
advances the physics by one cycle (0x1006) and sends TPDO1 then TPDO2, once each. PDOs only
flow in NMT OPERATIONAL. It faults by itself (zero torque, FAULT, EMCY) on over-speed, on the
software position limit and, in OPERATION ENABLED, on its SYNC watchdog: no SYNC (no cycle) for
longer than ``sync_watchdog_s`` (default 1 s), e.g. because the master's bus is gone (EMCY
0x8130). It refuses tuning values it cannot run (SDO abort 0x06090030).

By default it is our drive (profile ``sim``, sim/data/drive.eds, dbc/drive.dbc). Given a vendor
EDS or DCF (``eds=``) and a drive profile (``profile=``, commissioning/profiles), it presents that
drive instead: the standard CiA 402 objects in the file's units (:mod:`sim.presentation`), the
file's default PDO mapping until a master remaps it by SDO (:mod:`sim.pdo`), and the tuning
objects the profile names, which its velocity loop then runs.

canopen's ``LocalNode`` gives the SDO server, the NMT slave, the heartbeat and the EMCY
producer; it does not latch RPDOs, answer SYNC or gate PDOs by NMT state, so this class does
(docs/drive-interface.md). The callbacks run one at a time: in lockstep on the virtual bus in
the thread that sent the frame (:class:`sim.process_data.SenderThreadDelivery`: the answer to a
SYNC is there when the master's send returns), else in the one Notifier thread of the drive's
bus; a lock guards the state for callers in other threads.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError

from commissioning.bus.timing import ThreadPriority
from commissioning.profiles import DriveProfile

from . import dictionary
from .cia402 import DeviceState, decode_command, next_state, statusword
from .clock import CLOCKS, DriveClock
from .loop import BiquadFilter, VelocityLoop
from .objects import LOAD_SIGNATURE
from .pdo import ABORT_DEVICE_STATE, ABORT_VALUE_RANGE, PdoEngine, is_pdo_parameter
from .physics import Measurement, PlantSimulator
from .plant import PlantParameters
from .presentation import (
    DEFAULT_INCREMENTS_PER_REV,
    DEFAULT_RATED_TORQUE_NM,
    DEFAULT_TORQUE_CONSTANT_NM_PER_A,
    Presentation,
)
from .process_data import DatedVirtualBus, ProcessDataExchange
from .store import ParameterStore

logger = logging.getLogger(__name__)

ABORT_CANNOT_STORE = 0x08000020  # data cannot be transferred or stored (wrong signature)

EMCY_OVER_SPEED = 0x8400
EMCY_POSITION_LIMIT = 0x8612
EMCY_SYNC_WATCHDOG = 0x8130  # CiA 301: life guard error or heartbeat error
TRIP_OVER_SPEED = 1  # EMCY byte 3
TRIP_POSITION_LIMIT = 2
TRIP_SYNC_WATCHDOG = 3
ERROR_REGISTER_GENERIC = 0x01

MIN_INTERPOLATION_S, MAX_INTERPOLATION_S = 1e-4, 1.0  # what a 0x60C2 may say
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82
NMT_ENTER_PRE_OPERATIONAL = 0x80


def _check_positive(rated_torque_nm: float, increments_per_rev: float, torque_constant_nm_per_a: float) -> None:
    for name, x in (("rated torque", rated_torque_nm), ("increments per revolution", increments_per_rev),
                    ("torque constant", torque_constant_nm_per_a)):
        if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
            raise ValueError(f"{name} must be positive, got {x!r}")


class SimulatedDrive(ProcessDataExchange):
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
        Cycle time at power-on (and at every reset node), s, one of the supported cycles
        (250 us .. 8 ms), over a stored one; None: the stored cycle object, else the file's,
        else 1 ms.
    sync_watchdog_s : float or None
        Communication watchdog, s: in OPERATION ENABLED, no SYNC (no :meth:`cycle`) for
        longer than this faults the drive (zero torque, FAULT, EMCY 0x8130), so a drive whose
        master is gone stays safe. Counted only while OPERATION ENABLED (from entering it or
        from the last cycle, whichever is later). Generous by default: a loaded test machine
        can stall a lockstep master for several hundred ms. None or 0 disables it.
    eds : path or None
        A vendor EDS or DCF to present (read by canopen's ``import_od``); None: our drive's
        (profile ``sim``) or, for another profile, a dictionary built from the profile.
    profile : DriveProfile, str, path or None
        The drive profile (a shipped name or a TOML file) that says in which objects and
        units the drive shows its values and which tuning objects its loop runs; None: ``sim``
        without an EDS, else the one the tool would choose: by the file's identity 0x1018,
        else ``cia402``.
    rated_torque_nm, increments_per_rev, torque_constant_nm_per_a : float
        What the drive fills in where the file gives 0 or nothing: 0x6076 (default 10 Nm),
        0x608F (default 2^16 increments per revolution; also where the drive has no 0x608F),
        the motor's torque constant for gains in current units (default 1 Nm/A).
    supported_modes : tuple of int or None
        Modes of operation besides 0 (9 CSV, 10 CST); None: those the file's 0x6502 names.
    clock : {"lockstep", "realtime"}
        ``"lockstep"``: one cycle per SYNC (the master's timing does not show). ``"realtime"``:
        the drive's own timer runs the cycle every Ts, locked to the SYNC (:mod:`sim.clock`):
        synchronous RPDOs latched at a SYNC take effect at the next tick, the TPDOs carry that
        tick's measurement, and a late RPDO or SYNC holds the old command another cycle. Its
        threads (the timer's, its bus's) run at real-time priority where the process may
        (:class:`commissioning.bus.timing.ThreadPriority`), as a drive's own controller does
        not wait for the master's machine.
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
                 eds: str | Path | None = None, profile: DriveProfile | str | Path | None = None,
                 rated_torque_nm: float = DEFAULT_RATED_TORQUE_NM,
                 increments_per_rev: int = DEFAULT_INCREMENTS_PER_REV,
                 torque_constant_nm_per_a: float = DEFAULT_TORQUE_CONSTANT_NM_PER_A,
                 supported_modes: tuple[int, ...] | None = None, clock: str = "lockstep",
                 **bus_kwargs: Any):
        if bus is None and channel is None:
            raise ValueError("give a channel (with its interface) or a bus")
        if not 1 <= int(node_id) <= 127:
            raise ValueError(f"node id must be in 1..127, got {node_id!r}")
        _check_positive(rated_torque_nm, increments_per_rev, torque_constant_nm_per_a)
        if clock not in CLOCKS:
            raise ValueError(f"clock must be one of {', '.join(CLOCKS)}, got {clock!r}")
        self.clock: DriveClock | None = None
        self._latched: dict = {}
        self._tpdo_due: int | None = None  # the SYNC count whose TPDOs the next tick sends
        self.plant = plant
        self.node_id = int(node_id)
        self._seed = seed
        self._lock = threading.RLock()
        self._closed = False
        if sync_watchdog_s is not None and not (math.isfinite(sync_watchdog_s) and sync_watchdog_s >= 0):
            raise ValueError(f"sync watchdog must be a time >= 0 s or None, got {sync_watchdog_s!r}")
        self._sync_watchdog_s = float(sync_watchdog_s) if sync_watchdog_s else None
        self._last_cycle = time.monotonic()
        self._watchdog_stop = threading.Event()
        self._watchdog: threading.Thread | None = None

        self.profile = dictionary.as_profile(profile, eds)
        self.od = dictionary.load_dictionary(eds, self.profile, self.node_id)
        self.presentation = Presentation(self.profile, float(rated_torque_nm), int(increments_per_rev),
                                         float(torque_constant_nm_per_a))
        self._defaults = dictionary.power_on_values(self.od)
        self._present = set(self._defaults)
        self._unset = dictionary.unset_keys(self.od)
        self._modes = dictionary.supported_modes(self.od, supported_modes)
        if (0x6502, 0) in self._defaults and not self._defaults[(0x6502, 0)]:
            self._defaults[(0x6502, 0)] = dictionary.mode_bits(self._modes)  # the file gives none (Elmo)
        self._cycle_keys = set(dictionary.cycle_keys(self.profile, self.od))
        fixed = self.profile.cycle.fixed_us
        self._fixed_cycle_s = (fixed or dictionary.DEFAULT_CYCLE_US) * 1e-6
        self._power_on_cycle_s: float | None = None
        if sample_time_s is not None:
            if not dictionary.cycle_supported(sample_time_s):
                raise ValueError(f"sample time must be one of {dictionary.SUPPORTED_CYCLES_US} us, "
                                 f"got {sample_time_s!r} s")
            self._power_on_cycle_s = float(sample_time_s)
        self._store = ParameterStore(store_path, dictionary.stored_keys(self.profile, self._defaults))
        self._store_object = self.profile.store.object.key if self.profile.store else (0x1010, 1)
        self._save_signature = self.profile.store.value if self.profile.store else None
        self._unit_keys = {k for k in self._present if k[0] in (0x6076, 0x608F, 0x60A9, 0x6091, 0x6092)}
        t = self.profile.torque
        self._unit_keys |= {r.key for r in (t.rated_torque, t.rated_current) if r is not None}
        self._tuning_keys = self.presentation.tuning_keys()
        self._values: dict[tuple[int, int], Any] = {}
        self._pending: dict[tuple[int, int], Any] = {}
        self.pdo = PdoEngine(self.od, self._values)
        self.state = DeviceState.NOT_READY_TO_SWITCH_ON
        self._power_on()

        #: The epoch clock less perf_counter: the frames' timestamps on this process's clock.
        self._epoch_offset_s = time.time() - time.perf_counter()
        if bus is None and interface == "virtual":
            bus = DatedVirtualBus(channel=channel, **bus_kwargs)  # the TPDOs dated by the timer
        if bus is None:
            bus = can.Bus(interface=interface, channel=channel, **bus_kwargs)
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = self.NOTIFIER_CYCLE_S
        if clock == "lockstep" and isinstance(bus, DatedVirtualBus):
            bus.deliver_in_sender(self.network.listeners)  # answers in the sender's thread
        self.node = canopen.LocalNode(self.node_id, self.od)
        self.network.add_node(self.node)
        self.node.add_read_callback(self._on_sdo_read)
        self.node.add_write_callback(self._on_sdo_write)
        self.network.connect()
        self._rpdo_ids: set[int] = set()
        self._subscribe_rpdos()
        self.network.subscribe(self._values.get((0x1005, 0), 0x80) & 0x7FF, self._on_sync)
        self.network.subscribe(0, self._on_nmt)
        # Boot-up frame, then PRE-OPERATIONAL, which starts the heartbeat (0x1017).
        self.node.nmt.send_command(NMT_RESET_NODE)
        self.node.nmt.send_command(NMT_ENTER_PRE_OPERATIONAL)
        self._priority = ThreadPriority()
        if clock == "realtime":
            self.clock = DriveClock(self._tick, lambda: self.sample_time_s,
                                    name=f"sim-drive-{self.node_id}-clock")
            # a real drive's timer and its bus controller are not delayed by the master's
            # machine: the drive's own threads at real-time priority where the process may
            readers = getattr(self.network.notifier, "_readers", ())
            self._priority.raise_threads([self.clock.thread,
                                          *(r for r in readers if isinstance(r, threading.Thread))])
        if self._sync_watchdog_s is not None:
            self._watchdog = threading.Thread(target=self._watch_sync, daemon=True,
                                              name=f"sim-drive-{self.node_id}-sync-watchdog")
            self._watchdog.start()

    @staticmethod
    def check_arguments(*, eds: str | Path | None = None, profile: DriveProfile | str | Path | None = None,
                        rated_torque_nm: float = DEFAULT_RATED_TORQUE_NM,
                        increments_per_rev: int = DEFAULT_INCREMENTS_PER_REV,
                        torque_constant_nm_per_a: float = DEFAULT_TORQUE_CONSTANT_NM_PER_A) -> None:
        """Raise ValueError for a file, profile or default the drive cannot present, before any
        bus is opened (``sim-drive`` then exits 2, not 4)."""
        _check_positive(rated_torque_nm, increments_per_rev, torque_constant_nm_per_a)
        p = dictionary.as_profile(profile, eds)
        od = dictionary.load_dictionary(eds, p, 1)
        values = dictionary.power_on_values(od)
        pres = Presentation(p, float(rated_torque_nm), int(increments_per_rev), float(torque_constant_nm_per_a))
        pres.fill_defaults(values, set(values), dictionary.unset_keys(od))
        pres.units(values)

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
        if self.clock is not None:
            self.clock.stop()
        self._priority.restore()
        self.node.nmt.stop_heartbeat()
        self.network.disconnect()

    def __enter__(self) -> SimulatedDrive:  # noqa: PYI034 - typing.Self needs Python 3.11
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _power_on(self) -> None:
        """Application reset: defaults, then stored values; SWITCH ON DISABLED.

        The mechanics do not reset with the firmware: after an NMT reset node the axis is
        where it was (if the cycle changed, the next cycle rebuilds the physics, keeping its state).
        """
        self._values.clear()
        self._values.update(self._defaults)
        self._values.update(self._store.saved)
        self.presentation.fill_defaults(self._values, self._present, self._unset)
        if self._power_on_cycle_s is not None:
            self._fixed_cycle_s = self._power_on_cycle_s
            dictionary.set_cycle(self.profile, self._values, self._power_on_cycle_s)
        elif self.profile.cycle.kind == "period_us" and (0x1006, 0) in self._values and \
                not self._values[(0x1006, 0)]:
            self._values[(0x1006, 0)] = dictionary.DEFAULT_CYCLE_US  # 0: "not used" (Elmo's file)
        self.pdo.invalidate()
        self._pending.clear()
        self.cycles = 0
        self._syncs = 0
        self.time_s = 0.0
        self._units = self.presentation.units(self._values)
        self.loop = VelocityLoop(biquads=[BiquadFilter() for _ in self.profile.slots("forward")],
                                 setpoint_biquads=[BiquadFilter() for _ in self.profile.slots("command")])
        self._sync_loop_parameters()
        if getattr(self, "simulator", None) is None:  # power-on, not a reset node
            self.simulator = PlantSimulator(self.plant, self.sample_time_s, seed=self._seed)
            self._measurement = Measurement(0.0, 0.0, 0.0)
        self._controlword = 0
        self.torque_demand_nm = 0.0
        self._clipped = False
        # transition 1 (NOT READY TO SWITCH ON -> SWITCH ON DISABLED) is automatic
        self._set_state(DeviceState.SWITCH_ON_DISABLED)
        self._publish()

    # --- object values -------------------------------------------------------------------
    def value(self, index: int, subindex: int = 0) -> Any:
        """Current value of an object (the number the SDO server would answer, in bus units)."""
        with self._lock:
            return self._values[(index, subindex)]

    @property
    def sample_time_s(self) -> float:
        """Cycle time Ts, s (the profile's cycle object: 0x1006, 0x60C2, or fixed)."""
        return dictionary.cycle_of(self.profile, self._values, self._fixed_cycle_s)

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    @property
    def rated_torque_nm(self) -> float:
        """The torque reference of the per mille (0x6076, or what the drive filled in), Nm."""
        return self._units.rated_torque_nm

    @property
    def max_torque_nm(self) -> float:
        """Tmax, Nm: 0x6072 (per mille of the rated torque), or the default where there is none."""
        return self.presentation.max_torque_nm(self._values, self._units)

    def _sync_loop_parameters(self) -> None:
        kp, ti, filters, command = self.presentation.loop_parameters(self._values, self._units,
                                                                     self.sample_time_s)
        self.loop.kp, self.loop.ti = kp, ti
        self.loop.sample_time_s = self.sample_time_s
        for bq, coefficients in zip(self.loop.biquads + self.loop.setpoint_biquads,
                                    tuple(filters) + tuple(command)):
            bq.b0, bq.b1, bq.b2, bq.a1, bq.a2 = coefficients

    # --- SDO -----------------------------------------------------------------------------
    def _on_sdo_read(self, index: int, subindex: int, od) -> Any:
        with self._lock:
            return self._values.get((index, subindex))

    def _on_sdo_write(self, index: int, subindex: int, od, data: bytes) -> None:
        value = od.decode_raw(data)
        key = (index, subindex)
        with self._lock:
            self._check_write(index, subindex, value)
            self._values[key] = value
            if key == self._store_object:
                self._values[key] = 1  # reads back as "saves on command"
                self._store.save(self._values)
            elif key == (0x1011, 1):
                self._values[key] = 1
                self._store.clear()  # CiA 301: the defaults take effect at the next reset node
            elif index == 0x6040:
                self._apply_controlword(value)
            elif index == 0x6060:
                self._apply_mode()
            elif is_pdo_parameter(index):
                self.pdo.invalidate()
                self._subscribe_rpdos()
            if key in self._unit_keys:
                self._units = self.presentation.units(self._values)
            if key in self._tuning_keys or key in self._unit_keys or key in self._cycle_keys:
                self._sync_loop_parameters()

    def _check_write(self, index: int, subindex: int, value: Any) -> None:
        """Raise SdoAbortedError for a value the drive cannot take."""
        key = (index, subindex)
        if isinstance(value, float) and not math.isfinite(value):
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if key in self._tuning_keys:
            self.presentation.check_tuning_write(self._values, index, subindex, value)
        if key in self._cycle_keys:
            trial = dict(self._values)
            trial[key] = value
            ts = dictionary.cycle_of(self.profile, trial, self._fixed_cycle_s)
            ok = dictionary.cycle_supported(ts) if self.profile.cycle.kind == "period_us" else (
                MIN_INTERPOLATION_S <= ts <= MAX_INTERPOLATION_S)
            if not ok:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            if self.state.torque_enabled:
                raise SdoAbortedError(ABORT_DEVICE_STATE)
        if index == 0x6060 and value not in self._modes:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if key == self._store_object and value != self._save_signature:
            raise SdoAbortedError(ABORT_CANNOT_STORE)
        if key == (0x1011, 1) and value != LOAD_SIGNATURE:
            raise SdoAbortedError(ABORT_CANNOT_STORE)
        if is_pdo_parameter(index):
            self.pdo.check_write(index, subindex, value)

    def _change_cycle_time(self) -> None:
        """New physics at the new Ts with the state of the old one.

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
            elif command == NMT_RESET_COMMUNICATION:
                # CiA 301: the communication objects (0x1000..0x1FFF) to their power-on values
                for key in [k for k in self._values if 0x1000 <= k[0] <= 0x1FFF]:
                    self._values[key] = self._store.saved.get(key, self._defaults[key])
                self.pdo.invalidate()
            if command in (NMT_RESET_NODE, NMT_RESET_COMMUNICATION):
                self._subscribe_rpdos()
                self.node.nmt.send_command(NMT_RESET_NODE)  # boot-up frame
                self.node.nmt.send_command(NMT_ENTER_PRE_OPERATIONAL)
            if self.nmt_state != "OPERATIONAL" and self.state in (
                    DeviceState.OPERATION_ENABLED, DeviceState.QUICK_STOP_ACTIVE):
                self._set_state(DeviceState.SWITCH_ON_DISABLED)  # lost the process data: disable

    # --- the drive's cycle -----------------------------------------------------------------
    def cycle(self) -> Measurement:
        """One cycle Ts: torque demand of the mode, physics, limits; return the measurement.

        Called on every SYNC (after latching the RPDOs); public so a test or a script without
        a bus master can clock the drive itself.
        """
        with self._lock:
            ts = self.sample_time_s  # the cycle objects cannot change while the lock is held
            if self.simulator.sample_time_s != ts:
                self._change_cycle_time()
            tau = self._torque_demand()
            self.torque_demand_nm = tau
            self._measurement = self.simulator.step(tau)
            self.cycles += 1
            if self.clock is None:
                self._last_cycle = time.monotonic()
            self.time_s += ts
            if self.state in (DeviceState.OPERATION_ENABLED, DeviceState.QUICK_STOP_ACTIVE):
                self._check_limits()
            if self.state is DeviceState.QUICK_STOP_ACTIVE and self.simulator.stuck:
                self._set_state(DeviceState.SWITCH_ON_DISABLED)  # quick stop option 2: stopped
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
                    if self._closed or self.state is not DeviceState.OPERATION_ENABLED:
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
        mode = self._values.get((0x6061, 0), 0)
        t_max = self.max_torque_nm
        if mode == dictionary.MODE_CST:
            tau = self.presentation.torque_command_nm(self._values, self._units)
            clipped = min(max(tau, -t_max), t_max)
            self._clipped = clipped != tau
            return clipped
        if mode == dictionary.MODE_CSV:
            w_ref = self.presentation.velocity_target_rad_s(self._values, self._units)
            offset = self.presentation.torque_offset_nm(self._values, self._units)
            tau, self._clipped = self.loop.step(w_ref, self._measurement.velocity_rad_s, t_max, offset)
            return tau
        return 0.0

    def _check_limits(self) -> None:
        m = self._measurement
        if self.presentation.over_speed(self._values, self._units, m.velocity_rad_s):
            self.fault(EMCY_OVER_SPEED, TRIP_OVER_SPEED)
            return
        if self.presentation.outside_position_limit(self._values, self._units, m.position_rad):
            self.fault(EMCY_POSITION_LIMIT, TRIP_POSITION_LIMIT)

    def fault(self, emcy_code: int, trip: int = 0) -> None:
        """Fault reaction: zero torque from now on, state FAULT, EMCY ``emcy_code``."""
        with self._lock:
            self._values[(0x603F, 0)] = emcy_code
            self._values[(0x1001, 0)] = ERROR_REGISTER_GENERIC
            # transitions 13 and 14 at once: the reaction (zero torque) takes no time here
            self._set_state(DeviceState.FAULT)
            logger.info("drive %d fault 0x%04X", self.node_id, emcy_code)
            self.node.emcy.send(emcy_code, ERROR_REGISTER_GENERIC, bytes([trip, 0, 0, 0, 0]))

    def _apply_controlword(self, controlword: int) -> None:
        command = decode_command(controlword, self._controlword, self.state)
        self._controlword = controlword
        new = next_state(self.state, command)
        if new is self.state:
            return
        if self.state is DeviceState.FAULT:  # transition 15: fault reset
            self._values[(0x603F, 0)] = 0
            self._values[(0x1001, 0)] = 0
            self.node.emcy.reset()
        if new is DeviceState.OPERATION_ENABLED:
            self.loop.reset()
        self._set_state(new)

    def _apply_mode(self) -> None:
        mode = self._values[(0x6060, 0)]
        if mode != self._values.get((0x6061, 0)):
            self.loop.reset()
        self._values[(0x6061, 0)] = mode

    def _set_state(self, state: DeviceState) -> None:
        if state is DeviceState.OPERATION_ENABLED and self.state is not DeviceState.OPERATION_ENABLED:
            self._last_cycle = time.monotonic()  # the watchdog counts from entering it
        self.state = state
        self._values[(0x6041, 0)] = statusword(state, internal_limit=self._clipped)

    def _publish(self) -> None:
        """Measured values into the objects the TPDOs and the SDO server read."""
        self._values[(0x6041, 0)] = statusword(self.state, internal_limit=self._clipped)
        self.presentation.publish(self._values, self._units, self._measurement)
