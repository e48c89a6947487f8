"""What a drive profile says, as frozen dataclasses (docs/drive-profiles.md).

A profile never touches a bus: it names objects (:class:`ObjectRef`) and units. The loader
(:mod:`.loader`) builds these from a TOML file; :mod:`.units` resolves the units against the
values read from a drive; :mod:`.tuning` maps the design onto the tuning objects and back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

#: Velocity-loop gain units a profile may name for Kp (converted from Nm/(rad/s)).
KP_UNITS = ("Nm/(rad/s)", "A/(rad/s)", "mA/(rad/s)", "uA/(rad/s)", "mA/Hz")
#: Units of an integral time Ti (``ti``).
TI_UNITS = ("s", "ms", "us")
#: Units of an integral gain (``ki``): a corner frequency 1/(2 pi Ti), 1/Ti, or Kp/Ti.
KI_UNITS = ("Hz", "1/s", "Nm/rad", "A/rad", "mA/rad", "uA/rad")
#: Where a filter slot sits: on the PI output, on the velocity set-point, on the feedback.
FILTER_PLACES = ("forward", "command", "feedback")
#: How a slot takes a filter (docs/drive-profiles.md, "Filter slots").
FILTER_FORMS = ("coefficients", "frequency_q", "frequency_damping", "lowpass")
#: Which values each form's ``objects`` table names (``type`` is optional where listed).
FORM_FIELDS = {
    "coefficients": ("b0", "b1", "b2", "a1", "a2"),
    "frequency_q": ("fz", "qz", "fp", "qp"),
    "frequency_damping": ("fz", "dz", "fp", "dp"),
    "lowpass": ("f",),
}
#: How a drive turns an s-domain slot into its discrete filter (the simulator runs this).
DISCRETIZATIONS = ("tustin_prewarp_fz", "tustin_prewarp_fp", "tustin")


@dataclass(frozen=True, order=True)
class ObjectRef:
    """One object of the dictionary: index and sub-index (``"0x2100:01"`` in a profile)."""

    index: int
    subindex: int = 0

    def __str__(self) -> str:
        return f"0x{self.index:04X}" + (f":{self.subindex:02X}" if self.subindex else "")

    @property
    def key(self) -> tuple[int, int]:
        return (self.index, self.subindex)


@dataclass(frozen=True)
class FineTorque:
    """A vendor high-resolution torque object: INTEGER32 counts of ``scale_nm`` Nm."""

    object: ObjectRef
    scale_nm: float


@dataclass(frozen=True)
class TorqueSpec:
    """Torque objects: INTEGER16 per mille of the reference (CiA 402 0x6071/0x6077/0x6072).

    ``reference`` is ``"rated_torque"`` (``rated_torque`` names the object, mNm, usually 0x6076)
    or ``"rated_current"`` (``rated_current`` names the object, mA; torque through the motor's
    torque constant).
    """

    target: ObjectRef
    actual: ObjectRef
    max: ObjectRef | None
    reference: str
    rated_torque: ObjectRef | None
    rated_current: ObjectRef | None
    offset: ObjectRef | None = None
    fine_target: FineTorque | None = None
    fine_actual: FineTorque | None = None


@dataclass(frozen=True)
class VelocitySpec:
    """Velocity objects. ``unit``: ``"rpm"``, ``"si_unit"`` (0x60A9 says), ``"increments_per_s"``
    (position units per second), or ``"scale"`` with ``scale_rad_s`` rad/s per count.
    ``max_unit`` is the unit of ``max`` (0x6080): ``"rpm"`` or ``"velocity"`` (as 0x606C)."""

    actual: ObjectRef
    target: ObjectRef | None
    max: ObjectRef | None
    unit: str
    scale_rad_s: float | None = None
    si_unit: ObjectRef | None = None
    max_unit: str = "rpm"


@dataclass(frozen=True)
class PositionSpec:
    """Position objects. ``unit``: ``"increments"`` (per motor revolution: the factor group's
    0x608F, else ``increments_per_rev``) or ``"scale"`` with ``scale_rad`` rad per count."""

    actual: ObjectRef
    limits: ObjectRef | None
    unit: str
    scale_rad: float | None = None
    increments_per_rev: int | None = None
    encoder: ObjectRef | None = None  # 0x608F: sub 1 increments, sub 2 motor revolutions


@dataclass(frozen=True)
class CycleSpec:
    """The cycle object: ``"period_us"`` (0x1006, UNSIGNED32 us), ``"interpolation"``
    (0x60C2: sub 1 value, sub 2 index, period = value x 10^index s), or ``"fixed"`` (the drive
    has neither, e.g. EPOS4 firmware 0x0110: it runs at ``fixed_us`` and follows the SYNC). With
    an object, ``fixed_us`` is the cycle of a drive that lacks that object."""

    object: ObjectRef | None
    kind: str
    index_exponent: int = -3  # the 0x60C2 index the tool writes
    fixed_us: int | None = None


@dataclass(frozen=True)
class PdoMap:
    """One PDO the tool maps by SDO: its number (1..) and the objects, in order."""

    number: int
    map: tuple[ObjectRef, ...]


@dataclass(frozen=True)
class StoreSpec:
    """Store command (CiA 301 0x1010): the object and its four-character signature."""

    object: ObjectRef
    signature: str

    @property
    def value(self) -> int:
        """The signature as the UNSIGNED32 written ("save" = 0x65766173)."""
        return int.from_bytes(self.signature.encode("ascii"), "little")


@dataclass(frozen=True)
class Gain:
    """One velocity-loop gain object: its unit (:data:`KP_UNITS`, :data:`TI_UNITS`,
    :data:`KI_UNITS`), a vendor scale (drive value = value in ``unit`` / ``scale``), and
    whether the drive takes an integer (rounded) or a float."""

    object: ObjectRef
    unit: str
    scale: float = 1.0
    integer: bool = False


@dataclass(frozen=True)
class VelocityLoopSpec:
    """The drive's velocity PI: Kp, and either Ti (``ti``) or Ki (``ki``)."""

    kp: Gain
    ti: Gain | None = None
    ki: Gain | None = None


