"""The tuning writer: velocity-loop PI and biquads into the drive by SDO, verified and stored.

Tuning objects (docs/drive-interface.md): PI 0x2100 sub 1 Kp, sub 2 Ti; biquads 0x2101..0x2104,
each REAL64 b0, b1, b2, a1, a2; the speed set-point filter 0x2105, 0x2106 (the simulator
profile's "command" slots), the same form, written when the result has one. Every value is read back and compared bit for bit; the store
(0x1010:1 "save") is a separate step, made once the new loop is checked. On a failed write or
store the previous values are written back and the error says whether that worked.
"""

from __future__ import annotations

import struct

from canopen.sdo.exceptions import SdoAbortedError

from ..errors import (
    BusError,
    CommissioningError,
    CommunicationTimeoutError,
    ParameterWriteError,
    UsageError,
)
from ..method.resonance import PASS_THROUGH
from ..profiles.model import ObjectRef
from .sdo import SdoAccess, abort_text, od_name

PI_INDEX = 0x2100
BIQUAD_INDICES = (0x2101, 0x2102, 0x2103, 0x2104)
BIQUAD_FIELDS = ("b0", "b1", "b2", "a1", "a2")
#: The speed set-point filter (velocity command filter): two biquads on the CSV target velocity.
SETPOINT_BIQUAD_INDICES = (0x2105, 0x2106)
#: Order in which a biquad's sub-indices are written: a1 to 0 first, then a2, a1, the b's.
#: Every intermediate denominator z^2 + a1 z + a2 is then stable when the old and the new one
#: are ((0, a2_old) and (0, a2_new) lie inside the stability triangle), so a drive that checks
#: stability on each write accepts every step of a valid update.
_BIQUAD_WRITE_ORDER = ((4, "zero"), (5, "new"), (4, "new"), (1, "new"), (2, "new"), (3, "new"))

_REAL64 = struct.Struct("<d")

#: The objects this writer touches, in the order a profile lists them (Kp, Ti, then each
#: biquad's b0 b1 b2 a1 a2, the forward ones and the set-point ones): only a profile with
#: exactly these is written by it.
TUNING_OBJECTS = (ObjectRef(PI_INDEX, 1), ObjectRef(PI_INDEX, 2)) + tuple(
    ObjectRef(index, sub) for index in BIQUAD_INDICES + SETPOINT_BIQUAD_INDICES for sub in range(1, 6))


