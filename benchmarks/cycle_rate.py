"""Cycle rate of ``commission --simulate`` against a bare python-can lockstep loop, and the
wall time of whole runs against their machine time.

All is timed in the same benchmark run, on the same machine, and reported as ratios:

- bare: python-can only, two ``virtual`` buses on one channel, the "drive" in a thread that
  answers every SYNC with TPDO1 and TPDO2; the master sends RPDO1 and SYNC and waits for both
  TPDOs (the shape of a lockstep cycle, without canopen, cantools or physics);
- the cycle loop: the tool's own torque axis (``DriveSession.torque_axis``: canopen, the
  compiled PDOs, the per-cycle check) against the simulated drive in lockstep (canopen
  ``LocalNode``, its PDO engine, the CiA 402 state machine, the plant physics), the cycles
  alone;
- the whole run: ``commission run --simulate --yes`` in a subprocess per preset (the built-in
  simulated drive in lockstep, the whole procedure, the write, the verification step, the
  figures), cycles counted from its outputs (trace.csv and verification.csv), divided by the
  wall time of the whole process (start-up and imports included); and that wall time against
  the experiment's machine time (its cycles times Ts).

The machine is shared, and a loaded one slows a loop of thread hand-overs by a factor of up to
three from one second to the next: the bare loop and the cycle loop run alternately
:data:`REPEATS` times and the best of each (the least disturbed) is the figure; the whole runs
are compared with the best bare loop too.
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can

BARE_CYCLES = 3000
LOOP_CYCLES = 3000
REPEATS = 4
COMMISSION_TIMEOUT_S = 150.0
PRESETS = ("rigid", "elastic")


def bare_lockstep_rate(cycles: int = BARE_CYCLES) -> float:
    """Cycles/s of RPDO + SYNC out, TPDO1 + TPDO2 back, drive in a thread (python-can only)."""
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    master = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    drive = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    stop = threading.Event()

    def serve() -> None:
        tpdo1 = can.Message(arbitration_id=0x181, data=bytes(7), is_extended_id=False)
        tpdo2 = can.Message(arbitration_id=0x281, data=bytes(8), is_extended_id=False)
        while not stop.is_set():
            msg = drive.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == 0x080:
                drive.send(tpdo1)
                drive.send(tpdo2)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    rpdo = can.Message(arbitration_id=0x201, data=bytes(7), is_extended_id=False)
    sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
    try:
        t0 = time.perf_counter()
        for _ in range(cycles):
            master.send(rpdo)
            master.send(sync)
            got = 0
            while got < 2:
                msg = master.recv(timeout=1.0)
                if msg is None:
                    raise TimeoutError("the bare loop's drive thread did not answer")
                got += msg.arbitration_id in (0x181, 0x281)
        return cycles / (time.perf_counter() - t0)
    finally:
        stop.set()
        thread.join(timeout=1.0)
        master.shutdown()
        drive.shutdown()


def cycle_loop_rate(cycles: int = LOOP_CYCLES, preset: str = "elastic") -> float:
    """Cycles/s of the tool's torque axis against the simulated drive in lockstep (cycles only)."""
    from commissioning.bus.session import DriveSession
    from sim.drive import SimulatedDrive
    from sim.plant import load_plant

    channel = f"bench-{uuid.uuid4().hex[:8]}"
    with SimulatedDrive(load_plant(preset), channel, interface="virtual", seed=1):
        bus = can.Bus(interface="virtual", channel=channel)
        try:
            with DriveSession(bus, pacing="lockstep") as session:
                session.connect()
                axis = session.torque_axis()
                t0 = time.perf_counter()
                for k in range(cycles):
                    axis.apply(0.2 * math.sin(0.01 * k))
                rate = cycles / (time.perf_counter() - t0)
                session.safe_stop()
        finally:
            bus.shutdown()
    return rate


