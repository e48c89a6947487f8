"""The result of a tuning: every estimate, the plan, the FRF, filters, gains, margins, the
predicted response, the supervisor's actions, typed; JSON both ways (schema 1)."""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..axis import Trace
from ..errors import UsageError
from .limits import Limits, TuningOptions
from .margins import Margins
from .resonance import Biquad
from .response import DisturbancePrediction, StepPrediction
from .setpoint import SetpointDesign
from .sections import (
    DriveRecord,
    Excitation,
    Filters,
    FrfRecord,
    Friction,
    Model,
    Noise,
    Peaks,
    PiGains,
    Refusal,
    Resonance,
    StepRequestRecord,
    SupervisorRecord,
    _plain,
)

if TYPE_CHECKING:
    from ..verification import Verification

SCHEMA = 1
_KEYS = ("sample_time_s", "limits", "options", "noise", "friction", "excitation", "frf",
         "resonances", "biquads", "model", "pi", "margins", "prediction", "supervisor", "peaks",
         "verification", "warnings")
# added after schema 1 was first written: absent in older files
_OPTIONAL_KEYS = ("filters", "drive", "request", "setpoint_filter", "refusal", "disturbance", "timing",
                  "hold")
# optional sections written as {} when there is none (absent only where a file read lacked them)
_EMPTY_WHEN_NONE = ("setpoint_filter", "disturbance")


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON types: dicts (string keys), lists, finite floats (NaN and infinities
    become None), ints, bools, strings; numpy arrays and scalars and paths converted."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


