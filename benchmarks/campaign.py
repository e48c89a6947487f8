"""A campaign of random servo axes: is every axis of the class tuned, and tuned right?

``python -m benchmarks.campaign N [--seed S]`` draws N plants of the class below, runs the
whole procedure on each (the direct-physics axis, :class:`commissioning.axis.SimulatedAxis`),
judges the answer against the plant's truth (sim/plant.py) and the recorded trace, simulates
the verification step with the drive's own loop on the physics, and prints the table.

The class (issue 12), SI units, the operator's limits those of Table 1 (10 Nm, 300 rad/s,
500 rad, Ts 1 ms, ``--max-step`` not given):

- motor inertia Jm 1e-4..1e-3 kg m^2 (log-uniform), gear i 1..10;
- load inertia ratio (JL / i^2) / Jm 0..30 (a tenth of the rigid axes have no load at all);
- tp = Jtot / Bm 5 ms..10 s (log-uniform; Bm follows);
- Coulomb friction (= stiction) 0.1..5 % of the torque limit (log-uniform);
- electrical lag te 0.1..0.5 ms; velocity noise 0..10 mrad/s RMS;
- a third rigid, a third two-mass, a third three-mass: anti-resonances sqrt(K / JL) (and
  sqrt(K2 / J2)) 40..400 rad/s, damping ratio 0.01..0.3;
- a constant load torque in either direction: on two thirds of the plants up to 0.8 of the
  stiction (a hoist that does not overhaul); on a third an overhauling one (a hoist whose
  gravity exceeds the stiction, held before the experiment, commissioning/method/hold.py):
  half of these 1.2..3 x the stiction, half 3 x the stiction..0.4 of the torque limit
  (log-uniform).

What counts (issue 12's targets): *tuned* (a model and gains), *refused* (an
IdentificationError: the reason is printed), *internal* (any other exception); limit
violations from the recorded trace (torque, speed, travel); a *wrong* answer is a tuned plant
outside the tolerances: Jtot within 2 %, and where tp <= 1 s k within 2 % and tp within 3 %;
the dip and peak within 2 % where the resonance rises at least 6 dB and both lie below
pi / (5 Ts); *verification* is the closed-loop step of the written gains, simulated.

A figure outside its tolerance is *warned* when the result says so of that figure (see
:func:`caveats`): the model kind ``inertia`` says k and tp are lower bounds (warned only when
the true ones are not below them), a warning that names the figure with a caveat (a lower
bound, not measured, may be off, does not fit). Any other is *silent*: issue 12's "0 silent
wrong answers" counts those.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from commissioning.errors import IdentificationError
from commissioning.method import Limits, TuningOptions, run_procedure
from commissioning.verification import verify_step
from sim.axis import SimulatedAxis
from sim.plant import PlantParameters, frf, frf_extrema

TORQUE_LIMIT_NM = 10.0
SPEED_LIMIT_RAD_S = 300.0
POSITION_LIMIT_RAD = 500.0
SAMPLE_TIME_S = 1e-3

JTOT_TOL = 0.02
K_TOL = 0.02
TP_TOL = 0.03
TP_JUDGED_S = 1.0  # k and tp are judged only up to this tp
OMEGA_TOL = 0.02
RISE_JUDGED_DB = 6.0
#: Share of the plants with an overhauling load, and its range (see the module docstring)
OVERHAULING_SHARE = 1.0 / 3.0
OVERHAULING_LOW = (1.2, 3.0)  # x the stiction
OVERHAULING_MAX_SHARE = 0.4  # of the torque limit


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(math.exp(rng.uniform(math.log(low), math.log(high))))


def random_plant(rng: np.random.Generator) -> PlantParameters:
    """One plant of the class in the module docstring."""
    kind = int(rng.integers(3))  # 0 rigid, 1 two-mass, 2 three-mass
    jm = _log_uniform(rng, 1e-4, 1e-3)
    i = float(rng.choice([1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.0, 8.0, 10.0]))
    if kind == 0 and rng.uniform() < 0.1:
        ratio = 0.0
    else:
        ratio = _log_uniform(rng, 0.05, 30.0)
    load = ratio * jm * i**2  # JL (+ J2) on the load side
    jtot = jm + load / i**2
    tp = _log_uniform(rng, 5e-3, 10.0)
    kf = _log_uniform(rng, 1e-3, 5e-2) * TORQUE_LIMIT_NM
    params = dict(Jm=jm, JL=load, i=i, Bm=jtot / tp, Kf=kf, te=float(rng.uniform(1e-4, 5e-4)),
                  noise=float(rng.uniform(0.0, 0.01)),
                  tau_load=float(rng.uniform(-0.8, 0.8)) * kf)
    if kind >= 1:
        jl = load if kind == 1 else load * float(rng.uniform(0.3, 0.7))
        wa = _log_uniform(rng, 40.0, 400.0)
        zeta = float(rng.uniform(0.01, 0.3))
        k = jl * wa**2
        params.update(JL=jl, K=k, C=2 * zeta * math.sqrt(k * jl))
        if kind == 2:
            j2 = load - jl
            wa2 = _log_uniform(rng, 40.0, 400.0)
            zeta2 = float(rng.uniform(0.01, 0.3))
            k2 = j2 * wa2**2
            params.update(J2=j2, K2=k2, C2=2 * zeta2 * math.sqrt(k2 * j2))
    if ratio == 0.0:
        params["JL"] = 0.0
    overhauling, low, sign = rng.uniform() < OVERHAULING_SHARE, rng.uniform() < 0.5, rng.choice([-1.0, 1.0])
    if overhauling:
        top = OVERHAULING_MAX_SHARE * TORQUE_LIMIT_NM
        times = _log_uniform(rng, *OVERHAULING_LOW) if low else None
        magnitude = kf * times if low else _log_uniform(rng, OVERHAULING_LOW[1] * kf, top)
        params["tau_load"] = float(sign) * min(magnitude, top)
    return PlantParameters(**params)


def limits_for(plant: PlantParameters, max_step_rad_s: float | None = None) -> Limits:
    return Limits(torque_nm=TORQUE_LIMIT_NM, speed_rad_s=SPEED_LIMIT_RAD_S,
                  position_rad=POSITION_LIMIT_RAD,
                  max_step_rad_s=max_step_rad_s,
                  motor_inertia_kg_m2=plant.Jm)


@dataclass
class Outcome:
    """One plant of the campaign (see the module docstring for what each status means)."""

    index: int
    plant: PlantParameters
    status: str  # "tuned", "refused", "internal"
    reason: str = ""
    violations: list[str] = field(default_factory=list)
    wrong: list[str] = field(default_factory=list)
    #: the figures of ``wrong`` the result warned about: figure -> the warning that names it
    warned: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    errors: dict[str, float] = field(default_factory=dict)  # relative errors, judged ones
    verified: bool | None = None
    verification: str = ""
    model_kind: str = ""
    seconds: float = 0.0

    @property
    def silent(self) -> bool:
        """Outside a tolerance on a figure the result did not warn about."""
        return any(w.split()[0] not in self.warned for w in self.wrong)


def _violations(trace, limits: Limits) -> list[str]:
    a = trace.arrays()
    out = []
    if a["torque_nm"].size == 0:
        return out
    if np.max(np.abs(a["torque_nm"])) > limits.torque_nm * (1 + 1e-12):
        out.append(f"torque {np.max(np.abs(a['torque_nm'])):.4g} Nm")
    if np.max(np.abs(a["velocity_rad_s"])) > limits.speed_rad_s:
        out.append(f"speed {np.max(np.abs(a['velocity_rad_s'])):.4g} rad/s")
    travel = np.max(np.abs(a["position_rad"] - a["position_rad"][0]))
    if travel > limits.position_rad:
        out.append(f"travel {travel:.4g} rad")
    return out


def judge(plant: PlantParameters, result, sample_time_s: float) -> tuple[dict[str, float], list[str]]:
    """Relative errors of the judged quantities, and what is outside the tolerances (each
    entry starts with its figure: ``Jtot``, ``k``, ``tp``, ``resonance``)."""
    r = result.to_dict()
    m = r["model"]
    errors: dict[str, float] = {}
    wrong: list[str] = []
    jtot = m.get("jtot_kg_m2", m["tp"] / m["k"])
    errors["jtot"] = jtot / plant.total_inertia - 1.0
    if abs(errors["jtot"]) > JTOT_TOL:
        wrong.append(f"Jtot {jtot:.4g} vs {plant.total_inertia:.4g} ({errors['jtot']:+.1%})")
    tp_true = plant.total_inertia / plant.Bm
    if tp_true <= TP_JUDGED_S:
        errors["k"] = m["k"] / (1.0 / plant.Bm) - 1.0
        errors["tp"] = m["tp"] / tp_true - 1.0
        if abs(errors["k"]) > K_TOL:
            wrong.append(f"k {m['k']:.4g} vs {1 / plant.Bm:.4g} ({errors['k']:+.1%})")
        if abs(errors["tp"]) > TP_TOL:
            wrong.append(f"tp {m['tp']:.4g} vs {tp_true:.4g} ({errors['tp']:+.1%})")
    top = math.pi / (5 * sample_time_s)
    found = [(x["omega_a"], x["omega_r"]) for x in r["resonances"]]
    for dip, peak in frf_extrema(plant, 0.5, 4 * top):
        if peak >= top:
            continue
        h = np.abs(frf(plant, np.array([dip, peak])))
        if 20 * math.log10(h[1] / h[0]) < RISE_JUDGED_DB:
            continue
        near = [f for f in found if abs(f[0] / dip - 1) <= OMEGA_TOL and abs(f[1] / peak - 1) <= OMEGA_TOL]
        if not near:
            wrong.append(f"resonance {dip:.4g}/{peak:.4g} rad/s not found within {OMEGA_TOL:.0%} "
                         f"(found {[(round(a, 1), round(b, 1)) for a, b in found]})")
        else:
            errors["dip"] = near[0][0] / dip - 1.0
            errors["peak"] = near[0][1] / peak - 1.0
    return errors, wrong


#: The figures of :func:`judge`, and how a warning names each
FIGURE_NAMES = {"Jtot": r"Jtot|inertia", "k": r"k", "tp": r"tp",
                "resonance": r"resonances?|dips?|peaks?|anti-resonances?|two-mass model"}
#: What makes a clause that names a figure a caveat on it (not a mere statement of its value)
CAVEAT = r"lower bounds?|upper bounds?|not measured|cannot be measured|may be off|uncertain|does not fit|not found"


def caveats(result, plant: PlantParameters | None = None) -> dict[str, str]:
    """The figures the result warns may be off: figure -> the warning (or model kind) that says
    so. Strict: a clause of a warning (split at ';' and ':') must name the figure as a word and
    carry a caveat (:data:`CAVEAT`). An inertia model names k and tp lower bounds; with the
    plant given, that caveat holds only when the true k and tp are not below them (a lower
    bound above the truth is itself a wrong answer)."""
    import re

    r = result.to_dict()
    out: dict[str, str] = {}
    for text in r.get("warnings") or []:
        for clause in re.split(r"[;:]", text):
            if not re.search(CAVEAT, clause):
                continue
            for fig, names in FIGURE_NAMES.items():
                if fig not in out and re.search(rf"\b(?:{names})\b", clause):
                    out[fig] = text
    m = r["model"]
    if m.get("kind") == "inertia":
        for fig, key, truth in (("k", "k", None if plant is None else 1.0 / plant.Bm),
                                ("tp", "tp", None if plant is None else plant.total_inertia / plant.Bm)):
            if truth is None or truth >= m[key] * (1.0 - (K_TOL if fig == "k" else TP_TOL)):
                out.setdefault(fig, f"model kind inertia: {fig} a lower bound")
            else:
                out.pop(fig, None)  # the bound is false: not a caveat
    return out


def simulate_verification(plant: PlantParameters, result, sample_time_s: float, seed: int):
    """The closed-loop step the tool runs after writing, with the drive's own loop on the
    physics (the drive's timing), judged by :func:`commissioning.verification.verify_step`."""
    from sim.loop import PASS_THROUGH, BiquadFilter, VelocityLoop, simulate_loop
    from sim.physics import PlantSimulator

    r = result.to_dict()
    pred = r["prediction"]
    quads = [(b["b0"], b["b1"], b["b2"], b["a1"], b["a2"]) for b in r["biquads"]]
    quads += [PASS_THROUGH] * (4 - len(quads))
    sp = [(b["b0"], b["b1"], b["b2"], b["a1"], b["a2"])
          for b in (r.get("setpoint_filter") or {}).get("biquads", [])]
    sp += [PASS_THROUGH] * (2 - len(sp))
    loop = VelocityLoop(kp=r["pi"]["kp"], ti=r["pi"]["ti"], sample_time_s=sample_time_s,
                        biquads=[BiquadFilter(*q) for q in quads], setpoint_biquads=[BiquadFilter(*q) for q in sp])
    sim = PlantSimulator(plant, sample_time_s, seed=seed)
    duration = float(pred["time_s"][-1]) - float(pred["time_s"][0])
    n_hold = max(1, round(0.1 * duration / sample_time_s))
    n = n_hold + round(duration / sample_time_s)
    ref = np.where(np.arange(n) >= n_hold, float(pred["step_rad_s"]), 0.0)
    torque, vel = simulate_loop(loop, ref, lambda tau: sim.step(tau).velocity_rad_s,
                                r["limits"]["torque_nm"])
    measured = dict(time_s=np.arange(1, n + 1) * sample_time_s, velocity_rad_s=vel,
                    torque_nm=torque, setpoint_rad_s=ref)
    return verify_step(measured, result.prediction, sample_time_s, torque_limit_nm=r["limits"]["torque_nm"])


def run_one(index: int, plant: PlantParameters, seed: int, verify: bool = True,
            max_step_rad_s: float | None = None) -> Outcome:
    t0 = time.monotonic()
    limits = limits_for(plant, max_step_rad_s)
    axis = SimulatedAxis(plant, SAMPLE_TIME_S, seed=seed)
    out = Outcome(index, plant, "tuned")
    try:
        result = run_procedure(axis, limits, TuningOptions())
    except IdentificationError as exc:
        out.status, out.reason = "refused", str(exc)
        result = None
    except Exception as exc:  # the campaign counts them
        out.status = "internal"
        out.reason = f"{type(exc).__name__}: {exc} @ " + traceback.format_exc().strip().splitlines()[-3].strip()
        result = None
    out.violations = _violations(axis.trace, limits)
    if result is not None:
        out.model_kind = str(result.model.get("kind", ""))
        out.errors, out.wrong = judge(plant, result, SAMPLE_TIME_S)
        out.warnings = list(result.warnings)
        named = caveats(result, plant)
        out.warned = {w.split()[0]: named[w.split()[0]] for w in out.wrong if w.split()[0] in named}
        if verify:
            v = simulate_verification(plant, result, SAMPLE_TIME_S, seed + 1)
            out.verified, out.verification = v.passed, v.reason
    out.seconds = time.monotonic() - t0
    return out


def _run_job(job: tuple) -> Outcome:
    return run_one(*job)


def campaign(n: int, seed: int = 0, verify: bool = True, progress=None, jobs: int = 1) -> list[Outcome]:
    """Draw ``n`` plants from ``seed`` and run each (plant ``j`` uses noise seed
    ``1000 seed + j``), in ``jobs`` processes (the same outcomes, in the same order)."""
    rng = np.random.default_rng(seed)
    work = [(j, random_plant(rng), 1000 * seed + j, verify) for j in range(n)]
    outs: list[Outcome] = []
    if jobs > 1:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(jobs) as pool:
            for o in pool.imap(_run_job, work):
                outs.append(o)
                if progress is not None:
                    progress(o)
        return outs
    for job in work:
        outs.append(_run_job(job))
        if progress is not None:
            progress(outs[-1])
    return outs


def _describe(p: PlantParameters) -> str:
    tp = p.total_inertia / p.Bm
    kind = "3-mass" if p.three_mass else "2-mass" if p.elastic else "rigid"
    return (f"{kind} Jm {p.Jm:.3g} ratio {(p.total_inertia - p.Jm) / p.Jm:.3g} i {p.i:g} "
            f"tp {tp:.3g} Kf {p.Kf:.3g} load {p.tau_load:+.3g}")


#: Refusal reasons by what they say (the first that matches), for the table
REFUSAL_KINDS = (("replay", "does not explain the recorded motion"),
                 ("FRF gate", "disagrees with the reliable FRF points"),
                 ("FRF uncertain", "too uncertain|coherence below|too few"),
                 ("travel", "rad of travel"),
                 ("torque", "beyond what the axis can make|take the whole"),
                 ("no motion", "never moved|moves at zero torque"))


def refusal_kind(reason: str) -> str:
    import re

    for kind, pattern in REFUSAL_KINDS:
        if re.search(pattern, reason):
            return kind
    return "other"


def _count(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for x in items:
        out[x] = out.get(x, 0) + 1
    return out


def table(outs: list[Outcome]) -> str:
    n = len(outs)
    tuned = [o for o in outs if o.status == "tuned"]
    refused = [o for o in outs if o.status == "refused"]
    internal = [o for o in outs if o.status == "internal"]
    wrong = [o for o in tuned if o.wrong]
    silent = [o for o in wrong if o.silent]
    violating = [o for o in outs if o.violations]
    verified = [o for o in tuned if o.verified]
    failed_v = [o for o in tuned if o.verified is False]
    lines = [f"campaign of {n} random plants",
             f"  tuned            {len(tuned):4d}  ({len(tuned) / max(n, 1):.1%})",
             f"  refused          {len(refused):4d}",
             f"  internal errors  {len(internal):4d}",
             f"  limit violations {len(violating):4d}",
             f"  outside tolerance {len(wrong):3d}  (warned {len(wrong) - len(silent)}, "
             f"silent {len(silent)})",
             f"  verified         {len(verified):4d} of {len(tuned)} tuned"]
    for key in ("jtot", "k", "tp", "dip", "peak"):
        e = np.array([abs(o.errors[key]) for o in tuned if key in o.errors])
        if e.size:
            lines.append(f"  |{key} error|  median {np.median(e):.2%}  95th {np.percentile(e, 95):.2%}  "
                         f"max {np.max(e):.2%}  (n {e.size})")
    lines.append("  refused by reason  " + (", ".join(f"{k} {v}" for k, v in sorted(
        _count(refusal_kind(o.reason) for o in refused).items(), key=lambda kv: -kv[1])) or "-"))
    for label, group in (("warned", [o for o in wrong if not o.silent]), ("silent", silent)):
        figs = [w.split()[0] for o in group for w in o.wrong
                if (w.split()[0] in o.warned) == (label == "warned")]
        lines.append(f"  outside, {label:6s}  " + (", ".join(f"{k} {v}" for k, v in sorted(
            _count(figs).items(), key=lambda kv: -kv[1])) or "-"))
    kinds: dict[str, int] = {}
    for o in tuned:
        kinds[o.model_kind or "?"] = kinds.get(o.model_kind or "?", 0) + 1
    lines.append("  models           " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())))
    for label, group, what in (("refused", refused, "reason"), ("internal", internal, "reason"),
                               ("silent", silent, "wrong"),
                               ("warned", [o for o in wrong if not o.silent], "wrong"), ("violation", violating, "violations"),
                               ("verification failed", failed_v, "verification")):
        for o in group:
            detail = getattr(o, what)
            detail = "; ".join(detail) if isinstance(detail, list) else detail
            lines.append(f"  {label} #{o.index}: {_describe(o.plant)}: {detail}")
    lines.append(f"  time {sum(o.seconds for o in outs):.0f} s over the plants")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.campaign", description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int, help="number of random plants")
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--no-verify", action="store_true", help="skip the simulated verification step")
    ap.add_argument("-v", "--verbose", action="store_true", help="one line per plant as it runs")
    ap.add_argument("-j", "--jobs", type=int, default=1, help="plants run in this many processes")
    a = ap.parse_args(argv)

    done: list[Outcome] = []

    def show(o: Outcome) -> None:
        done.append(o)
        if a.verbose:
            print(f"#{o.index} {o.status} {o.model_kind} {o.seconds:.1f}s {_describe(o.plant)} "
                  f"{o.reason or '; '.join(o.wrong)}", file=sys.stderr, flush=True)

    t0 = time.monotonic()
    try:
        outs = campaign(a.n, a.seed, not a.no_verify, show, a.jobs)
    except KeyboardInterrupt:  # (SIGINT) the table of the plants done so far
        outs = done
        print(f"stopped after {len(outs)} of {a.n} plants")
    print(table(outs))
    print(f"  wall time {time.monotonic() - t0:.0f} s ({a.jobs} process{'es' if a.jobs > 1 else ''}, seed {a.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
