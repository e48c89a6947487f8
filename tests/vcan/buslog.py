"""A candump log checked with cantools' own decoder (``python -m cantools decode``)."""

from __future__ import annotations

import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

#: Frames of each CAN id that go to cantools' decoder: the log holds tens of thousands, which
#: cantools' command line took minutes to print under emulation.
DECODED_PER_ID = 50
#: The least SYNCs (0x80) in the log of an experiment (thousands of cycles).
MIN_SYNCS = 1000


def check_bus_log(log: Path, dbc: Path, cyclic_ids: tuple[int, ...]) -> None:
    """The candump ``log`` holds an experiment (at least :data:`MIN_SYNCS` SYNCs) and each frame
    id of ``cyclic_ids`` at least :data:`DECODED_PER_ID` times, and ``python -m cantools decode``
    decodes them with ``dbc``: the first :data:`DECODED_PER_ID` frames of each id in the log go
    through it, and each of those of the cyclic ids is printed decoded by its message's name."""
    import cantools

    per_id: defaultdict[int, int] = defaultdict(int)
    sample = []
    for line in log.read_text().splitlines():
        # candump -l: "(1700000000.123456) vcan0 181#0011223344556677"
        can_id = int(line.split()[2].split("#")[0], 16)
        per_id[can_id] += 1
        if per_id[can_id] <= DECODED_PER_ID:
            sample.append(line)
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(dbc)], input="\n".join(sample) + "\n",
                             capture_output=True, text=True, timeout=300, check=False)
    assert decoded.returncode == 0, decoded.stderr
    db = cantools.database.load_file(str(dbc), strict=True)
    messages = [m for m in db.messages if m.frame_id in cyclic_ids]
    assert sorted(m.frame_id for m in messages) == sorted(cyclic_ids), "the DBC lacks a cyclic frame"
    counts = {hex(k): n for k, n in per_id.items()}
    assert per_id[0x80] >= MIN_SYNCS, counts
    assert all(per_id[m.frame_id] >= DECODED_PER_ID for m in messages), counts
    # cantools prints each decoded frame as "NAME(" at the start of a line
    for m in messages:
        printed = len(re.findall(rf"^{re.escape(m.name)}\($", decoded.stdout, re.MULTILINE))
        assert printed == DECODED_PER_ID, (m.name, printed)
