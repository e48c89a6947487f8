"""What the library's three functions share (:mod:`commissioning.api`): where they report, the
options and the output folder, the write decision, the checks around a write, the filter slots.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .commands._common import prepare_out
from .config import merge_tuning_options
from .errors import UsageError, VerificationFailedError
from .limit_merge import API_NAMES
from .method import Result, TuningOptions

#: ``write``: True, False, or a function of the result that decides (the CLI asks the operator).
WriteDecision = bool | Callable[[Result], bool]


class Report:
    """Where the functions talk: ``say`` the report, ``note`` side remarks; both go to ``lines``
    (None: nowhere). The CLI's :class:`commissioning.commands._common.Console` has the same two
    methods and prints them on stdout and stderr."""

    def __init__(self, lines: Callable[[str], Any] | None = None):
        self._lines = lines

    def say(self, text: str = "") -> None:
        if self._lines is not None:
            self._lines(text)

    note = say


def _report(report: Any) -> Any:
    """A Console-like object (``say``, ``note``) from a line callback, a Console or None."""
    if hasattr(report, "say") and hasattr(report, "note"):
        return report
    return Report(report)


def _options(options: TuningOptions | Mapping[str, Any] | None,
             base: Mapping[str, Any] | None = None) -> TuningOptions:
    if isinstance(options, TuningOptions):
        return options
    if options is not None and not isinstance(options, Mapping):
        raise UsageError(f"options must be a TuningOptions, a mapping of its fields or None, got {options!r}")
    return merge_tuning_options(base, options)


def _prepare_out(out: str | Path | None, console: Any, log_file: str | Path | None = None,
                 names: Mapping[str, str] = API_NAMES) -> Path | None:
    """Make the output folder now (fail before the experiment, not after); None: no files."""
    if out is None:
        return None
    out_dir = Path(out)
    prepare_out(out_dir, console, Path(log_file) if log_file is not None else None, names["log_file"])
    return out_dir


def _dry_run_name(names: Mapping[str, str]) -> str:
    """How the caller says "write nothing": --dry-run on the command line, else write=False."""
    return "--dry-run" if names.get("write", "").startswith("--dry-run") else "write=False"


def _decide(write: WriteDecision, result: Result, console: Any, names: Mapping[str, str] = API_NAMES) -> bool:
    if callable(write):
        return bool(write(result))
    if not write:
        console.say(f"Not written: {names.get('write', 'write=False')}.")
    return bool(write)


def _check_verification(result: Result, written: Any, out_dir: Path | None) -> None:
    v = result.verification
    if v is not None and not v.passed:
        where = f" (outputs in {out_dir})" if out_dir is not None else ""
        exc = VerificationFailedError(f"verification failed: {v.reason}; {written.drive_holds}{where}")
        exc.result = result
        raise exc


def _limit_travel(drive: Any, limits: Any, console: Any) -> None:
    """The drive's own software position limits 0x607D around the start, for the session."""
    window = drive.limit_travel(limits.position_rad)
    if window is not None:
        console.say(f"  drive's software position limits 0x607D set to {window[0]:.6g} .. {window[1]:.6g} rad "
                    "for the session")


def _filter_slots(profile: Any, units: Any = None):
    """The profile's filter slots (and gain steps) for the design; None (as designed, for the
    operator to set) for a profile without tuning objects."""
    from .profiles import ProfileSlots

    kt = getattr(units, "torque_constant_nm_per_a", None)
    return ProfileSlots(profile, kt) if profile.has_tuning_objects else None


@dataclass(frozen=True)
class _Kt:
    """The torque constant where there is no drive (``_filter_slots`` reads it from units)."""

    torque_constant_nm_per_a: float | None
