"""The whole procedure on a simulated plant, run once per test session and shared by the modules
that assert on the same run (test_method_procedure, test_paper_reproduction,
test_method_elastic_loop, test_method_gate): each run is 5-15 s of CPU, and before it was
shared several modules ran the same plant, seed and options each.

A run is the plain :func:`commissioning.method.run_procedure` on a
:class:`sim.axis.SimulatedAxis` (no bus), with the phases it reported to ``progress`` kept
beside its result. Treat the result as read-only: other tests read the same object.
"""

from __future__ import annotations

import functools

from benchmarks.plants import by_name
from commissioning.method import Limits, Result, TuningOptions, run_procedure
from sim.axis import SimulatedAxis
from sim.plant import PRESETS, load_plant

TS = 1e-3
#: Table 1's limits, the operator's step 200 rad/s
LIMITS = Limits(torque_nm=10.0, speed_rad_s=300.0, position_rad=500.0, max_step_rad_s=200.0,
                motor_inertia_kg_m2=2.8e-4)


def plant_and_sample_time(name: str, extra: tuple = ()):
    """A preset of sim.plant (with the ``extra`` parameters changed), else a benchmark plant."""
    if name in PRESETS:
        return load_plant(dict(PRESETS[name], **dict(extra))), TS
    assert not extra, "extra parameters only for the presets"
    bp = by_name(name)
    return bp.plant, bp.sample_time_s


@functools.cache
def _run(name: str, seed: int, paper_mode: bool, extra: tuple, pi_rule: str):
    plant, ts = plant_and_sample_time(name, extra)
    seen: list[tuple[str, float]] = []
    result = run_procedure(SimulatedAxis(plant, ts, seed=seed), LIMITS,
                           TuningOptions(paper_mode=paper_mode, pi_rule=pi_rule),
                           progress=lambda phase, fraction: seen.append((phase, fraction)))
    return result, tuple(seen)


def tuned(name: str, seed: int, paper_mode: bool = False, extra: tuple = (), pi_rule: str = "stiff") -> Result:
    """The result of the procedure on plant ``name`` (see :func:`plant_and_sample_time`) at
    :data:`LIMITS`, noise seed ``seed``."""
    return _run(name, seed, paper_mode, tuple(extra), pi_rule)[0]


def progress_of(name: str, seed: int, paper_mode: bool = False, extra: tuple = (),
                pi_rule: str = "stiff") -> tuple[tuple[str, float], ...]:
    """The ``(phase, fraction)`` calls the same run made to its progress callback, in order."""
    return _run(name, seed, paper_mode, tuple(extra), pi_rule)[1]
