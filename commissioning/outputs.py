"""What ``commission --out DIR`` writes, from a :class:`~commissioning.method.Result`.

The parameter files come from ``parameters``, the figures from ``plots``, and the reader of
recorded traces is ``trace_io``.

Files of an output folder (README.md documents every field of result.json):

================  ==================================================================
result.json       every figure of the result (``Result.to_dict()`` + ``verification``)
trace.csv         the experiment: ``time_s, torque_nm, velocity_rad_s, position_rad, phase``
frf.csv           the measured frequency response (Hv, H1, H2, coherence) and the fit
parameters.dcf    the drive's object dictionary with the tuned values (canopen ``export_od``)
parameters.txt    the tuned parameters, one a line: ``index:sub name value unit``
bode.png          Bode diagram: measured FRF, the first-order fit, the filters
traces.png        the experiment's torque, speed and travel with the limits drawn
verification.png  the verification step, predicted against measured (when it ran)
================  ==================================================================

Everything is written as far as the data go: after a failure mid-experiment only trace.csv
(and whatever else can be made of the partial data) is on disk.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .axis import Trace
from .errors import CommissioningError
from .method.result import jsonable
from .parameters import profile_has_tuning_objects, write_dcf_from_eds, write_parameter_list
from .plots import PlotWorker, bode_data, db, draw, filters_response, traces_data, verification_data

RESULT_JSON = "result.json"
TRACE_CSV = "trace.csv"
FRF_CSV = "frf.csv"
VERIFICATION_CSV = "verification.csv"
PARAMETERS_DCF = "parameters.dcf"
PARAMETERS_TXT = "parameters.txt"
BODE_PNG = "bode.png"
TRACES_PNG = "traces.png"
VERIFICATION_PNG = "verification.png"
#: The process data the tool mapped (cantools DBC): ``python -m cantools decode`` a --log-file.
PROCESS_DATA_DBC = "process-data.dbc"

class OutputError(CommissioningError, OSError):
    """An output file could not be written."""

    exit_code = 11


# --- result, trace, FRF, verification ---------------------------------------------------

def write_result_json(path: Path, result: Any) -> None:
    """``result.to_dict()`` (a :class:`~commissioning.method.Result`), or a partial result's dict."""
    data = result if isinstance(result, Mapping) else result.to_dict()
    path.write_text(json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n")


def write_trace_csv(path: Path, trace: Trace) -> None:
    """``time_s, torque_nm, velocity_rad_s, position_rad, phase, cycle``, one sample a row
    (``cycle``: "" a cycle as planned, "late" or "lost", see :class:`~commissioning.axis.Trace`).

    Numbers are written in their shortest exact form (``repr``), so ``commission analyze`` on the
    file sees the very values the run analysed and reproduces its result.
    """
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(Trace.COLUMNS + Trace.OPTIONAL_COLUMNS)
        for row in zip(trace.time_s, trace.torque_nm, trace.velocity_rad_s, trace.position_rad,
                       trace.phase, trace.cycle_flags()):
            w.writerow([repr(float(row[0])), repr(float(row[1])), repr(float(row[2])),
                        repr(float(row[3])), row[4], row[5]])


def write_frf_csv(path: Path, result: Any) -> None:
    """The measured FRF (Hv, H1, H2, coherence), |Hv| in dB and its phase, the fit and the filters."""
    frf = result.frf
    omega = np.asarray(frf.omega_rad_s, float)
    hv = frf.hv
    fit = result.model.first_order_response(omega)
    filt = filters_response(result, omega)
    cols = ["omega_rad_s", "hv_re", "hv_im", "h1_re", "h1_im", "h2_re", "h2_im", "coherence"]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols + ["hv_mag_db", "hv_phase_deg", "fit_mag_db", "fit_phase_deg",
                           "filters_mag_db", "filters_phase_deg"])
        arrays = [np.asarray(frf.get(c) or [math.nan] * omega.size, float) for c in cols]
        extra = [db(hv), np.degrees(np.unwrap(np.angle(hv))), db(fit), np.degrees(np.angle(fit)),
                 db(filt), np.degrees(np.angle(filt))]
        for row in zip(*arrays, *extra):
            w.writerow([f"{v:.9g}" for v in row])


def write_verification_csv(path: Path, step: Mapping[str, Sequence[float]]) -> None:
    keys = [k for k in ("time_s", "setpoint_rad_s", "velocity_rad_s", "torque_nm", "position_rad") if k in step]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for row in zip(*(step[k] for k in keys)):
            w.writerow([f"{float(v):.9g}" for v in row])


# --- the whole folder ---------------------------------------------------------------------

OUTPUT_NAMES = (RESULT_JSON, TRACE_CSV, FRF_CSV, VERIFICATION_CSV, PARAMETERS_DCF, PARAMETERS_TXT,
                BODE_PNG, TRACES_PNG, VERIFICATION_PNG, PROCESS_DATA_DBC)


