"""The tuning writer: the velocity-loop PI and its filters into the drive by SDO, as the drive
profile maps them, each value read back, stored on request, the previous values written back
on failure.

One writer for every profile. :func:`commissioning.profiles.tuning_writes` gives the
(object, value) writes of the designed loop in the drive's own units (the ``sim`` profile:
Kp Nm/(rad/s) and Ti s in 0x2100, biquads b0 b1 b2 a1 a2 in 0x2101..0x2106, as sim.toml states
them; a vendor profile: its gains and filter slots). Coefficient slots are written a1 = 0, a2,
a1, b0, b1, b2, so a drive that checks stability on each write accepts every step of a valid
update. Every value is read back and compared bit for bit as the object's data type (the EDS)
holds it: REAL64 exactly, REAL32 rounded once, integers exact. The store (the profile's,
0x1010:1 "save") is a separate step, made once the new loop is checked. On a failed write or
store the previous values are written back, and the error says whether that worked.
"""

from __future__ import annotations

import math

from canopen.sdo.exceptions import SdoAbortedError

from ..errors import (
    BusError,
    CommissioningError,
    CommunicationTimeoutError,
    ParameterWriteError,
    UsageError,
)
from ..method.resonance import Biquad
from ..profiles.model import ObjectRef
from .sdo import SdoAccess, abort_text, od_name

#: What a failed write, read-back or store raises (besides the SDO abort it maps).
_WRITE_ERRORS = (ParameterWriteError, CommunicationTimeoutError, BusError)
#: Said when the previous parameters are back after a failure.
PUT_BACK = "the previous parameters were written back, nothing was stored"


def _partial_set(error: Exception, too: bool) -> str:
    """What the drive may hold when writing the previous parameters back failed too."""
    return (f"writing back the previous parameters failed{' too' if too else ''} ({error}): the drive "
            "may hold a PARTIAL set; write the parameters again before running it")


def coefficient_filters(filters, what: str = "biquad") -> list[Biquad]:
    """Designed filters (:class:`~commissioning.method.resonance.Biquad`) as they are, and
    ``(b0, b1, b2, a1, a2)`` tuples as discrete-only filters (kind ``"coefficients"``, no
    s-domain form: only a coefficient slot takes them).

    Raises
    ------
    UsageError
        A tuple that is not five numbers.
    """
    out = []
    for i, f in enumerate(filters or []):
        if isinstance(f, Biquad):
            out.append(f)
            continue
        try:
            c = tuple(float(x) for x in f)
        except (TypeError, ValueError) as e:
            raise UsageError(f"{what} {i + 1}: tuning values must be numbers: {e}") from e
        if len(c) != 5:
            raise UsageError(f"{what} {i + 1} needs 5 coefficients (b0, b1, b2, a1, a2), got {len(c)}")
        out.append(Biquad("coefficients", math.nan, None, None, *c))
    return out


