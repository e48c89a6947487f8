"""A session with one CiA 402 drive: connect, torque axis, velocity step, tuning, safe stop.

The session puts together the protocol's parts, each in its own module:

* :mod:`.sdo`: SDO access (canopen's client behind a lock, retries, the tool's errors);
* :mod:`.watch`: NMT start, heartbeat and EMCY of our node;
* :mod:`.cyclic`: the process data of ``dbc/drive.dbc`` (:mod:`.pdo`) per SYNC cycle, and the
  one per-cycle check;
* :mod:`.power`: CiA 402 enable into a cyclic mode and the safe stop;
* :mod:`.identify`: the first answer, the identity 0x1018 and the profile it chooses, the
  heartbeat period, the units' objects and the supported modes;
* :mod:`.cycle_time`: the cycle object (0x1006, 0x60C2 or the profile's fixed cycle);
* :mod:`.torque_axis`: the method's axis in cyclic synchronous torque;
* :mod:`.velocity_step`: the closed-loop step in cyclic synchronous velocity;
* :mod:`.tuning`: the tuning writer; :mod:`.limits`: the drive's limits and the session's
  lowered max torque; :mod:`.parameters`: the parameter list and DCF.

canopen's Notifier is the only one on the bus.

Pacing (``pacing=``):

``"lockstep"``
    the next SYNC goes out as soon as the TPDOs of the last cycle are in: the experiment runs
    as fast as the drive answers (the simulated drive; its machine time is then independent of
    the wall time).
``"realtime"``
    SYNC every Ts by the clock (``time.perf_counter``, ``time.sleep``), the RPDOs in the window
    after the last TPDOs: real drives, whose physics run in real time. The SYNC dates, late
    SYNCs, lost TPDOs and overruns (the grid moved) are in :attr:`DriveSession.timing`
    (:mod:`.timing`, result.json's ``timing``); the torque axis flags the late and lost cycles
    in its trace's ``cycle`` column.
``None`` (default)
    ``"lockstep"`` on python-can's virtual bus, else ``"realtime"``.

Every failure of a cyclic exchange (TPDO missing past the cycle timeout, statusword fault or
another state than OPERATION ENABLED, EMCY, heartbeat lost or not OPERATIONAL, bus error)
first brings the drive to zero torque and disabled (:meth:`DriveSession.safe_stop`) and then
raises the matching :mod:`commissioning.errors` exception.
"""

from __future__ import annotations

import logging
from pathlib import Path

import can
import canopen
import numpy as np
from canopen.sdo.exceptions import SdoAbortedError

from ..errors import (
    BusError,
    CommissioningError,
    UsageError,
    require_positive,
)
from . import parameters
from .cia402 import Mode, State
from .cycle_time import cycle_spec, read_sample_time, write_sample_time
from .cyclic import PACINGS, CollectorPause, CycleFailure, CyclicExchange, cycle_error
from .identify import (
    DriveInfo,
    choose_profile,
    read_heartbeat_period_s,
    read_identity,
    read_supported_modes,
    read_units,
    wait_for_node,
)
from .limits import DriveLimits, TorqueCap, TravelCap, read_limits
from .network import LoggingNetwork, TrafficLog, bus_channel_name, is_virtual
from .pdo import process_data, write_dbc
from .pdo_setup import PdoSetup
from .power import Cia402Power, safe_stop_objects
from .sdo import SdoAccess
from .torque_axis import CanTorqueAxis
from .tuning import TuningWriter
from .velocity_step import StepPlan, check_step, run_velocity_step
from .watch import EMCY_LIMIT_TRIPS, NodeWatch, describe_emcy

logger = logging.getLogger(__name__)

