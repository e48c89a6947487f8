"""A progress display on stderr for the phases of the procedure.

``Progress`` is the ``progress(phase, fraction)`` callback of ``run_procedure``. On a terminal it
redraws one line (``\\r``); elsewhere (a pipe, a log, a test) it prints one line per phase, so
logs stay short and readable.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

PHASE_NAMES = {
    "noise": "(i) velocity noise at standstill",
    "hold": "(i) holding the load (it moved at zero torque)",
    "probe": "(ii) a first short move, for the plan",
    "friction+": "(i) static friction, positive",
    "friction-": "(i) static friction, negative",
    "excitation1+": "(ii) torque steps, full torque, out",
    "excitation1-": "(ii) torque steps, full torque, back",
    "excitation2+": "(ii) torque steps, half torque, out",
    "excitation2-": "(ii) torque steps, half torque, back",
    "analysis": "(ii-iv) FRF, filters, model, PI",
}


def phase_label(phase: str) -> str:
    """A readable name for a phase of ``commissioning.method`` (the name itself if unknown)."""
    return PHASE_NAMES.get(phase, phase)


class Progress:
    """Callable ``(phase: str, fraction: float)``; fraction in 0..1 within the phase.

    Parameters
    ----------
    stream : text stream, default sys.stderr
    enabled : bool
        False makes every call a no-op (``--quiet`` style use by scripts).
    width : int
        Width of the bar on a terminal, characters.
    """

    def __init__(self, stream: TextIO | None = None, enabled: bool = True, width: int = 30):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.width = width
        self._phase: str | None = None
        self._t0 = time.monotonic()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._open_line = False

    def __call__(self, phase: str, fraction: float) -> None:
        if not self.enabled:
            return
        fraction = min(max(float(fraction), 0.0), 1.0)
        label = phase_label(phase)
        if self._tty:
            if phase != self._phase and self._open_line:
                self.stream.write("\n")
            filled = int(round(fraction * self.width))
            bar = "#" * filled + "-" * (self.width - filled)
            self.stream.write(f"\r  {label:<40} [{bar}] {fraction:4.0%}")
            self._open_line = True
            self.stream.flush()
        else:
            if phase != self._phase:
                self.stream.write(f"  {label} ...\n")
                self.stream.flush()
        self._phase = phase

    def done(self) -> None:
        """End the display (a newline on a terminal) and say how long it took."""
        if not self.enabled:
            return
        if self._tty and self._open_line:
            self.stream.write("\n")
            self._open_line = False
        self.stream.write(f"  phases done in {time.monotonic() - self._t0:.1f} s wall time\n")
        self.stream.flush()
