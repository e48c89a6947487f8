"""Reading and checking a result.json before anything of it is used: ``apply`` and ``analyze``.

A result file may have been edited, truncated or written by another version; ``commission
apply`` writes what it says into a drive. So before the drive is touched the whole file is
checked (:func:`check_result`): the schema, the type and range of every field the tool reads,
the stability and static gain of each filter, the number of filter slots, the predicted step,
and the margins of the loop RECOMPUTED from the file's own measured FRF with the file's own
gains and filters (:func:`recomputed_margins`; the file's ``margins`` section is not trusted).
``commission analyze`` reads an earlier result only for its limits, sample time and options
(:func:`check_earlier_result`): a refused run's result without gains is still a valid source.

Every defect is a :class:`~commissioning.errors.UsageError` of one line naming the file and the
field, e.g. ``result.json: pi.kp = 1e+09 is out of range (0 < kp <= 4.77)``. Fields the tool
does not know are accepted (newer versions add some); the known ones must be right."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .errors import CommissioningError, UsageError
from .json_fields import Fields, check_nesting, show
from .limit_merge import LIMIT_FIELDS, MAX_SAMPLE_TIME_S, MIN_SAMPLE_TIME_S
from .method.result import SCHEMA

#: Kp may exceed eq. 13's tau_bar / step by this factor (a tuning for stiffness raises it);
#: beyond it the value is not a tuning but a typo. The recomputed margins decide in between.
MAX_KP_FACTOR = 100.0

#: Largest integral time Ti accepted, s (tp of the slowest axes is ~10 s).
MAX_TI_S = 1000.0

#: Largest |coefficient| of a biquad; the tool's filters have |b|, |a| below 4.
MAX_BIQUAD_COEFFICIENT = 1e3

#: The drive's filters have unit static gain (notch, pole shift, eqs. 6-9): tolerance.
BIQUAD_STATIC_GAIN_RTOL = 1e-3


#: The recomputed loop must keep at least these margins, else apply refuses: floors, below the
#: design's own targets (:data:`commissioning.method.design.MIN_GAIN_MARGIN_DB`, ``MIN_PHASE_MARGIN_DEG``);
#: below them a loop is close to instability.
APPLY_MIN_GAIN_MARGIN_DB = 6.0
APPLY_MIN_PHASE_MARGIN_DEG = 30.0

#: Fewest FRF points to recompute margins on (the tool's grid has n_grid + 1 >= 11).
MIN_FRF_POINTS = 10


# --- the sections -------------------------------------------------------------------------

def _schema(f: Fields, d: Mapping[str, Any]) -> None:
    v = d.get("schema")
    if isinstance(v, bool) or v != SCHEMA:
        raise f.fail("schema", f"= {show(v)} is not supported (this version reads schema {SCHEMA})")


def _sample_time(f: Fields, d: Mapping[str, Any]) -> float:
    return f.number(d, "sample_time_s", "sample_time_s", lo=MIN_SAMPLE_TIME_S, hi=MAX_SAMPLE_TIME_S)


def _limits(f: Fields, d: Mapping[str, Any], required: bool = True) -> dict[str, float] | None:
    sec = f.section(d, "limits", "limits", required)
    if sec is None:
        return None
    keys = [k for k in LIMIT_FIELDS  # a run refused before its step was sized has none
            if required or k != "max_step_rad_s" or sec.get(k) is not None]
    out = {k: f.number(sec, k, f"limits.{k}", lo=0.0, lo_open=True) for k in keys}
    if "max_step_rad_s" in out and out["max_step_rad_s"] > out["speed_rad_s"] * (1 + 1e-9):
        raise f.fail("limits.max_step_rad_s", f"= {out['max_step_rad_s']:g} is above limits.speed_rad_s "
                     f"{out['speed_rad_s']:g}")
    return out


def _options(f: Fields, d: Mapping[str, Any]) -> None:
    sec = f.section(d, "options", "options", required=False)
    if sec is None:
        return
    from .method import TuningOptions

    try:
        TuningOptions.from_dict(sec)
    except UsageError as exc:
        raise f.fail("options", f"are not valid: {exc}") from None


def _pi(f: Fields, d: Mapping[str, Any], limits: Mapping[str, float]) -> tuple[float, float]:
    sec = f.section(d, "pi", "pi")
    kp_max = MAX_KP_FACTOR * limits["torque_nm"] / limits["max_step_rad_s"]
    kp = f.number(sec, "kp", "pi.kp", lo=0.0, lo_open=True, hi=kp_max,
                  rule=f"0 < kp <= {kp_max:.4g}, {MAX_KP_FACTOR:g} x eq. 13's limits.torque_nm / "
                       "limits.max_step_rad_s")
    ti = f.number(sec, "ti", "pi.ti", lo=0.0, hi=MAX_TI_S)
    for k in ("integral_gain_nm_rad", "torque_ripple_nm"):  # the report shows them (a stiff PI)
        f.number(sec, k, f"pi.{k}", required=False)
    return kp, ti


def _slots(d: Mapping[str, Any], place: str) -> int | None:
    """How many filter slots at ``place`` the result's drive profile has (``drive.profile``,
    default ``sim``); None when the profile writes no filters (``cia402``) or is not known here
    (the writer of the drive the result is applied to places them, or says why not)."""
    from .profiles import load_profile

    drv = d.get("drive") if isinstance(d.get("drive"), dict) else {}
    name = drv.get("profile") or "sim"
    try:
        profile = load_profile(name) if isinstance(name, str) else None
    except CommissioningError:
        return None
    if profile is None or not profile.has_tuning_objects:
        return None
    return len(profile.slots(place))


def _biquads(f: Fields, d: Mapping[str, Any], key: str = "biquads", where: str = "biquads",
             slots: int | None = None) -> list[tuple[float, float, float, float, float]]:
    quads = f.array(d, key, where, required=False) or []
    if slots is not None and len(quads) > slots:
        raise f.fail(where, f"has {len(quads)} filters; the drive has {slots} slots (its profile's)")
    out = []
    for path, bq in f.items(d, key, where, required=False):
        c = tuple(f.number(bq, k, f"{path}.{k}", lo=-MAX_BIQUAD_COEFFICIENT, hi=MAX_BIQUAD_COEFFICIENT)
                  for k in ("b0", "b1", "b2", "a1", "a2"))
        b0, b1, b2, a1, a2 = c
        roots = np.abs(np.roots([1.0, a1, a2]))
        if not np.all(roots < 1.0):
            raise f.fail(path, f"is unstable: a pole of 1 + a1 z^-1 + a2 z^-2 (a1 {a1:g}, a2 {a2:g}) "
                         f"has |z| = {float(np.max(roots)):.6g}, not inside the unit circle")
        gain = (b0 + b1 + b2) / (1.0 + a1 + a2)
        if not abs(gain - 1.0) <= BIQUAD_STATIC_GAIN_RTOL:
            raise f.fail(path, f"has a static gain (b0+b1+b2)/(1+a1+a2) = {gain:.6g}; the drive's "
                         "filters keep 1")
        f.text(bq, "kind", f"{path}.kind")
        f.number(bq, "omega_rad_s", f"{path}.omega_rad_s", lo=0.0, lo_open=True, required=False)
        out.append(c)
    return out


def _setpoint_filter(f: Fields, d: Mapping[str, Any]) -> None:
    """The speed set-point filter (optional): stable, unit static gain, at most the drive's
    command slots of the result's drive profile."""
    sec = f.section(d, "setpoint_filter", "setpoint_filter", required=False)
    if sec:
        quads = _biquads(f, sec, "biquads", "setpoint_filter.biquads", _slots(d, "command"))
        for k in ("lag_s", "peak_torque_nm", "overshoot"):  # the report shows them
            f.number(sec, k, f"setpoint_filter.{k}", lo=0.0, required=bool(quads))
        mode = f.section(sec, "notch_mode", "setpoint_filter.notch_mode", required=False)
        if mode is not None:
            f.number(mode, "omega_rad_s", "setpoint_filter.notch_mode.omega_rad_s", lo=0.0, lo_open=True)


