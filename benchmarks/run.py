"""``python -m benchmarks.run``: every method on every plant; the table into README.md, a plot.

Options: ``--plants rigid,elastic`` and ``--methods prbs,relay`` to run a subset (then the
README is left alone unless ``--write``), ``--seed N``, ``--no-cycle-rate``.
The full run takes about a minute here (15 s of it the `commission --simulate` subprocess).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from commissioning.errors import CommissioningError
from sim.plant import dc_gain, frf, frf_extrema, time_constant

from . import design as design_module
from .alternatives import chirp, ideal, optimum, ours, prbs_welch, relay
from .closed_loop import (
    DisturbanceMetrics,
    StepMetrics,
    disturbance_response,
    step_response,
    true_margins,
)
from .common import LIMITS, Outcome, method_grid
from .plants import PLANTS, check

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PLOT = Path(__file__).resolve().parent / "results.png"
START, END = "<!-- benchmarks:start -->", "<!-- benchmarks:end -->"

METHODS = {  # key: (runner, label)
    "ours": (ours.run, "this tool (default)"),
    "ours-paper-rule": (ours.run_paper_rule, "this tool (eq. 13 PI)"),
    "ours-paper": (ours.run_paper, "this tool (paper mode)"),
    "prbs": (prbs_welch.run, "PRBS + Welch H1"),
    "chirp": (chirp.run, "chirp (swept sine)"),
    "relay": (relay.run, "relay + Ziegler-Nichols"),
    "ideal": (ideal.run, "ideal (true model)"),
    "ideal-pi": (ideal.run_without_filters, "ideal, PI only (no filters)"),
    "optimum": (optimum.run, "optimum (true plant, brute force)"),
}


@dataclass
class Row:
    plant: str
    outcome: Outcome
    step: StepMetrics | None
    errors: dict[str, float | str | None]
    record: tuple | None
    margins: object | None = None  # commissioning.method.margins.Margins on the true plant
    disturbance: DisturbanceMetrics | None = None


_TRUE_PAIRS: dict[str, list[tuple[float, float]]] = {}


def true_pairs(bp) -> list[tuple[float, float]]:
    """The true (dip, peak) pairs inside the method's grid, computed once per plant."""
    if bp.name not in _TRUE_PAIRS:
        grid = method_grid(bp.sample_time_s)
        _TRUE_PAIRS[bp.name] = frf_extrema(bp.plant, grid[0], grid[-1])
    return _TRUE_PAIRS[bp.name]


def identification_errors(bp, outcome: Outcome) -> dict[str, float | str | None]:
    """Relative errors (fractions) of k, tp, and the worst dip and peak against the truth.

    k and tp against 1/Bm and Jtot/Bm; the dips and peaks against the extrema of the true FRF
    inside the grid, each true pair matched with the estimated pair nearest to it; a true pair
    with no estimate within 30 % is "missed", an estimated pair with no true one "spurious".
    """
    t = outcome.tuning
    out: dict[str, float | str | None] = {"k": None, "tp": None, "dip": None, "peak": None}
    if t is None or t.k is None:
        return out
    out["k"] = t.k / dc_gain(bp.plant) - 1
    out["tp"] = t.tp_s / time_constant(bp.plant) - 1
    truth = true_pairs(bp)
    if not t.looked_for_pairs:
        return out
    est = list(t.resonances)
    if not truth:
        if est:
            out["dip"] = out["peak"] = f"{len(est)} spurious"
        return out
    worst_a = worst_r = 0.0
    for wa, wr in truth:
        near = [p for p in est if abs(p[1] / wr - 1) < 0.3 or abs(p[0] / wa - 1) < 0.3]
        if not near:
            out["dip"] = out["peak"] = "missed"
            return out
        pa, pr = min(near, key=lambda p: abs(math.log(p[1] / wr)))
        worst_a = max(worst_a, pa / wa - 1, key=abs)  # signed, the largest in size
        worst_r = max(worst_r, pr / wr - 1, key=abs)
    out["dip"], out["peak"] = worst_a, worst_r
    if len(est) > len(truth):
        out["peak"] = f"{_pct(worst_r)}, {len(est) - len(truth)} spurious"
    return out


