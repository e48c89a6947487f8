"""The closed-loop check: a measured velocity step against the predicted one (pure, no bus).

After the gains are written the drive runs a set-point step of ``--max-step`` in cyclic
synchronous velocity mode; :func:`verify_step` compares what it measured with the prediction of
``result.prediction`` (the designed loop on the identified model).

Figures, each measured from the step onset (the first sample whose set-point is at least half
the step):

- time constant: time until the velocity first reaches 63.2 % of the step, s;
- overshoot: ``(max velocity - step) / step`` (0 when the response never passes the step);
- peak torque: the largest |torque| after the onset, Nm;
- settling: the time from the onset until the velocity stays within ``SETTLING_BAND`` (2 %) of
  the step, s (NaN: not within the record).

Tolerances (module constants, so a test or a caller can see and change them):

- time constant within ``TIME_CONSTANT_RTOL`` (30 %) of the prediction, or within
  ``TIME_CONSTANT_ATOL_SAMPLES`` (3) sample times, whichever is larger (friction and the
  one-cycle delays of the bus shift a fast loop by a few samples);
- overshoot no more than ``OVERSHOOT_ATOL`` (0.10, i.e. 10 % of the step) above the prediction;
- peak torque no more than ``PEAK_TORQUE_RTOL`` (30 %) above the prediction plus
  ``PEAK_TORQUE_ATOL_NM`` (0.1 Nm, a Coulomb friction's worth), and never above the torque
  limit when one is given;
- settling within ``SETTLING_RTOL`` (30 %) of the prediction or ``SETTLING_ATOL_SAMPLES`` (5)
  sample times, whichever is larger (checked when both settle within their records);
- the response reaches 63.2 % of the step at all within the recorded window.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .method.response import (
    RISE_FRACTION,
    DisturbancePrediction,
    StepPrediction,
    rise_time_constant_s,
    step_metrics,
)

TIME_CONSTANT_RTOL = 0.30
TIME_CONSTANT_ATOL_SAMPLES = 3
OVERSHOOT_ATOL = 0.10
PEAK_TORQUE_RTOL = 0.30
PEAK_TORQUE_ATOL_NM = 0.1
SETTLING_BAND = 0.02
SETTLING_RTOL = 0.30
SETTLING_ATOL_SAMPLES = 5


@dataclass(frozen=True)
class StepFigures:
    """Figures of one step response (s, fraction of the step, Nm). ``time_constant_s`` is NaN
    when the response never reached 63.2 % of the step."""

    time_constant_s: float
    overshoot: float
    peak_torque_nm: float
    settling_s: float = math.nan


def settling_time_s(time_s: np.ndarray, normalised: np.ndarray) -> float:
    """Time (from ``time_s``'s origin) after which ``normalised`` (1.0 = the step) stays within
    :data:`SETTLING_BAND` of 1; NaN when its last sample is still outside."""
    outside = np.flatnonzero(np.abs(np.asarray(normalised, float) - 1.0) > SETTLING_BAND)
    if outside.size == 0:
        return 0.0
    if outside[-1] == normalised.size - 1:
        return math.nan
    return float(time_s[outside[-1] + 1])


@dataclass(frozen=True)
class Verification:
    """Outcome of the closed-loop check; ``to_dict()`` is ``result.json``'s ``verification``."""

    passed: bool
    reason: str
    step_rad_s: float
    measured: StepFigures
    predicted: StepFigures
    tolerances: dict[str, float]
    disturbance: DisturbanceVerification | None = None  # the load-torque step, when it ran

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for part in ("measured", "predicted"):
            d[part] = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                       for k, v in d[part].items()}
            if d[part]["settling_s"] is None:  # not settled in the record, or an older file's
                del d[part]["settling_s"]
        if self.disturbance is None:
            del d["disturbance"]
        else:
            d["disturbance"] = self.disturbance.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Verification:
        """Read ``to_dict``'s layout back (a figure written as null: NaN)."""
        def figures(x: Mapping[str, Any]) -> StepFigures:
            return StepFigures(*(math.nan if x.get(k) is None else float(x[k])
                                 for k in ("time_constant_s", "overshoot", "peak_torque_nm", "settling_s")))
        dist = d.get("disturbance")
        return cls(bool(d["passed"]), str(d["reason"]), float(d["step_rad_s"]), figures(d["measured"]),
                   figures(d["predicted"]), dict(d.get("tolerances") or {}),
                   DisturbanceVerification.from_dict(dist) if dist else None)


