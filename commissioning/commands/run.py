"""``commission [run]``: :func:`commissioning.api.commission` with the operator's options, printed."""

from __future__ import annotations

from pathlib import Path

from ..api import Result, run_commissioning
from ..config import Settings, settings_limits, tuning_options
from ..limit_merge import CLI_NAMES
from ..progress import Progress
from ._common import Console, default_out_dir
from .connect import Connection
from .write import may_write


def run(s: Settings, console: Console | None = None) -> Result:
    """Commission one drive as the options say; return the result (as in result.json).

    Raises what :func:`commissioning.api.commission` raises, the messages naming the options;
    the outputs go to ``--out`` (default ``commission-run-<UTC time>``) as far as the data go.
    """
    console = console or Console()
    out_dir = Path(s.out) if s.out is not None else default_out_dir("run")
    return run_commissioning(Connection.from_settings(s), settings_limits(s), tuning_options(s),
                             # --dry-run is known before the experiment: nothing the writer alone
                             # needs (a torque constant) is asked for then
                             write=False if s.dry_run else (lambda result: may_write(s, console)),
                             out=out_dir,
                             progress=Progress(console.err), sample_time_s=s.sample_time,
                             keep_on_failure=s.keep_on_failure,
                             console=console, names=CLI_NAMES)
