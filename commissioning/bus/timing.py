"""The cycle timing of a run: SYNC dates, late commands, lost TPDOs, overruns.

:class:`CycleTiming` is fed by :class:`~.cyclic.CyclicExchange` once per cycle (when the RPDOs
and the SYNC went out, whether the cycle's TPDOs came). :meth:`CycleTiming.summary`
is the ``timing`` section of result.json and the terminal's timing line.

A cycle is flagged (the trace's ``cycle`` column, :data:`commissioning.axis.CYCLE_LATE` /
:data:`~commissioning.axis.CYCLE_LOST`):

late
    the cycle's RPDOs went out after the date of the SYNC they belonged to (the drive held the
    previous torque another cycle: the trace records that one), or the SYNC went out more than
    half a cycle after its date (the drive on its own clock ticked once more with the old
    torque, unrecorded);
lost
    the cycle's TPDOs did not come before the next SYNC date: its measurement is a hole (the
    values are the previous cycle's).
"""

from __future__ import annotations

import numpy as np

#: A SYNC this much of a cycle after its date is late (the drive ticked without it).
LATE_SYNC_FRACTION = 0.5


class CycleTiming:
    """Per-cycle dates and counters of one session (see the module docstring)."""

    def __init__(self) -> None:
        self.sync_dates_s: list[float] = []
        self.late_syncs = 0
        self.late_rpdos = 0
        self.lost_tpdos = 0
        self.overruns = 0

    def summary(self, pacing: str, sample_time_s: float | None) -> dict:
        """The ``timing`` section: SYNC period p50/p99/max (ms), counts of the late and lost cycles."""
        d = np.diff(np.asarray(self.sync_dates_s, float)) * 1e3
        period = ({"p50": float(np.percentile(d, 50)), "p99": float(np.percentile(d, 99)),
                   "max": float(d.max())} if d.size else {"p50": None, "p99": None, "max": None})
        return {"pacing": pacing, "sample_time_ms": sample_time_s * 1e3 if sample_time_s else None,
                "cycles": len(self.sync_dates_s), "sync_period_ms": period,
                "late_syncs": self.late_syncs, "late_rpdos": self.late_rpdos,
                "lost_tpdos": self.lost_tpdos, "overruns": self.overruns}


def describe(timing: dict) -> str:
    """One line for the terminal."""
    p = timing.get("sync_period_ms") or {}
    if p.get("p50") is None:
        per = "no SYNC period"
    else:
        per = f"SYNC period p50 {p['p50']:.3f} ms, p99 {p['p99']:.3f} ms, max {p['max']:.3f} ms"
    return (f"{timing.get('pacing')}: {per}; {timing.get('late_rpdos', 0)} late RPDO, "
            f"{timing.get('late_syncs', 0)} late SYNC, {timing.get('lost_tpdos', 0)} lost TPDO, "
            f"{timing.get('overruns', 0)} overruns")