#: Longest phase of the load-torque step accepted, s.
MAX_DISTURBANCE_PHASE_S = 60.0


def _disturbance(f: Fields, d: Mapping[str, Any], limits: Mapping[str, float]) -> None:
    """The load-torque step ``apply`` runs (optional): a speed within the largest step, a
    braking offset within the torque limit, phases of sane length, the arrays of one length."""
    sec = f.section(d, "disturbance", "disturbance", required=False)
    if not sec:
        return
    f.number(sec, "speed_rad_s", "disturbance.speed_rad_s", lo=0.0, lo_open=True,
             hi=limits["max_step_rad_s"] * (1 + 1e-9),
             rule=f"0 < speed_rad_s <= limits.max_step_rad_s {limits['max_step_rad_s']:g}")
    f.number(sec, "offset_nm", "disturbance.offset_nm", lo=-limits["torque_nm"], hi=0.0, lo_open=True,
             rule=f"-limits.torque_nm {limits['torque_nm']:g} < offset_nm <= 0 (a braking torque)")
    for key in ("settle_s", "after_s"):
        f.number(sec, key, f"disturbance.{key}", lo=0.0, lo_open=True, hi=MAX_DISTURBANCE_PHASE_S)
    t = f.numbers(sec, "time_s", "disturbance.time_s", min_n=2)
    for key in ("velocity_rad_s", "torque_nm", "offset_profile_nm"):
        f.numbers(sec, key, f"disturbance.{key}", n=t.size)