@dataclass(frozen=True)
class FilterSlot:
    """One filter slot of the drive, in series order.

    ``objects`` maps each field of the form (:data:`FORM_FIELDS`) to its object; ``type``
    (optional) is an object that selects the slot's filter type, written with ``type_on``
    when a filter is placed and ``type_off`` when the slot is left empty. ``off`` gives the
    field values of an empty slot (a pass-through). ``denominator_sign`` = -1 for drives whose
    a1, a2 are those of ``1 - a1 z^-1 - a2 z^-2``. ``discretization`` is how the drive turns
    an s-domain slot into its discrete filter at Ts.
    """

    name: str
    where: str
    form: str
    objects: dict[str, ObjectRef]
    off: dict[str, float]
    type: ObjectRef | None = None
    type_on: int | None = None
    type_off: int | None = None
    denominator_sign: int = 1
    discretization: str = "tustin_prewarp_fz"
    min_hz: float | None = None
    max_hz: float | None = None
    order: int = 2  # lowpass: first or second order


@dataclass(frozen=True)
class DriveProfile:
    """One drive family, as its TOML file says (docs/drive-profiles.md)."""

    name: str
    title: str
    hardware_verified: bool
    note: str
    match: tuple[dict[str, int], ...]
    cycle: CycleSpec
    torque: TorqueSpec
    velocity: VelocitySpec
    position: PositionSpec
    rpdo: tuple[PdoMap, ...]
    tpdo: tuple[PdoMap, ...]
    heartbeat: ObjectRef | None
    store: StoreSpec | None
    emcy_trips: dict[int, str]
    velocity_loop: VelocityLoopSpec | None
    filters: tuple[FilterSlot, ...] = ()
    torque_constant_nm_per_a: float | None = None  # the motor's, if the profile knows it
    eds: Path | None = None  # an object dictionary shipped with the profile
    path: Path | None = field(default=None, compare=False)

    @property
    def has_tuning_objects(self) -> bool:
        """False for a profile with no vendor tuning objects (``cia402``): nothing is written."""
        return self.velocity_loop is not None

    def matches(self, identity: dict[str, int]) -> bool:
        """True when the 0x1018 values in ``identity`` (vendor_id, product_code, revision,
        serial) fit one of the ``match`` entries; a profile without ``match`` fits none."""
        return any(all(identity.get(k) == v for k, v in m.items()) for m in self.match)

    def slots(self, where: str = "forward") -> tuple[FilterSlot, ...]:
        """The filter slots at ``where`` (:data:`FILTER_PLACES`), in series order."""
        return tuple(s for s in self.filters if s.where == where)

    def tuning_objects(self) -> tuple[ObjectRef, ...]:
        """Every object the tuning writer touches (gains, filter fields, type selectors)."""
        out: list[ObjectRef] = []
        if self.velocity_loop is not None:
            for g in (self.velocity_loop.kp, self.velocity_loop.ti, self.velocity_loop.ki):
                if g is not None:
                    out.append(g.object)
        for slot in self.filters:
            out.extend(slot.objects.values())
            if slot.type is not None:
                out.append(slot.type)
        return tuple(out)
