"""A session with one CiA 402 drive: connect, torque axis, velocity step, tuning, safe stop.

Services:

* SDO, NMT, heartbeat and EMCY with the canopen package (a ``RemoteNode`` built from the EDS;
  canopen's Notifier is the only one on the bus; SDO requests serialised by a lock).
* Cyclic process data with the frames of ``dbc/drive.dbc`` (:mod:`.pdo`): per cycle RPDO1
  (and RPDO2 where it changes), then SYNC, then the drive's TPDO1 and TPDO2 of that cycle,
  waited for on an Event set by the TPDO callbacks in the Notifier thread.

Pacing (``pacing=``):

``"lockstep"``
    the next SYNC goes out as soon as the TPDOs of the last cycle are in: the experiment runs
    as fast as the drive answers (the simulated drive; its machine time is then independent of
    the wall time).
``"realtime"``
    SYNC every Ts by the clock (``time.perf_counter``, ``time.sleep``): real drives, whose
    physics run in real time. A cycle whose TPDOs come later than the next SYNC date moves the
    grid (counted in :attr:`DriveSession.overruns`).
``None`` (default)
    ``"lockstep"`` on python-can's virtual bus, else ``"realtime"``.

Every failure of a cyclic exchange (TPDO missing past the cycle timeout, statusword fault or
another state than OPERATION ENABLED, EMCY, heartbeat lost or not OPERATIONAL, bus error)
first brings the drive to zero torque and disabled (:meth:`DriveSession.safe_stop`) and then
raises the matching :mod:`commissioning.errors` exception.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
import numpy as np
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from ..axis import Axis
from ..errors import (
    BusError,
    CommissioningError,
    CommunicationTimeoutError,
    DriveFaultError,
    DriveNotFoundError,
    ParameterWriteError,
    UsageError,
)
from . import cia402
from .cia402 import (
    SW_OPERATION_ENABLED,
    SW_OPERATION_ENABLED_MASK,
    Command,
    Mode,
    State,
)
from .network import LoggingNetwork, TrafficLog, bus_channel_name, is_virtual
from .pdo import load_process_data

logger = logging.getLogger(__name__)

PACINGS = ("lockstep", "realtime")

#: NMT states of the heartbeat, by number.
NMT_STATES = {0: "INITIALISING", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}
NMT_OPERATIONAL = 5

#: Tuning objects (docs/drive-interface.md): PI 0x2100 sub 1 Kp, sub 2 Ti; biquads 0x2101..0x2104.
PI_INDEX = 0x2100
BIQUAD_INDICES = (0x2101, 0x2102, 0x2103, 0x2104)
BIQUAD_FIELDS = ("b0", "b1", "b2", "a1", "a2")
#: The speed set-point filter (velocity command filter) of the simulated drive: two biquads.
SETPOINT_BIQUAD_INDICES = (0x2105, 0x2106)
PASS_THROUGH = (1.0, 0.0, 0.0, 0.0, 0.0)
#: Order in which a biquad's sub-indices are written: a1 to 0 first, then a2, a1, the b's.
#: Every intermediate denominator z^2 + a1 z + a2 is then stable when the old and the new one
#: are ((0, a2_old) and (0, a2_new) lie inside the stability triangle), so a drive that checks
#: stability on each write accepts every step of a valid update.
_BIQUAD_WRITE_ORDER = ((4, "zero"), (5, "new"), (4, "new"), (1, "new"), (2, "new"), (3, "new"))

EMCY_LIMIT_TRIPS = {1: "over-speed", 2: "software position limit"}

_REAL64 = struct.Struct("<d")


@dataclass(frozen=True)
class DriveLimits:
    """Limits the drive reports, SI.

    Attributes
    ----------
    torque_nm : float
        0x6072 (per mille of 0x6076) in Nm.
    speed_rad_s : float
        0x6080 (rpm) in rad/s.
    position_min_rad, position_max_rad : float or None
        0x607D sub 1 and 2 in rad; ``None`` when the drive's software limits are off (min >= max).
    """

    torque_nm: float
    speed_rad_s: float
    position_min_rad: float | None
    position_max_rad: float | None


@dataclass(frozen=True)
class DriveInfo:
    """What :meth:`DriveSession.connect` found.

    Attributes
    ----------
    identity : dict
        0x1018: ``vendor_id``, ``product_code``, ``revision``, ``serial`` (ints; absent when the
        drive refuses the sub-index).
    device_name : str
        0x1008 ("" when the drive has none).
    nmt_state : str
        From the heartbeat ("PRE-OPERATIONAL", "OPERATIONAL", ...; "UNKNOWN" without heartbeat).
    state : str
        CiA 402 state from 0x6041 (:class:`~commissioning.bus.cia402.State` value).
    limits : DriveLimits
    sample_time_s : float
        0x1006 in s.
    """

    identity: dict
    device_name: str
    nmt_state: str
    state: str
    limits: DriveLimits
    sample_time_s: float


class _NoTpdo(Exception):
    """Internal: the TPDOs of a cycle did not come in time."""


class CanTorqueAxis(Axis):
    """The drive in cyclic synchronous torque over CAN: one :meth:`apply` is one SYNC cycle.

    Made by :meth:`DriveSession.torque_axis`. A failure inside :meth:`apply` has already
    stopped the drive safely when it is raised; :attr:`trace` keeps every completed cycle.
    """

    def __init__(self, session: DriveSession):
        super().__init__(session.sample_time_s)
        self._session = session

    def _apply(self, torque_nm: float) -> tuple[float, float]:
        return self._session._torque_cycle(torque_nm)

    def safe_stop(self) -> None:
        self._session.safe_stop()


class DriveSession:
    """One drive at ``node_id`` on an open python-can ``bus`` (see the module docstring).

    Parameters
    ----------
    bus : can.BusABC
        Open bus (:func:`commissioning.bus.open_bus`); it stays the caller's: :meth:`close` does
        not shut it down. canopen's Notifier is started on it, so it must not have another.
    node_id : int
        CANopen node id 1..127.
    pacing : {"lockstep", "realtime"} or None
        SYNC pacing; ``None``: lockstep on the virtual bus, realtime elsewhere.
    log_file : path-like or None
        Write the whole bus traffic there with ``can.Logger`` (format from the suffix).
    tpdo_timeout_s : float
        Longest wait, s, for the TPDOs of a cycle after its SYNC (in lockstep at least
        :attr:`lockstep_min_timeout_s`; see :attr:`cycle_timeout_s`).
    sdo_timeout_s : float
        SDO response timeout, s.
    eds_path : path-like or None
        Object dictionary of the drive; default the contract's ``sim/data/drive.eds``.
    dbc_path : path-like or None
        Process-data frames; default ``dbc/drive.dbc``.
    """

    #: In lockstep the TPDO deadline has no physical meaning (the drive's time only advances on
    #: SYNC), it only detects a silent drive; the host may stall a thread for 100+ ms under load
    #: (measured: 154 ms worst of 30000 cycles, load 4 on 2 cores). So in lockstep the wait is
    #: at least this long, s. Realtime pacing uses ``tpdo_timeout_s`` as given.
    lockstep_min_timeout_s = 1.0
    #: Longest time, s, for CiA 402 to reach OPERATION ENABLED (and the mode) after the request.
    enable_timeout_s = 1.0
    #: The heartbeat counts as lost after this many producer periods (0x1017) without one ...
    heartbeat_timeout_periods = 3.0
    #: ... but never less than this, s.
    heartbeat_timeout_min_s = 0.5
    #: A heartbeat saying "not OPERATIONAL" this soon after our NMT start may have been sent
    #: before the drive took the command; it is not an alarm, s.
    heartbeat_grace_s = 0.05
    #: SDO timeout, s, for the write of 0x1006: a drive may re-plan its cycle before it answers
    #: (the simulated drive takes up to 0.3 s).
    sample_time_sdo_timeout_s = 2.0

    def __init__(self, bus: can.BusABC, node_id: int = 1, pacing: str | None = None, log_file=None,
                 tpdo_timeout_s: float = 0.1, sdo_timeout_s: float = 0.5, eds_path=None, dbc_path=None):
        if not (isinstance(node_id, int) and 1 <= node_id <= 127):
            raise UsageError(f"node id must be an integer 1..127, got {node_id!r}")
        if pacing is None:
            pacing = "lockstep" if is_virtual(bus) else "realtime"
        if pacing not in PACINGS:
            raise UsageError(f"pacing must be one of {', '.join(PACINGS)}, got {pacing!r}")
        for name, value in (("tpdo_timeout_s", tpdo_timeout_s), ("sdo_timeout_s", sdo_timeout_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise UsageError(f"{name} must be a positive number of seconds, got {value!r}")
        self.bus = bus
        self.node_id = node_id
        self.pacing = pacing
        self.tpdo_timeout_s = float(tpdo_timeout_s)
        self.sdo_timeout_s = float(sdo_timeout_s)
        self.pd = load_process_data(node_id, dbc_path)
        if eds_path is None:
            from sim import EDS_PATH  # the contract's object dictionary

            eds_path = EDS_PATH
        self.eds_path = Path(eds_path)
        try:
            node = canopen.RemoteNode(node_id, str(self.eds_path))
        except Exception as e:  # canopen/configparser raise various types on a bad file
            raise UsageError(f"cannot load the object dictionary {self.eds_path}: {e}") from e
        node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout_s
        self.node = node

        # state shared with the Notifier thread (written there, read here after the Event)
        self._want = 0  # bit 0: TPDO1 of this cycle awaited, bit 1: TPDO2
        # Hand-off from the Notifier thread: held while a cycle's TPDOs are awaited, released by
        # the callback that completes the pair (a bare Lock is cheaper than an Event here).
        self._rx_done = threading.Lock()
        self._rx_done.acquire()
        self._sw = 0
        self._mode_display = 0
        self._torque_raw = 0
        self._velocity_raw = 0
        self._position_raw = 0
        self._alarm = False  # set by EMCY / heartbeat callbacks while cyclic
        self._emcy: canopen.emcy.EmcyError | None = None
        self.emcy_log: list = []
        self._hb_event = threading.Event()
        self._hb_state: int | None = None
        self._hb_time = 0.0
        self._hb_timeout_s = 0.0  # 0: not monitored
        self._nmt_start_time = -math.inf
        #: Counters: SYNCs sent, TPDO1/TPDO2 received, TPDOs that came unasked (late/duplicate).
        self.stats = {"sync": 0, "tpdo1": 0, "tpdo2": 0, "unexpected_tpdo": 0, "bad_tpdo": 0}
        self.overruns = 0
        #: True when the last safe stop was acknowledged by the drive (its SDO answers).
        self.stop_confirmed = False

        self._log = None
        self._closed = False
        self._cyclic_mode: Mode | None = None  # mode while we hold the drive enabled
        self._safe = False  # True after a completed safe stop, until the next enable
        self._in_safe_stop = False
        self._connected = False
        self.sample_time_s: float | None = None
        self.heartbeat_period_s: float | None = None
        self._sdo_lock = threading.RLock()
        self._next_sync = None

        self._rpdo1 = can.Message(arbitration_id=self.pd.rpdo1.cob_id, is_extended_id=False,
                                  data=bytearray(self.pd.rpdo1.dlc))
        self._rpdo2 = can.Message(arbitration_id=self.pd.rpdo2.cob_id, is_extended_id=False,
                                  data=bytearray(self.pd.rpdo2.dlc))
        self._sync = can.Message(arbitration_id=self.pd.sync_cob_id, is_extended_id=False, data=bytearray())
        self._pack_r1 = self.pd.rpdo1.struct.pack_into
        self._pack_r2 = self.pd.rpdo2.struct.pack_into
        self._unpack_t1 = self.pd.tpdo1.struct.unpack
        self._unpack_t2 = self.pd.tpdo2.struct.unpack
        self._torque_scale = self.pd.rpdo1.scale("torque_fine_nm")
        self._velocity_target_scale = self.pd.rpdo2.scale("target_velocity_rad_s")
        self._torque_actual_scale = self.pd.tpdo1.scale("torque_actual_nm")
        self._velocity_scale = self.pd.tpdo2.scale("velocity_rad_s")
        self._position_scale = self.pd.tpdo2.scale("position_rad")
        self._pack_r2(self._rpdo2.data, 0, 0, 0)

        if log_file is not None:
            self._log = TrafficLog(log_file, bus_channel_name(bus))
        self.network = LoggingNetwork(bus, self._log)
        self.network.add_node(node)
        self.network.subscribe(self.pd.tpdo1.cob_id, self._on_tpdo1)
        self.network.subscribe(self.pd.tpdo2.cob_id, self._on_tpdo2)
        node.emcy.add_callback(self._on_emcy)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)
        self._bus_send = bus.send
        try:
            self.network.connect()
        except (ValueError, can.CanError) as e:  # ValueError: the bus already has a Notifier
            if self._log is not None:
                self._log.stop()
            raise BusError(f"cannot listen on the CAN bus: {e}") from e

    # ------------------------------------------------------------------ context, close
    def __enter__(self) -> DriveSession:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def close(self) -> None:
        """Safe stop if we hold the drive enabled, stop listening, close the log; safe twice.

        The bus is left open (it is the caller's).
        """
        if self._closed:
            return
        try:
            if self._cyclic_mode is not None or not self._safe and self._connected:
                self.safe_stop()
        finally:
            self._closed = True
            for step in (self.network.stop_notifier, self._detach):
                try:
                    step()
                except Exception:
                    logger.exception("closing the CANopen network failed")
            if self._log is not None:
                self._log.stop()

    def _detach(self) -> None:
        for cob_id in (self.pd.tpdo1.cob_id, self.pd.tpdo2.cob_id):
            self.network.subscribers.pop(cob_id, None)
        if self.node_id in self.network:
            del self.network[self.node_id]

    # ------------------------------------------------------------------ Notifier-thread callbacks
    def _on_tpdo1(self, can_id, data, timestamp) -> None:
        try:
            self._sw, self._mode_display, self._torque_raw = self._unpack_t1(data)
        except struct.error:
            self.stats["bad_tpdo"] += 1
            return
        self.stats["tpdo1"] += 1
        want = self._want
        if want & 1:
            want &= 2
            self._want = want
            if not want:
                self._release()
        else:
            self.stats["unexpected_tpdo"] += 1

    def _on_tpdo2(self, can_id, data, timestamp) -> None:
        try:
            self._velocity_raw, self._position_raw = self._unpack_t2(data)
        except struct.error:
            self.stats["bad_tpdo"] += 1
            return
        self.stats["tpdo2"] += 1
        want = self._want
        if want & 2:
            want &= 1
            self._want = want
            if not want:
                self._release()
        else:
            self.stats["unexpected_tpdo"] += 1

    def _release(self) -> None:
        try:
            self._rx_done.release()
        except RuntimeError:  # already released (cannot happen with the _want bookkeeping)
            pass

    def _on_emcy(self, entry) -> None:
        self.emcy_log.append(entry)
        if entry.code & 0xFF00:  # 0x00xx is "error reset / no error"
            if self._emcy is None:
                self._emcy = entry
            self._alarm = True

    def _on_heartbeat(self, state: int) -> None:
        self._hb_time = time.monotonic()
        self._hb_state = state
        if state != NMT_OPERATIONAL and self._cyclic_mode is not None \
                and self._hb_time - self._nmt_start_time > self.heartbeat_grace_s:
            self._alarm = True  # not a heartbeat sent before our NMT start took effect
        self._hb_event.set()

    # ------------------------------------------------------------------ SDO helpers
    def _sdo_read(self, index: int, subindex: int | None = None):
        """Read an object by SDO (decoded with the EDS data type)."""
        with self._sdo_lock:
            try:
                var = self.node.sdo[index] if subindex is None else self.node.sdo[index][subindex]
                return _retry_unexpected(lambda: var.raw)
            except SdoCommunicationError as e:
                raise CommunicationTimeoutError(
                    f"no SDO answer from node {self.node_id} reading {_od_name(index, subindex)}: {e}") from e
            except can.CanError as e:
                raise BusError(f"CAN bus failed during an SDO read: {e}") from e
            except KeyError as e:
                raise UsageError(f"{_od_name(index, subindex)} is not in the object dictionary {self.eds_path}") from e

    def _sdo_write(self, index: int, subindex: int | None, value) -> None:
        """Write an object by SDO (encoded with the EDS data type); SdoAbortedError passes through."""
        with self._sdo_lock:
            try:
                var = self.node.sdo[index] if subindex is None else self.node.sdo[index][subindex]
                _retry_unexpected(lambda: setattr(var, "raw", value))
            except SdoCommunicationError as e:
                raise CommunicationTimeoutError(
                    f"no SDO answer from node {self.node_id} writing {_od_name(index, subindex)}: {e}") from e
            except can.CanError as e:
                raise BusError(f"CAN bus failed during an SDO write: {e}") from e
            except KeyError as e:
                raise UsageError(f"{_od_name(index, subindex)} is not in the object dictionary {self.eds_path}") from e

    def _sdo_download(self, index: int, subindex: int, data: bytes) -> None:
        with self._sdo_lock:
            try:
                _retry_unexpected(lambda: self.node.sdo.download(index, subindex, data))
            except SdoCommunicationError as e:
                raise CommunicationTimeoutError(
                    f"no SDO answer from node {self.node_id} writing {_od_name(index, subindex)}: {e}") from e
            except can.CanError as e:
                raise BusError(f"CAN bus failed during an SDO write: {e}") from e

    def _sdo_upload(self, index: int, subindex: int) -> bytes:
        with self._sdo_lock:
            try:
                return _retry_unexpected(lambda: self.node.sdo.upload(index, subindex))
            except SdoCommunicationError as e:
                raise CommunicationTimeoutError(
                    f"no SDO answer from node {self.node_id} reading {_od_name(index, subindex)}: {e}") from e
            except can.CanError as e:
                raise BusError(f"CAN bus failed during an SDO read: {e}") from e

    def _read_optional(self, index, subindex=None, default=None):
        try:
            return self._sdo_read(index, subindex)
        except (SdoAbortedError, UsageError) as e:
            logger.info("%s not readable: %s", _od_name(index, subindex), e)
            return default

    # ------------------------------------------------------------------ connect
    def connect(self, timeout_s: float = 2.0) -> DriveInfo:
        """Find the drive and read what the tool needs to know about it.

        Waits for a heartbeat or an SDO answer (up to ``timeout_s``), then reads the identity
        0x1018, the device name 0x1008, the statusword 0x6041, the limits 0x6072/0x6076,
        0x6080, 0x607D, the cycle 0x1006 and the heartbeat period 0x1017.

        Raises
        ------
        DriveNotFoundError
            Nothing answered at the node id within ``timeout_s``.
        """
        self._check_open()
        deadline = time.monotonic() + timeout_s
        answered = False
        while not answered:
            try:
                self._sdo_read(0x1000)
                answered = True
            except SdoAbortedError:
                answered = True  # an abort is an answer
            except CommunicationTimeoutError:
                if time.monotonic() >= deadline:
                    what = "a heartbeat but no SDO answer" if self._hb_event.is_set() else "no heartbeat, no SDO answer"
                    raise DriveNotFoundError(
                        f"no drive at node {self.node_id} ({what} within {timeout_s:g} s)") from None
        identity = {}
        for sub, key in ((1, "vendor_id"), (2, "product_code"), (3, "revision"), (4, "serial")):
            value = self._read_optional(0x1018, sub)
            if value is not None:
                identity[key] = int(value)
        device_name = self._read_optional(0x1008, None, "") or ""
        hb_ms = self._read_optional(0x1017, None, 0) or 0
        self.heartbeat_period_s = hb_ms / 1000.0 if hb_ms else None
        if not self._hb_event.is_set() and self.heartbeat_period_s:
            self._hb_event.wait(min(max(deadline - time.monotonic(), 0.0), 2.5 * self.heartbeat_period_s))
        nmt_state = NMT_STATES.get(self._hb_state, "UNKNOWN") if self._hb_event.is_set() else "UNKNOWN"
        state = self.read_state()
        self.limits = self.read_limits()
        self.sample_time_s = self._read_sample_time()
        self._connected = True
        return DriveInfo(identity, str(device_name), nmt_state, state.value, self.limits, self.sample_time_s)

    def read_state(self) -> State:
        """The CiA 402 state, from the statusword 0x6041 read by SDO."""
        sw = self._sdo_read(0x6041)
        try:
            return cia402.decode_state(sw)
        except cia402.UnknownStatusword as e:
            raise DriveFaultError(str(e)) from None

    def read_limits(self) -> DriveLimits:
        """0x6072 (with 0x6076), 0x6080, 0x607D in SI (see :class:`DriveLimits`)."""
        max_torque_permille = self._sdo_read(0x6072)
        rated_mnm = self._sdo_read(0x6076)
        max_rpm = self._sdo_read(0x6080)
        pmin = self._read_optional(0x607D, 1)
        pmax = self._read_optional(0x607D, 2)
        if pmin is None or pmax is None or pmin >= pmax:
            pmin_rad = pmax_rad = None
        else:
            pmin_rad, pmax_rad = pmin * 1e-5, pmax * 1e-5
        return DriveLimits(torque_nm=max_torque_permille / 1000.0 * rated_mnm * 1e-3,
                           speed_rad_s=max_rpm * 2.0 * math.pi / 60.0,
                           position_min_rad=pmin_rad, position_max_rad=pmax_rad)

    def _read_sample_time(self) -> float:
        us = self._sdo_read(0x1006)
        if not us:
            raise DriveFaultError("the drive reports a communication cycle 0x1006 of 0 us")
        return us * 1e-6

    def _ensure_connected(self) -> None:
        self._check_open()
        if not self._connected:
            self.connect()

    def _check_open(self) -> None:
        if self._closed:
            raise UsageError("the drive session is closed")

    # ------------------------------------------------------------------ sample time
    def set_sample_time(self, sample_time_s: float) -> None:
        """Write the communication cycle 0x1006 (whole microseconds).

        Raises
        ------
        UsageError
            Not a whole number of microseconds, or the drive refused it (SDO abort).
        """
        self._check_open()
        if not (isinstance(sample_time_s, (int, float)) and math.isfinite(sample_time_s) and sample_time_s > 0):
            raise UsageError(f"sample time must be a positive number of seconds, got {sample_time_s!r}")
        us = round(sample_time_s * 1e6)
        if us < 1 or abs(us * 1e-6 - sample_time_s) > 1e-12 + 1e-9 * sample_time_s:
            raise UsageError(f"sample time {sample_time_s!r} s is not a whole number of microseconds")
        try:
            with self._sdo_lock:
                self.node.sdo.RESPONSE_TIMEOUT = max(self.sdo_timeout_s, self.sample_time_sdo_timeout_s)
                try:
                    self._sdo_write(0x1006, None, us)
                finally:
                    self.node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout_s
        except SdoAbortedError as e:
            raise UsageError(f"the drive refuses a sample time of {sample_time_s * 1e3:g} ms "
                             f"(0x1006 = {us} us; SDO abort 0x{e.code:08X}: {_abort_text(e)})") from e
        self.sample_time_s = us * 1e-6

    # ------------------------------------------------------------------ cyclic exchange
    @property
    def cycle_timeout_s(self) -> float:
        """The wait for a cycle's TPDOs, s: ``tpdo_timeout_s``, floored by
        :attr:`lockstep_min_timeout_s` in lockstep."""
        if self.pacing == "lockstep":
            return max(self.tpdo_timeout_s, self.lockstep_min_timeout_s)
        return self.tpdo_timeout_s

    def _send(self, msg: can.Message) -> None:
        try:
            self._bus_send(msg)
        except can.CanError as e:
            raise BusError(f"CAN bus failed on send: {e}") from e
        if self._log is not None:
            self._log.tx(msg)

    def _exchange(self, rpdo2: bool, timeout_s: float) -> None:
        """One cycle: RPDO1 (and RPDO2), SYNC, wait for TPDO1 and TPDO2 (:class:`_NoTpdo` if not)."""
        if self.pacing == "realtime":
            self._pace()
        done = self._rx_done
        done.acquire(False)  # re-take it if a late pair of a timed-out cycle released it
        self._want = 3
        send = self._send
        send(self._rpdo1)
        if rpdo2:
            send(self._rpdo2)
        send(self._sync)
        self.stats["sync"] += 1
        if not done.acquire(True, timeout_s):
            raise _NoTpdo()

    def _pace(self) -> None:
        ts = self.sample_time_s
        now = time.perf_counter()
        if self._next_sync is None:
            self._next_sync = now
        delay = self._next_sync - now
        if delay > 0:
            time.sleep(delay)
        elif delay < -ts:
            self.overruns += 1
            self._next_sync = now
        self._next_sync += ts

    def _torque_cycle(self, torque_nm: float) -> tuple[float, float]:
        """Hot path of :class:`CanTorqueAxis`: one CST cycle; returns (rad/s, rad)."""
        if self._cyclic_mode is not Mode.CYCLIC_SYNCHRONOUS_TORQUE:
            raise UsageError("the torque axis is no longer enabled (safe stop, fault or another mode since)")
        try:
            self._pack_r1(self._rpdo1.data, 0, Command.ENABLE_OPERATION, Mode.CYCLIC_SYNCHRONOUS_TORQUE,
                          round(torque_nm / self._torque_scale))
        except struct.error:
            self._fail(CommissioningError(f"torque command {torque_nm!r} Nm does not fit the PDO"))
        try:
            self._exchange(False, self.cycle_timeout_s)
        except _NoTpdo:
            self._fail_timeout()
        except BusError as e:
            self._fail(e)
        if (self._alarm or (self._sw & SW_OPERATION_ENABLED_MASK) != SW_OPERATION_ENABLED
                or self._mode_display != Mode.CYCLIC_SYNCHRONOUS_TORQUE):
            self._fail_state()
        if self._hb_timeout_s and time.monotonic() - self._hb_time > self._hb_timeout_s:
            self._fail_heartbeat()
        return self._velocity_raw * self._velocity_scale, self._position_raw * self._position_scale

    # ------------------------------------------------------------------ failures
    def _fail(self, exc: CommissioningError):
        """Safe stop, then raise ``exc``."""
        self.safe_stop()
        raise exc

    def _fail_timeout(self):
        missing = [name for bit, name in ((1, "TPDO1"), (2, "TPDO2")) if self._want & bit]
        exc = self.network.notifier.exception if self.network.notifier is not None else None
        if exc is not None:
            err = BusError(f"CAN reception stopped: {exc}")
            err.__cause__ = exc
            self._fail(err)
        self.safe_stop()
        raise CommunicationTimeoutError(
            f"{' and '.join(missing) or 'TPDO'} of node {self.node_id} missing {self.cycle_timeout_s * 1e3:g} ms "
            f"after SYNC {self.stats['sync']}; {self._stop_note()}")

    def _stop_note(self) -> str:
        if self.stop_confirmed:
            return "the drive was stopped (zero torque, disabled)"
        return "the drive did not confirm the safe stop (silent or bus down)"

    def _fail_heartbeat(self):
        age = time.monotonic() - self._hb_time
        self.safe_stop()
        raise DriveNotFoundError(
            f"heartbeat of node {self.node_id} lost (none for {age:.2f} s, expected every "
            f"{self.heartbeat_period_s:g} s); {self._stop_note()}")

    def _fail_state(self):
        sw, mode_display, emcy = self._sw, self._mode_display, self._emcy
        hb_state = self._hb_state
        self.safe_stop()
        try:
            state = cia402.decode_state(sw).value
        except cia402.UnknownStatusword:
            state = f"unknown (statusword 0x{sw:04X})"
        if emcy is not None or sw & cia402.SW_FAULT:
            code = emcy.code if emcy is not None else self._read_error_code()
            raise DriveFaultError(f"drive fault: {describe_emcy(emcy) if emcy is not None else _code_text(code)}; "
                                  f"state {state}; {self._stop_note()}", emcy_code=code)
        if hb_state is not None and hb_state != NMT_OPERATIONAL:
            raise DriveFaultError(f"the drive left NMT OPERATIONAL (heartbeat says "
                                  f"{NMT_STATES.get(hb_state, hb_state)}); {self._stop_note()}")
        if (sw & SW_OPERATION_ENABLED_MASK) != SW_OPERATION_ENABLED:
            raise DriveFaultError(f"the drive left OPERATION ENABLED (now {state}); {self._stop_note()}")
        raise DriveFaultError(f"the drive left the commanded mode (mode display {mode_display}); "
                              f"{self._stop_note()}")

    def _read_error_code(self) -> int | None:
        try:
            return int(self._sdo_read(0x603F))
        except (CommissioningError, SdoAbortedError):
            return None

    # ------------------------------------------------------------------ enable / safe stop
    def _nmt_operational(self) -> None:
        """NMT start unless the heartbeat says OPERATIONAL already.

        In realtime pacing (a real drive, which may take a while to start its PDOs) the
        session then waits, up to 2.5 heartbeat periods, for a heartbeat saying OPERATIONAL;
        on the virtual bus frames are handled in order, so the next SYNC finds it started.
        """
        if self._hb_state == NMT_OPERATIONAL:
            return
        self._hb_event.clear()
        try:
            self._nmt_start_time = time.monotonic()
            self.node.nmt.send_command(0x01)  # start remote node
        except can.CanError as e:
            raise BusError(f"CAN bus failed sending NMT start: {e}") from e
        if self.pacing == "realtime" and self.heartbeat_period_s:
            until = time.monotonic() + 2.5 * self.heartbeat_period_s
            while self._hb_state != NMT_OPERATIONAL and time.monotonic() < until:
                self._hb_event.wait(max(until - time.monotonic(), 0.0))
                self._hb_event.clear()

    def _enable(self, mode: Mode, first_target_velocity_raw: int = 0) -> None:
        """NMT OPERATIONAL, then CiA 402 to OPERATION ENABLED in ``mode`` by PDO cycles.

        Every cycle waits for its TPDO pair (the first one up to ``enable_timeout_s``); a pair
        that does not come ends it with CommunicationTimeoutError (never a SYNC more with a
        pair owed: a late pair could then pass for the next cycle's).
        """
        self._ensure_connected()
        self._alarm = False
        self._emcy = None
        state = self.read_state()
        self._nmt_operational()
        self._pack_r2(self._rpdo2.data, 0, first_target_velocity_raw, 0)
        self._cyclic_mode = None
        self._safe = False
        self._next_sync = None
        deadline = time.monotonic() + self.enable_timeout_s
        cw = cia402.HOLD.get(state, Command.DISABLE_VOLTAGE)
        got_tpdo = False
        try:
            while True:
                if state is State.OPERATION_ENABLED and got_tpdo and self._mode_display == mode:
                    break
                if time.monotonic() > deadline:
                    raise self._refused(state, mode, got_tpdo)
                if state is State.FAULT:
                    cw = Command.DISABLE_VOLTAGE if cw & 0x80 else Command.FAULT_RESET  # a rising edge
                else:
                    cmd = cia402.next_command(state, State.OPERATION_ENABLED)
                    if cmd is not None:
                        cw = cmd
                    elif state is State.OPERATION_ENABLED:
                        cw = Command.ENABLE_OPERATION
                self._pack_r1(self._rpdo1.data, 0, cw, mode, 0)
                timeout = self.cycle_timeout_s if got_tpdo else max(self.cycle_timeout_s, self.enable_timeout_s)
                try:
                    self._exchange(True, timeout)
                except _NoTpdo:
                    raise CommunicationTimeoutError(
                        f"no TPDO pair from node {self.node_id} within {timeout:g} s of SYNC while enabling "
                        f"({'after NMT start' if not got_tpdo else state.value})") from None
                got_tpdo = True
                try:
                    state = cia402.decode_state(self._sw)
                except cia402.UnknownStatusword as e:
                    raise DriveFaultError(str(e)) from None
        except CommissioningError:
            self._cyclic_mode = mode  # so safe_stop disables by PDO as well
            self.safe_stop()
            raise
        self._alarm = False
        self._emcy = None
        self._cyclic_mode = mode
        # heartbeat supervision while cyclic: only for a drive seen producing one
        self._hb_timeout_s = (max(self.heartbeat_timeout_periods * self.heartbeat_period_s,
                                  self.heartbeat_timeout_min_s)
                              if self.heartbeat_period_s and self._hb_state is not None else 0.0)

    def _refused(self, state: State, mode: Mode, got_tpdo: bool) -> CommissioningError:
        if not got_tpdo:
            return CommunicationTimeoutError(
                f"no TPDO from node {self.node_id} within {self.enable_timeout_s:g} s of NMT start and SYNC")
        emcy = self._emcy
        if state is State.OPERATION_ENABLED:
            return DriveFaultError(f"the drive did not switch to mode {mode.value} ({mode.name}); "
                                   f"mode display {self._mode_display}")
        what = f"; last EMCY: {describe_emcy(emcy)}" if emcy is not None else ""
        return DriveFaultError(
            f"the drive refused the transition to OPERATION ENABLED: still {state.value} after "
            f"{self.enable_timeout_s:g} s{what}", emcy_code=emcy.code if emcy is not None else None)

    def safe_stop(self) -> None:
        """Zero torque, then disable (CiA 402 SWITCH ON DISABLED); safe to call twice.

        By PDO when the drive is held in a cyclic mode: one cycle at zero torque (and zero
        target velocity), one with the controlword "disable voltage"; then by SDO: 0x2010,
        0x6071, 0x60FF = 0 and 0x6040 = 0 (disable voltage). A drive in FAULT stays there (no
        torque). Never raises: on a dead bus or a silent drive each step that fails is logged
        and the remaining steps that need an answer are skipped.
        """
        if self._in_safe_stop or self._safe or self._closed:
            return
        self._in_safe_stop = True
        self.stop_confirmed = False
        try:
            self._safe_stop()
        except Exception:
            logger.exception("safe stop of node %d failed", self.node_id)
        finally:
            self._in_safe_stop = False
            self._cyclic_mode = None
            self._safe = True
            self._next_sync = None

    def _safe_stop(self) -> None:
        mode = self._cyclic_mode
        answering = True
        if mode is not None:
            try:
                self._pack_r2(self._rpdo2.data, 0, 0, 0)
                for cw in (Command.ENABLE_OPERATION, Command.DISABLE_VOLTAGE):
                    self._pack_r1(self._rpdo1.data, 0, cw, mode, 0)
                    if answering:
                        try:
                            self._exchange(True, self.tpdo_timeout_s)
                        except _NoTpdo:
                            answering = False
                            logger.warning("safe stop: node %d sends no TPDO", self.node_id)
                    else:  # still tell it, without waiting
                        self._send(self._rpdo1)
                        self._send(self._rpdo2)
                        self._send(self._sync)
            except BusError as e:
                logger.error("safe stop: %s; the drive could not be told to stop", e)
                return
        for index, value in ((0x2010, 0), (0x6071, 0), (0x60FF, 0), (0x6040, int(Command.DISABLE_VOLTAGE))):
            try:
                self._sdo_write(index, None, value)
                if index == 0x6040:
                    self.stop_confirmed = True
            except SdoAbortedError as e:
                logger.warning("safe stop: writing %s refused: %s", _od_name(index, None), e)
            except (CommissioningError, Exception) as e:  # no answer, bus dead: stop trying
                logger.error("safe stop: writing %s failed: %s", _od_name(index, None), e)
                return

    # ------------------------------------------------------------------ torque axis
    def torque_axis(self) -> CanTorqueAxis:
        """NMT OPERATIONAL, CiA 402 OPERATION ENABLED in cyclic synchronous torque (10).

        Returns
        -------
        CanTorqueAxis
            ``apply(torque_nm)`` runs one SYNC cycle (RPDO1: controlword, mode 10, 0x2010 fine
            torque; SYNC; TPDO1 + TPDO2 of that cycle) and returns the measurement.

        Raises
        ------
        DriveFaultError
            The drive faulted or refused a transition.
        CommunicationTimeoutError
            No TPDO came.
        """
        self._enable(Mode.CYCLIC_SYNCHRONOUS_TORQUE)
        return CanTorqueAxis(self)

    # ------------------------------------------------------------------ velocity step
    def velocity_step(self, step_rad_s: float, duration_s: float, sample_time_s: float | None = None, *,
                      hold_s: float | None = None) -> dict[str, np.ndarray]:
        """Closed-loop step in cyclic synchronous velocity (9) with the drive's own loop.

        Holds a zero set-point for ``hold_s`` (default a tenth of ``duration_s``, at least one
        cycle), then ``step_rad_s`` for ``duration_s``; then safe stop.

        Parameters
        ----------
        step_rad_s : float
            Set-point step, rad/s.
        duration_s : float
            Time recorded after the step, s.
        sample_time_s : float or None
            Cycle Ts, s; written to 0x1006 first when it differs from the drive's.
        hold_s : float or None
            Time at zero set-point before the step, s.

        Returns
        -------
        dict of numpy arrays, one value per cycle
            ``time_s`` (k * Ts at the end of cycle k = 1..N; the step starts at
            ``n_hold * Ts``), ``velocity_rad_s`` (0x606C), ``torque_nm`` (0x2011),
            ``setpoint_rad_s`` (the 0x60FF of that cycle).

        Raises
        ------
        DriveFaultError, CommunicationTimeoutError, DriveNotFoundError, BusError
            After a safe stop; the exception's ``record`` attribute holds the arrays so far.
        """
        self._ensure_connected()
        for name, value in (("step_rad_s", step_rad_s), ("duration_s", duration_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise UsageError(f"{name} must be a finite number, got {value!r}")
        if duration_s <= 0:
            raise UsageError(f"duration_s must be positive, got {duration_s!r}")
        if sample_time_s is not None and abs(sample_time_s - self.sample_time_s) > 1e-12:
            self.set_sample_time(sample_time_s)
        ts = self.sample_time_s
        n_hold = max(1, round((0.1 * duration_s if hold_s is None else hold_s) / ts))
        n_total = n_hold + max(1, round(duration_s / ts))
        step_raw = round(step_rad_s / self._velocity_target_scale)
        vel = np.empty(n_total)
        tq = np.empty(n_total)
        sp = np.empty(n_total)
        k = 0
        try:
            try:
                self._pack_r2(self._rpdo2.data, 0, step_raw, 0)
            except struct.error:
                raise UsageError(f"velocity step {step_rad_s!r} rad/s does not fit the PDO") from None
            self._enable(Mode.CYCLIC_SYNCHRONOUS_VELOCITY)
            self._pack_r1(self._rpdo1.data, 0, Command.ENABLE_OPERATION, Mode.CYCLIC_SYNCHRONOUS_VELOCITY, 0)
            vscale, tscale = self._velocity_scale, self._torque_actual_scale
            for k in range(n_total):
                target = 0 if k < n_hold else step_raw
                self._pack_r2(self._rpdo2.data, 0, target, 0)
                try:
                    self._exchange(True, self.cycle_timeout_s)
                except _NoTpdo:
                    self._fail_timeout()
                except BusError as e:
                    self._fail(e)
                if (self._alarm or (self._sw & SW_OPERATION_ENABLED_MASK) != SW_OPERATION_ENABLED
                        or self._mode_display != Mode.CYCLIC_SYNCHRONOUS_VELOCITY):
                    self._fail_state()
                if self._hb_timeout_s and time.monotonic() - self._hb_time > self._hb_timeout_s:
                    self._fail_heartbeat()
                vel[k] = self._velocity_raw * vscale
                tq[k] = self._torque_raw * tscale
                sp[k] = target * self._velocity_target_scale
            k = n_total
        except CommissioningError as e:
            e.record = _step_record(vel, tq, sp, k, ts)
            self.safe_stop()
            raise
        self.safe_stop()
        return _step_record(vel, tq, sp, n_total, ts)

    # ------------------------------------------------------------------ tuning
    def read_tuning(self, setpoint: bool = False) -> dict:
        """PI and biquads from the drive by SDO: ``dict(kp=, ti=, biquads=[(b0, b1, b2, a1, a2)] * 4)``;
        with ``setpoint`` also ``setpoint_biquads`` (0x2105, 0x2106)."""
        self._check_open()
        kp = _REAL64.unpack(self._sdo_upload(PI_INDEX, 1))[0]
        ti = _REAL64.unpack(self._sdo_upload(PI_INDEX, 2))[0]
        out = {"kp": kp, "ti": ti, "biquads": self._read_biquads(BIQUAD_INDICES)}
        if setpoint:
            out["setpoint_biquads"] = self._read_biquads(SETPOINT_BIQUAD_INDICES)
        return out

    def _read_biquads(self, indices) -> list:
        return [tuple(_REAL64.unpack(self._sdo_upload(index, sub))[0] for sub in range(1, 6))
                for index in indices]

    def write_tuning(self, kp: float, ti: float, biquads, setpoint_biquads=None) -> None:
        """Write PI and biquads by SDO, read each back, compare exactly, store (0x1010 'save').

        Parameters
        ----------
        kp : float
            Velocity loop gain 0x2100:1, Nm/(rad/s).
        ti : float
            Integral time 0x2100:2, s (0: no integral action).
        biquads : sequence of up to 4 (b0, b1, b2, a1, a2)
            Into 0x2101.. in order; unused slots written as pass-through (1, 0, 0, 0, 0).
        setpoint_biquads : sequence of up to 2 (b0, b1, b2, a1, a2), optional
            The speed set-point filter, into 0x2105, 0x2106 (unused slots pass-through); None
            leaves those objects alone.

        Raises
        ------
        ParameterWriteError
            On an SDO abort (``abort_code`` set), a read-back mismatch or a failed store. The
            previous parameters are then written back, and the message says whether that
            worked (so a partial set is never left unannounced).
        UsageError
            Malformed arguments (nothing written).
        """
        self._check_open()
        if self._cyclic_mode is not None:
            raise UsageError("the drive is enabled (a torque axis or a velocity step runs): "
                             "safe_stop() before writing the tuning")
        with_setpoint = setpoint_biquads is not None
        new = _tuning_values(kp, ti, biquads, setpoint_biquads)
        old = self.read_tuning(setpoint=with_setpoint)
        old_values = _tuning_values(old["kp"], old["ti"], old["biquads"], old.get("setpoint_biquads"))
        try:
            self._write_verify(new)
            try:
                self._sdo_download(0x1010, 1, b"save")
            except SdoAbortedError as e:
                raise ParameterWriteError(
                    f"storing the parameters (0x1010:1 'save') refused: SDO abort 0x{e.code:08X} "
                    f"({_abort_text(e)})", abort_code=e.code) from e
            except CommissioningError as e:
                raise ParameterWriteError(f"storing the parameters (0x1010:1 'save') failed: {e}") from e
        except (ParameterWriteError, CommunicationTimeoutError, BusError) as e:
            raise ParameterWriteError(f"{e}; {self._roll_back(old_values)}",
                                      abort_code=getattr(e, "abort_code", None)) from e

    def _write_verify(self, values: dict) -> None:
        """Write ``values`` ({(index, sub): float}) in a safe order and read each back."""
        for index, sub, value in _write_sequence(values):
            self._write_real(index, sub, value)
        for (index, sub), value in values.items():
            data = self._sdo_upload(index, sub)
            if bytes(data) != _REAL64.pack(value):
                got = _REAL64.unpack(data)[0] if len(data) == 8 else data.hex()
                raise ParameterWriteError(f"read-back of {_od_name(index, sub)} gives {got!r}, "
                                          f"written {value!r}")

    def _write_real(self, index: int, sub: int, value: float) -> None:
        try:
            self._sdo_download(index, sub, _REAL64.pack(value))
        except SdoAbortedError as e:
            raise ParameterWriteError(f"the drive refused {_od_name(index, sub)} = {value!r}: SDO abort "
                                      f"0x{e.code:08X} ({_abort_text(e)})", abort_code=e.code) from e

    def _roll_back(self, old: dict) -> str:
        try:
            self._write_verify(old)
        except Exception as e:  # report, do not hide the first error
            return (f"writing back the previous parameters failed too ({e}): the drive may hold a "
                    f"PARTIAL set; write the parameters again before running it")
        return "the previous parameters were written back, nothing was stored"

    # ------------------------------------------------------------------ parameters / DCF
    def read_parameters(self) -> list[dict]:
        """Every readable object of the EDS read from the drive by SDO.

        Returns
        -------
        list of dict
            ``index``, ``subindex``, ``name`` (EDS), ``value`` (decoded with the EDS type), in
            object-dictionary order; objects the drive refuses are left out.
        """
        self._check_open()
        rows = []
        for var in _od_variables(self.node.object_dictionary):
            if not var.readable or var.data_type == canopen.objectdictionary.DOMAIN:
                continue
            try:
                value = self._sdo_read(var.index, var.subindex if _is_sub(var) else None)
            except SdoAbortedError as e:
                logger.debug("%s not readable: %s", _od_name(var.index, var.subindex), e)
                continue
            rows.append({"index": var.index, "subindex": var.subindex, "name": _full_name(var), "value": value})
        return rows

    def export_dcf(self, path) -> list[dict]:
        """The drive's current parameters read by SDO, written as a DCF with canopen's export_od.

        Returns the parameters read (:meth:`read_parameters`), for a plain list next to the DCF.
        """
        from canopen.objectdictionary import export_od, import_od

        rows = self.read_parameters()
        od = import_od(str(self.eds_path), self.node_id)
        for row in rows:
            obj = od[row["index"]]
            var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[row["subindex"]]
            var.value = row["value"]
            var.value_raw = None  # canopen formats the value by its data type
        try:
            export_od(od, str(path), doc_type="dcf")
        except OSError as e:
            raise UsageError(f"cannot write the DCF {path}: {e}") from e
        return rows


# ---------------------------------------------------------------------- helpers
#: How often an SDO transfer is repeated after an answer that belongs to another transfer.
SDO_UNEXPECTED_RETRIES = 2


def _retry_unexpected(transfer):
    """Run an SDO transfer; repeat it when canopen saw an answer to someone else's request.

    Another master on the default SDO channel (a second tool, a test's checking client) makes
    its answers arrive in our queue too; canopen then raises "Unexpected response" (and sends
    an abort). The transfers the session makes are idempotent, so asking again is correct.
    Timeouts are not repeated: ``sdo_timeout_s`` bounds them.
    """
    for attempt in range(SDO_UNEXPECTED_RETRIES + 1):
        try:
            return transfer()
        except SdoCommunicationError as e:
            if not str(e).startswith("Unexpected response") or attempt == SDO_UNEXPECTED_RETRIES:
                raise
            logger.info("SDO: %s; asking again", e)


def _step_record(vel, tq, sp, n, ts) -> dict[str, np.ndarray]:
    return {"time_s": np.arange(1, n + 1) * ts, "velocity_rad_s": vel[:n].copy(),
            "torque_nm": tq[:n].copy(), "setpoint_rad_s": sp[:n].copy()}


def _tuning_values(kp, ti, biquads, setpoint_biquads=None) -> dict:
    """{(index, sub): float} of every tuning object, unused biquads as pass-through; the
    set-point biquads only when given."""
    try:
        kp, ti = float(kp), float(ti)
    except (TypeError, ValueError) as e:
        raise UsageError(f"tuning values must be numbers: {e}") from e
    values = {(PI_INDEX, 1): kp, (PI_INDEX, 2): ti}
    values.update(_biquad_values(biquads, BIQUAD_INDICES, "biquad"))
    if setpoint_biquads is not None:
        values.update(_biquad_values(setpoint_biquads, SETPOINT_BIQUAD_INDICES, "set-point biquad"))
    return values


def _biquad_values(biquads, indices, what: str) -> dict:
    try:
        biquads = [tuple(float(c) for c in bq) for bq in (biquads or [])]
    except (TypeError, ValueError) as e:
        raise UsageError(f"tuning values must be numbers: {e}") from e
    if len(biquads) > len(indices):
        raise UsageError(f"the drive has {len(indices)} {what}s, got {len(biquads)}")
    for i, bq in enumerate(biquads):
        if len(bq) != 5:
            raise UsageError(f"{what} {i + 1} needs 5 coefficients (b0, b1, b2, a1, a2), got {len(bq)}")
    biquads += [PASS_THROUGH] * (len(indices) - len(biquads))
    values = {}
    for index, bq in zip(indices, biquads):
        for sub, c in enumerate(bq, start=1):
            values[(index, sub)] = c
    return values


def _write_sequence(values: dict):
    """(index, sub, value) in write order: the PI, then each biquad as in :data:`_BIQUAD_WRITE_ORDER`."""
    seq = [(PI_INDEX, 1, values[(PI_INDEX, 1)]), (PI_INDEX, 2, values[(PI_INDEX, 2)])]
    for index in BIQUAD_INDICES + SETPOINT_BIQUAD_INDICES:
        if (index, 1) not in values:
            continue
        for sub, which in _BIQUAD_WRITE_ORDER:
            seq.append((index, sub, 0.0 if which == "zero" else values[(index, sub)]))
    return seq


def _od_variables(od):
    for obj in od.values():
        if isinstance(obj, canopen.objectdictionary.ODVariable):
            yield obj
        else:
            for sub in obj.values():
                yield sub


def _is_sub(var) -> bool:
    return var.parent is not None and not isinstance(var.parent, canopen.objectdictionary.ObjectDictionary)


def _full_name(var) -> str:
    if _is_sub(var):
        return f"{var.parent.name}.{var.name}"
    return var.name


def _od_name(index: int, subindex: int | None) -> str:
    return f"0x{index:04X}" if subindex is None else f"0x{index:04X}:{subindex}"


def _abort_text(e: SdoAbortedError) -> str:
    text = str(e)
    return text.split(": ", 1)[1] if ": " in text else text


def _code_text(code: int | None) -> str:
    return "statusword fault bit set" + (f" (error code 0x{code:04X})" if code is not None else "")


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
