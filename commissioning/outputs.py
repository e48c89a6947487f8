"""What ``commission --out DIR`` writes (the reader of recorded traces is ``trace_io``).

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

#: Tuning objects of the drive (docs/drive-interface.md): (index, sub, name, unit).
TUNING_OBJECTS: tuple[tuple[int, int, str, str], ...] = (
    (0x2100, 1, "velocity loop Kp", "Nm/(rad/s)"),
    (0x2100, 2, "velocity loop Ti", "s"),
) + tuple(
    (0x2101 + n, sub + 1, f"biquad {n + 1} {coef}", "-")
    for n in range(4) for sub, coef in enumerate(("b0", "b1", "b2", "a1", "a2"))
) + tuple(
    (0x2105 + n, sub + 1, f"set-point biquad {n + 1} {coef}", "-")
    for n in range(2) for sub, coef in enumerate(("b0", "b1", "b2", "a1", "a2"))
)
PASS_THROUGH = (1.0, 0.0, 0.0, 0.0, 0.0)
MAX_BIQUADS = 4
MAX_SETPOINT_BIQUADS = 2


class OutputError(CommissioningError, OSError):
    """An output file could not be written."""

    exit_code = 11


# --- tuned parameters ---------------------------------------------------------------------

def tuned_parameters(result: Mapping[str, Any]) -> list[tuple[int, int, str, float, str]]:
    """The drive parameters of a result: ``(index, sub, name, value, unit)``, all 32 of them.

    Biquads the result does not use are pass-through (1, 0, 0, 0, 0); so is the set-point
    filter of a result without one.
    """
    pi = result["pi"]
    quads = biquad_tuples(result)
    if len(quads) > MAX_BIQUADS:
        raise CommissioningError(f"the result has {len(quads)} biquads; the drive has {MAX_BIQUADS}")
    quads += [PASS_THROUGH] * (MAX_BIQUADS - len(quads))
    sp = setpoint_tuples(result)
    if len(sp) > MAX_SETPOINT_BIQUADS:
        raise CommissioningError(f"the result has {len(sp)} set-point biquads; the drive has "
                                 f"{MAX_SETPOINT_BIQUADS}")
    sp += [PASS_THROUGH] * (MAX_SETPOINT_BIQUADS - len(sp))
    values = [float(pi["kp"]), float(pi["ti"])] + [c for q in quads + sp for c in q]
    return [(i, s, n, v, u) for (i, s, n, u), v in zip(TUNING_OBJECTS, values)]


def biquad_tuples(result: Mapping[str, Any]) -> list[tuple[float, float, float, float, float]]:
    """The result's discrete biquads as ``(b0, b1, b2, a1, a2)`` tuples (for ``write_tuning``)."""
    return [tuple(float(b[k]) for k in ("b0", "b1", "b2", "a1", "a2")) for b in result.get("biquads") or []]


def setpoint_tuples(result: Mapping[str, Any]) -> list[tuple[float, float, float, float, float]]:
    """The result's speed set-point biquads as ``(b0, b1, b2, a1, a2)`` (none with eq. 13)."""
    sp = result.get("setpoint_filter") or {}
    return [tuple(float(b[k]) for k in ("b0", "b1", "b2", "a1", "a2")) for b in sp.get("biquads") or []]


def write_parameter_list(path: Path, result: Mapping[str, Any]) -> None:
    """``index:sub name value unit``, one parameter a line, plus the cycle time 0x1006."""
    lines = ["# tuned velocity loop; index:sub name value unit"]
    for index, sub, name, value, unit in tuned_parameters(result):
        lines.append(f"0x{index:04X}:{sub:02d} {name.replace(' ', '_')} {value:.17g} {unit}")
    ts_us = round(float(result["sample_time_s"]) * 1e6)
    lines.append(f"0x1006:00 communication_cycle_period {ts_us} us")
    path.write_text("\n".join(lines) + "\n")


