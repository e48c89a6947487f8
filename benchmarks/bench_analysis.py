"""Benchmark: the analysis (phases i-iv) of a recorded 10 s trace at 1 kHz, to the gains.

Target: under 0.2 s on this machine. Not a timed test: run ``python benchmarks/bench_analysis.py``.
The trace is a real experiment on the elastic preset (the slower case: one resonance pair to
refine), padded with zero-torque rest to 10 s, rebuilt from its columns as from trace.csv.
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import LIMITS as TABLE_1
from commissioning.axis import Trace
from commissioning.method import Limits, TuningOptions, analyze_trace, run_experiment
from sim.axis import SimulatedAxis
from sim.plant import load_plant

TS = 1e-3
LIMITS = Limits(**dataclasses.asdict(TABLE_1))  # Table 1's, as every benchmark's
TARGET_S = 0.2


def recorded_trace(plant: str = "elastic", duration_s: float = 10.0, seed: int = 1) -> Trace:
    axis = SimulatedAxis(load_plant(plant), TS, seed=seed)
    run_experiment(axis, LIMITS, TuningOptions())  # the experiment's samples are in axis.trace
    while len(axis.trace) * TS < duration_s:
        axis.apply(0.0)  # still labelled with the last phase: rest
    out = Trace()
    for c in Trace.COLUMNS:
        setattr(out, c, list(getattr(axis.trace, c)))
    return out


def main(repeats: int = 20) -> int:
    rows = []
    for plant in ("rigid", "elastic"):
        trace = recorded_trace(plant)
        analyze_trace(trace, TS, LIMITS)  # warm-up (imports, caches)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            result = analyze_trace(trace, TS, LIMITS)
            times.append(time.perf_counter() - t0)
        rows.append((plant, len(trace), min(times), statistics.median(times), max(times), result.pi))
    print(f"analysis of a recorded trace at 1 kHz to the gains ({repeats} runs, target < {TARGET_S} s)")
    print(f"{'plant':8s} {'samples':>8s} {'min s':>8s} {'median s':>9s} {'max s':>8s}  gains")
    ok = True
    for plant, n, lo, med, hi, gains in rows:
        print(f"{plant:8s} {n:8d} {lo:8.4f} {med:9.4f} {hi:8.4f}  Kp={gains['kp']:.4g} Ti={gains['ti']:.4g}")
        ok &= med < TARGET_S
    print("target met" if ok else "target NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
