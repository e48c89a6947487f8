"""The drive's communication cycle: which object holds it (CiA 301 0x1006, CiA 402 0x60C2, or
the profile's fixed cycle), reading it and writing it by SDO."""

from __future__ import annotations


from canopen.sdo.exceptions import SdoAbortedError

from ..errors import DriveFaultError, UsageError, require_positive
from ..profiles.model import ObjectRef
from .sdo import SdoAccess, abort_text, od_name


def cycle_spec(profile, sdo: SdoAccess):
    """The profile's cycle object, as this drive's dictionary has it: a profile that names
    0x1006 uses 0x60C2 (the interpolation period) on a drive that has only that, and the
    profile's ``fixed_us`` on a drive with neither."""
    from ..profiles import CycleSpec

    spec = profile.cycle
    if spec.kind != "fixed" and not sdo.has_ref(ObjectRef(spec.object.index, 0 if spec.kind == "period_us" else 1)):
        if spec.kind == "period_us" and sdo.has(0x60C2, 1) and sdo.has(0x60C2, 2):
            return CycleSpec(ObjectRef(0x60C2), "interpolation", spec.index_exponent, spec.fixed_us)
        if spec.fixed_us is not None:  # the profile says the cycle of a drive without the object
            return CycleSpec(None, "fixed", spec.index_exponent, spec.fixed_us)
        raise UsageError(f"the drive has no cycle object ({spec.object} and 0x60C2 absent): its drive "
                         f"profile must give the cycle (fixed_us), not {profile.name!r}")
    return spec


def read_sample_time(sdo: SdoAccess, spec) -> float:
    """The cycle the drive runs, s (DriveFaultError when it says 0)."""
    from ..profiles import cycle_time_s

    if spec.kind == "fixed":  # no cycle object (EPOS4 0x0110): the drive follows the SYNC
        return cycle_time_s(spec, {})
    i = spec.object.index
    subs = (0,) if spec.kind == "period_us" else (1, 2)
    values = {(i, sub): sdo.read_ref(ObjectRef(i, sub), required=True) for sub in subs}
    ts = cycle_time_s(spec, values)
    if not ts > 0:
        raise DriveFaultError(f"the drive reports a communication cycle {spec.object} of 0")
    return ts


def write_sample_time(sdo: SdoAccess, spec, sample_time_s: float, timeout_s: float) -> float:
    """Write the cycle (whole microseconds) with an SDO timeout of at least ``timeout_s``;
    returns the cycle now in use, s.

    Raises
    ------
    UsageError
        Not a positive whole number of microseconds, or the drive refused it (SDO abort).
    """
    from ..profiles import cycle_values

    require_positive("sample time", sample_time_s, "seconds")
    us = round(sample_time_s * 1e6)
    if us < 1 or abs(us * 1e-6 - sample_time_s) > 1e-12 + 1e-9 * sample_time_s:
        raise UsageError(f"sample time {sample_time_s!r} s is not a whole number of microseconds")
    writes = cycle_values(spec, sample_time_s)
    try:
        with sdo.patient(timeout_s):
            for index, sub, value in writes:
                sdo.write(index, sub or None, value)
    except SdoAbortedError as e:
        what = ", ".join(f"{od_name(i, sub or None)} = {v}" for i, sub, v in writes)
        raise UsageError(f"the drive refuses a sample time of {sample_time_s * 1e3:g} ms "
                         f"({what}; SDO abort 0x{e.code:08X}: {abort_text(e)})") from e
    return us * 1e-6