class TuningWriter:
    """Reads and writes one drive's tuning objects, as its profile maps them, over
    :class:`~.sdo.SdoAccess`.

    Parameters
    ----------
    sdo : SdoAccess
    profile : DriveProfile
        A profile with tuning objects (``velocity_loop``).
    units : DriveUnits or None
        The drive's units (the torque constant, for gains in current); None: the profile's.
    sample_time_s : float
        The cycle, s (s-domain slots are realised at it).
    """

    def __init__(self, sdo: SdoAccess, profile, units, sample_time_s: float):
        if not profile.has_tuning_objects:
            raise UsageError(f"the drive profile {profile.name!r} has no tuning objects: nothing "
                             "vendor-specific is written")
        self.sdo, self.profile, self.units, self.sample_time_s = sdo, profile, units, sample_time_s

    # --- reading ---------------------------------------------------------------------------
    def objects(self, setpoint: bool = True) -> tuple[ObjectRef, ...]:
        """The tuning objects of the profile; without ``setpoint`` those of its command slots
        (the speed set-point filter) are left out."""
        command = set() if setpoint else {ref.key for slot in self.profile.slots("command")
                                          for ref in _slot_objects(slot)}
        return tuple(ref for ref in self.profile.tuning_objects() if ref.key not in command)

    def read(self, setpoint: bool = True) -> dict:
        """``{"profile_values": {(index, sub): value}}`` of :meth:`objects`, as the drive holds
        them: what :meth:`write` returns, for :meth:`restore` and :meth:`store`."""
        return {"profile_values": {ref.key: self.sdo.read_ref(ref, required=True)
                                   for ref in self.objects(setpoint)}}

    def loop(self, setpoint: bool = False) -> dict:
        """The loop the drive runs, in SI: ``dict(kp=, ti=, biquads=[(b0, b1, b2, a1, a2)] per
        forward slot)``, with ``setpoint`` also ``setpoint_biquads`` (its command slots); empty
        slots are pass-through (:func:`commissioning.profiles.read_tuning`)."""
        from ..profiles import read_tuning

        values = self.read(setpoint)["profile_values"]
        t = read_tuning(self.profile, values, self.units, self.sample_time_s)
        out = {"kp": t.kp_nm_s_rad, "ti": t.ti_s, "biquads": list(t.filters)}
        if setpoint:
            out["setpoint_biquads"] = list(read_tuning(self.profile, values, self.units, self.sample_time_s,
                                                       where="command").filters)
        return out

    # --- writing ---------------------------------------------------------------------------
    def plan(self, kp: float, ti: float, filters, setpoint_filters=None):
        """The profile's writes for the designed loop (:func:`commissioning.profiles.tuning_writes`);
        ``setpoint_filters`` None leaves the command slots alone."""
        from ..profiles import tuning_writes

        try:
            kp, ti = float(kp), float(ti)
        except (TypeError, ValueError) as e:
            raise UsageError(f"tuning values must be numbers: {e}") from e
        return tuning_writes(self.profile, kp, ti, coefficient_filters(filters),
                             self.units, self.sample_time_s,
                             None if setpoint_filters is None
                             else coefficient_filters(setpoint_filters, "set-point biquad"))

    def write(self, kp: float, ti: float, filters, setpoint_filters=None) -> dict:
        """Write the gains and filters, read each back; nothing is stored.

        Parameters
        ----------
        kp : float
            Velocity loop gain, Nm/(rad/s).
        ti : float
            Integral time, s (0: no integral action).
        filters : sequence of Biquad or (b0, b1, b2, a1, a2)
            The forward filters in series order, placed into the profile's forward slots (the
            empty ones written as a pass-through); coefficient tuples fit coefficient slots only.
        setpoint_filters : sequence, optional
            The speed set-point filter, into the command slots likewise; None leaves those
            objects alone.

        Returns
        -------
        dict
            What the drive held before (:meth:`read`), for :meth:`restore` and :meth:`store`.

        Raises
        ------
        UsageError
            Values that cannot be written (not numbers, negative or non-finite gains, more
            filters than the slots take): nothing written.
        ParameterWriteError
            An SDO abort (``abort_code`` set) or a read-back mismatch. The previous values are
            then written back, and the message says whether that worked (a partial set is never
            left unannounced).
        """
        plan = self.plan(kp, ti, filters, setpoint_filters)
        if not plan.placement.complete:
            raise UsageError("the drive's filter slots cannot take the filters: "
                             + "; ".join(n.reason for n in plan.placement.not_placed))
        old = self.read(setpoint=setpoint_filters is not None)
        try:
            self._write_verify(list(plan.writes))
        except _WRITE_ERRORS as e:
            raise ParameterWriteError(f"{e}; {self.roll_back(old)}", abort_code=getattr(e, "abort_code", None)) from e
        except KeyboardInterrupt as e:  # Ctrl-C mid-write: never leave a partial set behind
            e.add_note(f"interrupted while writing the parameters; {self.roll_back(old)}")
            raise
        return old

    def restore(self, previous: dict) -> None:
        """Write back what :meth:`write` returned (in the profile's safe order) and read each
        back; nothing is stored.

        Raises
        ------
        ParameterWriteError
            The write-back failed: the message says the drive may hold a partial set.
        """
        try:
            self._write_verify(self._previous_writes(previous))
        except _WRITE_ERRORS as e:
            raise ParameterWriteError(_partial_set(e, too=False), abort_code=getattr(e, "abort_code", None)) from e

    def roll_back(self, previous: dict) -> str:
        """:meth:`restore` after another failure: never raises, says what the drive holds."""
        try:
            self._write_verify(self._previous_writes(previous))
        except Exception as e:  # report, do not hide the first error
            return _partial_set(e, too=True)
        return PUT_BACK

    def store(self, previous: dict | None = None) -> None:
        """The profile's store command (0x1010:01 'save'); on failure ``previous`` (what
        :meth:`write` returned) is written back.

        Raises
        ------
        ParameterWriteError
            The store was refused (``abort_code`` set) or got no answer; the message says
            whether the previous parameters were written back.
        """
        store = self.profile.store
        if store is None:
            return
        try:
            store_parameters(self.sdo, store.object, store.signature)
        except ParameterWriteError as e:
            if previous is None:
                raise
            raise ParameterWriteError(f"{e}; {self.roll_back(previous)}", abort_code=e.abort_code) from e

    # --- the transfers -----------------------------------------------------------------------
    def _previous_writes(self, previous: dict) -> list[tuple[ObjectRef, float | int]]:
        """The writes that put ``previous`` back: the gains, then each slot's type selector and
        fields in the profile's safe order (:func:`commissioning.profiles.tuning.slot_writes`)."""
        from ..profiles.tuning import slot_writes

        values = previous["profile_values"]
        writes = []
        loop = self.profile.velocity_loop
        for g in (loop.kp, loop.ti, loop.ki):
            if g is not None:
                writes.append((g.object, values[g.object.key]))
        for slot in self.profile.filters:
            if not all(ref.key in values for ref in _slot_objects(slot)):
                continue  # a command slot this write left alone
            writes += slot_writes(slot, {k: values[r.key] for k, r in slot.objects.items()})
            if slot.type is not None:  # its own on/off state last
                writes.append((slot.type, values[slot.type.key]))
        return writes

    def _write_verify(self, writes) -> None:
        """Write each (object, value) in order, then read every object written back once, in
        the profile's order of its tuning objects."""
        from ..profiles.tuning import object_names

        names = object_names(self.profile)
        last: dict = {}
        for ref, value in writes:
            try:
                self.sdo.write_ref(ref, value)
            except SdoAbortedError as e:
                raise ParameterWriteError(f"the drive refused {_name(ref, names)} = {value!r}: SDO abort "
                                          f"0x{e.code:08X} ({abort_text(e)})", abort_code=e.code) from e
            last[ref.key] = (ref, value)
        order = {ref.key: n for n, ref in enumerate(self.profile.tuning_objects())}
        for ref, value in sorted(last.values(), key=lambda rv: order.get(rv[0].key, len(order))):
            got = self.sdo.read_ref(ref, required=True)
            var = self.sdo.variable(ref)
            if var.encode_raw(got) != var.encode_raw(value):
                raise ParameterWriteError(f"read-back of {_name(ref, names)} gives {got!r}, written {value!r}")


def _slot_objects(slot) -> list[ObjectRef]:
    return list(slot.objects.values()) + ([slot.type] if slot.type is not None else [])


def _name(ref: ObjectRef, names: dict) -> str:
    name = names.get(ref.key, ("", ""))[0]
    return od_name(ref.index, ref.subindex) + (f" ({name})" if name else "")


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
