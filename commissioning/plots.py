"""The figures of an output folder: the Bode diagram (bode.png), the experiment (traces.png),
the verification step (verification.png). Matplotlib's Agg back end: no display needed.

Each figure is made in two steps: its data (``*_data``: plain numpy arrays and strings, computed
from the result in the tool's process) and its drawing (``draw``: matplotlib only). The drawing
runs in a :class:`PlotWorker`, a separate process (``python -m commissioning.plots``) that
imports matplotlib while the experiment runs and draws while the tool goes on (the
verification step, the other files), so neither matplotlib's import nor the drawing is on the
run's critical path; :meth:`PlotWorker.finish` waits for every figure before the run returns.
The worker runs at a lower priority (:data:`WORKER_NICENESS`): on a machine with few cores, or
a loaded one, its import and drawing take the CPU the run's cycles and analysis do not want.
When the worker cannot start or dies, the figures are drawn in the tool's process instead.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .axis import Trace

#: How much nicer than the tool the plot worker runs (``os.nice``): it yields the cores to the
#: run, whose critical path it is not on.
WORKER_NICENESS = 10


def db(h: np.ndarray) -> np.ndarray:
    """|h| in dB (-inf at 0)."""
    with np.errstate(divide="ignore"):
        return 20 * np.log10(np.abs(h))


def filters_response(result: Any, omega: np.ndarray) -> np.ndarray:
    """The result's biquads in series at ``omega`` rad/s (:func:`resonance.cascade_response`)."""
    from .method.resonance import cascade_response

    return cascade_response(result.biquads, omega, float(result.sample_time_s))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


# --- the data of each figure (the tool's process) ------------------------------------------

def bode_data(result: Any) -> dict:
    """What :func:`draw_bode` draws: the measured Hv, the first-order fit, the biquads, the
    compensated FRF, the fit with the resonances, the resonances' frequencies."""
    omega = np.asarray(result.frf.omega_rad_s, float)
    rational = result.model.rational_fit
    return {"omega": omega, "hv": np.asarray(result.frf.hv, complex),
            "fit": np.asarray(result.model.first_order_response(omega), complex),
            "filters": np.asarray(filters_response(result, omega), complex) if result.biquads else None,
            "full": np.asarray(rational.response(omega), complex) if rational is not None else None,
            "k": float(result.model.k), "tp": float(result.model.tp),
            "resonances": [(float(r.omega_a), float(r.omega_r)) for r in result.resonances]}


def traces_data(trace: Trace, limits: Mapping[str, Any] | None) -> dict:
    """What :func:`draw_traces` draws: torque, velocity, position, the limits, the phases."""
    a = trace.arrays()
    marks = [(float(trace.time_s[k]), str(trace.phase[k])) for k in range(1, len(trace))
             if trace.phase[k] != trace.phase[k - 1]]
    lim = {k: (None if v is None else float(v)) for k, v in (limits or {}).items()
           if k in ("torque_nm", "speed_rad_s", "position_rad")}
    return {"columns": {k: np.asarray(a[k], float) for k in ("time_s", "torque_nm", "velocity_rad_s",
                                                            "position_rad")},
            "limits": lim, "phases": marks}


def verification_data(step: Mapping[str, Sequence[float]], prediction: Any, onset_s: float,
                      verdict: str) -> dict:
    """What :func:`draw_verification` draws: the measured step against the prediction."""
    return {"step": {k: np.asarray(step[k], float) for k in ("time_s", "setpoint_rad_s",
                                                             "velocity_rad_s", "torque_nm")},
            "prediction": {"time_s": np.asarray(prediction.time_s, float),
                           "velocity_rad_s": np.asarray(prediction.velocity_rad_s, float),
                           "torque_nm": np.asarray(prediction.torque_nm, float)},
            "onset_s": float(onset_s), "verdict": str(verdict)}


# --- the drawings (matplotlib only: the worker imports nothing of the method) --------------

def draw_bode(path: Path, d: Mapping[str, Any]) -> None:
    """Measured Hv, the first-order fit, the biquads, the compensated FRF (see :func:`bode_data`)."""
    plt = _pyplot()
    omega, hv, fit, filt, full = d["omega"], d["hv"], d["fit"], d["filters"], d["full"]
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 6.5))
    ax_m.semilogx(omega, db(hv), color="C0", label="measured Hv")
    if filt is not None:
        ax_m.semilogx(omega, db(hv * filt), color="C1", label="measured x filters", alpha=0.8)
        ax_m.semilogx(omega, db(filt), "--", color="C2", label="filters (biquads)")
    ax_m.semilogx(omega, db(fit), "k:", label=f"fit k/(tp s+1), k={d['k']:.4g}, tp={d['tp']:.4g} s")
    if full is not None:
        ax_m.semilogx(omega, db(full), "--", color="C3", lw=1.0, label="fit with the resonances")
    for omega_a, omega_r in d["resonances"]:
        ax_m.axvline(omega_a, color="tab:green", lw=0.8, ls="-.")
        ax_m.axvline(omega_r, color="tab:red", lw=0.8, ls="-.")
    ax_m.set_ylabel("|velocity / torque| (dB rad/s/Nm)")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8)
    ax_p.semilogx(omega, np.degrees(np.unwrap(np.angle(hv))), color="C0", label="measured Hv")
    if filt is not None:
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


