"""``analyze``: the analysis again, offline, on a recorded trace; no bus (``commission analyze``)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import outputs, trace_io
from .api_support import _filter_slots, _Kt, _options, _prepare_out, _report
from .commands.report import compare_results, show_limits, show_result
from .errors import UsageError
from .limit_merge import API_NAMES, LIMIT_FIELDS, given_limits, merge_limits
from .method import Limits, Result, TuningOptions
from .method.sections import DriveRecord

#: Relative difference below which a re-analysis "reproduces" the earlier gains.
REPRODUCE_RTOL = 1e-6


@dataclass
class _NoDriveLimits:
    """Stands in for the drive's limits when there is no drive: nothing to be tighter than."""

    torque_nm: float | None = None
    speed_rad_s: float | None = None
    position_min_rad: float | None = None
    position_max_rad: float | None = None


def analyze(source: str | Path | Any, *, sample_time_s: float | None = None,
            limits: Limits | Mapping[str, float] | None = None,
            options: TuningOptions | Mapping[str, Any] | None = None, out: str | Path | None = None,
            node_id: int = 1, report: Callable[[str], Any] | None = None, profile: Any = None,
            torque_constant_nm_per_a: float | None = None) -> Result:
    """The analysis again, offline, on a recorded trace (``commission analyze``); no bus.

    ``source`` is an output folder, a trace CSV or a :class:`commissioning.axis.Trace`. Limits,
    the sample time and the options not given come from the folder's result.json; a bare
    trace needs all five limits (the sample time defaults to the median step of ``time_s``).
    ``options`` as a mapping overrides the earlier run's options key by key. ``node_id`` is the
    DCF's. ``profile`` (a shipped name, a TOML file or a DriveProfile; default: the earlier
    result's drive profile where it is a shipped one) gives the filter slots the design places
    its filters into, as the run on that drive does (``torque_constant_nm_per_a``: for gains in
    current, their integer steps). Raises :class:`~commissioning.errors.IdentificationError`
    when the data give no trustworthy model.
    """
    return run_analysis(source, given_limits(limits, API_NAMES), options, sample_time_s=sample_time_s,
                        out=out, node_id=node_id, console=_report(report), names=API_NAMES,
                        profile=profile, torque_constant_nm_per_a=torque_constant_nm_per_a)


def _analysis_profile(profile: Any, earlier: Mapping[str, Any] | None, console: Any):
    """The profile whose slots the offline design fills: the caller's, else the earlier
    result's drive profile where it is a shipped one, else None (as designed)."""
    from .profiles import DriveProfile, load_profile, shipped_profiles

    if isinstance(profile, DriveProfile):
        return profile
    if profile is not None:
        return load_profile(profile)
    drive = (earlier or {}).get("drive")
    name = drive.get("profile") if isinstance(drive, dict) else None
    if isinstance(name, str) and name in shipped_profiles():
        console.note(f"filter slots of the earlier run's drive profile {name!r} (--profile to choose another)")
        return load_profile(name)
    return None


def run_analysis(source: Any, given: Mapping[str, float | None],
                 options: TuningOptions | Mapping[str, Any] | None, *, sample_time_s: float | None,
                 out: str | Path | None | Callable[[Path], Path], node_id: int, console: Any,
                 names: Mapping[str, str], profile: Any = None,
                 torque_constant_nm_per_a: float | None = None) -> Result:
    """:func:`analyze` with its limits checked; ``out`` may be a function of the source's path
    (the CLI's default folder beside it)."""
    from .axis import Trace
    from .method import analyze_trace

    if isinstance(source, Trace):
        trace, earlier, src = source, None, None
    else:
        src = Path(source)
        trace, earlier = trace_io.read_trace(src)
    earlier_limits = (earlier or {}).get("limits") or {}
    filled = {f: given.get(f) if given.get(f) is not None else earlier_limits.get(f) for f in LIMIT_FIELDS}
    missing = [names[f] for f in LIMIT_FIELDS if filled[f] is None]
    if missing:
        what = f"{src} has no result.json" if src is not None else "a bare trace has no earlier result"
        raise UsageError(f"{what} to take the limits from: give {' '.join(missing)}")
    lim = merge_limits(filled, _NoDriveLimits(), names=names)
    where = str(src) if src is not None else "the trace"
    if sample_time_s is not None:
        ts = float(sample_time_s)
        trace_io.check_sample_time(trace, ts, where, names["sample_time_s"])
    elif earlier and earlier.get("sample_time_s"):
        ts = float(earlier["sample_time_s"])
        trace_io.check_sample_time(trace, ts, where, "the earlier result.json")
    else:
        ts = trace_io.sample_time_of(trace)
    base = earlier.get("options") if earlier and isinstance(earlier.get("options"), dict) else None
    opts = _options(options, base)  # the earlier run's options, overridden by the caller's
    drive_profile = _analysis_profile(profile, earlier, console)
    slots = None
    if drive_profile is not None:
        slots = _filter_slots(drive_profile, _Kt(torque_constant_nm_per_a or drive_profile.torque_constant_nm_per_a))
        console.say(f"  filter slots of drive profile {drive_profile.name!r}: "
                    + (", ".join(f"{w} {len(drive_profile.slots(w))}" for w in ("forward", "command"))
                       if slots is not None else "none (no tuning objects: designed as for the simulator's)"))
    show_limits(console, lim)
    console.say(f"  sample time {ts * 1e3:g} ms, {len(trace)} samples"
                + (f" from {src}" if src is not None else ""))
    if callable(out):
        out = out(src)
    out_dir = _prepare_out(out, console)  # after reading: the source may be the output folder itself
    result = analyze_trace(trace, ts, lim, opts, filter_slots=slots)
    if earlier and isinstance(earlier.get("drive"), dict):
        result.drive = DriveRecord.from_dict(earlier["drive"])
    show_result(console, result)
    if earlier and earlier.get("pi"):
        compare_results(console, earlier, result, REPRODUCE_RTOL)
    if out_dir is not None:
        paths = outputs.write_outputs(out_dir, trace=trace, result=result, node_id=node_id)
        console.say(f"Outputs         {len(paths)} files in {out_dir}")
    return result
