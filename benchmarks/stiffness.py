"""``python -m benchmarks.stiffness``: issue 13's targets over the seven plants and three seeds.

For each plant and seed: this tool's default (the stiff PI and its set-point filter), the same
with ``--pi-rule paper`` (eq. 13) and the optimum (:mod:`.alternatives.optimum`, brute force on
the true plant), each judged on the plant, independently of the tool's own figures:

- the crossover against the optimum's, and the margins GM / PM / Ms on the true sampled plant
  (:func:`.closed_loop.true_margins`);
- the largest speed drop under a 1 Nm load-torque step (:func:`.closed_loop.disturbance_response`)
  against eq. 13's;
- the largest step (200 rad/s) on the simulated plant: its peak torque (the clip is 1.00),
  overshoot and the load's residual ringing against eq. 13's (:func:`.closed_loop.step_response`);
- the verification the tool runs after writing, simulated on the plant with the drive's loop:
  the step (time constant, overshoot, peak torque) and the load-torque step (drop, recovery),
  measured against predicted: the largest relative difference.

Options: ``--seeds 1,2,3``, ``--plants``, ``--write`` (the table into benchmarks/README.md),
``--bound``: instead, the smallest peak drop any PI (and any PI with one lead biquad) reaches
under the same margins on the true plant, by brute force (:func:`drop_bound`), against eq. 13's.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from commissioning.errors import CommissioningError
from commissioning.method import Limits, TuningOptions, response, run_procedure
from commissioning.verification import (
    predicted_figures,
    step_figures,
    step_onset,
    verify_disturbance,
)
from sim.axis import SimulatedAxis
from sim.physics import PlantSimulator

from .alternatives import optimum, ours
from .campaign import simulate_verification
from .closed_loop import disturbance_response, step_response, true_margins
from .common import LIMITS
from .plants import PLANTS

README = Path(__file__).resolve().parent / "README.md"
START, END = "<!-- stiffness:start -->", "<!-- stiffness:end -->"
DROP_PLANTS = ("rigid", "elastic", "light")  # drop at most 1/2.5 of eq. 13's there
RING_PLANTS = ("heavy", "flexible", "three-mass")  # ringing at most 10 % of eq. 13's there


def _verification_errors(bp, result, seed: int) -> tuple[float, float]:
    """(step, disturbance): the largest relative difference measured/predicted of each test's
    figures, simulated on the plant as the tool runs them."""
    ts = bp.sample_time_s
    r = result.to_dict()
    from sim.loop import PASS_THROUGH, BiquadFilter, VelocityLoop, simulate_loop

    pred = result.prediction
    step = float(pred.step_rad_s)
    quads = [(b["b0"], b["b1"], b["b2"], b["a1"], b["a2"]) for b in r["biquads"]]
    sp = [(b["b0"], b["b1"], b["b2"], b["a1"], b["a2"]) for b in (r.get("setpoint_filter") or {}).get("biquads", [])]
    loop = VelocityLoop(kp=r["pi"]["kp"], ti=r["pi"]["ti"], sample_time_s=ts,
                        biquads=[BiquadFilter(*q) for q in quads + [PASS_THROUGH] * (4 - len(quads))],
                        setpoint_biquads=[BiquadFilter(*q) for q in sp + [PASS_THROUGH] * (2 - len(sp))])
    sim = PlantSimulator(bp.plant, ts, seed=seed)
    duration = float(pred.time_s[-1])
    n_hold = max(1, round(0.1 * duration / ts))
    n = n_hold + round(duration / ts)
    ref = np.where(np.arange(n) >= n_hold, step, 0.0)
    torque, vel = simulate_loop(loop, ref, lambda tau: sim.step(tau).velocity_rad_s, LIMITS.torque_nm)
    t = np.arange(1, n + 1) * ts
    got = step_figures(t, vel, torque, step, step_onset(t, ref, step))
    want = predicted_figures(pred)
    errs = [abs(got.time_constant_s / want.time_constant_s - 1), abs(got.peak_torque_nm / want.peak_torque_nm - 1),
            abs(got.overshoot - want.overshoot)]  # overshoot: a fraction of the step already
    dist = result.disturbance
    derr = math.nan
    if dist is not None:
        dloop = response.DriveLoop(r["pi"]["kp"], r["pi"]["ti"], quads, LIMITS.torque_nm, ts, sp)
        dsim = PlantSimulator(bp.plant, ts, seed=seed + 100)
        m = response.predict_disturbance(lambda tau: dsim.step(tau).velocity_rad_s, dloop, dist.speed_rad_s,
                                         dist.offset_nm, dist.settle_s, dist.after_s)
        dv = verify_disturbance(dict(time_s=m.time_s, velocity_rad_s=m.velocity_rad_s,
                                     offset_nm=m.offset_profile_nm), dist, ts)
        derr = max(abs(dv.measured.peak_drop_rad_s / dv.predicted.peak_drop_rad_s - 1),
                   abs(dv.measured.recovery_s - dv.predicted.recovery_s) / max(dv.predicted.recovery_s, 3 * ts))
    return max(errs), derr


def run(plants, seeds, verbose=True) -> list[dict]:
    rows = []
    optima = {}
    for bp in plants:
        o = optimum.run(bp, LIMITS)
        optima[bp.name] = (o.tuning, true_margins(bp.plant, o.tuning, bp.sample_time_s))
    for seed in seeds:
        for bp in plants:
            t0 = time.perf_counter()
            ts = bp.sample_time_s
            lim = Limits(LIMITS.torque_nm, LIMITS.speed_rad_s, LIMITS.position_rad, LIMITS.max_step_rad_s,
                         LIMITS.motor_inertia_kg_m2)
            paper = ours.run_paper_rule(bp, LIMITS, seed)
            try:
                result = run_procedure(SimulatedAxis(bp.plant, ts, seed=seed), lim, TuningOptions())
            except CommissioningError as exc:
                rows.append(dict(plant=bp.name, seed=seed, error=f"{type(exc).__name__}: {exc}"))
                continue
            if paper.tuning is None:
                rows.append(dict(plant=bp.name, seed=seed, error=paper.error))
                continue
            tool = ours._tuning(result.to_dict())
            mg = true_margins(bp.plant, tool, ts)
            opt_t, opt_m = optima[bp.name]
            st = step_response(bp.plant, tool, ts, LIMITS, seed=seed + 1)
            st_p = step_response(bp.plant, paper.tuning, ts, LIMITS, seed=seed + 1)
            d = disturbance_response(bp.plant, tool, ts, LIMITS, seed=seed + 1)
            d_p = disturbance_response(bp.plant, paper.tuning, ts, LIMITS, seed=seed + 1)
            verr, derr = _verification_errors(bp, result, seed + 7)
            rows.append(dict(
                plant=bp.name, seed=seed, crossover=mg.crossover_rad_s, crossover_opt=opt_m.crossover_rad_s,
                gm=mg.gain_margin_db, pm=mg.phase_margin_deg, ms=mg.sensitivity_peak,
                drop=d.peak_drop_rad_s, drop_paper=d_p.peak_drop_rad_s, peak_torque=st.peak_torque,
                overshoot=st.overshoot, ring=st.load_ringing_rad_s, ring_paper=st_p.load_ringing_rad_s,
                verify_step=verr, verify_dist=derr,
                step_passed=simulate_verification(bp.plant, result, ts, seed + 7).passed))
            if verbose:
                print(f"{bp.name:10s} seed {seed} {time.perf_counter() - t0:5.1f} s", file=sys.stderr)
    return rows


#: :func:`drop_bound`'s leads (:func:`commissioning.method.resonance.lead_biquad`, the tool's
#: form): (double zero, double pole) as multiples of the Nyquist frequency, finer than the tool's
#: :func:`commissioning.method.design.lead_candidates`
LEADS = [(z, z * r) for z in (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
         for r in (1.3, 1.6, 2.0, 2.5, 3.0) if z * r <= 0.95]


def drop_bound(bp) -> dict:
    """The smallest peak drop (measured speed per Nm of a load-torque step,
    :class:`commissioning.method.pi.LoadStep`) on the true sampled plant of any PI keeping
    GM 10 dB, PM 45 deg, Ms 1.6 (:func:`commissioning.method.pi.stiff_pi`, no guard band, a
    grid twice as fine), of any such PI behind one lead of :data:`LEADS` (no resonance filter),
    and eq. 13's."""
    from commissioning.method import margins, pi, resonance
    from sim.plant import time_constant

    from .closed_loop import sampled_frf

    ts = bp.sample_time_s
    w = np.geomspace(0.1, 0.98 * math.pi / ts, 1500)
    loop0 = sampled_frf(bp.plant, w, ts) * np.exp(-1j * w * ts)
    tp = time_constant(bp.plant)
    kp_ref = LIMITS.torque_nm / LIMITS.max_step_rad_s
    paper = pi.LoadStep(w, loop0, np.ones(w.size), ts).peak_drop(kp_ref, tp)

    def best(quads):
        r = pi.stiff_pi(w, loop0, resonance.cascade_response(quads, w, ts) if quads else np.ones(w.size), ts,
                        margins.ROBUSTNESS["normal"], kp_ref, tp, n_ti=2 * pi.N_TI, n_kp=2 * pi.N_KP)
        return math.inf if r is None else r.peak_drop_rad_s_per_nm

    nyq = math.pi / ts
    pi_only = best([])
    lead = min(best([resonance.lead_biquad(z * nyq, p * nyq, ts)]) for z, p in LEADS)
    return dict(plant=bp.name, paper=paper, pi=pi_only, lead=min(lead, pi_only))