@dataclass
class Result:
    """Every estimate of one tuning: ``result.model.k``, ``result.pi.kp``,
    ``result.verification.passed``, ``result.friction.kf`` ...

    Each section is a dataclass (:mod:`commissioning.method.sections`, or the type the method
    computes it as); ``to_dict()`` / ``to_json()`` give result.json (schema 1, the layout of
    README.md) and ``from_dict()`` / ``from_json()`` read it back, older files included (a
    section or key they lack is None) and newer ones (keys this version does not know are kept
    in the sections' ``extra`` and :attr:`extra`, and written back). ``trace`` is the recorded
    experiment (not in ``to_dict`` unless asked: the CLI writes it as trace.csv).
    """

    sample_time_s: float
    limits: Limits
    options: TuningOptions
    noise: Noise = field(default_factory=Noise)
    friction: Friction = field(default_factory=Friction)
    excitation: Excitation = field(default_factory=Excitation)
    frf: FrfRecord = field(default_factory=FrfRecord)
    resonances: list[Resonance] = field(default_factory=list)
    biquads: list[Biquad] = field(default_factory=list)
    filters: Filters | None = None  # how the filters were chosen (absent in older files)
    # the speed set-point filter (stiff PI): its biquads and what its design predicted; None
    # (the drive's pass-through) with eq. 13
    setpoint_filter: SetpointDesign | None = None
    # the load-torque disturbance the verification runs, predicted (None in paper mode, or with no
    # room for an offset within the torque)
    disturbance: DisturbancePrediction | None = None
    request: StepRequestRecord | None = None  # the step: given or the default, its bounds
    refusal: Refusal | None = None  # a refused analysis: its reason (the estimates up to there)
    model: Model = field(default_factory=Model)
    pi: PiGains = field(default_factory=PiGains)
    margins: Margins | None = None
    prediction: StepPrediction | None = None
    supervisor: SupervisorRecord = field(default_factory=SupervisorRecord)
    peaks: Peaks = field(default_factory=Peaks)
    verification: Verification | None = None  # None until the parameters were written and checked
    warnings: list[str] = field(default_factory=list)
    drive: DriveRecord | None = None  # which drive the result was made on (None: offline)
    # the experiment's cycle timing on the bus (SYNC period p50/p99/max ms, late RPDOs and SYNCs,
    # lost TPDOs, held torques, overruns; commissioning.bus.timing); None offline
    timing: dict[str, Any] | None = None
    # an overhauling load held before the experiment (commissioning.method.hold.HoldRecord's
    # keys: holding_torque_nm, the fall's bound and the fall measured); None without one
    hold: dict[str, Any] | None = None
    trace: Trace | None = None
    extra: dict[str, Any] = field(default_factory=dict, repr=False)  # top-level keys not known here

    # convenience
    @property
    def kp(self) -> float:
        return self.pi.kp

    @property
    def ti(self) -> float:
        return self.pi.ti

    def to_dict(self, include_trace: bool = False) -> dict[str, Any]:
        d: dict[str, Any] = {"schema": SCHEMA}
        absent = getattr(self, "_absent", frozenset())  # optional keys the file read lacked
        for k in _KEYS + _OPTIONAL_KEYS:
            v = getattr(self, k)
            if k in _EMPTY_WHEN_NONE and v is None and k not in absent:
                d[k] = {}  # none (a set-point filter: the drive's pass-through)
                continue
            if v is None and k in _OPTIONAL_KEYS:
                continue
            d[k] = _plain(copy.deepcopy(v))
        d.update(copy.deepcopy(self.extra))
        if include_trace and self.trace is not None:
            d["trace"] = {c: list(getattr(self.trace, c)) for c in Trace.COLUMNS}
            d["trace"]["cycle"] = list(self.trace.cycle_flags())
        return jsonable(d)

    def to_json(self, include_trace: bool = False, indent: int | None = 1) -> str:
        return json.dumps(self.to_dict(include_trace), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "result") -> Result:
        """Read result.json's object back. Raises UsageError (one line naming the key) when it
        is not a schema-1 result."""
        if not isinstance(d, dict):
            raise UsageError(f"{where}: expected a JSON object")
        if d.get("schema") != SCHEMA:
            raise UsageError(f"{where}: unsupported schema {d.get('schema')!r} (expected {SCHEMA})")
        from ..result_check import check_earlier_result  # not at the top: it imports the method

        check_earlier_result(d, where)  # types and ranges of what every reader uses, one line
        missing = [k for k in _KEYS if k not in d]
        if missing:
            raise UsageError(f"{where}: missing key {missing[0]!r}")
        d = copy.deepcopy(d)
        try:
            kw: dict[str, Any] = {
                "sample_time_s": float(d["sample_time_s"]),
                "limits": Limits.from_dict(d["limits"]),
                "options": TuningOptions.from_dict(d["options"]),
                "noise": Noise.from_dict(d["noise"] or {}, f"{where}: noise"),
                "friction": Friction.from_dict(d["friction"] or {}, f"{where}: friction"),
                "excitation": Excitation.from_dict(d["excitation"] or {}, f"{where}: excitation"),
                "frf": FrfRecord.from_dict(d["frf"] or {}, f"{where}: frf"),
                "resonances": [Resonance.from_dict(x, f"{where}: resonances") for x in d["resonances"] or []],
                "biquads": [Biquad.from_dict(x) for x in d["biquads"] or []],
                "model": Model.from_dict(d["model"] or {}, f"{where}: model"),
                "pi": PiGains.from_dict(d["pi"] or {}, f"{where}: pi"),
                "margins": Margins.from_dict(d["margins"]) if d["margins"] else None,
                "prediction": StepPrediction.from_dict(d["prediction"]) if d["prediction"] else None,
                "supervisor": SupervisorRecord.from_dict(d["supervisor"] or {}, f"{where}: supervisor"),
                "peaks": Peaks.from_dict(d["peaks"] or {}, f"{where}: peaks"),
                "verification": _verification(d["verification"]),
                "warnings": list(d["warnings"] or []),
            }
            if d.get("filters") is not None:
                kw["filters"] = Filters.from_dict(d["filters"], f"{where}: filters")
            if d.get("setpoint_filter"):
                kw["setpoint_filter"] = SetpointDesign.from_dict(d["setpoint_filter"])
            if d.get("disturbance"):
                kw["disturbance"] = DisturbancePrediction.from_dict(d["disturbance"])
            if d.get("refusal") is not None:
                kw["refusal"] = Refusal.from_dict(d["refusal"], f"{where}: refusal")
            if d.get("request") is not None:
                kw["request"] = StepRequestRecord.from_dict(d["request"], f"{where}: request")
            if d.get("drive") is not None:
                kw["drive"] = DriveRecord.from_dict(d["drive"], f"{where}: drive")
            if d.get("hold") is not None:
                if not isinstance(d["hold"], dict):
                    raise UsageError(f"{where}: hold is not an object")
                kw["hold"] = dict(d["hold"])
            if d.get("timing") is not None:
                if not isinstance(d["timing"], dict):
                    raise UsageError(f"{where}: timing is not an object")
                kw["timing"] = dict(d["timing"])
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, UsageError):
                raise
            raise UsageError(f"{where}: a section does not have the layout of schema {SCHEMA} "
                             f"({type(exc).__name__}: {exc})") from exc
        trace = None
        if "trace" in d:
            trace = Trace()
            for c in Trace.COLUMNS:
                setattr(trace, c, list(d["trace"][c]))
            trace.cycle = list(d["trace"].get("cycle") or [])
        known = set(_KEYS + _OPTIONAL_KEYS) | {"schema", "trace"}
        out = cls(trace=trace, extra={k: v for k, v in d.items() if k not in known}, **kw)
        out._absent = frozenset(k for k in _OPTIONAL_KEYS if k not in d)
        return out

    @classmethod
    def from_json(cls, text: str, where: str = "result") -> Result:
        try:
            d = json.loads(text)
        except ValueError as exc:
            raise UsageError(f"{where}: not JSON: {exc}") from exc
        return cls.from_dict(d, where)


def _verification(d: Any) -> Verification | None:
    from ..verification import Verification  # not at the top: verification imports the method

    return None if d is None else Verification.from_dict(d)
