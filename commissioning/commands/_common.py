"""What every command needs: the console it reports on, and the output folder.

The rest the commands share lives by concept: :mod:`.connect` (opening the drive, real or
simulated, and what it can do), :mod:`.report` (the lines printed about a drive, limits and
result), :mod:`.write` (asking, writing, verifying, putting back). Every function there raises
only :class:`~commissioning.errors.CommissioningError` subclasses for the failures an operator
can meet; the CLI turns them into one line and an exit code.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import sys
from pathlib import Path
from typing import TextIO

from .. import outputs
from ..errors import UsageError


@dataclasses.dataclass
class Console:
    """Where the commands talk: the report on ``out`` (stdout), notes and progress on ``err``."""

    out: TextIO = dataclasses.field(default_factory=lambda: sys.stdout)
    err: TextIO = dataclasses.field(default_factory=lambda: sys.stderr)

    def say(self, text: str = "") -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def note(self, text: str) -> None:
        self.err.write(text + "\n")
        self.err.flush()


def prepare_out(out_dir: Path, console: Console, log_file: Path | None = None,
                log_file_name: str = "--log-file") -> None:
    """Make the output folder now (fail before the experiment, not after), clear old outputs.

    A bus log (``log_file``, named ``log_file_name`` in the message) that would be one of the
    output files is refused (UsageError).
    """
    if log_file is not None:
        log = Path(log_file).resolve()
        if log.parent == Path(out_dir).resolve() and log.name in outputs.OUTPUT_NAMES:
            raise UsageError(f"{log_file_name} {log_file} is one of the outputs written in {out_dir}: "
                             "give another name or folder")
    removed = outputs.prepare_out_dir(out_dir)
    if removed:
        console.note(f"replacing the outputs of an earlier run in {out_dir}")


def default_out_dir(command: str) -> Path:
    """``commission-<command>-<UTC timestamp>`` in the working folder."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return Path(f"commission-{command}-{stamp}")