def _ok(flag: bool) -> str:
    return "yes" if flag else "**no**"


def table(rows: list[dict]) -> str:
    head = ("| plant | seed | crossover / optimum's | GM dB / PM ° / Ms (true plant) | drop / eq. 13's | "
            "peak τ step | overshoot | load ringing / eq. 13's (mrad/s) | verification: step / "
            "disturbance (largest difference) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['plant']} | {r['seed']} | no tuning: {r['error']} |" + " |" * 6)
            continue
        ring = "—" if math.isnan(r["ring"]) else (f"{1e3 * r['ring']:.1f} / {1e3 * r['ring_paper']:.1f} "
                                                  f"({r['ring'] / r['ring_paper']:.0%})")
        dist = "—" if math.isnan(r["verify_dist"]) else f"{r['verify_dist']:.1%}"
        lines.append(
            f"| {r['plant']} | {r['seed']} | {r['crossover']:.0f} / {r['crossover_opt']:.0f} "
            f"({r['crossover'] / r['crossover_opt']:.0%}) | {r['gm']:.1f} / {r['pm']:.0f} / {r['ms']:.2f} | "
            f"{r['drop']:.2f} / {r['drop_paper']:.2f} ({r['drop'] / r['drop_paper']:.2f}) | "
            f"{r['peak_torque']:.2f} | {100 * r['overshoot']:.1f} % | {ring} | {r['verify_step']:.1%} / {dist} |")
    return "\n".join(lines)