def step_figures(time_s: Sequence[float], velocity_rad_s: Sequence[float],
                 torque_nm: Sequence[float], step_rad_s: float,
                 onset_s: float = 0.0) -> StepFigures:
    """Time constant, overshoot, peak torque and settling time of a step response.

    Parameters
    ----------
    time_s, velocity_rad_s, torque_nm : array_like, shape (n,)
        The response, s, rad/s, Nm.
    step_rad_s : float
        Size of the set-point step, rad/s (sign included; the figures use its direction).
    onset_s : float
        Time of the step, s; samples before it are ignored.
    """
    t = np.asarray(time_s, float)
    v = np.asarray(velocity_rad_s, float)
    tau = np.asarray(torque_nm, float)
    if not (t.shape == v.shape == tau.shape) or t.ndim != 1:
        raise ValueError("time, velocity and torque must be 1-D arrays of one length")
    if step_rad_s == 0 or not math.isfinite(step_rad_s):
        raise ValueError(f"step must be a non-zero finite speed, got {step_rad_s!r}")
    sel = t >= onset_s
    t, v, tau = t[sel] - onset_s, v[sel], tau[sel]
    if t.size == 0:
        return StepFigures(math.nan, math.nan, math.nan)
    direction = math.copysign(1.0, step_rad_s)
    normalised = direction * v / abs(step_rad_s)  # 1.0 = the step reached
    tc = rise_time_constant_s(t, normalised)
    overshoot = max(0.0, float(np.max(normalised)) - 1.0)
    peak = float(np.max(np.abs(tau)))
    return StepFigures(tc, overshoot, peak, settling_time_s(t, normalised))


def predicted_figures(prediction: StepPrediction) -> StepFigures:
    """The prediction's figures: its own ``time_constant_s``, ``overshoot``, ``peak_torque_nm``
    when it states them (finite), else computed from its arrays as the method does
    (:func:`commissioning.method.response.step_metrics`: ``time_s`` is time from the step, the
    response at rest at 0)."""
    step = float(prediction.step_rad_s)
    tc, overshoot = step_metrics(prediction.time_s, prediction.velocity_rad_s, step)
    computed = StepFigures(tc, overshoot, float(np.max(np.abs(np.asarray(prediction.torque_nm, float)))))

    def pick(key: str, fallback: float) -> float:
        v = getattr(prediction, key)
        return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else fallback

    t = np.asarray(prediction.time_s, float)
    settling = settling_time_s(t, math.copysign(1.0, step) * np.asarray(prediction.velocity_rad_s, float) / abs(step))
    return StepFigures(pick("time_constant_s", computed.time_constant_s), pick("overshoot", computed.overshoot),
                       pick("peak_torque_nm", computed.peak_torque_nm), settling)


def step_onset(time_s, setpoint_rad_s, step_rad_s: float) -> float:
    """Time of a set-point step, s: the cycle before the first sample at half the step or more."""
    time_s = np.asarray(time_s, float)
    setpoint = np.asarray(setpoint_rad_s, float)
    hits = np.flatnonzero(np.sign(step_rad_s) * setpoint >= abs(step_rad_s) / 2)
    if hits.size == 0:
        raise ValueError("the measured set-point never reaches half the step")
    k = int(hits[0])
    # the set-point applies from the cycle before the sample that shows its effect
    return float(time_s[k - 1]) if k > 0 else float(time_s[0])


def _step_end(time_s: np.ndarray, setpoint_rad_s: np.ndarray, step_rad_s: float, onset_s: float) -> int:
    """Index past the step: the first sample after the onset whose set-point is below half the step."""
    back = np.flatnonzero((time_s > onset_s) & (np.sign(step_rad_s) * setpoint_rad_s < abs(step_rad_s) / 2))
    return int(back[0]) + 1 if back.size else time_s.size


