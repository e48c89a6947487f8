"""Reading a recorded experiment for ``commission analyze``: an output folder or a trace CSV.

The CSV is the one ``outputs.write_trace_csv`` writes (``time_s, torque_nm, velocity_rad_s,
position_rad, phase``); other columns are ignored. Every defect of the file is a
:class:`~commissioning.errors.UsageError` naming the file, the line and what is wrong.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .axis import Trace
from .errors import UsageError
from .outputs import RESULT_JSON, TRACE_CSV


def read_trace(path: str | Path) -> tuple[Trace, dict[str, Any] | None]:
    """Read a recorded experiment for ``commission analyze``.

    Parameters
    ----------
    path : str or Path
        An output folder (its trace.csv, and result.json when there is one) or a CSV file with
        the columns ``time_s, torque_nm, velocity_rad_s, position_rad`` and optionally ``phase``
        (other columns are ignored).

    Returns
    -------
    (Trace, dict or None)
        The trace and the folder's earlier result (``None`` for a bare CSV).

    Raises
    ------
    UsageError
        One line naming the file and what is wrong: missing, no header, a missing column, a
        non-numeric or non-finite value (with its line number), fewer than two samples.
    """
    p = Path(path)
    earlier = None
    if p.is_dir():
        csv_path = p / TRACE_CSV
        if not csv_path.is_file():
            raise UsageError(f"{p} is a folder without {TRACE_CSV}")
        rj = p / RESULT_JSON
        if rj.is_file():
            try:
                earlier = json.loads(rj.read_text())
            except ValueError as exc:
                raise UsageError(f"{rj} is not valid JSON: {exc}") from exc
            if not isinstance(earlier, dict):
                raise UsageError(f"{rj} does not hold a result object")
    elif p.is_file():
        csv_path = p
    else:
        raise UsageError(f"no trace file or output folder at {p}")
    trace = Trace()
    numeric = Trace.COLUMNS[:-1]
    try:
        with open(csv_path, newline="") as fh:
            reader = csv.reader(fh)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise UsageError(f"{csv_path} is empty") from None
            missing = [c for c in numeric if c not in header]
            if missing:
                raise UsageError(f"{csv_path} lacks the column{'s' if len(missing) > 1 else ''} "
                                 f"{', '.join(missing)} (needs {', '.join(Trace.COLUMNS)})")
            idx = [header.index(c) for c in numeric]
            iphase = header.index("phase") if "phase" in header else None
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) < len(header):
                    raise UsageError(f"{csv_path} line {lineno}: {len(row)} fields, the header has "
                                     f"{len(header)}")
                values = []
                for col, i in zip(numeric, idx):
                    try:
                        v = float(row[i])
                    except ValueError:
                        raise UsageError(f"{csv_path} line {lineno}: {col} is not a number: "
                                         f"{row[i]!r}") from None
                    if not math.isfinite(v):
                        raise UsageError(f"{csv_path} line {lineno}: {col} is not finite: {row[i]!r}")
                    values.append(v)
                trace.time_s.append(values[0])
                trace.torque_nm.append(values[1])
                trace.velocity_rad_s.append(values[2])
                trace.position_rad.append(values[3])
                trace.phase.append(row[iphase].strip() if iphase is not None else "")
    except OSError as exc:
        raise UsageError(f"cannot read {csv_path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise UsageError(f"{csv_path} is not a text CSV file") from exc
    if len(trace) < 2:
        raise UsageError(f"{csv_path} holds {len(trace)} sample{'s' if len(trace) != 1 else ''}: "
                         "too few to analyse")
    dt = np.diff(np.asarray(trace.time_s))
    if np.any(dt <= 0):
        k = int(np.flatnonzero(dt <= 0)[0])
        raise UsageError(f"{csv_path} line {k + 3}: time_s does not increase")
    return trace, earlier


def sample_time_of(trace: Trace) -> float:
    """The sample time of a trace from its time column (the median step, rounded to 1 us), s."""
    dt = float(np.median(np.diff(np.asarray(trace.time_s))))
    return round(dt * 1e6) / 1e6 if dt >= 1e-6 else dt
