"""CiA 402 power: enable into a cyclic mode by PDO cycles, and the safe stop.

:class:`Cia402Power` walks the drive's state machine (:mod:`.cia402`, canopen's table) to
OPERATION ENABLED in the requested mode of operation, after the NMT start of our node; and
brings it back to zero torque and disabled (:meth:`Cia402Power.safe_stop`), by PDO while it is
held in a cyclic mode, then by SDO. The safe stop never raises: it is what every failure runs
before the error is reported.
"""

from __future__ import annotations

import logging
import time

from canopen.sdo.exceptions import SdoAbortedError

from ..errors import BusError, CommissioningError, CommunicationTimeoutError, DriveFaultError
from . import cia402
from .cia402 import Command, Mode, State
from .cyclic import CyclicExchange, NoTpdo
from ..profiles.model import ObjectRef
from .sdo import SdoAccess
from .watch import NodeWatch, describe_emcy

logger = logging.getLogger(__name__)

#: The controlword object.
CONTROLWORD = ObjectRef(0x6040)


def safe_stop_objects(profile) -> tuple[tuple[ObjectRef, int], ...]:
    """What the SDO part of the safe stop writes, in order: every torque and velocity
    set-point the profile names to zero, then the controlword "disable voltage"."""
    t, v = profile.torque, profile.velocity
    refs = [t.fine_target.object if t.fine_target is not None else None, t.target, v.target]
    return tuple((r, 0) for r in refs if r is not None) + ((CONTROLWORD, int(Command.DISABLE_VOLTAGE)),)