def verify_step(measured: Mapping[str, Sequence[float]], prediction: StepPrediction,
                sample_time_s: float, torque_limit_nm: float | None = None) -> Verification:
    """Compare a measured velocity step with the predicted one.

    Parameters
    ----------
    measured : mapping
        ``time_s``, ``velocity_rad_s``, ``torque_nm`` and ``setpoint_rad_s`` arrays, shape (n,),
        as returned by ``DriveSession.velocity_step``; samples after the set-point returned to
        zero are not compared.
    prediction : commissioning.method.response.StepPrediction
        ``result.prediction``: ``step_rad_s``, ``time_s``, ``velocity_rad_s``, ``torque_nm``
        (``time_s`` is time from the step onset), and its own ``time_constant_s``,
        ``overshoot`` and ``peak_torque_nm`` (used when finite, see :func:`predicted_figures`).
    sample_time_s : float
        Ts, s (the absolute tolerance on the time constant is a few samples).
    torque_limit_nm : float, optional
        The measured peak torque must not exceed it.
    """
    step = float(prediction.step_rad_s)
    t = np.asarray(measured["time_s"], float)
    sp = np.asarray(measured["setpoint_rad_s"], float)
    want = predicted_figures(prediction)
    try:
        onset = step_onset(t, sp, step)
    except ValueError as exc:
        nan = StepFigures(math.nan, math.nan, math.nan)
        return Verification(False, str(exc), step, nan, want, {})
    # the figures are of the step alone: the set-point's return to zero after it is not predicted
    end = _step_end(t, sp, step, onset)
    got = step_figures(t[:end], np.asarray(measured["velocity_rad_s"], float)[:end],
                       np.asarray(measured["torque_nm"], float)[:end], step, onset)
    tc_tol = max(TIME_CONSTANT_RTOL * want.time_constant_s, TIME_CONSTANT_ATOL_SAMPLES * sample_time_s)
    peak_bound = want.peak_torque_nm * (1 + PEAK_TORQUE_RTOL) + PEAK_TORQUE_ATOL_NM
    st_tol = max(SETTLING_RTOL * want.settling_s, SETTLING_ATOL_SAMPLES * sample_time_s)
    tolerances = {"time_constant_s": float(tc_tol), "overshoot": OVERSHOOT_ATOL,
                  "peak_torque_nm": float(peak_bound - want.peak_torque_nm)}
    if math.isfinite(st_tol):
        tolerances["settling_s"] = float(st_tol)
    reasons = []
    if not math.isfinite(got.time_constant_s):
        reasons.append(f"the velocity never reached {RISE_FRACTION:.1%} of the {step:g} rad/s step")
    elif math.isfinite(want.time_constant_s) and abs(got.time_constant_s - want.time_constant_s) > tc_tol:
        reasons.append(f"time constant {got.time_constant_s * 1e3:.2f} ms, predicted "
                       f"{want.time_constant_s * 1e3:.2f} ms (tolerance {tc_tol * 1e3:.2f} ms)")
    if got.overshoot > want.overshoot + OVERSHOOT_ATOL:
        reasons.append(f"overshoot {got.overshoot:.1%}, predicted {want.overshoot:.1%} "
                       f"(tolerance +{OVERSHOOT_ATOL:.0%})")
    if got.peak_torque_nm > peak_bound:
        reasons.append(f"peak torque {got.peak_torque_nm:.3g} Nm, predicted "
                       f"{want.peak_torque_nm:.3g} Nm (bound {peak_bound:.3g} Nm)")
    if (math.isfinite(want.settling_s) and math.isfinite(got.settling_s)
            and abs(got.settling_s - want.settling_s) > st_tol):
        reasons.append(f"settling {got.settling_s * 1e3:.1f} ms, predicted {want.settling_s * 1e3:.1f} ms "
                       f"(tolerance {st_tol * 1e3:.1f} ms)")
    if torque_limit_nm is not None and got.peak_torque_nm > torque_limit_nm * (1 + 1e-9):
        reasons.append(f"peak torque {got.peak_torque_nm:.3g} Nm above the torque limit "
                       f"{torque_limit_nm:g} Nm")
    if reasons:
        return Verification(False, "; ".join(reasons), step, got, want, tolerances)
    reason = (f"time constant {got.time_constant_s * 1e3:.2f} ms (predicted "
              f"{want.time_constant_s * 1e3:.2f}), overshoot {got.overshoot:.1%} (predicted "
              f"{want.overshoot:.1%}), peak torque {got.peak_torque_nm:.3g} Nm (predicted "
              f"{want.peak_torque_nm:.3g}), settling {got.settling_s * 1e3:.1f} ms (predicted "
              f"{want.settling_s * 1e3:.1f})")
    return Verification(True, reason, step, got, want, tolerances)


# --- the load-torque disturbance ------------------------------------------------------------

#: measured against predicted: the speed drop within this fraction (plus a noise allowance of
#: ``DISTURBANCE_NOISE_ATOL`` times the standstill noise's RMS), the recovery within this
#: fraction or ``TIME_CONSTANT_ATOL_SAMPLES`` sample times
DISTURBANCE_RTOL = 0.10
DISTURBANCE_NOISE_ATOL = 3.0