class TuningWriter:
    """Reads and writes the tuning objects of one drive over :class:`~.sdo.SdoAccess`."""

    def __init__(self, sdo: SdoAccess):
        self.sdo = sdo

    def read(self, setpoint: bool = False) -> dict:
        """PI and biquads from the drive: ``dict(kp=, ti=, biquads=[(b0, b1, b2, a1, a2)] * 4)``;
        with ``setpoint`` also ``setpoint_biquads`` (two)."""
        up = self.sdo.upload
        kp = _REAL64.unpack(up(PI_INDEX, 1))[0]
        ti = _REAL64.unpack(up(PI_INDEX, 2))[0]

        def quads(indices):
            return [tuple(_REAL64.unpack(up(index, sub))[0] for sub in range(1, 6)) for index in indices]

        out = {"kp": kp, "ti": ti, "biquads": quads(BIQUAD_INDICES)}
        if setpoint:
            out["setpoint_biquads"] = quads(SETPOINT_BIQUAD_INDICES)
        return out

    def write(self, kp: float, ti: float, biquads, setpoint_biquads=None) -> dict:
        """Write PI and biquads by SDO and read each back (compared exactly); nothing is stored.

        Store with :meth:`store` once the new loop is checked, or put the previous parameters
        back with :meth:`restore`.

        Parameters
        ----------
        kp : float
            Velocity loop gain 0x2100:1, Nm/(rad/s).
        ti : float
            Integral time 0x2100:2, s (0: no integral action).
        biquads : sequence of up to 4 (b0, b1, b2, a1, a2)
            Into 0x2101.. in order; unused slots written as pass-through (1, 0, 0, 0, 0).
        setpoint_biquads : sequence of up to 2 (b0, b1, b2, a1, a2), optional
            The speed set-point filter into 0x2105, 0x2106 (unused slots pass-through); None
            leaves those objects alone.

        Returns
        -------
        dict
            The parameters the drive held before (as :meth:`read`), for :meth:`restore` and
            :meth:`store`.

        Raises
        ------
        ParameterWriteError
            On an SDO abort (``abort_code`` set) or a read-back mismatch. The previous
            parameters are then written back, and the message says whether that worked (so a
            partial set is never left unannounced).
        UsageError
            Malformed arguments (nothing written).
        """
        new = tuning_values(kp, ti, biquads, setpoint_biquads)
        old = self.read(setpoint=setpoint_biquads is not None)
        try:
            self._write_verify(new)
        except (ParameterWriteError, CommunicationTimeoutError, BusError) as e:
            raise ParameterWriteError(f"{e}; {self._roll_back(_values_of(old))}",
                                      abort_code=getattr(e, "abort_code", None)) from e
        except KeyboardInterrupt as e:  # Ctrl-C mid-write: never leave a partial set behind
            e.add_note(f"interrupted while writing the parameters; {self._roll_back(_values_of(old))}")
            raise
        return old

    def restore(self, previous: dict) -> None:
        """Write back parameters read by :meth:`read` (returned by :meth:`write`) and read each
        back; nothing is stored.

        Raises
        ------
        ParameterWriteError
            The write-back failed: the message says the drive may hold a partial set.
        """
        try:
            self._write_verify(_values_of(previous))
        except (ParameterWriteError, CommunicationTimeoutError, BusError) as e:
            raise ParameterWriteError(f"writing back the previous parameters failed ({e}): the drive may "
                                      f"hold a PARTIAL set; write the parameters again before running it",
                                      abort_code=getattr(e, "abort_code", None)) from e

    def store(self, previous: dict | None = None) -> None:
        """Store the parameters the drive holds (0x1010:1 'save').

        Parameters
        ----------
        previous : dict or None
            What :meth:`write` returned: when the store fails these are written back.

        Raises
        ------
        ParameterWriteError
            The store was refused (``abort_code`` set) or got no answer; the message says
            whether the previous parameters were written back.
        """
        try:
            store_parameters(self.sdo, ObjectRef(0x1010, 1), "save")
        except ParameterWriteError as e:
            if previous is None:
                raise
            raise ParameterWriteError(f"{e}; {self._roll_back(_values_of(previous))}", abort_code=e.abort_code) from e

    def _write_verify(self, values: dict) -> None:
        """Write ``values`` ({(index, sub): float}) in a safe order and read each back."""
        for index, sub, value in write_sequence(values):
            self._write_real(index, sub, value)
        for (index, sub), value in values.items():
            data = self.sdo.upload(index, sub)
            if bytes(data) != _REAL64.pack(value):
                got = _REAL64.unpack(data)[0] if len(data) == 8 else data.hex()
                raise ParameterWriteError(f"read-back of {od_name(index, sub)} gives {got!r}, "
                                          f"written {value!r}")

    def _write_real(self, index: int, sub: int, value: float) -> None:
        try:
            self.sdo.download(index, sub, _REAL64.pack(value))
        except SdoAbortedError as e:
            raise ParameterWriteError(f"the drive refused {od_name(index, sub)} = {value!r}: SDO abort "
                                      f"0x{e.code:08X} ({abort_text(e)})", abort_code=e.code) from e

    def _roll_back(self, old: dict) -> str:
        try:
            self._write_verify(old)
        except Exception as e:  # report, do not hide the first error
            return (f"writing back the previous parameters failed too ({e}): the drive may hold a "
                    f"PARTIAL set; write the parameters again before running it")
        return "the previous parameters were written back, nothing was stored"


def _values_of(tuning: dict) -> dict:
    return tuning_values(tuning["kp"], tuning["ti"], tuning["biquads"], tuning.get("setpoint_biquads"))


def tuning_values(kp, ti, biquads, setpoint_biquads=None) -> dict:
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
    return {(index, sub): c for index, bq in zip(indices, biquads) for sub, c in enumerate(bq, start=1)}


def write_sequence(values: dict):
    """(index, sub, value) in write order: the PI, then each biquad as in :data:`_BIQUAD_WRITE_ORDER`."""
    seq = [(PI_INDEX, 1, values[(PI_INDEX, 1)]), (PI_INDEX, 2, values[(PI_INDEX, 2)])]
    for index in BIQUAD_INDICES + SETPOINT_BIQUAD_INDICES:
        if (index, 1) not in values:
            continue
        for sub, which in _BIQUAD_WRITE_ORDER:
            seq.append((index, sub, 0.0 if which == "zero" else values[(index, sub)]))
    return seq