def _prediction(f: Fields, d: Mapping[str, Any], limits: Mapping[str, float]) -> None:
    sec = f.section(d, "prediction", "prediction")
    f.number(sec, "step_rad_s", "prediction.step_rad_s", lo=0.0, lo_open=True,
             hi=limits["max_step_rad_s"] * (1 + 1e-9),
             rule=f"0 < step_rad_s <= limits.max_step_rad_s {limits['max_step_rad_s']:g}")
    t = f.numbers(sec, "time_s", "prediction.time_s", min_n=2)
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        raise f.fail("prediction.time_s", "must be increasing from 0 or later (time from the step)")
    for key in ("velocity_rad_s", "torque_nm"):
        f.numbers(sec, key, f"prediction.{key}", n=t.size)
    f.number(sec, "time_constant_s", "prediction.time_constant_s", lo=0.0, lo_open=True, required=False)
    f.number(sec, "overshoot", "prediction.overshoot", lo=0.0, required=False)
    f.number(sec, "peak_torque_nm", "prediction.peak_torque_nm", lo=0.0, hi=limits["torque_nm"] * (1 + 1e-9),
             required=False, rule=f"0 <= peak_torque_nm <= limits.torque_nm {limits['torque_nm']:g}")


def _frf(f: Fields, d: Mapping[str, Any], ts: float) -> tuple[np.ndarray, np.ndarray]:
    sec = f.section(d, "frf", "frf")
    w = f.numbers(sec, "omega_rad_s", "frf.omega_rad_s", min_n=MIN_FRF_POINTS)
    if w[0] <= 0 or np.any(np.diff(w) <= 0):
        raise f.fail("frf.omega_rad_s", "must be positive and increasing")
    if w[-1] >= math.pi / ts:
        raise f.fail("frf.omega_rad_s", f"reaches {w[-1]:g} rad/s, beyond Nyquist pi/Ts = {math.pi / ts:g}")
    re = f.numbers(sec, "hv_re", "frf.hv_re", n=w.size)
    im = f.numbers(sec, "hv_im", "frf.hv_im", n=w.size)
    for key in ("h1_re", "h1_im", "h2_re", "h2_im", "coherence"):
        f.numbers(sec, key, f"frf.{key}", n=w.size, required=False)
    h = re + 1j * im
    if np.any(h == 0):
        raise f.fail("frf", "has a zero response point")
    return w, h