@dataclass(frozen=True)
class DisturbanceFigures:
    """Figures of a load-torque step: the speed before it (rad/s), its largest drop (rad/s)
    and the recovery time (s; NaN when the speed did not recover within the record)."""

    speed_before_rad_s: float
    peak_drop_rad_s: float
    recovery_s: float


@dataclass(frozen=True)
class DisturbanceVerification:
    """Outcome of the disturbance check; ``to_dict()`` is ``verification.disturbance``."""

    passed: bool
    reason: str
    offset_nm: float
    measured: DisturbanceFigures
    predicted: DisturbanceFigures
    tolerances: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for part in ("measured", "predicted"):
            d[part] = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                       for k, v in d[part].items()}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DisturbanceVerification:
        """Read ``to_dict``'s layout back (a figure written as null: NaN)."""
        def figures(x: Mapping[str, Any]) -> DisturbanceFigures:
            return DisturbanceFigures(*(math.nan if x.get(k) is None else float(x[k])
                                        for k in ("speed_before_rad_s", "peak_drop_rad_s", "recovery_s")))
        return cls(bool(d["passed"]), str(d["reason"]), float(d["offset_nm"]), figures(d["measured"]),
                   figures(d["predicted"]), dict(d.get("tolerances") or {}))


def verify_disturbance(measured: Mapping[str, Sequence[float]], prediction: DisturbancePrediction,
                       sample_time_s: float, noise_rms_rad_s: float = 0.0) -> DisturbanceVerification:
    """Compare a measured load-torque step (``DriveSession.velocity_step`` with an offset: its
    ``time_s``, ``velocity_rad_s``, ``offset_nm``) with ``result.disturbance``: the speed drop
    within :data:`DISTURBANCE_RTOL` (plus :data:`DISTURBANCE_NOISE_ATOL` x the noise RMS), the
    recovery within :data:`DISTURBANCE_RTOL` or :data:`TIME_CONSTANT_ATOL_SAMPLES` samples."""
    from .method.response import disturbance_figures

    def figures(t, v, off) -> DisturbanceFigures:
        _, v0, drop, rec = disturbance_figures(t, v, off)
        return DisturbanceFigures(v0, drop, rec)

    want = figures(prediction.time_s, prediction.velocity_rad_s, prediction.offset_profile_nm)
    offset = float(prediction.offset_nm)
    nan = DisturbanceFigures(math.nan, math.nan, math.nan)
    if "offset_nm" not in measured:
        return DisturbanceVerification(False, "the record has no torque offset", offset, nan, want, {})
    got = figures(measured["time_s"], measured["velocity_rad_s"], measured["offset_nm"])
    drop_tol = DISTURBANCE_RTOL * want.peak_drop_rad_s + DISTURBANCE_NOISE_ATOL * noise_rms_rad_s
    rec_tol = max(DISTURBANCE_RTOL * want.recovery_s, TIME_CONSTANT_ATOL_SAMPLES * sample_time_s)
    tolerances = {"peak_drop_rad_s": float(drop_tol), "recovery_s": float(rec_tol)}
    reasons = []
    if not abs(got.peak_drop_rad_s - want.peak_drop_rad_s) <= drop_tol:
        reasons.append(f"speed drop {got.peak_drop_rad_s:.4g} rad/s, predicted {want.peak_drop_rad_s:.4g} "
                       f"(tolerance {drop_tol:.3g})")
    if not math.isfinite(got.recovery_s):
        reasons.append("the speed did not recover within the record")
    elif math.isfinite(want.recovery_s) and not abs(got.recovery_s - want.recovery_s) <= rec_tol:
        reasons.append(f"recovery {1e3 * got.recovery_s:.1f} ms, predicted {1e3 * want.recovery_s:.1f} ms "
                       f"(tolerance {1e3 * rec_tol:.1f} ms)")
    if reasons:
        return DisturbanceVerification(False, "; ".join(reasons), offset, got, want, tolerances)
    reason = (f"a {offset:.3g} Nm load step at {got.speed_before_rad_s:.4g} rad/s: speed drop "
              f"{got.peak_drop_rad_s:.4g} rad/s (predicted {want.peak_drop_rad_s:.4g}), recovery "
              f"{1e3 * got.recovery_s:.1f} ms (predicted {1e3 * want.recovery_s:.1f})")
    return DisturbanceVerification(True, reason, offset, got, want, tolerances)
