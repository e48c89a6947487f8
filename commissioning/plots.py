"""The figures of an output folder: the Bode diagram (bode.png), the experiment (traces.png),
the verification step (verification.png). Matplotlib's Agg back end: no display needed."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .axis import Trace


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


def plot_bode(path: Path, result: Any) -> None:
    """Measured Hv (and H1/H2 range), the first-order fit, the biquads, the compensated FRF."""
    plt = _pyplot()
    omega = np.asarray(result.frf.omega_rad_s, float)
    hv = result.frf.hv
    fit = result.model.first_order_response(omega)
    filt = filters_response(result, omega)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 6.5))
    ax_m.semilogx(omega, db(hv), color="C0", label="measured Hv")
    if result.biquads:
        ax_m.semilogx(omega, db(hv * filt), color="C1", label="measured x filters", alpha=0.8)
        ax_m.semilogx(omega, db(filt), "--", color="C2", label="filters (biquads)")
    ax_m.semilogx(omega, db(fit), "k:", label=f"fit k/(tp s+1), k={result.model.k:.4g}, "
                                                  f"tp={result.model.tp:.4g} s")
    rational = result.model.rational_fit
    full = rational.response(omega) if rational is not None else None
    if full is not None:
        ax_m.semilogx(omega, db(full), "--", color="C3", lw=1.0, label="fit with the resonances")
    for r in result.resonances:
        ax_m.axvline(r.omega_a, color="tab:green", lw=0.8, ls="-.")
        ax_m.axvline(r.omega_r, color="tab:red", lw=0.8, ls="-.")
    ax_m.set_ylabel("|velocity / torque| (dB rad/s/Nm)")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8)
    ax_p.semilogx(omega, np.degrees(np.unwrap(np.angle(hv))), color="C0", label="measured Hv")
    if result.biquads:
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


def plot_verification(path: Path, step: Mapping[str, Sequence[float]], prediction: Any,
                      onset_s: float, verdict: str) -> None:
    """The verification step: measured velocity and torque against the prediction."""
    plt = _pyplot()
    fig, (ax_v, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    t = np.asarray(step["time_s"], float) - onset_s
    tp = np.concatenate([[0.0], np.asarray(prediction.time_s, float)])  # time from the step
    ax_v.plot(t, step["setpoint_rad_s"], color="0.5", lw=0.8, label="set-point")
    ax_v.plot(t, step["velocity_rad_s"], label="measured")
    ax_v.plot(tp, np.concatenate([[0.0], prediction.velocity_rad_s]), "--", label="predicted")
    ax_v.set_ylabel("velocity (rad/s)")
    ax_v.legend(fontsize=8)
    ax_v.grid(True, alpha=0.3)
    ax_t.plot(t, step["torque_nm"], label="measured")
    ax_t.plot(tp[1:], prediction.torque_nm, "--", label="predicted")
    ax_t.set_ylabel("torque (Nm)")
    ax_t.set_xlabel("time from the step (s)")
    ax_t.grid(True, alpha=0.3)
    fig.suptitle(f"Verification step: {verdict}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
