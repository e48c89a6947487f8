"""The sections of result.json that have no type of their own elsewhere, as dataclasses.

Each is a :class:`Section`: its fields are the section's keys (README.md, "result.json"), in SI
units as named; ``to_dict()`` gives the JSON object, ``from_dict()`` reads one back. A field
missing from an older file is None; keys a newer writer added that this version does not know
are kept in ``extra`` and written back as they were, so a file read and written again loses
nothing (a key an older file lacks stays out of ``to_dict`` while its field is None).
``section["key"]`` and ``section.get("key")`` read a key as result.json spells it
(a field or an ``extra`` key).

The sections with a type of their own are those types: ``excitation.levels`` are
:class:`~commissioning.method.excitation.LevelPlan`, ``biquads`` :class:`~commissioning.method.
resonance.Biquad`, ``model.rational_fit`` :class:`~commissioning.method.model.RationalFit`,
``margins`` :class:`~commissioning.method.margins.Margins`, ``prediction``
:class:`~commissioning.method.response.StepPrediction`, ``verification``
:class:`~commissioning.verification.Verification`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from ..errors import UsageError


@dataclass
class Section:
    """A section of result.json: typed fields, plus the keys this version does not know."""

    extra: dict[str, Any] = field(default_factory=dict, kw_only=True, repr=False, compare=True)

    #: Fields left out of ``to_dict`` when None (keys result.json has only in some runs).
    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset()

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls) if f.name != "extra"]

    def to_dict(self) -> dict[str, Any]:
        absent = getattr(self, "_absent", frozenset())  # keys the file it was read from lacked
        d: dict[str, Any] = {}
        for name in self.field_names():
            v = getattr(self, name)
            if v is None and (name in self.OMIT_WHEN_NONE or name in absent):
                continue
            d[name] = _plain(v)
        d.update(self.extra)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "result"):
        if not isinstance(d, Mapping):
            raise UsageError(f"{where}: expected an object, got {type(d).__name__}")
        names = cls.field_names()
        kw = {k: cls._read(k, d[k]) for k in names if k in d}
        out = cls(**kw, extra={k: v for k, v in d.items() if k not in names})
        out._absent = frozenset(n for n in names if n not in d)  # written back as they were: absent
        return out

    @classmethod
    def _read(cls, name: str, value: Any) -> Any:
        """A JSON value as the field's type (subclasses convert their typed fields)."""
        return value

    def __getitem__(self, key: str) -> Any:
        if key in self.field_names():
            return getattr(self, key)
        return self.extra[key]

    def get(self, key: str, default: Any = None) -> Any:
        try:
            v = self[key]
        except KeyError:
            return default
        return default if v is None else v


def _plain(v: Any) -> Any:
    """A field value as JSON-ready data: typed records by their ``to_dict``."""
    if hasattr(v, "to_dict"):
        return v.to_dict()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


@dataclass
class Noise(Section):
    """Phase (i), the standstill at zero torque (rad/s)."""

    velocity_peak_rad_s: float | None = None
    velocity_rms_rad_s: float | None = None
    motion_threshold_rad_s: float | None = None


@dataclass
class Friction(Section):
    """Phase (i), the torque staircase (Nm)."""

    kf: float | None = None
    kf_paper: float | None = None
    kf_positive: float | None = None
    kf_negative: float | None = None
    load_torque_nm: float | None = None
    method: str | None = None
    kf_paper_negative: float | None = None


@dataclass
class Excitation(Section):
    """Phase (ii), the three-trait torque steps: the plan's levels and what was recorded."""

    levels: list = field(default_factory=list)  # of excitation.LevelPlan
    duration_s: float | None = None
    phases: list[str] | None = None

    @classmethod
    def _read(cls, name: str, value: Any) -> Any:
        if name == "levels":
            from .excitation import LevelPlan

            return [LevelPlan.from_dict(lv) for lv in value or []]
        return value


@dataclass
class FrfRecord(Section):
    """The measured frequency response on the grid (rad/s; rad/s/Nm), eqs. 3-5."""

    omega_rad_s: list[float] = field(default_factory=list)
    hv_re: list[float] = field(default_factory=list)
    hv_im: list[float] = field(default_factory=list)
    h1_re: list[float] | None = None
    h1_im: list[float] | None = None
    h2_re: list[float] | None = None
    h2_im: list[float] | None = None
    coherence: list[float] | None = None
    snr: list[float] | None = None
    n_records: int | None = None

    @property
    def hv(self):
        """Hv as a complex array."""
        import numpy as np

        return np.asarray(self.hv_re, float) + 1j * np.asarray(self.hv_im, float)


@dataclass
class Resonance(Section):
    """Phase (iii), one anti-resonance / resonance pair (rad/s), and in default mode its fitted
    modes (``omega_zero``, ``zeta_zero``, ``omega_pole``, ``zeta_pole``; None otherwise)."""

    omega_a: float | None = None
    omega_r: float | None = None
    R: float | None = None
    F: float | None = None
    rise_db: float | None = None
    omega_zero: float | None = None
    zeta_zero: float | None = None
    omega_pole: float | None = None
    zeta_pole: float | None = None

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset(
        {"rise_db", "omega_zero", "zeta_zero", "omega_pole", "zeta_pole"})