def targets(rows: list[dict]) -> list[str]:
    ok = [r for r in rows if "error" not in r]
    out = []

    def line(label, good):
        out.append(f"- {label}: {_ok(all(good) and len(ok) == len(rows))}")

    line("crossover at least 90 % of the optimum's", [r["crossover"] >= 0.9 * r["crossover_opt"] for r in ok])
    line("GM >= 10 dB, PM >= 45°, Ms <= 1.6 on the true plant",
         [r["gm"] >= 10 and r["pm"] >= 45 and r["ms"] <= 1.6 for r in ok])
    worst = max((r["drop"] / r["drop_paper"] for r in ok if r["plant"] in DROP_PLANTS), default=math.nan)
    line(f"speed drop at most 1/2.5 of eq. 13's on rigid, elastic, light (worst {worst:.2f}, "
         "target 0.40)", [r["drop"] <= r["drop_paper"] / 2.5 for r in ok if r["plant"] in DROP_PLANTS])
    line("speed drop never worse than eq. 13's", [r["drop"] <= r["drop_paper"] for r in ok])
    line("the largest step within the torque (never clipped), overshoot <= 5 %",
         [r["peak_torque"] < 1.0 and r["overshoot"] <= 0.05 for r in ok])
    line("load ringing on heavy, flexible, three-mass at most 10 % of eq. 13's or below 0.1 % of the step",
         [r["ring"] <= 0.1 * r["ring_paper"] or r["ring"] < 1e-3 * LIMITS.max_step_rad_s
          for r in ok if r["plant"] in RING_PLANTS])
    worst_v = max(max(r["verify_step"], 0.0 if math.isnan(r["verify_dist"]) else r["verify_dist"]) for r in ok)
    line(f"verification, predicted against measured, within 10 % on each figure (worst {worst_v:.1%})",
         [r["verify_step"] <= 0.1 and (math.isnan(r["verify_dist"]) or r["verify_dist"] <= 0.1) for r in ok])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.stiffness", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--plants", help="comma-separated subset of: " + ", ".join(p.name for p in PLANTS))
    ap.add_argument("--write", action="store_true", help="write the table into benchmarks/README.md")
    ap.add_argument("--bound", action="store_true", help="the smallest drop any PI (with a lead) reaches")
    args = ap.parse_args(argv)
    plants = [p for p in PLANTS if not args.plants or p.name in args.plants.split(",")]
    if args.bound:
        print("| plant | eq. 13's drop (rad/s per Nm) | best PI | best PI + lead biquad |")
        print("|---|---|---|---|")
        for bp in plants:
            b = drop_bound(bp)
            print(f"| {b['plant']} | {b['paper']:.2f} | {b['pi']:.2f} ({b['pi'] / b['paper']:.2f}) | "
                  f"{b['lead']:.2f} ({b['lead'] / b['paper']:.2f}) |", flush=True)
        return 0
    seeds = [int(s) for s in args.seeds.split(",")]
    t0 = time.perf_counter()
    rows = run(plants, seeds)
    text = "\n".join([START, f"`python -m benchmarks.stiffness` (seeds {args.seeds}, "
                      f"{time.perf_counter() - t0:.0f} s here):", "", table(rows), "",
                      "Targets (issue 13):", "", *targets(rows), END])
    print(text)
    if args.write:
        old = README.read_text()
        if START in old and END in old:
            before, rest = old.split(START, 1)
            new = before + text + rest.split(END, 1)[1]
        else:
            new = old.rstrip("\n") + "\n\n## Stiffness targets (issue 13)\n\n" + text + "\n"
        README.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