def _rows(path: Path) -> int:
    if not path.exists():
        return 0
    with path.open() as fh:
        return max(0, sum(1 for _ in csv.reader(fh)) - 1)


def commission_run(preset: str = "elastic") -> dict:
    """A whole ``commission run --simulate --yes --plant PRESET``: cycles, experiment cycles,
    wall s, how it ended.

    A run that ends with an error after the experiment (a failed verification, exit 9) still
    ran its cycles: it is counted, and the ending is reported with the rate.
    """
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "commissioning.cli", "run", "--simulate", "--plant", preset,
               "--yes", "--out", str(out)]
        env = dict(os.environ, MPLBACKEND="Agg")
        cpu0 = _children_cpu_s()
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=COMMISSION_TIMEOUT_S,
                              env=env, check=False)
        wall = time.perf_counter() - t0
        cpu = _children_cpu_s() - cpu0
        ending = "exit 0"
        if proc.returncode != 0:
            last = (proc.stderr.strip() or proc.stdout.strip()).splitlines()[-1:] or ["?"]
            ending = f"exit {proc.returncode}: {last[0].split(' (outputs in')[0][:160]}"
        experiment = _rows(out / "trace.csv")
        cycles = experiment + _rows(out / "verification.csv")
        figures = sorted(p.name for p in out.glob("*.png")) if out.exists() else []
    if cycles == 0:
        raise RuntimeError(f"commission wrote no trace ({ending})")
    return {"preset": preset, "cycles": cycles, "experiment_cycles": experiment, "wall_s": wall,
            "cpu_s": cpu, "ending": ending, "figures": figures}


def _children_cpu_s() -> float:
    """CPU time (user + system) of the ended child processes so far, theirs included, s."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def measure(sample_time_s: float = 1e-3) -> str:
    """Lines for the README (a list): the rates and their ratios, the wall time per preset, or
    why one was not measured."""
    bares, loops = [], []
    try:
        for _ in range(REPEATS):
            bares.append(bare_lockstep_rate())
            loops.append(cycle_loop_rate())
    except (can.CanError, OSError, TimeoutError) as exc:  # reported in the README line
        return f"- not measured (the loops failed: {type(exc).__name__}: {exc})"
    runs = []
    for preset in PRESETS:
        try:
            runs.append(commission_run(preset))
        except (OSError, RuntimeError, subprocess.TimeoutExpired) as exc:
            runs.append({"preset": preset, "error": f"{type(exc).__name__}: {exc}"})
    bare, loop = max(bares), max(loops)
    lines = [f"bare python-can lockstep loop {bare:,.0f} cycles/s, the tool's cycle loop against the "
             f"simulated drive {loop:,.0f} cycles/s (best of {REPEATS} alternating runs of "
             f"{LOOP_CYCLES}; all: {', '.join(f'{x:,.0f}' for x in bares)} and "
             f"{', '.join(f'{x:,.0f}' for x in loops)}): ratio {loop / bare:.2f}."]
    for r in runs:
        if "error" in r:
            lines.append(f"`commission run --simulate --plant {r['preset']}` not measured ({r['error']})")
            continue
        rate = r["cycles"] / r["wall_s"]
        machine = r["experiment_cycles"] * sample_time_s
        lines.append(
            f"`commission run --simulate --plant {r['preset']} --yes` {r['cycles']} cycles in "
            f"{r['wall_s']:.2f} s, the whole process ({r['ending']}; figures "
            f"{', '.join(r['figures']) or 'none'}): {rate:,.0f} cycles/s, ratio {rate / bare:.2f} "
            f"to the bare loop; wall time {r['wall_s'] / machine:.2f} of the experiment's "
            f"{machine:.2f} s of machine time; CPU {r['cpu_s']:.2f} s (the plot worker's included).")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines.append(f"Machine: {os.cpu_count()} cores, load average {load:.1f} at the end.")
    return "\n".join(f"- {line}" for line in lines)


if __name__ == "__main__":
    print(measure())