def _model(f: Fields, d: Mapping[str, Any]):
    """The model section; returns the fitted model with its resonances when there is one."""
    from .method.model import RationalFit, ResonanceMode

    sec = f.section(d, "model", "model")
    f.number(sec, "k", "model.k", lo=0.0, lo_open=True)
    f.number(sec, "tp", "model.tp", lo=0.0, lo_open=True)
    fit = f.section(sec, "rational_fit", "model.rational_fit", required=False)
    if fit is None:
        return None
    p = "model.rational_fit"
    vals = {k: f.number(fit, k, f"{p}.{k}", lo=0.0, lo_open=k != "te") for k in ("k", "tp", "tp_pole", "te")}
    modes = []
    for path, m in f.items(fit, "modes", f"{p}.modes"):
        modes.append(ResonanceMode(**{k: f.number(m, k, f"{path}.{k}", lo=0.0, lo_open=True)
                             for k in ("omega_zero", "zeta_zero", "omega_pole", "zeta_pole")}))
    rms = f.number(fit, "rms_error", f"{p}.rms_error", lo=0.0, required=False)
    top = f.number(fit, "band_top_rad_s", f"{p}.band_top_rad_s", lo=0.0, lo_open=True, required=False)
    return RationalFit(vals["k"], vals["tp"], vals["tp_pole"], vals["te"], tuple(modes),
                       rms if rms is not None else math.nan, top if top is not None else math.nan)


def _shown(f: Fields, d: Mapping[str, Any]) -> None:
    """Fields the report and the plots format (wrong types there would crash the report)."""
    fr = f.section(d, "friction", "friction", required=False)
    if fr is not None:
        for k in ("kf", "kf_paper"):
            f.number(fr, k, f"friction.{k}", required=False)
    ex = f.section(d, "excitation", "excitation", required=False)
    if ex is not None:
        for path, lv in f.items(ex, "levels", "excitation.levels", required=False):
            for k in ("amplitude_nm", "accel_bound_rad_s2", "t_tot", "alpha", "t_a"):
                f.number(lv, k, f"{path}.{k}")
    for path, r in f.items(d, "resonances", "resonances", required=False):
        for k in ("omega_a", "omega_r", "R", "F"):
            f.number(r, k, f"{path}.{k}", lo=0.0, lo_open=k.startswith("omega"))
        if "omega_pole" in r:
            for k in ("omega_zero", "zeta_zero", "omega_pole", "zeta_pole"):
                f.number(r, k, f"{path}.{k}")
    fl = f.section(d, "filters", "filters", required=False)
    if fl is not None:
        for k in ("without_filters_rad_s", "with_filters_rad_s"):
            f.number(fl, k, f"filters.{k}", required=False)
    pk = f.section(d, "peaks", "peaks", required=False)
    if pk is not None:
        for k in ("torque_nm", "speed_rad_s", "travel_rad"):
            f.number(pk, k, f"peaks.{k}", required=False)
    f.items(d, "warnings", "warnings", kind=str, required=False)
    drv = f.section(d, "drive", "drive", required=False)
    if drv is not None:
        ident = f.section(drv, "identity", "drive.identity", required=False) or {}
        for k in ("vendor_id", "product_code", "revision", "serial"):
            v = ident.get(k)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**32):
                raise f.fail(f"drive.identity.{k}", f"= {show(v)} is not an UNSIGNED32")


# --- the margins, recomputed --------------------------------------------------------------

def recomputed_margins(d: Mapping[str, Any], where: str = "result.json"):
    """The loop's margins from the file's measured FRF, its PI gains and its biquads.

    Above the measured grid (where the phase often crosses -180 deg) the FRF is continued with
    the file's model times the zero-order hold, sinc^2(omega Ts / 2) (the fitted model with its
    resonances when there is one, else k/(tp s + 1)), scaled to meet the last measured point.
    Assumes the fields passed
    :func:`check_result`'s type checks. Returns :class:`commissioning.method.margins.Margins`.
    """
    from .method import margins, pi, resonance

    f = Fields(where)
    ts = float(d["sample_time_s"])
    w, h = _frf(f, d, ts)
    fit = _model(f, d)
    kp, ti = float(d["pi"]["kp"]), float(d["pi"]["ti"])
    quads = [tuple(float(b[k]) for k in ("b0", "b1", "b2", "a1", "a2")) for b in d.get("biquads") or []]
    ext = margins.extension_grid(w, ts)
    if ext.size:
        def model(omega: np.ndarray) -> np.ndarray:
            zoh = np.sinc(omega * ts / (2 * math.pi)) ** 2
            if fit is not None:
                return fit.response(omega) * zoh
            k, tp = float(d["model"]["k"]), float(d["model"]["tp"])
            return k / (1j * omega * tp + 1.0) * zoh

        # anchored on the last measured point: what the model misses there (a lag) carries on
        anchor = h[-1] / model(w[-1:])[0]
        wm, hm = np.concatenate([w, ext]), np.concatenate([h, anchor * model(ext)])
    else:
        wm, hm = w, h
    filters = resonance.cascade_response(quads, wm, ts)
    with np.errstate(all="ignore"):
        loop = margins.loop_gain(wm, hm, pi.pi_response(kp, ti, wm, ts), filters, ts)
        if not np.all(np.isfinite(loop)) or np.any(loop == 0):
            raise f.fail("frf", "gives a loop gain that is not finite with these gains and filters")
        return margins.margins(wm, loop, ts)