class Cia402Power:
    """Enable and safe stop of one drive (see the module docstring).

    Attributes
    ----------
    mode : Mode or None
        The cyclic mode while we hold the drive enabled, else None.
    safe : bool
        True after a completed safe stop, until the next enable.
    stop_confirmed : bool
        True when the last safe stop was acknowledged by the drive (its SDO answers).
    """

    def __init__(self, sdo: SdoAccess, cyclic: CyclicExchange, watch: NodeWatch,
                 stop_writes: tuple[tuple[ObjectRef, int], ...] = ((CONTROLWORD, int(Command.DISABLE_VOLTAGE)),)):
        self.sdo = sdo
        self.stop_writes = tuple((r, v) for r, v in stop_writes if sdo.has_ref(r))
        self.cyclic = cyclic
        self.watch = watch
        self.node_id = sdo.node_id
        self._mode: Mode | None = None
        self.safe = False
        self.stop_confirmed = False
        self._in_safe_stop = False
        self.closed = False  # set by the session: a closed session stops nothing more

    @property
    def mode(self) -> Mode | None:
        return self._mode

    @mode.setter
    def mode(self, value: Mode | None) -> None:
        self._mode = value
        self.watch.armed = value is not None

    def read_state(self) -> State:
        """The CiA 402 state, from the statusword 0x6041 read by SDO."""
        sw = self.sdo.read(0x6041)
        try:
            return cia402.decode_state(sw)
        except cia402.UnknownStatusword as e:
            raise DriveFaultError(str(e)) from None

    def stop_note(self) -> str:
        if self.stop_confirmed:
            return "the drive was stopped (zero torque, disabled)"
        return "the drive did not confirm the safe stop (silent or bus down)"

    # ------------------------------------------------------------------ enable
    def enable(self, mode: Mode, *, cycle_timeout_s: float, enable_timeout_s: float, nmt_wait_s: float,
               first_target_velocity_raw: int = 0) -> None:
        """NMT OPERATIONAL, then CiA 402 to OPERATION ENABLED in ``mode`` by PDO cycles.

        Every cycle waits for its TPDO pair (the first one up to ``enable_timeout_s``); a pair
        that does not come ends it with CommunicationTimeoutError (never a SYNC more with a
        pair owed: a late pair could then pass for the next cycle's). On any failure the drive
        is stopped safely before the error is raised.

        Parameters
        ----------
        mode : Mode
        cycle_timeout_s : float
            TPDO wait of each cycle after the first, s.
        enable_timeout_s : float
            Longest time to OPERATION ENABLED in ``mode``, s.
        nmt_wait_s : float
            How long to wait for a heartbeat saying OPERATIONAL after the NMT start, s (0: not).
        first_target_velocity_raw : int
            RPDO2's target velocity while enabling, counts.
        """
        cyclic, watch = self.cyclic, self.watch
        watch.clear()
        state = self.read_state()
        watch.start_operational(nmt_wait_s)
        cyclic.set_target_velocity(first_target_velocity_raw)
        self.mode = None
        self.safe = False
        cyclic.restart_clock()
        deadline = time.monotonic() + enable_timeout_s
        cw = cia402.HOLD.get(state, Command.DISABLE_VOLTAGE)
        got_tpdo = False
        try:
            while True:
                if state is State.OPERATION_ENABLED and got_tpdo and cyclic.mode_display == mode:
                    break
                if time.monotonic() > deadline:
                    raise self._refused(state, mode, got_tpdo, enable_timeout_s)
                if state is State.FAULT:
                    cw = Command.DISABLE_VOLTAGE if cw & 0x80 else Command.FAULT_RESET  # a rising edge
                else:
                    cmd = cia402.next_command(state, State.OPERATION_ENABLED)
                    if cmd is not None:
                        cw = cmd
                    elif state is State.OPERATION_ENABLED:
                        cw = Command.ENABLE_OPERATION
                cyclic.set_command(cw, mode, 0)
                timeout = cycle_timeout_s if got_tpdo else max(cycle_timeout_s, enable_timeout_s)
                try:
                    cyclic.exchange(True, timeout)
                except NoTpdo:
                    raise CommunicationTimeoutError(
                        f"no TPDO pair from node {self.node_id} within {timeout:g} s of SYNC while enabling "
                        f"({'after NMT start' if not got_tpdo else state.value})") from None
                got_tpdo = True
                try:
                    state = cia402.decode_state(cyclic.statusword)
                except cia402.UnknownStatusword as e:
                    raise DriveFaultError(str(e)) from None
        except CommissioningError:
            self.mode = mode  # so safe_stop disables by PDO as well
            self.safe_stop()
            raise
        watch.clear()
        self.mode = mode

    def _refused(self, state: State, mode: Mode, got_tpdo: bool, enable_timeout_s: float) -> CommissioningError:
        if not got_tpdo:
            return CommunicationTimeoutError(
                f"no TPDO from node {self.node_id} within {enable_timeout_s:g} s of NMT start and SYNC")
        emcy = self.watch.emcy
        if state is State.OPERATION_ENABLED:
            return DriveFaultError(f"the drive did not switch to mode {mode.value} ({mode.name}); "
                                   f"mode display {self.cyclic.mode_display}")
        what = f"; last EMCY: {describe_emcy(emcy)}" if emcy is not None else ""
        return DriveFaultError(
            f"the drive refused the transition to OPERATION ENABLED: still {state.value} after "
            f"{enable_timeout_s:g} s{what}", emcy_code=emcy.code if emcy is not None else None)

    # ------------------------------------------------------------------ safe stop
    def safe_stop(self, tpdo_timeout_s: float | None = None) -> None:
        """Zero torque, then disable (CiA 402 SWITCH ON DISABLED); safe to call twice.

        By PDO when the drive is held in a cyclic mode: one cycle at zero torque (and zero
        target velocity), one with the controlword "disable voltage"; then by SDO
        (:func:`safe_stop_objects`). A drive in FAULT stays there (no torque). Never raises: on a
        dead bus or a silent drive each step that fails is logged and the remaining steps that
        need an answer are skipped. A KeyboardInterrupt during the stop runs the stop again,
        whole, before it goes on.
        """
        if self._in_safe_stop or self.safe or self.closed:
            return
        self._in_safe_stop = True
        self.stop_confirmed = False
        timeout_s = self.tpdo_timeout_s if tpdo_timeout_s is None else tpdo_timeout_s
        try:
            self._safe_stop(timeout_s)
        except KeyboardInterrupt:  # Ctrl-C mid-stop: stop again, whole, then let it go on
            try:
                self._safe_stop(timeout_s)
            except Exception:
                logger.exception("safe stop of node %d failed", self.node_id)
            raise
        except Exception:
            logger.exception("safe stop of node %d failed", self.node_id)
        finally:
            self._in_safe_stop = False
            self.mode = None
            self.safe = True
            self.cyclic.restart_clock()

    #: TPDO wait of the PDO part of the safe stop, s (the session sets its ``tpdo_timeout_s``).
    tpdo_timeout_s = 0.1

    def _safe_stop(self, tpdo_timeout_s: float) -> None:
        mode, cyclic = self.mode, self.cyclic
        answering = True
        if mode is not None:
            try:
                cyclic.set_target_velocity(0)
                for cw in (Command.ENABLE_OPERATION, Command.DISABLE_VOLTAGE):
                    cyclic.set_command(cw, mode, 0)
                    if answering:
                        try:
                            cyclic.exchange(True, tpdo_timeout_s)
                        except NoTpdo:
                            answering = False
                            logger.warning("safe stop: node %d sends no TPDO", self.node_id)
                    else:  # still tell it, without waiting
                        cyclic.send_without_waiting()
            except BusError as e:
                logger.error("safe stop: %s; the drive could not be told to stop", e)
                return
        for ref, value in self.stop_writes:
            try:
                self.sdo.write_ref(ref, value)
                if ref == CONTROLWORD:
                    self.stop_confirmed = True
            except SdoAbortedError as e:
                logger.warning("safe stop: writing %s refused: %s", ref, e)
            except (CommissioningError, Exception) as e:  # no answer, bus dead: stop trying
                logger.error("safe stop: writing %s failed: %s", ref, e)
                return
