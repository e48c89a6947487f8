"""Reading a recorded experiment for ``commission analyze``: an output folder or a trace CSV.

The CSV is the one ``outputs.write_trace_csv`` writes (``time_s, torque_nm, velocity_rad_s,
position_rad, phase`` and the optional ``cycle`` flag); other columns are ignored. Every defect of the file is a
:class:`~commissioning.errors.UsageError` naming the file, the line and what is wrong.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from .axis import CYCLE_LATE, CYCLE_LOST, CYCLE_OK, Trace
from .errors import UsageError
from .limit_merge import MAX_SAMPLE_TIME_S
from .outputs import RESULT_JSON, TRACE_CSV

#: Largest trace file read, bytes (an hour at 1 kHz is ~0.25 GB; the tool's own runs are ~0.5 MB).
MAX_TRACE_BYTES = 200_000_000

#: Largest CSV field, characters (a number or a phase label; csv's own limit is 128 k).
MAX_FIELD_CHARS = 1000

#: Largest relative deviation of a time step from the trace's median step: the analysis
#: assumes one sample per drive cycle (the tool's own traces deviate by ~1e-12).
MAX_STEP_DEVIATION = 0.01

#: A median time step longer than this is no velocity-loop cycle the tool runs at (the longest
#: ``--sample-time`` it accepts): a time column in ms (or us).
MAX_TRACE_STEP_S = MAX_SAMPLE_TIME_S


def read_trace(path: str | Path) -> tuple[Trace, dict[str, Any] | None]:
    """Read a recorded experiment for ``commission analyze``.

    Parameters
    ----------
    path : str or Path
        An output folder (its trace.csv, and result.json when there is one) or a CSV file with
        the columns ``time_s, torque_nm, velocity_rad_s, position_rad`` and optionally ``phase``
        (other columns are ignored). A UTF-8 byte-order mark is allowed.

    Returns
    -------
    (Trace, dict or None)
        The trace and the folder's earlier result (``None`` for a bare CSV), whose limits,
        sample time and options were checked (:func:`~commissioning.result_check.check_earlier_result`).

    Raises
    ------
    UsageError
        One line naming the file and what is wrong: missing, too large, no header, a missing
        column, a CSV syntax error, a non-numeric or non-finite value (with its line number),
        fewer than two samples, a time that does not increase, a time step off the trace's own
        (non-uniform sampling, with its line) or a median step too long for a drive cycle (a
        time column in ms).
    """
    from .json_fields import read_json_file
    from .result_check import check_earlier_result

    p = Path(path)
    earlier = None
    if p.is_dir():
        csv_path = p / TRACE_CSV
        if not csv_path.is_file():
            raise UsageError(f"{p} is a folder without {TRACE_CSV}")
        rj = p / RESULT_JSON
        if rj.is_file():
            earlier = read_json_file(rj)
            check_earlier_result(earlier, str(rj))
    elif p.is_file():
        csv_path = p
    else:
        raise UsageError(f"no trace file or output folder at {p}")
    trace = _read_csv(csv_path)
    check_time_column(trace, str(csv_path))
    return trace, earlier


def _read_csv(csv_path: Path) -> Trace:
    trace = Trace()
    numeric = Trace.COLUMNS[:-1]
    try:
        size = csv_path.stat().st_size
        if size > MAX_TRACE_BYTES:
            raise UsageError(f"{csv_path} is {size / 1e6:.0f} MB: too large for a trace "
                             f"(at most {MAX_TRACE_BYTES / 1e6:g} MB)")
        with open(csv_path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(_bounded_lines(fh, csv_path))
            last_line = 0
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
            icycle = header.index("cycle") if "cycle" in header else None
            last_line = reader.line_num
            for row in reader:
                lineno, last_line = last_line + 1, reader.line_num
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
                                         f"{_clip(row[i])!r}") from None
                    if not math.isfinite(v):
                        raise UsageError(f"{csv_path} line {lineno}: {col} is not finite: {row[i]!r}")
                    values.append(v)
                trace.time_s.append(values[0])
                trace.torque_nm.append(values[1])
                trace.velocity_rad_s.append(values[2])
                trace.position_rad.append(values[3])
                trace.phase.append(row[iphase].strip() if iphase is not None else "")
                flag = row[icycle].strip() if icycle is not None else CYCLE_OK
                if flag not in (CYCLE_OK, CYCLE_LATE, CYCLE_LOST):
                    raise UsageError(f"{csv_path} line {lineno}: cycle is {_clip(flag)!r}, not "
                                     f"'', {CYCLE_LATE!r} or {CYCLE_LOST!r}")
                trace.cycle.append(flag)
    except csv.Error as exc:
        raise UsageError(f"{csv_path} line {last_line + 1}: not valid CSV ({exc}; an unclosed quote?)"
                         ) from None
    except OSError as exc:
        raise UsageError(f"cannot read {csv_path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise UsageError(f"{csv_path} is not a text CSV file") from exc
    return trace


def _bounded_lines(fh, csv_path: Path):
    """The file's lines, refusing one longer than a row of a trace can be."""
    limit = 16 * MAX_FIELD_CHARS
    for n, line in enumerate(fh, start=1):
        if len(line) > limit:
            raise UsageError(f"{csv_path} line {n}: {len(line)} characters, more than a trace row "
                             f"can hold ({limit}; an unclosed quote?)")
        yield line


