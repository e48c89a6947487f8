"""Smoke test of the benchmark harness (benchmarks/ is not part of the suite; this is one case).

PRBS + Welch on the rigid plant: the estimated FRF must match the true one at low frequency,
and the drive's loop with the resulting tuning must follow a step.
"""


import numpy as np

# benchmarks/ is not an installed package: pyproject's pytest `pythonpath` puts the checkout first.
from benchmarks.alternatives import prbs_welch
from benchmarks.closed_loop import step_response
from benchmarks.plants import by_name
from sim.plant import frf


def test_prbs_welch_frf_matches_truth_at_low_frequency_and_tuning_tracks_a_step():
    bp = by_name("rigid")
    outcome = prbs_welch.run(bp, seed=3)  # the benchmark's settings: 8 s, 6 Welch averages
    w, h = outcome.frf
    low = (w > 5.0) & (w < 50.0)
    ratio = np.abs(h[low]) / np.abs(frf(bp.plant, w[low]))
    assert low.sum() >= 10
    assert np.all(np.abs(ratio - 1) < 0.03), ratio
    assert outcome.peak_speed < 1 and outcome.peak_travel < 1 and outcome.peak_torque <= 1
    m = step_response(bp.plant, outcome.tuning, bp.sample_time_s, step_rad_s=20.0, duration_s=0.3)
    assert not m.tripped
    assert m.settling_s < 0.1 and m.overshoot < 0.05
