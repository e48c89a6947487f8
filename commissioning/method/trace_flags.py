"""The cycles a trace flags (late, lost; ``Trace.cycle``): how many the identification takes, and
the trace the analysis uses with them accounted for.
"""

from __future__ import annotations

import numpy as np

from ..axis import CYCLE_LATE, CYCLE_LOST, Trace
from ..errors import IdentificationError

#: Largest share of the cycles whose measurement was lost (a hole, filled by interpolation)
#: the identification takes; more and it refuses.
MAX_LOST_SHARE = 0.002
#: Largest share of the late cycles (the drive held the previous torque, which the trace
#: records, or ticked once more unrecorded) the identification takes; more and it refuses.
#: It was 1 %: realtime at 1 ms against the drive on its own clock, elastic preset, took 21 and 24
#: late cycles of about 3500 (0.6-0.7 %) and gave k +0.63 % and +0.72 % with no refusal (the
#: target is 0.3 %); 3-15 late (up to 0.46 %) had given k within 0.1 %.
MAX_LATE_SHARE = 0.003


def flagged_cycles(trace: Trace, warnings: list[str]) -> Trace:
    """The trace the analysis uses, its flagged cycles accounted for (``Trace.cycle``).

    A late cycle holds the torque the drive applied (the previous one after a late RPDO) but may
    hide a cycle the drive ran unrecorded (a late SYNC); a lost cycle's velocity and position are a
    hole, here filled linearly between its neighbours. Both are counted in ``warnings``; more
    than :data:`MAX_LATE_SHARE` / :data:`MAX_LOST_SHARE` of the cycles and the data do not give
    a trustworthy model (IdentificationError, naming the counts). A trace without flags is
    returned as it is.
    """
    flags = trace.cycle_flags()
    late = [k for k, f in enumerate(flags) if f == CYCLE_LATE]
    lost = [k for k, f in enumerate(flags) if f == CYCLE_LOST]
    if not late and not lost:
        return trace
    n = len(flags)
    what = (f"{len(late)} late cycle{'s' if len(late) != 1 else ''} (a SYNC late or answered unseen, "
            f"or an RPDO after its SYNC) and {len(lost)} lost measurement{'s' if len(lost) != 1 else ''} "
            f"in {n} cycles")
    if len(late) > MAX_LATE_SHARE * n or len(lost) > MAX_LOST_SHARE * n:
        raise IdentificationError(
            f"the bus timing spoiled the record: {what} (at most {MAX_LATE_SHARE:.1%} late and "
            f"{MAX_LOST_SHARE:.1%} lost are taken): a slower cycle or a less loaded master")
    out = Trace(**{c: list(getattr(trace, c)) for c in Trace.COLUMNS + Trace.OPTIONAL_COLUMNS})
    if lost:
        good = np.array([f != CYCLE_LOST for f in flags])
        t = np.asarray(trace.time_s, float)
        for name in ("velocity_rad_s", "position_rad"):
            y = np.asarray(getattr(trace, name), float)
            y[~good] = np.interp(t[~good], t[good], y[good])
            setattr(out, name, y.tolist())
    warnings.append(f"{what}: the late ones used as the drive applied them, the lost ones interpolated")
    return out