def draw_traces(path: Path, d: Mapping[str, Any]) -> None:
    """Torque, velocity and position of the experiment, with the operator's limits drawn."""
    plt = _pyplot()
    a = d["columns"]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    pairs = (("torque_nm", "torque (Nm)", "torque_nm"),
             ("velocity_rad_s", "velocity (rad/s)", "speed_rad_s"),
             ("position_rad", "position (rad)", "position_rad"))
    start = a["position_rad"][0] if len(a["position_rad"]) else 0.0
    for ax, (key, label, lim_key) in zip(axes, pairs):
        ax.plot(a["time_s"], a[key], lw=0.8)
        lim = d["limits"].get(lim_key)
        if lim is not None:
            offset = start if key == "position_rad" else 0.0
            for sign in (1, -1):
                ax.axhline(offset + sign * lim, color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for t, phase in d["phases"]:  # phase boundaries
        for ax in axes:
            ax.axvline(t, color="0.6", lw=0.6)
        axes[0].annotate(phase, (t, 1.0), xycoords=("data", "axes fraction"), fontsize=7, rotation=90,
                         va="top")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Experiment (red dashed: the limits)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def draw_verification(path: Path, d: Mapping[str, Any]) -> None:
    """The verification step: measured velocity and torque against the prediction."""
    plt = _pyplot()
    step, pred = d["step"], d["prediction"]
    fig, (ax_v, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    t = step["time_s"] - d["onset_s"]
    tp = np.concatenate([[0.0], pred["time_s"]])  # time from the step
    ax_v.plot(t, step["setpoint_rad_s"], color="0.5", lw=0.8, label="set-point")
    ax_v.plot(t, step["velocity_rad_s"], label="measured")
    ax_v.plot(tp, np.concatenate([[0.0], pred["velocity_rad_s"]]), "--", label="predicted")
    ax_v.set_ylabel("velocity (rad/s)")
    ax_v.legend(fontsize=8)
    ax_v.grid(True, alpha=0.3)
    ax_t.plot(t, step["torque_nm"], label="measured")
    ax_t.plot(tp[1:], pred["torque_nm"], "--", label="predicted")
    ax_t.set_ylabel("torque (Nm)")
    ax_t.set_xlabel("time from the step (s)")
    ax_t.grid(True, alpha=0.3)
    fig.suptitle(f"Verification step: {d['verdict']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


DRAW = {"bode": draw_bode, "traces": draw_traces, "verification": draw_verification}


def draw(kind: str, path: str | Path, data: Mapping[str, Any]) -> None:
    """Draw figure ``kind`` (a key of :data:`DRAW`) of ``data`` into ``path``."""
    DRAW[kind](Path(path), data)


def plot_bode(path: Path, result: Any) -> None:
    draw_bode(path, bode_data(result))


def plot_traces(path: Path, trace: Trace, limits: Mapping[str, Any] | None) -> None:
    draw_traces(path, traces_data(trace, limits))


def plot_verification(path: Path, step: Mapping[str, Sequence[float]], prediction: Any,
                      onset_s: float, verdict: str) -> None:
    draw_verification(path, verification_data(step, prediction, onset_s, verdict))


# --- the worker process ---------------------------------------------------------------------

class PlotWorker:
    """Figures drawn in a separate process (see the module docstring).

    :meth:`submit` hands a figure over and returns at once; :meth:`finish` waits for all and
    returns the paths drawn. A figure the worker did not draw (it could not start, it died, the
    drawing failed there) is drawn again in this process, so its error, if any, is raised here.
    """

    def __init__(self) -> None:
        self._jobs: list[tuple[str, Path, dict]] = []
        #: After :meth:`finish`: the figures the worker process drew (the others were drawn here).
        self.drawn_by_worker: list[Path] = []
        try:
            self._proc: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-m", "commissioning.plots"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        except OSError:
            self._proc = None

    def submitted(self, path: Path) -> bool:
        return any(p == Path(path) for _, p, _ in self._jobs)

    def submit(self, kind: str, path: Path, data: dict) -> None:
        self._jobs.append((kind, Path(path), data))
        proc = self._proc
        if proc is None:
            return
        try:
            pickle.dump((kind, str(path), data), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.flush()
        except (OSError, ValueError):  # the worker is gone: drawn here at finish
            self._proc = None

    def finish(self) -> list[Path]:
        """Wait for every figure submitted; the paths drawn, in the order submitted."""
        jobs, self._jobs = self._jobs, []
        done: dict[str, str | None] = {}
        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                out, _ = proc.communicate(b"")
                done = pickle.loads(out) if out else {}
            except (OSError, ValueError, pickle.UnpicklingError, EOFError):
                done = {}
        drawn = []
        for kind, path, data in jobs:
            if done.get(str(path), "missing") is not None:
                draw(kind, path, data)  # the worker did not: here (an error is the caller's)
            else:
                self.drawn_by_worker.append(path)
            drawn.append(path)
        return drawn

    def close(self) -> None:
        """Stop the worker without waiting for its figures (a failed run draws its own)."""
        self._jobs = []
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.kill()
            proc.wait()


def _serve() -> None:
    """The worker: figures from stdin (pickled ``(kind, path, data)``) until it closes; then
    on stdout, pickled, ``{path: None or "ErrorType: message"}``."""
    try:
        os.nice(WORKER_NICENESS)
    except (AttributeError, OSError):  # no nice on this system: at the tool's priority
        pass
    _pyplot()  # matplotlib's import while the tool's process still runs its experiment
    results: dict[str, str | None] = {}
    stdin = sys.stdin.buffer
    while True:
        try:
            kind, path, data = pickle.load(stdin)
        except EOFError:
            break
        try:
            draw(kind, path, data)
            results[path] = None
        except Exception as exc:  # reported to the tool, which draws it again or reports it
            results[path] = f"{type(exc).__name__}: {exc}"
    sys.stdout.buffer.write(pickle.dumps(results))
    sys.stdout.buffer.flush()


if __name__ == "__main__":
    _serve()