def write_dcf_from_eds(path: Path, result: Mapping[str, Any], node_id: int = 1,
                       eds_path: str | Path | None = None) -> None:
    """The drive's EDS with the tuned values as ParameterValue, exported as a DCF (no drive needed)."""
    import canopen
    from canopen.objectdictionary import export_od

    if eds_path is None:  # the object dictionary of the result's drive profile (default: sim's)
        from .profiles import load_profile

        eds_path = load_profile((result.get("drive") or {}).get("profile") or "sim").eds
        if eds_path is None:
            raise CommissioningError("the result's drive profile ships no object dictionary for the DCF")
    od = canopen.import_od(str(eds_path), node_id)
    for index, sub, _name, value, _unit in tuned_parameters(result):
        var = od[index][sub]
        var.value_raw = None
        var.value = value
    cycle = od[0x1006]
    cycle.value_raw = None
    cycle.value = int(round(float(result["sample_time_s"]) * 1e6))
    export_od(od, str(path), doc_type="dcf")


def _profile_has_tuning_objects(result: Mapping[str, Any]) -> bool:
    """Whether the EDS-based DCF applies: the result's drive profile holds the tuning objects
    this module fills in (:data:`TUNING_OBJECTS`, the sim profile's); False for ``cia402`` (no
    tuning objects) and for vendor profiles (their objects are in the drive's own units)."""
    from .profiles import load_profile

    name = (result.get("drive") or {}).get("profile") or "sim"
    try:
        objects = load_profile(name).tuning_objects()
    except CommissioningError:  # a profile file no longer where it was
        return False
    return {(o.index, o.subindex) for o in objects} >= {(i, sub) for i, sub, _n, _u in TUNING_OBJECTS}


# --- result, trace, FRF --------------------------------------------------------------------

def write_result_json(path: Path, result: Mapping[str, Any]) -> None:
    path.write_text(json.dumps(jsonable(result), indent=2, allow_nan=False) + "\n")


def write_trace_csv(path: Path, trace: Trace) -> None:
    """``time_s, torque_nm, velocity_rad_s, position_rad, phase``, one sample a row.

    Numbers are written in their shortest exact form (``repr``), so ``commission analyze`` on the
    file sees the very values the run analysed and reproduces its result.
    """
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(Trace.COLUMNS)
        for row in zip(trace.time_s, trace.torque_nm, trace.velocity_rad_s, trace.position_rad,
                       trace.phase):
            w.writerow([repr(float(row[0])), repr(float(row[1])), repr(float(row[2])),
                        repr(float(row[3])), row[4]])


def model_response(result: Mapping[str, Any], omega: np.ndarray) -> np.ndarray:
    """The identified first-order model k/(tp s + 1) at ``omega`` rad/s."""
    k, tp = float(result["model"]["k"]), float(result["model"]["tp"])
    return k / (1j * omega * tp + 1)


def rational_response(result: Mapping[str, Any], omega: np.ndarray) -> np.ndarray | None:
    """The fitted model with its resonances (``model.rational_fit``) at ``omega``, or None."""
    from .method.model import Mode, RationalFit

    f = (result.get("model") or {}).get("rational_fit")
    if not f:
        return None
    modes = tuple(Mode(**m) for m in f["modes"])
    return RationalFit(f["k"], f["tp"], f["tp_pole"], f["te"], modes, f["rms_error"],
                       f["band_top_rad_s"]).response(omega)


def filters_response(result: Mapping[str, Any], omega: np.ndarray) -> np.ndarray:
    """The result's biquads in series at ``omega`` rad/s (:func:`resonance.cascade_response`)."""
    from .method.resonance import Biquad, cascade_response

    quads = [Biquad.from_dict(b) for b in result.get("biquads") or []]
    return cascade_response(quads, omega, float(result["sample_time_s"]))