def _clip(text: str) -> str:
    return text if len(text) <= 40 else text[:37] + "..."


def check_time_column(trace: Trace, where: str) -> None:
    """The trace is sampled once per drive cycle: ``time_s`` increases by one steady step.

    Raises
    ------
    UsageError
        Fewer than two samples; a time that does not increase; a step more than
        :data:`MAX_STEP_DEVIATION` off the median (line and figures); a median step above
        :data:`MAX_TRACE_STEP_S` (a time column in ms). Line numbers count the header as 1
        and assume one sample a line.
    """
    if len(trace) < 2:
        raise UsageError(f"{where} holds {len(trace)} sample{'s' if len(trace) != 1 else ''}: "
                         "too few to analyse")
    dt = np.diff(np.asarray(trace.time_s))
    if np.any(dt <= 0):
        k = int(np.flatnonzero(dt <= 0)[0])
        raise UsageError(f"{where} line {k + 3}: time_s does not increase")
    step = float(np.median(dt))
    if step > MAX_TRACE_STEP_S:
        raise UsageError(f"{where}: time_s steps by {step:g} on the median, longer than a drive cycle "
                         f"can be ({MAX_TRACE_STEP_S:g} s): is the time column in ms? (it must be "
                         "in seconds)")
    if np.any(np.abs(dt - step) > MAX_STEP_DEVIATION * step):
        # where the step first changes (the median alone would point at either side of it)
        k = int(np.flatnonzero(np.abs(dt - dt[0]) > MAX_STEP_DEVIATION * step)[0])
        raise UsageError(f"{where} line {k + 3}: time_s steps by {dt[k]:.6g} s after {k} step"
                         f"{'s' if k != 1 else ''} of {dt[0]:.6g} s: the samples must be one drive "
                         "cycle apart (non-uniform sampling, or samples missing)")


def check_sample_time(trace: Trace, sample_time_s: float, where: str, source: str) -> None:
    """The trace's own step must be the sample time the analysis is told (``source`` says who).

    Raises
    ------
    UsageError
        The median step differs from ``sample_time_s`` by more than :data:`MAX_STEP_DEVIATION`.
    """
    step = float(np.median(np.diff(np.asarray(trace.time_s))))
    if abs(step - sample_time_s) > MAX_STEP_DEVIATION * sample_time_s:
        raise UsageError(f"{where}: time_s steps by {step:g} s, but {source} says the sample time is "
                         f"{sample_time_s:g} s (is the time column in other units?)")


def sample_time_of(trace: Trace) -> float:
    """The sample time of a trace from its time column (the median step, rounded to 1 us), s."""
    dt = float(np.median(np.diff(np.asarray(trace.time_s))))
    return round(dt * 1e6) / 1e6 if dt >= 1e-6 else dt
