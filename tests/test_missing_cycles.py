"""A record that lacks a cycle of the drive (its measurement answered a SYNC the master did not
see) is found from the data alone: the position moves two cycles' worth in one row. On the
simulated physics (the drive's cycle-mean speed and its position) a complete record has none,
and taking one row out of a move is found at that row."""

from __future__ import annotations

import numpy as np

from commissioning.method.validation import missing_cycles
from sim.axis import SimulatedAxis
from sim.plant import load_plant

TS = 1e-3


def _move(preset: str) -> tuple[np.ndarray, np.ndarray]:
    axis = SimulatedAxis(load_plant(preset), TS, seed=3)
    for k in range(600):  # full torque out, coast, back
        axis.apply(5.0 if k < 40 else (-5.0 if 300 <= k < 340 else 0.0))
    cols = axis.trace.arrays()
    return cols["velocity_rad_s"], cols["position_rad"]


def test_a_complete_record_has_no_missing_cycle():
    for preset in ("rigid", "elastic"):
        v, p = _move(preset)
        assert missing_cycles(v, p, TS, 1e-5).size == 0, preset


def test_a_row_taken_out_of_a_move_is_found_there():
    for preset in ("rigid", "elastic"):
        v, p = _move(preset)
        for row in (20, 60, 320):  # accelerating, coasting, braking
            keep = np.ones(v.size, bool)
            keep[row] = False
            assert list(missing_cycles(v[keep], p[keep], TS, 1e-5)) == [row - 1], (preset, row)