def write_frf_csv(path: Path, result: Mapping[str, Any]) -> None:
    """The measured FRF (Hv, H1, H2, coherence), |Hv| in dB and its phase, the fit and the filters."""
    frf = result["frf"]
    omega = np.asarray(frf["omega_rad_s"], float)
    hv = np.asarray(frf["hv_re"], float) + 1j * np.asarray(frf["hv_im"], float)
    fit = model_response(result, omega)
    filt = filters_response(result, omega)
    cols = ["omega_rad_s", "hv_re", "hv_im", "h1_re", "h1_im", "h2_re", "h2_im", "coherence"]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols + ["hv_mag_db", "hv_phase_deg", "fit_mag_db", "fit_phase_deg",
                           "filters_mag_db", "filters_phase_deg"])
        arrays = [np.asarray(frf.get(c, [math.nan] * omega.size), float) for c in cols]
        extra = [_db(hv), np.degrees(np.unwrap(np.angle(hv))), _db(fit), np.degrees(np.angle(fit)),
                 _db(filt), np.degrees(np.angle(filt))]
        for row in zip(*arrays, *extra):
            w.writerow([f"{v:.9g}" for v in row])


def _db(h: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20 * np.log10(np.abs(h))


def write_verification_csv(path: Path, step: Mapping[str, Sequence[float]]) -> None:
    keys = [k for k in ("time_s", "setpoint_rad_s", "velocity_rad_s", "torque_nm", "position_rad") if k in step]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for row in zip(*(step[k] for k in keys)):
            w.writerow([f"{float(v):.9g}" for v in row])


# --- plots ----------------------------------------------------------------------------------

def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_bode(path: Path, result: Mapping[str, Any]) -> None:
    """Measured Hv (and H1/H2 range), the first-order fit, the biquads, the compensated FRF."""
    plt = _pyplot()
    frf = result["frf"]
    omega = np.asarray(frf["omega_rad_s"], float)
    hv = np.asarray(frf["hv_re"], float) + 1j * np.asarray(frf["hv_im"], float)
    fit = model_response(result, omega)
    filt = filters_response(result, omega)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 6.5))
    ax_m.semilogx(omega, _db(hv), color="C0", label="measured Hv")
    if result.get("biquads"):
        ax_m.semilogx(omega, _db(hv * filt), color="C1", label="measured x filters", alpha=0.8)
        ax_m.semilogx(omega, _db(filt), "--", color="C2", label="filters (biquads)")
    ax_m.semilogx(omega, _db(fit), "k:", label=f"fit k/(tp s+1), k={result['model']['k']:.4g}, "
                                                  f"tp={result['model']['tp']:.4g} s")
    full = rational_response(result, omega)
    if full is not None:
        ax_m.semilogx(omega, _db(full), "--", color="C3", lw=1.0, label="fit with the resonances")
    for r in result.get("resonances") or []:
        ax_m.axvline(r["omega_a"], color="tab:green", lw=0.8, ls="-.")
        ax_m.axvline(r["omega_r"], color="tab:red", lw=0.8, ls="-.")
    ax_m.set_ylabel("|velocity / torque| (dB rad/s/Nm)")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8)
    ax_p.semilogx(omega, np.degrees(np.unwrap(np.angle(hv))), color="C0", label="measured Hv")
    if result.get("biquads"):
        ax_p.semilogx(omega, np.degrees(np.unwrap(np.angle(hv * filt))), color="C1", alpha=0.8,
                      label="measured x filters")
        ax_p.semilogx(omega, np.degrees(np.angle(filt)), "--", color="C2", label="filters")
    ax_p.semilogx(omega, np.degrees(np.angle(fit)), "k:", label="fit")
    if full is not None:
        ax_p.semilogx(omega, np.degrees(np.unwrap(np.angle(full))), "--", color="C3", lw=1.0,
                      label="fit with the resonances")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("angular frequency (rad/s)")
    ax_p.grid(True, which="both", alpha=0.3)
    fig.suptitle("Frequency response of the axis (torque to velocity)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_traces(path: Path, trace: Trace, limits: Mapping[str, Any] | None) -> None:
    """Torque, velocity and position of the experiment, with the operator's limits drawn."""
    plt = _pyplot()
    a = trace.arrays()
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    pairs = (("torque_nm", "torque (Nm)", "torque_nm"),
             ("velocity_rad_s", "velocity (rad/s)", "speed_rad_s"),
             ("position_rad", "position (rad)", "position_rad"))
    start = a["position_rad"][0] if len(trace) else 0.0
    for ax, (key, label, lim_key) in zip(axes, pairs):
        ax.plot(a["time_s"], a[key], lw=0.8)
        lim = (limits or {}).get(lim_key)
        if lim is not None:
            offset = start if key == "position_rad" else 0.0
            for sign in (1, -1):
                ax.axhline(offset + sign * float(lim), color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    # phase boundaries
    for k in range(1, len(trace)):
        if trace.phase[k] != trace.phase[k - 1]:
            for ax in axes:
                ax.axvline(trace.time_s[k], color="0.6", lw=0.6)
            axes[0].annotate(trace.phase[k], (trace.time_s[k], 1.0), xycoords=("data", "axes fraction"),
                             fontsize=7, rotation=90, va="top")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Experiment (red dashed: the limits)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_verification(path: Path, step: Mapping[str, Sequence[float]], prediction: Mapping[str, Any],
                      onset_s: float, verdict: str) -> None:
    """The verification step: measured velocity and torque against the prediction."""
    plt = _pyplot()
    fig, (ax_v, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    t = np.asarray(step["time_s"], float) - onset_s
    tp = np.concatenate([[0.0], np.asarray(prediction["time_s"], float)])  # time from the step
    ax_v.plot(t, step["setpoint_rad_s"], color="0.5", lw=0.8, label="set-point")
    ax_v.plot(t, step["velocity_rad_s"], label="measured")
    ax_v.plot(tp, np.concatenate([[0.0], prediction["velocity_rad_s"]]), "--", label="predicted")
    ax_v.set_ylabel("velocity (rad/s)")
    ax_v.legend(fontsize=8)
    ax_v.grid(True, alpha=0.3)
    ax_t.plot(t, step["torque_nm"], label="measured")
    ax_t.plot(tp[1:], prediction["torque_nm"], "--", label="predicted")
    ax_t.set_ylabel("torque (Nm)")
    ax_t.set_xlabel("time from the step (s)")
    ax_t.grid(True, alpha=0.3)
    fig.suptitle(f"Verification step: {verdict}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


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


def write_outputs(out_dir: str | Path, *, trace: Trace | None = None,
                  result: Mapping[str, Any] | None = None,
                  step: Mapping[str, Sequence[float]] | None = None, step_onset_s: float = 0.0,
                  drive: Any = None, node_id: int = 1, plots: bool = True,
                  limits: Mapping[str, Any] | None = None) -> list[Path]:
    """Write what there is into ``out_dir``; return the paths written.

    Parameters
    ----------
    trace : Trace, optional
        The experiment as recorded (a partial one after a failure).
    result : mapping, optional
        ``Result.to_dict()`` with ``verification`` filled in when the check ran.
    step : mapping, optional
        The verification step as measured (``time_s``, ``setpoint_rad_s``, ``velocity_rad_s``,
        ``torque_nm``).
    drive : commissioning.bus.DriveSession, optional
        When given (the parameters were written), the DCF is the drive's own export; else the
        EDS with the tuned values filled in.
    limits : mapping, optional
        Limits to draw on the trace plot when there is no result (keys of ``result["limits"]``).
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
        if result.get("frf"):
            _do(FRF_CSV, write_frf_csv, result)
        if result.get("pi") and not result.get("refusal"):  # a refused result has no parameters
            _do(PARAMETERS_TXT, write_parameter_list, result)
            if drive is not None:
                _do(PARAMETERS_DCF, lambda p: drive.export_dcf(p))
            elif _profile_has_tuning_objects(result):
                _do(PARAMETERS_DCF, write_dcf_from_eds, result, node_id)
    if step is not None:
        _do(VERIFICATION_CSV, write_verification_csv, step)
    if plots:
        lim = (result or {}).get("limits") or limits
        if trace is not None and len(trace):
            _do(TRACES_PNG, plot_traces, trace, lim)
        if result is not None and result.get("frf") and result.get("model"):
            _do(BODE_PNG, plot_bode, result)
        if step is not None and result is not None and result.get("prediction"):
            v = result.get("verification") or {}
            verdict = ("passed" if v.get("passed") else "failed") + (f": {v['reason']}" if v.get("reason") else "")
            _do(VERIFICATION_PNG, plot_verification, step, result["prediction"], step_onset_s, verdict)
    return written
