"""``commission apply DIR``: :func:`commissioning.api.apply` with the operator's options, printed.

For a series of identical machines: the drive must run at the result's sample time (the biquads
are discretised for it), its limits must not be tighter than those the result was designed for,
the parameters are read back and stored, and the closed-loop step is checked against the
prediction.
"""

from __future__ import annotations

from pathlib import Path

from ..api_apply import run_apply
from ..config import Settings, settings_limits
from ..limit_merge import CLI_NAMES
from ..method import Result
from ._common import Console, default_out_dir
from .connect import Connection
from .write import may_write


def apply_result(folder: str | Path, s: Settings, console: Console | None = None) -> Result:
    """Write the result in ``folder`` into the drive; return it with the new verification."""
    console = console or Console()
    return run_apply(folder, Connection.from_settings(s), settings_limits(s),
                     write=lambda result: may_write(s, console),
                     out=Path(s.out) if s.out is not None else default_out_dir("apply"),
                     sample_time_s=s.sample_time, keep_on_failure=s.keep_on_failure, console=console,
                     names=CLI_NAMES)
