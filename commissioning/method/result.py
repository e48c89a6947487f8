"""The result of a tuning: every estimate, the plan, the FRF, filters, gains, margins, the
predicted response, the supervisor's actions; JSON both ways (schema 1)."""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..axis import Trace
from ..errors import UsageError
from .limits import Limits, TuningOptions

SCHEMA = 1
_KEYS = ("sample_time_s", "limits", "options", "noise", "friction", "excitation", "frf",
         "resonances", "biquads", "model", "pi", "margins", "prediction", "supervisor", "peaks",
         "verification", "warnings")
# added after schema 1 was first written: absent in older files
_OPTIONAL_KEYS = ("filters", "drive", "request", "setpoint_filter", "refusal", "disturbance")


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
    """Every estimate of one tuning (see ``to_dict`` for the layout).

    The sections are plain dicts as written to result.json; ``trace`` is the recorded
    experiment (not in ``to_dict`` unless asked: the CLI writes it as trace.csv).
    """

    sample_time_s: float
    limits: Limits
    options: TuningOptions
    noise: dict = field(default_factory=dict)
    friction: dict = field(default_factory=dict)
    excitation: dict = field(default_factory=dict)
    frf: dict = field(default_factory=dict)
    resonances: list = field(default_factory=list)
    biquads: list = field(default_factory=list)
    filters: dict = field(default_factory=dict)  # how the filters were chosen (default mode)
    # the speed set-point filter (stiff PI): its biquads and what its design predicted; empty
    # (the drive's pass-through) with eq. 13
    setpoint_filter: dict = field(default_factory=dict)
    # the load-torque disturbance the verification runs, predicted (response.DisturbancePrediction)
    disturbance: dict = field(default_factory=dict)
    request: dict = field(default_factory=dict)  # the step: given or the default, its bounds
    refusal: dict | None = None  # a refused analysis: its reason (the estimates up to there)
    model: dict = field(default_factory=dict)
    pi: dict = field(default_factory=dict)
    margins: dict = field(default_factory=dict)
    prediction: dict = field(default_factory=dict)
    supervisor: dict = field(default_factory=lambda: dict(acted=False, events=[]))
    peaks: dict = field(default_factory=dict)
    verification: Any = None
    warnings: list = field(default_factory=list)
    drive: dict | None = None  # which drive the result was made on (None: offline)
    trace: Trace | None = None

    # convenience
    @property
    def kp(self) -> float:
        return self.pi["kp"]

    @property
    def ti(self) -> float:
        return self.pi["ti"]

    def to_dict(self, include_trace: bool = False) -> dict[str, Any]:
        d: dict[str, Any] = {"schema": SCHEMA}
        for k in _KEYS + _OPTIONAL_KEYS:
            v = getattr(self, k)
            if isinstance(v, (Limits, TuningOptions)):
                v = v.to_dict()
            d[k] = copy.deepcopy(v)
        if include_trace and self.trace is not None:
            d["trace"] = {c: list(getattr(self.trace, c)) for c in Trace.COLUMNS}
        return jsonable(d)

    def to_json(self, include_trace: bool = False, indent: int | None = 1) -> str:
        return json.dumps(self.to_dict(include_trace), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Result:
        if d.get("schema") != SCHEMA:
            raise UsageError(f"result: unsupported schema {d.get('schema')!r} (expected {SCHEMA})")
        missing = [k for k in _KEYS if k not in d]
        if missing:
            raise UsageError(f"result: missing key {missing[0]!r}")
        kw = {k: copy.deepcopy(d[k]) for k in _KEYS}
        kw.update({k: copy.deepcopy(d[k]) for k in _OPTIONAL_KEYS if k in d})
        kw["limits"] = Limits.from_dict(d["limits"])
        kw["options"] = TuningOptions.from_dict(d["options"])
        trace = None
        if "trace" in d:
            trace = Trace()
            for c in Trace.COLUMNS:
                setattr(trace, c, list(d["trace"][c]))
        return cls(trace=trace, **kw)

    @classmethod
    def from_json(cls, text: str) -> Result:
        try:
            d = json.loads(text)
        except ValueError as exc:
            raise UsageError(f"result: not JSON: {exc}") from exc
        if not isinstance(d, dict):
            raise UsageError("result: expected a JSON object")
        return cls.from_dict(d)