def run_all(plants, methods, seed: int, verbose: bool = True) -> list[Row]:
    rows = []
    for bp in plants:
        for key in methods:
            t0 = time.perf_counter()
            runner, label = METHODS[key]
            try:
                outcome = runner(bp, LIMITS, seed)
            except (CommissioningError, RuntimeError, ValueError) as exc:  # a result, not a crash
                outcome = Outcome(label, None, math.nan, math.nan, math.nan, math.nan, math.nan,
                                  error=f"{type(exc).__name__}: {exc}")
                if verbose:
                    traceback.print_exc()
            step = record = margins = dist = None
            if outcome.tuning is not None:
                step, record = step_response(bp.plant, outcome.tuning, bp.sample_time_s,
                                             LIMITS, seed=seed + 1, record=True)
                margins = true_margins(bp.plant, outcome.tuning, bp.sample_time_s)
                dist = disturbance_response(bp.plant, outcome.tuning, bp.sample_time_s, LIMITS,
                                            seed=seed + 1)
            rows.append(Row(bp.name, outcome, step, identification_errors(bp, outcome), record,
                            margins, dist))
            if verbose:
                print(f"{bp.name:10s} {outcome.method:26s} {time.perf_counter() - t0:5.2f} s"
                      + (f"  FAILED {outcome.error}" if outcome.error else ""), file=sys.stderr)
    return rows


# --- formatting --------------------------------------------------------------------------

def _pct(x, digits=1) -> str:
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    return f"{100 * x:+.{digits}f} %"