# --- the whole file -------------------------------------------------------------------------

def check_result(d: Any, where: str = "result.json") -> None:
    """Check everything ``commission apply`` uses of a result, before the drive is touched.

    Parameters
    ----------
    d : dict
        The parsed result.json.
    where : str
        The file's name for the messages.

    Raises
    ------
    UsageError
        One line naming the field: a wrong type, a value out of range, an unstable filter, more
        filters than the drive's slots, a missing or insane prediction, or recomputed margins
        below :data:`APPLY_MIN_GAIN_MARGIN_DB` / :data:`APPLY_MIN_PHASE_MARGIN_DEG`.
    """
    f = Fields(where)
    if not isinstance(d, dict):
        raise UsageError(f"{where} does not hold a result object")
    check_nesting(d, where)
    _schema(f, d)
    refusal = d.get("refusal")
    if refusal:
        reason = refusal.get("reason") if isinstance(refusal, dict) else refusal
        raise UsageError(f"{where}: the run was refused ({reason}): it has no tuning to apply")
    ts = _sample_time(f, d)
    limits = _limits(f, d)
    kp, ti = _pi(f, d, limits)
    _biquads(f, d, slots=_slots(d, "forward"))
    _setpoint_filter(f, d)
    _prediction(f, d, limits)
    _disturbance(f, d, limits)
    _frf(f, d, ts)
    _model(f, d)
    _shown(f, d)
    mg = recomputed_margins(d, where)
    if mg.crossover_rad_s is None:
        raise f.fail("pi.kp", f"= {kp:g} gives a loop that never crosses 0 dB on the measured FRF "
                     "(recomputed margins)")
    if not mg.gain_margin_db >= APPLY_MIN_GAIN_MARGIN_DB or not mg.phase_margin_deg >= APPLY_MIN_PHASE_MARGIN_DEG:
        n = len(d.get("biquads") or [])
        raise f.fail("pi.kp", f"= {kp:g} with pi.ti {ti:g} and {n} biquad{'s' if n != 1 else ''} gives "
                     f"a gain margin of {mg.gain_margin_db:.3g} dB and a phase margin of "
                     f"{mg.phase_margin_deg:.3g} deg, recomputed on the file's FRF (at least "
                     f"{APPLY_MIN_GAIN_MARGIN_DB:g} dB and {APPLY_MIN_PHASE_MARGIN_DEG:g} deg needed)")


def check_earlier_result(d: Any, where: str = "result.json") -> None:
    """Check what ``commission analyze`` takes from an earlier result: schema, sample time,
    limits and options (a refused run's result, without gains, is a valid source).

    Raises
    ------
    UsageError
        One line naming the field.
    """
    f = Fields(where)
    if not isinstance(d, dict):
        raise UsageError(f"{where} does not hold a result object")
    check_nesting(d, where)
    _schema(f, d)
    if d.get("sample_time_s") is not None:
        _sample_time(f, d)
    _limits(f, d, required=False)
    _options(f, d)
    pi = f.section(d, "pi", "pi", required=False)
    if pi is not None:  # compared with the new gains
        for k in ("kp", "ti"):
            f.number(pi, k, f"pi.{k}", required=False)
    model = f.section(d, "model", "model", required=False)
    if model is not None:
        for k in ("k", "tp"):
            f.number(model, k, f"model.{k}", required=False)
    drv = f.section(d, "drive", "drive", required=False)
    if drv is not None:
        f.section(drv, "identity", "drive.identity", required=False)
