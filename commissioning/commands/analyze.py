"""``commission analyze PATH``: the analysis again, offline, on a recorded trace; the same outputs."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from .. import outputs, trace_io
from ..config import Settings, resolve_limits, tuning_options
from ..errors import UsageError
from ._common import Console, limits_from_result, prepare_out, show_limits, show_result

#: Relative difference below which a re-analysis "reproduces" the earlier gains.
REPRODUCE_RTOL = 1e-6


@dataclasses.dataclass
class _NoDriveLimits:
    """Stands in for the drive's limits when there is no drive: nothing to be tighter than."""

    torque_nm: float | None = None
    speed_rad_s: float | None = None
    position_min_rad: float | None = None
    position_max_rad: float | None = None


def analyze_path(path: str | Path, s: Settings, console: Console | None = None) -> dict[str, Any]:
    """Re-run the analysis on ``path`` (an output folder or a trace CSV); return the result dict.

    Limits, sample time and tuning options come from the command line / config file, else from
    the folder's result.json; a bare CSV needs ``--torque-limit --speed-limit --position-limit
    --max-step --motor-inertia`` (the sample time defaults to the median step of ``time_s``).
    """
    from ..method import analyze

    console = console or Console()
    src = Path(path)
    trace, earlier = trace_io.read_trace(src)
    earlier_limits = (earlier or {}).get("limits") or {}
    # the earlier run's limits stand in for options not given
    filled = limits_from_result(s, earlier_limits)
    missing = [opt for opt, v in (("--torque-limit", filled.torque_limit), ("--speed-limit", filled.speed_limit),
                                  ("--position-limit", filled.position_limit), ("--max-step", filled.max_step),
                                  ("--motor-inertia", filled.motor_inertia)) if v is None]
    if missing:
        raise UsageError(f"{src} has no result.json to take the limits from: give {' '.join(missing)}")
    limits = resolve_limits(filled, _NoDriveLimits())
    if s.sample_time is not None:
        ts = s.sample_time
        trace_io.check_sample_time(trace, ts, str(src), "--sample-time")
    elif earlier and earlier.get("sample_time_s"):
        ts = float(earlier["sample_time_s"])
        trace_io.check_sample_time(trace, ts, str(src), "the earlier result.json")
    else:
        ts = trace_io.sample_time_of(trace)
    base = earlier.get("options") if earlier and isinstance(earlier.get("options"), dict) else None
    options = tuning_options(s, base)  # the earlier run's options, overridden by the operator's
    show_limits(console, limits)
    console.say(f"  sample time {ts * 1e3:g} ms, {len(trace)} samples from {src}")
    out_dir = Path(s.out) if s.out is not None else _default_out(src)
    prepare_out(out_dir, console)  # after reading: PATH may be the output folder itself
    result = analyze(trace, ts, limits, options)
    data = result.to_dict()
    data.setdefault("verification", None)
    if earlier and earlier.get("drive"):
        data["drive"] = earlier["drive"]
    show_result(console, data)
    if earlier and earlier.get("pi"):
        _compare(console, earlier, data)
    paths = outputs.write_outputs(out_dir, trace=trace, result=data, node_id=s.node_id)
    console.say(f"Outputs         {len(paths)} files in {out_dir}")
    return data


def _default_out(src: Path) -> Path:
    base = src if src.is_dir() else src.with_suffix("")
    return base.parent / f"{base.name}-analysis"


def _compare(console: Console, earlier: dict[str, Any], now: dict[str, Any]) -> None:
    pairs = [("pi", "kp"), ("pi", "ti"), ("model", "k"), ("model", "tp")]
    diffs = []
    for part, key in pairs:
        a, b = earlier.get(part, {}).get(key), now.get(part, {}).get(key)
        if a is None or b is None:
            continue
        rel = abs(a - b) / max(abs(a), 1e-300)
        diffs.append((f"{part}.{key}", a, b, rel))
    if all(rel <= REPRODUCE_RTOL for *_x, rel in diffs):
        console.say("Reproduced      the earlier result's gains and model (within "
                    f"{REPRODUCE_RTOL:g} relative)")
    else:
        for name, a, b, rel in diffs:
            if rel > REPRODUCE_RTOL or not math.isfinite(rel):
                console.say(f"Differs         {name}: earlier {a:.6g}, now {b:.6g} ({rel:.2%})")