class ProfileTuningWriter:
    """Reads and writes a vendor profile's tuning objects (its velocity loop and filter slots,
    :func:`commissioning.profiles.tuning_writes`) in the drive's own units and data types.

    Each value is written through the object dictionary (REAL32, integers as the EDS says) and
    read back; the read-back must equal the written value as the data type holds it. The order
    and the restore-on-failure are those of :class:`TuningWriter`; the store is the profile's."""

    def __init__(self, sdo: SdoAccess, profile, units, sample_time_s: float):
        self.sdo, self.profile, self.units, self.sample_time_s = sdo, profile, units, sample_time_s

    def read(self) -> dict:
        """``{"profile_values": {(index, sub): value}}`` of every tuning object of the profile."""
        return {"profile_values": {ref.key: self.sdo.read_ref(ref, required=True)
                                   for ref in self.profile.tuning_objects()}}

    def plan(self, kp: float, ti: float, filters, setpoint_filters=()):
        """The profile's writes for the designed loop (:func:`commissioning.profiles.tuning_writes`)."""
        from ..profiles import tuning_writes

        return tuning_writes(self.profile, float(kp), float(ti), list(filters or []), self.units,
                             self.sample_time_s, list(setpoint_filters or []))

    def write(self, kp: float, ti: float, filters, setpoint_filters=()) -> dict:
        """Write the gains and filters (designed :class:`~commissioning.method.resonance.Biquad`)
        in the drive's units and read each back; nothing is stored. Returns what the drive held
        before (for :meth:`restore` and :meth:`store`). Raises as :meth:`TuningWriter.write`."""
        plan = self.plan(kp, ti, filters, setpoint_filters)
        if not plan.placement.complete:  # the design placed them already: a mismatch is a bug
            raise UsageError("the drive's filter slots cannot take the result's filters: "
                             + "; ".join(n.reason for n in plan.placement.not_placed))
        old = self.read()
        try:
            self._write_verify(list(plan.writes))
        except (ParameterWriteError, CommunicationTimeoutError, BusError) as e:
            raise ParameterWriteError(f"{e}; {self._roll_back(old)}",
                                      abort_code=getattr(e, "abort_code", None)) from e
        except KeyboardInterrupt as e:
            e.add_note(f"interrupted while writing the parameters; {self._roll_back(old)}")
            raise
        return old

    def restore(self, previous: dict) -> None:
        try:
            self._write_previous(previous)
        except (ParameterWriteError, CommunicationTimeoutError, BusError) as e:
            raise ParameterWriteError(f"writing back the previous parameters failed ({e}): the drive may "
                                      f"hold a PARTIAL set; write the parameters again before running it",
                                      abort_code=getattr(e, "abort_code", None)) from e

    def store(self, previous: dict | None = None) -> None:
        """The profile's store command (e.g. 0x1010:01 'save'); on failure ``previous`` is written back."""
        store = self.profile.store
        if store is None:
            return
        try:
            store_parameters(self.sdo, store.object, store.signature)
        except ParameterWriteError as e:
            if previous is None:
                raise
            raise ParameterWriteError(f"{e}; {self._roll_back(previous)}", abort_code=e.abort_code) from e

    def _write_previous(self, previous: dict) -> None:
        values = previous["profile_values"]
        # the slots' type selectors and coefficients in the profile's safe order, then the gains
        from ..profiles.tuning import _slot_writes

        writes = []
        loop = self.profile.velocity_loop
        for g in (loop.kp, loop.ti, loop.ki):
            if g is not None:
                writes.append((g.object, values[g.object.key]))
        for slot in self.profile.filters:
            writes += _slot_writes(slot, {k: values[r.key] for k, r in slot.objects.items()})
            if slot.type is not None:  # its own on/off state last
                writes.append((slot.type, values[slot.type.key]))
        self._write_verify(writes)

    def _write_verify(self, writes) -> None:
        last: dict = {}
        for ref, value in writes:
            try:
                self.sdo.write_ref(ref, value)
            except SdoAbortedError as e:
                raise ParameterWriteError(f"the drive refused {ref} = {value!r}: SDO abort "
                                          f"0x{e.code:08X} ({abort_text(e)})", abort_code=e.code) from e
            last[ref.key] = (ref, value)
        for ref, value in last.values():
            got = self.sdo.read_ref(ref, required=True)
            if got != _as_held(self.sdo, ref, value):
                raise ParameterWriteError(f"read-back of {ref} gives {got!r}, written {value!r}")

    def _roll_back(self, old: dict) -> str:
        try:
            self._write_previous(old)
        except Exception as e:  # report, do not hide the first error
            return (f"writing back the previous parameters failed too ({e}): the drive may hold a "
                    f"PARTIAL set; write the parameters again before running it")
        return "the previous parameters were written back, nothing was stored"


def _as_held(sdo: SdoAccess, ref, value):
    """``value`` as the object's data type holds it (REAL32 rounds, integers are exact)."""
    var = sdo._var(*sdo._address(ref)).od
    return var.decode_raw(var.encode_raw(value))


def store_parameters(sdo: SdoAccess, ref: ObjectRef, signature: str) -> None:
    """The CiA 301 store command: the signature (``"save"``) written to ``ref`` (0x1010:01, or a
    profile's category sub-index).

    Raises
    ------
    ParameterWriteError
        The drive refused the store (``abort_code`` set) or did not answer.
    """
    what = f"storing the parameters ({ref} '{signature}')"
    try:
        sdo.download(ref.index, ref.subindex, signature.encode("ascii"))
    except SdoAbortedError as e:
        raise ParameterWriteError(f"{what} refused: SDO abort 0x{e.code:08X} ({abort_text(e)})",
                                  abort_code=e.code) from e
    except CommissioningError as e:
        raise ParameterWriteError(f"{what} failed: {e}") from e