__all__ = ["EMCY_LIMIT_TRIPS", "PACINGS", "CanTorqueAxis", "DriveInfo", "DriveLimits", "DriveSession",
           "describe_emcy"]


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
    periodic_sync : bool
        Realtime: SYNC by python-can's ``send_periodic`` (SocketCAN: the kernel's broadcast
        manager, can-bcm) while the drive is cyclic; False: timed by this thread.
    log_file : path-like or None
        Write the whole bus traffic there with ``can.Logger`` (format from the suffix).
    tpdo_timeout_s : float
        Longest wait, s, for the TPDOs of a cycle after its SYNC (in lockstep at least
        :attr:`lockstep_min_timeout_s`; see :attr:`cycle_timeout_s`).
    sdo_timeout_s : float
        SDO response timeout, s.
    eds_path : path-like or None
        The drive's EDS or DCF (read with canopen's ``import_od``); default the profile's own.
    profile : DriveProfile, str or None
        The drive profile (a shipped name or a TOML path); None: chosen by the identity 0x1018
        on :meth:`connect` (``cia402`` when no shipped profile matches).
    store_pdo_mapping : bool
        On :meth:`close`, store the PDO mapping the tool set up (0x1010:02) instead of writing
        the drive's own back.
    rated_torque_nm, increments_per_rev, torque_constant_nm_per_a : float or None
        The operator's values for units the drive does not give (0x6076 = 0, no 0x608F, ...).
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
                 tpdo_timeout_s: float = 0.1, sdo_timeout_s: float = 0.5, eds_path=None, profile=None,
                 store_pdo_mapping: bool = False, rated_torque_nm: float | None = None,
                 increments_per_rev: float | None = None, torque_constant_nm_per_a: float | None = None,
                 periodic_sync: bool = True):
        from ..profiles import DriveProfile, load_profile

        if not (isinstance(node_id, int) and 1 <= node_id <= 127):
            raise UsageError(f"node id must be an integer 1..127, got {node_id!r}")
        if pacing is None:
            pacing = "lockstep" if is_virtual(bus) else "realtime"
        if pacing not in PACINGS:
            raise UsageError(f"pacing must be one of {', '.join(PACINGS)}, got {pacing!r}")
        for name, value in (("tpdo_timeout_s", tpdo_timeout_s), ("sdo_timeout_s", sdo_timeout_s)):
            require_positive(name, value, "seconds")
        self.bus = bus
        self.node_id = node_id
        self.pacing = pacing
        self._collector = CollectorPause()  # no garbage collection while cyclic
        self._periodic_sync = bool(periodic_sync)
        self.tpdo_timeout_s = float(tpdo_timeout_s)
        self.sdo_timeout_s = float(sdo_timeout_s)
        self.store_pdo_mapping = bool(store_pdo_mapping)
        self._unit_overrides = {"rated_torque_nm": rated_torque_nm, "increments_per_rev": increments_per_rev,
                                "torque_constant_nm_per_a": torque_constant_nm_per_a}
        #: The drive profile: given, or chosen by the identity 0x1018 in :meth:`connect`.
        self.profile: DriveProfile | None = (
            profile if isinstance(profile, DriveProfile) or profile is None else load_profile(profile))
        #: How the profile was chosen: "given", "identity" or "default" (cia402: no shipped match).
        self.profile_source = "given" if self.profile is not None else None
        if eds_path is None and self.profile is not None:
            eds_path = self.profile.eds
        self.eds_path = Path(eds_path) if eds_path is not None else None
        node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        if self.eds_path is not None:
            self._use_object_dictionary(node, self.eds_path)
        self.node = node

        self._log = TrafficLog(log_file, bus_channel_name(bus)) if log_file is not None else None
        self.sdo = SdoAccess(node, self.sdo_timeout_s, self.eds_path or "(none yet)")
        self.watch = NodeWatch(node, self.heartbeat_grace_s)
        self.cyclic: CyclicExchange | None = None  # made by connect(), from the profile's PDOs
        self.power: Cia402Power | None = None
        self.pd = None
        self.units = None
        self.pdo_setup: PdoSetup | None = None
        self.torque_cap = TorqueCap(self.sdo)
        self.travel_cap = TravelCap(self.sdo)
        #: Set by :meth:`close` when it could not write back the drive's own limits: what it holds.
        self.limits_left: str | None = None
        self._closed = False
        self._connected = False
        self.sample_time_s: float | None = None
        self.heartbeat_period_s: float | None = None

        self.network = LoggingNetwork(bus, self._log)
        self.network.add_node(node)
        try:
            self.network.connect()
        except (ValueError, can.CanError) as e:  # ValueError: the bus already has a Notifier
            if self._log is not None:
                self._log.stop()
            raise BusError(f"cannot listen on the CAN bus: {e}") from e

    def _use_object_dictionary(self, node, path: Path) -> None:
        """Read the EDS/DCF at ``path`` with canopen and make it the node's dictionary."""
        try:
            od = canopen.import_od(str(path), self.node_id)
        except Exception as e:  # canopen/configparser raise various types on a bad file
            raise UsageError(f"cannot load the object dictionary {path}: {e}") from e
        node.object_dictionary = od
        node.sdo.od = od
        if hasattr(self, "sdo"):
            self.sdo.od_source = path

    # ------------------------------------------------------------------ what the parts report
    @property
    def stats(self) -> dict:
        """Counters: SYNCs sent, TPDO1/TPDO2 received, TPDOs that came unasked (late/duplicate)."""
        return self.cyclic.stats if self.cyclic is not None else {}

    @property
    def timing(self) -> dict:
        """The cycle timing so far (:meth:`.timing.CycleTiming.summary`): result.json's ``timing``."""
        if self.cyclic is None:
            return {}
        return self.cyclic.timing.summary(self.pacing, self.sample_time_s)

    @property
    def overruns(self) -> int:
        """Realtime cycles whose SYNC date had passed by more than a cycle (the grid moved)."""
        return self.cyclic.overruns if self.cyclic is not None else 0

    @property
    def emcy_log(self) -> list:
        """Every EMCY the drive sent during the session."""
        return self.watch.emcy_log

    @property
    def stop_confirmed(self) -> bool:
        """True when the last safe stop was acknowledged by the drive (its SDO answers)."""
        return self.power is not None and self.power.stop_confirmed

    # ------------------------------------------------------------------ context, close
    def __enter__(self) -> DriveSession:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def close(self) -> None:
        """Safe stop if we hold the drive enabled, write back the drive's own max torque (after
        :meth:`limit_torque`) and PDO mapping, return the node to NMT PRE-OPERATIONAL when we
        started it, stop listening, close the log; safe twice.

        The bus is left open (it is the caller's).
        """
        if self._closed:
            return
        try:
            if self.power is not None and (self.power.mode is not None or not self.power.safe and self._connected):
                self.safe_stop()
            if self.torque_cap.own is not None or self.travel_cap.own is not None:
                try:
                    self.restore_limits()
                except Exception as e:
                    logger.exception("writing back the drive's own max torque or position limits failed")
                    self.limits_left = (f"the drive's own max torque / software position limits could not be "
                                        f"written back ({e}): it holds the session's until they are")
            if self.pdo_setup is not None and self.pdo_setup.saved:
                try:
                    self._finish_pdo_mapping()
                except Exception:
                    logger.exception("writing back the drive's own PDO mapping failed")
            try:
                self.watch.release()
            except Exception:
                logger.exception("NMT enter pre-operational of node %d failed", self.node_id)
        finally:
            self._closed = True
            self._collector.resume()
            if self.power is not None:
                self.power.closed = True
            for step in (self.network.stop_notifier, self._detach):
                try:
                    step()
                except Exception:
                    logger.exception("closing the CANopen network failed")
            if self._log is not None:
                self._log.stop()

    def _finish_pdo_mapping(self) -> None:
        """The drive's own PDO mapping written back, or the tool's stored (``store_pdo_mapping``)."""
        if self.store_pdo_mapping:
            store = self.profile.store if self.profile is not None else None
            self.pdo_setup.store(store.object if store else None, store.signature if store else "save")
        else:
            self.pdo_setup.restore()

    def _detach(self) -> None:
        if self.cyclic is not None:
            self.cyclic.stop_sync()
            self.cyclic.unsubscribe(self.network)
        if self.node_id in self.network:
            del self.network[self.node_id]

    # ------------------------------------------------------------------ connect
    def connect(self, timeout_s: float = 2.0) -> DriveInfo:
        """Find the drive, choose its profile, read what the tool needs, map the PDOs.

        Waits for a heartbeat or an SDO answer (up to ``timeout_s``), then reads the identity
        0x1018 (which chooses the profile when none was given: a shipped profile's ``match``,
        else ``cia402``), the device name 0x1008, the heartbeat period, the statusword 0x6041,
        the objects of the profile's units, the limits and the cycle; then maps the profile's
        PDOs by SDO (:mod:`.pdo_setup`).

        Raises
        ------
        DriveNotFoundError
            Nothing answered at the node id within ``timeout_s``.
        UsageError
            No object dictionary (the profile ships none and no EDS was given), a unit the
            drive does not give, or a PDO the profile maps that the dictionary cannot carry.
        """
        self._check_open()
        sdo = self.sdo
        deadline = wait_for_node(sdo, lambda: self.watch.seen, timeout_s)
        identity = read_identity(sdo)
        if self.profile is None:
            self.profile, self.profile_source = choose_profile(identity)
        profile = self.profile
        if self.eds_path is None:
            if profile.eds is None:
                raise UsageError(f"the drive profile {profile.name!r} ships no object dictionary: give the "
                                 "drive's EDS or DCF with --eds")
            self.eds_path = Path(profile.eds)
            self._use_object_dictionary(self.node, self.eds_path)
        device_name = sdo.read_optional(0x1008, None, "") or ""
        self.heartbeat_period_s = read_heartbeat_period_s(sdo, profile)
        self.watch.wait_first_heartbeat(self.heartbeat_period_s, deadline)
        nmt_state = self.watch.state_name
        self.units = read_units(sdo, profile, self._unit_overrides)
        first = self.cyclic is None
        if first:
            self.pd = process_data(profile, self.node.object_dictionary, self.units, self.node_id)
            self.cyclic = CyclicExchange(self.bus, self.pd, self.watch, self.pacing, self._log,
                                         periodic_sync=self._periodic_sync)
            self.power = Cia402Power(self.sdo, self.cyclic, self.watch, safe_stop_objects(profile))
            self.torque_cap.configure(profile.torque.max, self.units.torque_nm_per_count)
            self.travel_cap.configure(profile.position.limits, profile.position.actual,
                                      self.units.position_rad_per_count)
        self.power.tpdo_timeout_s = self.tpdo_timeout_s
        state = self.read_state()
        self.limits = self.read_limits()
        self.sample_time_s = read_sample_time(self.sdo, self.cycle_spec())
        self.cyclic.sample_time_s = self.sample_time_s
        if first:
            self.pdo_setup = PdoSetup(sdo, self.pd)
            self.pdo_setup.apply()
            self.cyclic.subscribe(self.network)
        self._connected = True
        return DriveInfo(identity, str(device_name), nmt_state, state.value, self.limits, self.sample_time_s,
                         profile=profile.name, resolutions=self.units.resolutions(),
                         supported_modes=read_supported_modes(sdo))

    def read_state(self) -> State:
        """The CiA 402 state, from the statusword 0x6041 read by SDO."""
        if self.power is None:
            self.connect()
        return self.power.read_state()

    def read_limits(self) -> DriveLimits:
        """The profile's torque, speed and position limits in SI (see :class:`DriveLimits`)."""
        return read_limits(self.sdo, self.profile, self.units)

    def write_dbc(self, path) -> Path:
        """The process data the tool mapped, as a DBC (cantools) at ``path``, for decoding a bus log."""
        if self.pd is None:
            raise UsageError("connect() first: the process data are known once the PDOs are mapped")
        return write_dbc(self.pd, path)

    def cycle_spec(self):
        """The profile's cycle object as this drive's dictionary has it (:func:`.cycle_time.cycle_spec`)."""
        return cycle_spec(self.profile, self.sdo)

    def _ensure_connected(self) -> None:
        self._check_open()
        if not self._connected:
            self.connect()

    def _check_open(self) -> None:
        if self._closed:
            raise UsageError("the drive session is closed")

    # ------------------------------------------------------------------ sample time
    def set_sample_time(self, sample_time_s: float) -> None:
        """Write the communication cycle 0x1006 (whole microseconds; :func:`.cycle_time.write_sample_time`).

        Raises
        ------
        UsageError
            Not a positive whole number of microseconds, or the drive refused it (SDO abort).
        """
        self._ensure_connected()
        self.sample_time_s = write_sample_time(self.sdo, self.cycle_spec(), sample_time_s,
                                               self.sample_time_sdo_timeout_s)
        self.cyclic.sample_time_s = self.sample_time_s

    # ------------------------------------------------------------------ cyclic
    @property
    def cycle_timeout_s(self) -> float:
        """The wait for a cycle's TPDOs, s: ``tpdo_timeout_s``, floored by
        :attr:`lockstep_min_timeout_s` in lockstep."""
        if self.pacing == "lockstep":
            return max(self.tpdo_timeout_s, self.lockstep_min_timeout_s)
        return self.tpdo_timeout_s

    def _enable(self, mode: Mode) -> None:
        """NMT OPERATIONAL and CiA 402 OPERATION ENABLED in ``mode``; heartbeat supervision on."""
        self._ensure_connected()
        nmt_wait = 2.5 * self.heartbeat_period_s if self.pacing == "realtime" and self.heartbeat_period_s else 0.0
        self.power.tpdo_timeout_s = self.tpdo_timeout_s
        self.power.enable(mode, cycle_timeout_s=self.cycle_timeout_s, enable_timeout_s=self.enable_timeout_s,
                          nmt_wait_s=nmt_wait)
        self._collector.pause()  # until the safe stop
        # heartbeat supervision while cyclic: only for a drive seen producing one
        self.cyclic.heartbeat_timeout_s = (
            max(self.heartbeat_timeout_periods * self.heartbeat_period_s, self.heartbeat_timeout_min_s)
            if self.heartbeat_period_s and self.watch.state is not None else 0.0)

    def _cycle(self, mode: Mode, rpdo2: bool) -> None:
        """One cycle with its check; on failure safe stop, then the matching error."""
        try:
            self.cyclic.cycle(mode, rpdo2, self.cycle_timeout_s)
        except CycleFailure as failure:
            notifier = self.network.notifier
            notifier_exc = notifier.exception if notifier is not None and failure.kind == "timeout" else None
            self.safe_stop()
            raise cycle_error(failure, self.node_id, self.power.stop_note(), timeout_s=self.cycle_timeout_s,
                              heartbeat_period_s=self.heartbeat_period_s, notifier_exception=notifier_exc,
                              read_error_code=self._read_error_code) from None

    def _read_error_code(self) -> int | None:
        try:
            return int(self.sdo.read(0x603F))
        except (CommissioningError, SdoAbortedError):
            return None

    def safe_stop(self) -> None:
        """Zero torque, then disable (CiA 402 SWITCH ON DISABLED); safe to call twice.

        See :meth:`.power.Cia402Power.safe_stop`: by PDO while the drive is held in a cyclic
        mode, then by SDO; never raises.
        """
        if self.power is not None:
            self.power.safe_stop(self.tpdo_timeout_s)
        self._collector.resume()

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
                      hold_s: float | None = None, return_s: float | None = None,
                      offset_nm: float = 0.0, offset_from_s: float | None = None) -> dict[str, np.ndarray]:
        """Closed-loop step in cyclic synchronous velocity (9) with the drive's own loop.

        Holds a zero set-point for ``hold_s`` (default a tenth of ``duration_s``, at least one
        cycle), then ``step_rad_s`` for ``duration_s``, then zero again for ``return_s``
        (default ``duration_s``: the loop brings the axis back to rest instead of letting it
        coast from full speed at zero torque); then safe stop.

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
        return_s : float or None
            Time at zero set-point after the step, s.
        offset_nm : float
            A torque offset (the profile's fine torque, the sim's 0x2010 of RPDO1, else the
            torque offset 0x60B2 where the profile maps it: what CSV adds to the loop's output)
            from ``offset_from_s`` after the step until the step ends: a load-torque
            disturbance, Nm (in whole counts of that object).
        offset_from_s : float or None
            When the offset starts, s after the step (None: no offset).

        Returns
        -------
        dict of numpy arrays, one value per cycle
            ``time_s`` (k * Ts at the end of cycle k = 1..N; the step starts at
            ``n_hold * Ts``), ``velocity_rad_s`` (0x606C), ``torque_nm`` (0x2011),
            ``setpoint_rad_s`` (the 0x60FF of that cycle), ``position_rad`` (0x6064),
            ``offset_nm`` (the torque offset of that cycle).

        Raises
        ------
        DriveFaultError, CommunicationTimeoutError, DriveNotFoundError, BusError
            After a safe stop; the exception's ``record`` attribute holds the arrays so far.
        """
        self._ensure_connected()
        check_step(step_rad_s, duration_s)
        if sample_time_s is not None and abs(sample_time_s - self.sample_time_s) > 1e-12:
            self.set_sample_time(sample_time_s)
        plan = StepPlan.make(self, step_rad_s, duration_s, hold_s=hold_s, return_s=return_s,
                             offset_nm=offset_nm, offset_from_s=offset_from_s)
        return run_velocity_step(self, plan)

    # ------------------------------------------------------------------ tuning
    def read_tuning(self, setpoint: bool = False) -> dict:
        """The loop the drive runs, read by SDO, in SI: ``dict(kp=, ti=, biquads=[(b0, b1, b2,
        a1, a2)] per forward slot)``, with ``setpoint`` also ``setpoint_biquads``
        (:meth:`.tuning.TuningWriter.loop`)."""
        self._ensure_connected()
        return self._tuning_writer().loop(setpoint)

    def write_tuning(self, kp: float, ti: float, biquads=None, setpoint_biquads=None, *, filters=None,
                     setpoint_filters=None) -> dict:
        """Write PI and filters by SDO, as the drive profile maps them, and read each back;
        nothing is stored (:meth:`.tuning.TuningWriter.write`).

        ``filters``/``setpoint_filters`` are the designed filters
        (:class:`~commissioning.method.resonance.Biquad`, placed into the profile's slots);
        ``biquads``/``setpoint_biquads`` (b0, b1, b2, a1, a2) stand for them where the slots
        take coefficients (the ``sim`` profile). ``setpoint_*`` None leaves the speed set-point
        filter's objects alone. Refused (UsageError) while the drive is enabled. Store with
        :meth:`store_tuning` once the new loop is checked, or put the previous parameters back
        with :meth:`restore_tuning`.

        Returns
        -------
        dict
            The parameters the drive held before.
        """
        self._check_open()
        self._ensure_connected()
        writer = self._tuning_writer()
        if self.power.mode is not None:
            raise UsageError("the drive is enabled (a torque axis or a velocity step runs): "
                             "safe_stop() before writing the tuning")
        return writer.write(kp, ti, filters if filters is not None else biquads,
                            setpoint_filters if setpoint_filters is not None else setpoint_biquads)

    @property
    def csv_takes_torque_offset(self) -> bool:
        """Whether the RPDOs carry a torque that cyclic synchronous velocity adds to the loop's
        output: the profile's fine torque (the sim profile's 0x2010) or the torque offset 0x60B2
        where the profile maps it; the target torque 0x6071 is not added (CiA 402), so a
        load-torque step cannot be sent with it."""
        if self.profile.torque.fine_target is not None:
            return True
        return self.cyclic is not None and self.cyclic.has_torque_offset

    def _tuning_writer(self) -> TuningWriter:
        """The profile's tuning writer (UsageError for a profile without tuning objects)."""
        return TuningWriter(self.sdo, self.profile, self.units, self.sample_time_s)

    def restore_tuning(self, previous: dict) -> None:
        """Write back what :meth:`write_tuning` returned, read back; nothing is stored
        (ParameterWriteError when that fails: the drive may hold a partial set)."""
        self._check_open()
        self._tuning_writer().restore(previous)

    def roll_back_tuning(self, previous: dict) -> str:
        """:meth:`restore_tuning` after another failure: never raises; says what the drive holds."""
        self._check_open()
        return self._tuning_writer().roll_back(previous)

    def store_tuning(self, previous: dict | None = None) -> None:
        """Store the parameters the drive holds (the profile's store, 0x1010:1 'save'); on failure
        ``previous`` is written back."""
        self._check_open()
        self._tuning_writer().store(previous)

    # ------------------------------------------------------------------ session torque limit
    def limit_torque(self, torque_nm: float) -> float:
        """Lower the drive's max torque 0x6072 to at most ``torque_nm`` for this session.

        The drive's own loop (cyclic synchronous velocity) and its torque mode clip at 0x6072,
        so the operator's limit then holds in every phase. Never raises 0x6072. The drive's own
        value is written back by :meth:`restore_limits` (and by :meth:`close`). Returns the
        torque the drive now clips at, Nm (:meth:`.limits.TorqueCap.lower`).
        """
        self._ensure_connected()
        return self.torque_cap.lower(torque_nm)

    def limit_travel(self, travel_rad: float) -> tuple[float, float] | None:
        """Set the drive's software position limits (0x607D) to the position now +- ``travel_rad``
        for this session (inside its own window; :meth:`.limits.TravelCap.narrow`), so the drive
        itself trips should the travel ever pass. Returns the window in rad, or None when the
        drive has none. Written back by :meth:`restore_limits` (and by :meth:`close`)."""
        self._ensure_connected()
        return self.travel_cap.narrow(travel_rad)

    def restore_limits(self) -> None:
        """Write back the drive's own max torque and software position limits after
        :meth:`limit_torque` and :meth:`limit_travel`, read them back; safe twice."""
        try:
            self.torque_cap.restore()
        finally:
            self.travel_cap.restore()

    # ------------------------------------------------------------------ parameters / DCF
    def read_parameters(self) -> list[dict]:
        """Every readable object of the EDS read from the drive by SDO (:func:`.parameters.read_parameters`)."""
        self._ensure_connected()
        return parameters.read_parameters(self.sdo)

    def export_dcf(self, path) -> list[dict]:
        """The drive's current parameters read by SDO, written as a DCF (:func:`.parameters.export_dcf`)."""
        self._check_open()
        self._ensure_connected()
        return parameters.export_dcf(self.sdo, self.eds_path, self.node_id, path)
