"""The lines a command prints about the drive, the limits, the result, and a re-analysis
against an earlier result.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from ._common import Console


def _fmt(value: Any) -> str:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return ", ".join(f"{f.name} {_fmt(getattr(value, f.name))}" for f in dataclasses.fields(value))
    if isinstance(value, Mapping):
        return ", ".join(f"{k} {_fmt(v)}" for k, v in value.items())
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, int) and not isinstance(value, bool) and value > 255:
        return f"0x{value:X}"
    return str(value)


def show_drive(console: Console, info: Any) -> None:
    console.say("Drive")
    for name in ("device_name", "identity", "profile", "nmt_state", "state", "limits", "sample_time_s",
                 "resolutions"):
        if hasattr(info, name):
            value = getattr(info, name)
            if name == "limits" and dataclasses.is_dataclass(value):
                value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value) if f.name != "untrusted"}
            console.say(f"  {name.replace('_', ' '):<14} {_fmt(value)}")
    for why in (getattr(getattr(info, "limits", None), "untrusted", None) or {}).values():
        console.say(f"  not a limit    {why}")


def _step_text(step_rad_s: float | None) -> str:
    return "what the axis can do" if step_rad_s is None else f"{step_rad_s:g} rad/s"


def show_limits(console: Console, limits: Any) -> None:
    console.say("Limits used")
    console.say(f"  torque {limits.torque_nm:g} Nm, speed {limits.speed_rad_s:g} rad/s, "
                f"travel {limits.position_rad:g} rad, largest step {_step_text(limits.max_step_rad_s)}, "
                f"motor inertia {limits.motor_inertia_kg_m2:g} kg m^2")


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


def show_result(console: Console, r: Any) -> None:
    """The plan, the identified model, the filters, the gains, the margins, the peaks seen, of a
    :class:`~commissioning.method.Result`."""
    f = r.friction
    if f.kf is not None:
        console.say(f"Friction        Kf {f.kf:.4g} Nm"
                    + (f" (paper rule {f.kf_paper:.4g} Nm)" if f.kf_paper is not None else ""))
    hold = getattr(r, "hold", None)
    if hold:
        fall = ""
        if hold.get("bound"):
            b = hold["bound"]
            fall = (f"; it fell {hold['fall_travel_rad']:.3g} rad at up to {hold['fall_speed_rad_s']:.3g} rad/s "
                    f"before held (bound {b['travel_rad']:.3g} rad, {b['speed_rad_s']:.3g} rad/s)")
        console.say(f"Hold            holding torque {hold['holding_torque_nm']:.4g} Nm (a load beyond the "
                    f"stiction){fall}")
    if r.excitation.levels:
        console.say("Plan (three-trait torque steps)")
        for lv in r.excitation.levels:
            console.say(f"  amplitude {lv.amplitude_nm:.4g} Nm, accel bound {lv.accel_bound_rad_s2:.5g} "
                        f"rad/s^2: t_tot {lv.t_tot:.4f} s, alpha {lv.alpha:.4f}, t_a {lv.t_a:.4g} s")
    m = r.model
    has_model = m.k is not None
    if has_model:
        console.say(f"Model           k/(tp s + 1): k {m.k:.5g} rad/s/Nm, tp {_num(m.tp):.5g} s")
    res = r.resonances
    for x in res:
        console.say(f"Resonance       anti-resonance {_num(x.omega_a):.5g} rad/s, resonance {_num(x.omega_r):.5g} "
                    f"rad/s, R {_num(x.R):.4g}, F {_num(x.F):.4g}")
        if x.omega_pole is not None:
            console.say(f"  fitted modes  load (zero) {_num(x.omega_zero):.5g} rad/s, damping {_num(x.zeta_zero):.3g}; "
                        f"coupled (pole) {x.omega_pole:.5g} rad/s, damping {_num(x.zeta_pole):.3g}")
    quads = r.biquads
    choice = r.filters
    bare = choice.without_filters_rad_s if choice is not None else None
    filtered = choice.with_filters_rad_s if choice is not None else None
    if quads:
        console.say("Filters" + (f"         predicted ringing of motor and load {bare:.3g} rad/s without, "
                                 f"{_num(filtered):.3g} with" if bare is not None else ""))
        for b in quads:
            console.say(f"  {b.kind:<10} {b.omega_rad_s:.5g} rad/s: b {b.b0:.6g} {b.b1:.6g} "
                        f"{b.b2:.6g}, a 1 {b.a1:.6g} {b.a2:.6g}")
    elif not res and has_model:
        console.say("Filters         none (no resonance found)")
    elif res and choice is not None and str(choice.mode or "").endswith("stiff PI"):
        console.say("Filters         none: no filter within the margins raises the integral gain")
    elif res and bare is not None:
        console.say(f"Filters         none: predicted ringing of motor and load {bare:.3g} rad/s, "
                    "and no filter within the margins lowers it by a fifth")
    elif res:
        console.say("Filters         none (the two-mass model did not fit: see the warnings)")
    pi = r.pi
    if pi.kp is not None:
        console.say(f"Gains           Kp {pi.kp:.6g} Nm/(rad/s), Ti {_num(pi.ti):.6g} s"
                    + (" (eq. 13)" if pi.rule == "paper" else ""))
        if pi.rule == "stiff":
            console.say(f"  stiff PI      integral gain Kp/Ti {_num(pi.integral_gain_nm_rad):.4g} Nm/rad, the "
                        f"largest within the margins ({pi.robustness}); torque ripple from the "
                        f"speed noise {1e3 * _num(pi.torque_ripple_nm):.3g} mNm RMS")
    sp = r.setpoint_filter
    if sp is not None and sp.biquads:
        mode = sp.notch_mode
        console.say(f"Set-point filter lag {1e3 * sp.lag_s:.3g} ms"
                    + (f", notch on the load's mode {mode['omega_rad_s']:.4g} rad/s" if mode else "")
                    + f": largest step predicted to peak at {sp.peak_torque_nm:.3g} Nm, overshoot "
                    f"{sp.overshoot:.1%}")
        for b in sp.biquads:
            console.say(f"  {b.kind:<14} b {b.b0:.6g} {b.b1:.6g} {b.b2:.6g}, a 1 {b.a1:.6g} {b.a2:.6g}")
    placement = (getattr(r, "extra", None) or {}).get("filter_placement") or {}
    for where, rec in placement.items():
        for p in rec.get("placed", []):
            console.say(f"  placed        {p['kind']} into the drive's {where} slot {p['slot']!r} ({p['form']})")
        for miss in rec.get("not_placed", []):
            console.say(f"  NOT placed    ({where}) {miss['reason']}: left out of the drive's parameters, "
                        "the margins and the prediction")
    mg = r.margins
    if mg is not None:
        console.say("Margins         " + _margins_line(mg))
        if mg.without_filters is not None:
            console.say("  without filters " + _margins_line(mg.without_filters))
    pk, lim = r.peaks, r.limits
    if pk.torque_nm is not None:
        console.say(f"Peaks seen      |torque| {pk.torque_nm:.4g} of {lim.torque_nm:g} Nm, "
                    f"|speed| {_num(pk.speed_rad_s):.4g} of {lim.speed_rad_s:g} rad/s, "
                    f"|travel| {_num(pk.travel_rad):.4g} of {lim.position_rad:g} rad")
    for w in r.warnings:
        console.say(f"Warning         {w}")


def _margins_line(mg: Any) -> str:
    def num(value: Any, fmt: str) -> str:
        return format(value, fmt) if isinstance(value, (int, float)) and math.isfinite(value) else "n/a"

    return (f"gain {num(mg.gain_margin_db, '.3g')} dB, phase {num(mg.phase_margin_deg, '.3g')} deg, "
            f"Ms {num(mg.sensitivity_peak, '.3g')}, crossover {num(mg.crossover_rad_s, '.4g')} rad/s, phase crossover "
            f"{num(mg.phase_crossover_rad_s, '.4g')} rad/s, delay {num(mg.delay_s, '.3g')} s")


def compare_results(console: Console, earlier: Mapping[str, Any], now: Any, rtol: float) -> None:
    """Say whether a re-analysis (a Result) reproduced the earlier gains and model (result.json's
    dict) within ``rtol``."""
    pairs = [("pi", "kp"), ("pi", "ti"), ("model", "k"), ("model", "tp")]
    diffs = []
    for part, key in pairs:
        a, b = (earlier.get(part) or {}).get(key), getattr(getattr(now, part), key)
        if a is None or b is None:
            continue
        rel = abs(a - b) / max(abs(a), 1e-300)
        diffs.append((f"{part}.{key}", a, b, rel))
    if all(rel <= rtol for *_x, rel in diffs):
        console.say(f"Reproduced      the earlier result's gains and model (within {rtol:g} relative)")
    else:
        for name, a, b, rel in diffs:
            if rel > rtol or not math.isfinite(rel):
                console.say(f"Differs         {name}: earlier {a:.6g}, now {b:.6g} ({rel:.2%})")