@dataclass
class Filters(Section):
    """How the filters were chosen: ``mode``, and in default mode with resonances the rule,
    the predicted ringing without and with them (rad/s), the pole-shift factors, every candidate."""

    mode: str | None = None
    rule: str | None = None
    without_filters_rad_s: float | None = None
    with_filters_rad_s: float | None = None
    without_filters: dict | None = None
    with_filters: dict | None = None
    factors: list | None = None
    tried: list | None = None

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset(
        {"rule", "without_filters_rad_s", "with_filters_rad_s", "without_filters", "with_filters",
         "factors", "tried"})


@dataclass
class StepRequestRecord(Section):
    """The largest set-point step (rad/s) the gains are designed for: given by the operator or
    the default the axis can make, what bounds it, and the travel (rad) and window (s) of the
    verification step it needs (:mod:`commissioning.method.request`)."""

    step_rad_s: float | None = None
    given: bool | None = None
    speed_bound_rad_s: float | None = None
    torque_bound_rad_s: float | None = None
    travel_bound_rad_s: float | None = None
    rule: str | None = None
    travel_rad: float | None = None
    window_s: float | None = None


@dataclass
class Model(Section):
    """Phase (iv), P(s) = k / (tp s + 1), eq. 10: k rad/s/Nm, tp s; ``kind`` first-order or
    (default mode, too little viscous friction to measure) inertia, with Jtot kg m^2;
    ``rational_fit`` the two-mass fit (default mode with resonances) or None."""

    kind: str | None = None
    k: float | None = None
    tp: float | None = None
    jtot_kg_m2: float | None = None
    omega_p_rad_s: float | None = None
    inertia_reference_kg_m2: float | None = None
    inertia_reference_sigma_kg_m2: float | None = None
    tp_measurable_s: float | None = None
    fitted_on: str | None = None
    k_raw: float | None = None
    tp_raw: float | None = None
    k_filtered: float | None = None
    tp_filtered: float | None = None
    min_coherence: float | None = None
    replay_error: float | None = None
    rational_fit: Any = None  # model.RationalFit

    def first_order_response(self, omega_rad_s):
        """k / (j omega tp + 1) at ``omega_rad_s``, the first-order model of eq. 10."""
        import numpy as np

        return self.k / (1j * np.asarray(omega_rad_s, float) * self.tp + 1)

    @classmethod
    def _read(cls, name: str, value: Any) -> Any:
        if name == "rational_fit" and value is not None:
            from .model import RationalFit

            return RationalFit.from_dict(value)
        return value


@dataclass
class PiGains(Section):
    """The velocity PI, C(s) = Kp (Ti s + 1) / (Ti s), eq. 11: Kp Nm/(rad/s), Ti s, its discrete
    form at Ts (numerator ``b`` and denominator ``a`` in z^-1), the rule that chose it
    (``paper``: eq. 13; ``stiff``: the largest integral gain Kp/Ti, Nm/rad, within the margins)
    and, for the stiff PI, the robustness asked, its targets and the torque ripple (Nm RMS) the
    speed noise (rad/s RMS) gives."""

    kp: float | None = None
    ti: float | None = None
    b: list[float] | None = None
    a: list[float] | None = None
    rule: str | None = None
    integral_gain_nm_rad: float | None = None
    robustness: str | None = None
    targets: dict | None = None
    torque_ripple_nm: float | None = None
    max_torque_ripple_nm: float | None = None
    velocity_noise_rms_rad_s: float | None = None

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset(
        {"robustness", "targets", "torque_ripple_nm", "max_torque_ripple_nm", "velocity_noise_rms_rad_s"})


@dataclass
class SupervisorRecord(Section):
    """The limit supervisor of the experiment: whether and how it acted, and the inertia it
    estimated while braking (kg m^2; only after a run)."""

    acted: bool = False
    events: list = field(default_factory=list)
    inertia_estimate_kg_m2: float | None = None

    OMIT_WHEN_NONE: ClassVar[frozenset[str]] = frozenset({"inertia_estimate_kg_m2"})


@dataclass
class Peaks(Section):
    """What the experiment reached: |torque| Nm, |speed| rad/s, |travel| rad from the start."""

    torque_nm: float | None = None
    speed_rad_s: float | None = None
    travel_rad: float | None = None


@dataclass
class DriveRecord(Section):
    """The drive a result was made on: node id, 0x1008 name, 0x1018 identity, its own limits,
    its cycle 0x1006 (s) when found, the drive profile the tool used and its unit resolutions."""

    node_id: int | None = None
    device_name: str | None = None
    identity: dict = field(default_factory=dict)
    limits: dict | None = None
    sample_time_s: float | None = None
    profile: str | None = None
    resolutions: dict | None = None


@dataclass
class Refusal(Section):
    """Why the analysis refused the data (one line) and the exit code it ends with; the result
    then holds the estimates made up to there and no parameters."""

    reason: str | None = None
    exit_code: int | None = None