def prepare_out_dir(out_dir: str | Path) -> list[str]:
    """Create ``out_dir`` before anything runs, and clear the files of an earlier run from it.

    The folder then always describes the latest attempt only (a failed run must not leave an
    older result.json beside its partial trace). Only the names this module writes are removed.
    Returns the names removed.

    Raises
    ------
    OutputError
        The folder cannot be created or cleared (a file in the way, no permission).
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        removed = []
        for name in OUTPUT_NAMES:
            if (out / name).is_file():
                (out / name).unlink()
                removed.append(name)
    except OSError as exc:
        raise OutputError(f"cannot use the output folder {out}: {exc.strerror or exc}") from exc
    return removed


class _InProcess:
    """The figures drawn in this process, at :meth:`finish` (the :class:`PlotWorker` interface)."""

    def __init__(self) -> None:
        self._jobs: list[tuple[str, Path, dict]] = []

    def submitted(self, path: Path) -> bool:
        return any(p == path for _, p, _ in self._jobs)

    def submit(self, kind: str, path: Path, data: dict) -> None:
        self._jobs.append((kind, path, data))

    def finish(self) -> list[Path]:
        for kind, path, data in self._jobs:
            draw(kind, path, data)
        return [p for _, p, _ in self._jobs]


def submit_plots(plotter: Any, out_dir: str | Path, *, trace: Trace | None = None, result: Any = None,
                 limits: Mapping[str, Any] | None = None,
                 step: Mapping[str, Sequence[float]] | None = None, step_onset_s: float = 0.0) -> None:
    """Hand the figures there are data for to ``plotter`` (a :class:`PlotWorker`), each once:
    traces.png, bode.png, and verification.png when the step ran."""
    out = Path(out_dir)
    lim = result.limits.to_dict() if result is not None else limits
    if trace is not None and len(trace) and not plotter.submitted(out / TRACES_PNG):
        plotter.submit("traces", out / TRACES_PNG, traces_data(trace, lim))
    if (result is not None and result.frf.omega_rad_s and result.model.k is not None
            and not plotter.submitted(out / BODE_PNG)):
        plotter.submit("bode", out / BODE_PNG, bode_data(result))
    if (step is not None and result is not None and result.prediction is not None
            and not plotter.submitted(out / VERIFICATION_PNG)):
        v = result.verification
        verdict = ("passed" if v is not None and v.passed else "failed") + (f": {v.reason}" if v else "")
        plotter.submit("verification", out / VERIFICATION_PNG,
                       verification_data(step, result.prediction, step_onset_s, verdict))


def write_outputs(out_dir: str | Path, *, trace: Trace | None = None,
                  result: Any = None,
                  step: Mapping[str, Sequence[float]] | None = None, step_onset_s: float = 0.0,
                  drive: Any = None, node_id: int = 1, plots: bool = True,
                  limits: Mapping[str, Any] | None = None,
                  plotter: PlotWorker | None = None) -> list[Path]:
    """Write what there is into ``out_dir``; return the paths written.

    Parameters
    ----------
    trace : Trace, optional
        The experiment as recorded (a partial one after a failure).
    result : commissioning.method.Result, optional
        With ``verification`` filled in when the check ran.
    step : mapping, optional
        The verification step as measured (``time_s``, ``setpoint_rad_s``, ``velocity_rad_s``,
        ``torque_nm``).
    drive : commissioning.bus.DriveSession, optional
        When given (the parameters were written), the DCF is the drive's own export; else the
        EDS with the tuned values filled in.
    limits : mapping, optional
        Limits to draw on the trace plot when there is no result (keys of result.json's ``limits``).
    plotter : PlotWorker, optional
        Draws the figures in its own process (those :func:`submit_plots` handed it earlier are
        not drawn twice); waited for before this returns. None: drawn here.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the output folder {out}: {exc.strerror or exc}") from exc
    written: list[Path] = []

    def _do(name: str, fn, *args) -> None:
        path = out / name
        try:
            fn(path, *args)
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from exc
        written.append(path)

    if trace is not None:
        _do(TRACE_CSV, write_trace_csv, trace)
    if result is not None:
        _do(RESULT_JSON, write_result_json, result)
        if result.frf.omega_rad_s:
            _do(FRF_CSV, write_frf_csv, result)
        if result.pi.kp is not None and result.refusal is None:  # a refused result has no parameters
            _do(PARAMETERS_TXT, write_parameter_list, result)
            if drive is not None:
                _do(PARAMETERS_DCF, lambda p: drive.export_dcf(p))
            elif profile_has_tuning_objects(result):
                _do(PARAMETERS_DCF, write_dcf_from_eds, result, node_id)
    if step is not None:
        _do(VERIFICATION_CSV, write_verification_csv, step)
    if plots:
        worker = plotter if plotter is not None else _InProcess()
        submit_plots(worker, out, trace=trace, result=result, limits=limits, step=step,
                     step_onset_s=step_onset_s)
        try:
            written.extend(worker.finish())
        except OSError as exc:
            raise OutputError(f"cannot write a figure in {out}: {exc.strerror or exc}") from exc
    return written
