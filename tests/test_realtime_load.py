"""Realtime at 1 ms against the simulated drive on its own clock, with a CPU-bound process on
the other core: the identification targets of issue 3 hold (k 0.3 %, tp 0.5 %, dip and peak
1 %) with the late and lost cycles reported and the timing in the result, or the tool refuses
(exit 8) with the timing in the refused result. Never a worse model quietly. (The cycle runs at
real-time priority where the process may: result.json's ``timing.priority``.)

The hog is a subprocess that spins for at most :data:`HOG_S` seconds (and is killed when the
run ends)."""

from __future__ import annotations

import subprocess
import sys
import uuid

import pytest

from commissioning import commission
from commissioning.bus import open_bus
from commissioning.errors import IdentificationError
from sim.drive import SimulatedDrive
from sim.plant import dc_gain, frf_extrema, load_plant, time_constant

HOG_S = 60.0
HOG = f"import time\nt = time.monotonic() + {HOG_S}\nwhile time.monotonic() < t:\n    pass\n"


@pytest.fixture
def cpu_hog():
    p = subprocess.Popen([sys.executable, "-c", HOG])
    yield p
    p.kill()
    p.wait()


@pytest.mark.parametrize("preset", ["rigid", "elastic"])
def test_realtime_1ms_under_load_meets_the_targets_or_refuses(preset, cpu_hog, tmp_path):
    plant = load_plant(preset)
    channel = f"rt-load-{uuid.uuid4().hex[:8]}"
    drive = SimulatedDrive(plant, channel, interface="virtual", seed=2, clock="realtime")
    bus = open_bus(interface="virtual", channel=channel)
    try:
        try:
            r = commission(bus=bus, limits={"motor_inertia_kg_m2": plant.Jm, "position_rad": 100.0},
                           pacing="realtime", sample_time_s=1e-3, out=tmp_path / "out")
        except IdentificationError as exc:
            # refused, not a worse model: by the timing thresholds (the message names the bus
            # timing) or by the model's own checks on a record the timing spoiled; either way
            # the result says what the timing was
            t = exc.result.timing
            assert t["pacing"] == "realtime" and t["sample_time_ms"] == pytest.approx(1.0)
            assert t["cycles"] > 0 and t["sync_period_ms"]["max"] is not None
            assert t["priority"]
            print(f"\n{preset}: refused ({exc}); timing {t}; drive clock: {drive.clock.late} late, "
                  f"{drive.clock.free_ticks} on its own")
            return
    finally:
        bus.shutdown()
        drive.close()
    assert cpu_hog.poll() is None, "the hog ended before the run did"
    t = r.timing
    assert t["pacing"] == "realtime" and t["cycles"] > 1000
    assert t["sync_period_ms"]["p50"] == pytest.approx(1.0, rel=0.1)
    print(f"\n{preset}: timing {t}; k {r.model.k / dc_gain(plant) - 1:+.3%}, "
          f"tp {r.model.tp / time_constant(plant) - 1:+.3%}; drive clock: {drive.clock.late} late, "
          f"{drive.clock.free_ticks} on its own")
    flagged = sum(f != "" for f in r.trace.cycle_flags())
    if flagged:  # reported, and said in the warnings
        assert any("late cycle" in w for w in r.warnings)
    assert r.model.k == pytest.approx(dc_gain(plant), rel=0.003)
    assert r.model.tp == pytest.approx(time_constant(plant), rel=0.005)
    if plant.elastic:
        (wa, wr), = frf_extrema(plant)
        assert r.resonances[0].omega_a == pytest.approx(wa, rel=0.01)
        assert r.resonances[0].omega_r == pytest.approx(wr, rel=0.01)