def table(rows: list[Row]) -> str:
    head = ("| plant | method | experiment s | peak τ / v / x | k | tp | dip | peak | "
            "GM dB / PM ° / Ms | crossover rad/s | IAE rad | overshoot | settling ms | peak τ step | "
            "residual mrad/s | load ringing mrad/s | torque ripple mNm | disturbance drop rad/s | "
            "disturbance IAE mrad | analysis ms |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        o, s, e = r.outcome, r.step, r.errors
        peaks = "—" if o.experiment_s == 0 or math.isnan(o.experiment_s) else (
            f"{o.peak_torque:.2f} / {o.peak_speed:.2f} / {o.peak_travel:.2f}")
        exp = "—" if o.experiment_s == 0 or math.isnan(o.experiment_s) else f"{o.experiment_s:.2f}"
        if o.error:
            lines.append(f"| {r.plant} | {o.method} | {exp} | {peaks} | no tuning: {o.error} |"
                         + " |" * 15)
            continue
        if s.tripped:
            cl = "over-speed trip | — | — | — | — | — | —"
        else:
            settle = "never" if math.isinf(s.settling_s) else f"{1e3 * s.settling_s:.0f}"
            ring = "—" if math.isnan(s.load_ringing_rad_s) else f"{1e3 * s.load_ringing_rad_s:.1f}"
            cl = (f"{s.iae_rad:.2f} | {100 * s.overshoot:.1f} % | {settle} | {s.peak_torque:.2f} | "
                  f"{1e3 * s.residual_rad_s:.2f} | {ring} | {1e3 * s.torque_ripple_nm:.2f}")
        mg = r.margins
        gm = "∞" if math.isinf(mg.gain_margin_db) else f"{mg.gain_margin_db:.1f}"
        pm = "∞" if math.isinf(mg.phase_margin_deg) else f"{mg.phase_margin_deg:.0f}"
        wc = "—" if mg.crossover_rad_s is None else f"{mg.crossover_rad_s:.0f}"
        di = r.disturbance
        dist = "— | —" if di is None else f"{di.peak_drop_rad_s:.2f} | {1e3 * di.iae_rad:.1f}"
        lines.append(f"| {r.plant} | {o.method} | {exp} | {peaks} | {_pct(e['k'])} | "
                     f"{_pct(e['tp'])} | {_pct(e['dip'])} | {_pct(e['peak'])} | {gm} / {pm} / "
                     f"{mg.sensitivity_peak:.2f} | {wc} | {cl} | {dist} | {1e3 * o.analysis_s:.1f} |")
    return "\n".join(lines)


def _worst_id_error(e) -> float:
    vals = [abs(v) for v in e.values() if isinstance(v, float)]
    if any(isinstance(v, str) for v in e.values()):
        return math.inf
    return max(vals) if vals else math.nan


MEASURES = [  # (label, key(row) -> value, lower is better), over the non-ideal methods
    ("shortest experiment", lambda r: r.outcome.experiment_s),
    ("smallest worst identification error (k, tp, dip, peak)", lambda r: _worst_id_error(r.errors)),
    ("lowest IAE", lambda r: r.step.iae_rad if r.step else math.nan),
    ("shortest settling", lambda r: r.step.settling_s if r.step else math.nan),
    ("lowest residual oscillation", lambda r: r.step.residual_rad_s if r.step else math.nan),
    ("smallest speed drop under a load-torque step", lambda r: r.disturbance.peak_drop_rad_s
     if r.disturbance else math.nan),
]


TIE_RTOL = 0.05  # values within 5 % of the best count as a tie (one seed: differences below are noise)


def winners(rows: list[Row]) -> list[str]:
    """For each measure, which method is best on which plants (the ideals left out).

    Every method within ``TIE_RTOL`` of the best value shares the win.
    """
    lines = []
    plants = list(dict.fromkeys(r.plant for r in rows))
    for label, key in MEASURES:
        wins: dict[str, list[str]] = {}
        for p in plants:
            cands = [(key(r), r.outcome.method) for r in rows
                     if r.plant == p and not r.outcome.method.startswith(("ideal", "optimum"))
                     and r.outcome.error is None]
            cands = [c for c in cands if not math.isnan(c[0])]
            if cands:
                best = min(c[0] for c in cands)
                for v, m in cands:
                    if v <= best * (1 + TIE_RTOL) or v == best:
                        wins.setdefault(m, []).append(p)
        text = "; ".join(f"{m} on {', '.join(ps)}" for m, ps in wins.items())
        lines.append(f"- {label}: {text}")
    return lines


def section(rows: list[Row], cycle_rate: str | None, runtime_s: float, seed: int) -> str:
    return "\n".join([
        START,
        (f"`python -m benchmarks.run` (seed {seed}, {runtime_s:.0f} s here; settings and sources "
        "in [benchmarks/README.md](benchmarks/README.md)). Limits for every method: torque 10 Nm, "
        "speed 300 rad/s, travel 500 rad, largest step 200 rad/s, Jm 2.8e-4 kg m²; Ts 1 ms "
        "(0.5 ms on `stiff`). Peaks are fractions of the limits. Identification errors are "
        "relative to the truth of `sim/plant.py` (k = 1/Bm, tp = Jtot/Bm, dip/peak = extrema "
        "of the true FRF; the worst pair). Closed loop: the drive's own loop (`sim/loop.py`) on "
        "the plant, a 0 → 200 rad/s step from rest, 0.8 s; peak τ step its largest torque (a "
        "fraction of the limit: 1.00 is the clip); residual and ripple are RMS over "
        "the last 0.2 s; load ringing the residual oscillation of the load's speed (x gear) after "
        "the step (`residual_oscillation` from 60 ms, 0.7 x lowest dip to 1.5 x highest peak); "
        "GM/PM/Ms and the crossover are the loop's on the true sampled plant (the method's "
        "margin code, one cycle of delay). Disturbance: at 100 rad/s, a 1 Nm braking torque "
        "step joins the loop's torque (as the CSV torque offset does); its largest speed drop "
        "and the IAE over 0.5 s. The FRF-based rows (PRBS, chirp, ideal) use the same filter and PI "
        f"design: {design_module.DESIGN_SOURCE}. \"ideal, PI only\" is the same design on the "
        "true FRF with no filters, a reference for what the filters add or cost; \"eq. 13 PI\" "
        "is the tool's default mode with `--pi-rule paper` (the paper's rule, no set-point "
        "filter); \"optimum\" the best PI, filters and set-point filter under the same "
        "constraints on the true plant, by brute force (`benchmarks/alternatives/optimum.py`)."),
        "",
        table(rows),
        "",
        ("Best per plant (the two ideals and the optimum left out, ties within 5 %; computed by "
         "the run):"),
        "",
        *winners(rows),
        "",
        *( [f"Cycle rate:\n\n{cycle_rate}", ""] if cycle_rate else [] ),
        "![benchmark results](benchmarks/results.png)",
        END,
    ])


def write_readme(text: str, path: Path = README) -> None:
    """Replace what stands between the markers (add them at the end if missing)."""
    old = path.read_text() if path.exists() else ""
    if START in old and END in old:
        before, rest = old.split(START, 1)
        _, after = rest.split(END, 1)
        new = before + text + after
    else:
        new = old + ("\n" if old and not old.endswith("\n") else "") + "\n" + text + "\n"
    path.write_text(new)


def plot(rows: list[Row], plants, path: Path = PLOT) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colour = {label: f"C{i}" for i, (_, label) in enumerate(METHODS.values())}
    fig, axes = plt.subplots(2, len(plants), figsize=(4.2 * len(plants), 7.5), squeeze=False)
    for j, bp in enumerate(plants):
        ax_f, ax_s = axes[0, j], axes[1, j]
        grid = method_grid(bp.sample_time_s)
        ax_f.loglog(grid, np.abs(frf(bp.plant, grid)), "k", lw=3, alpha=0.3, label="true")
        for r in rows:
            if r.plant != bp.name:
                continue
            o = r.outcome
            if o.frf is not None and not o.method.startswith("ideal"):
                ax_f.loglog(o.frf[0], np.abs(o.frf[1]), lw=0.9, color=colour[o.method],
                            label=o.method)
            if r.record is not None:
                t, ref, w, _ = r.record
                ax_s.plot(t, w, lw=0.9, color=colour[o.method], label=o.method)
        ax_s.plot(t, ref, "k--", lw=0.8)
        ax_f.set_title(f"{bp.name}: |FRF| (rad/s)/Nm")
        ax_f.set_xlabel("ω rad/s")
        ax_s.set_title(f"{bp.name}: step response, motor speed")
        ax_s.set_xlabel("t s")
        ax_s.set_xlim(0, 0.5)
        ax_s.set_ylim(-10, 1.3 * LIMITS.max_step_rad_s)
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0])
    ap.add_argument("--plants", help="comma-separated subset of: " + ", ".join(p.name for p in PLANTS))
    ap.add_argument("--methods", help="comma-separated subset of: " + ", ".join(METHODS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--write", action="store_true", help="write README and plot even for a subset")
    ap.add_argument("--no-cycle-rate", action="store_true")
    args = ap.parse_args(argv)
    check(true_pairs)
    plants = [p for p in PLANTS if not args.plants or p.name in args.plants.split(",")]
    methods = list(METHODS) if not args.methods else args.methods.split(",")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        ap.error(f"unknown method {unknown[0]!r}")
    t0 = time.perf_counter()
    rows = run_all(plants, methods, args.seed)
    cycle_rate = None
    if not args.no_cycle_rate:
        from .cycle_rate import measure
        cycle_rate = measure()
    runtime = time.perf_counter() - t0
    text = section(rows, cycle_rate, runtime, args.seed)
    print(text)
    if args.write or (not args.plants and not args.methods):
        write_readme(text)
        plot(rows, plants)
        print(f"wrote {README} and {PLOT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
