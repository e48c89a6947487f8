"""Cycle rate of a simulated lockstep run against a bare python-can lockstep loop, and the wall
time of whole runs against their machine time (issue 15's targets; the definitions are in
benchmarks/README.md, section "Cycle rate").

Three figures, each printed with what it counts:

(a) the experiment: a whole simulated run (``commission(plant=P, write=True, out=...)``, the
    library call ``commission run --simulate --yes`` makes) in this process; its rate is the
    experiment's cycles (trace.csv's rows) divided by the wall time from the experiment's first
    cycle to its last (the procedure's computations between its phases included), against the
    bare python-can lockstep loop of the same number of cycles, in the same process, run
    alternately with it :data:`REPEATS` times; the best of each is the figure (the machine is
    shared: the least disturbed run of each);
(b) the run: the same runs, from the call (the virtual bus and the simulated drive opened) to
    result.json written (after the verification step; the figures may still be drawing in their
    worker process), all the cycles it ran (the experiment's and the verification's) per wall
    second against the same bare loop; and its wall time against the experiment's machine time
    (cycles x Ts): the target is at most 0.25;
(c) the process: ``commission run --simulate --plant P --yes`` as a subprocess, from its start
    to its exit (Python's start-up, the imports, the figures and everything else included).

The bare loop: two ``virtual`` buses on one channel, the "drive" in a thread that answers every
SYNC with TPDO1 and TPDO2; the master sends RPDO1 and SYNC and waits for both TPDOs. No
canopen, no cantools, no physics: the floor python-can's own traffic sets. Two thread hand-overs
a cycle (master to drive thread, drive thread to master), as in the tool's run: there the drive
answers in the master's thread (``sim.process_data.SenderThreadDelivery``) and canopen's Notifier
thread hands the TPDOs to the master.
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can

REPEATS = 4
COMMISSION_TIMEOUT_S = 150.0
PRESETS = ("rigid", "elastic")
#: The targets of issue 15.
RATE_TARGET = 0.5
WALL_TARGET = 0.25


def bare_lockstep_rate(cycles: int) -> float:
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


def _rows(path: Path) -> int:
    if not path.exists():
        return 0
    with path.open() as fh:
        return max(0, sum(1 for _ in csv.reader(fh)) - 1)


def simulated_run(preset: str) -> dict:
    """One whole simulated run in this process (see (a) and (b) of the module docstring)."""
    from commissioning import commission

    dates: dict[str, float] = {}

    def progress(phase: str, fraction: float) -> None:
        now = time.perf_counter()
        dates.setdefault("first", now)  # the first report comes with the first cycle's phase
        if phase == "analysis":
            dates.setdefault("analysis", now)

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        cpu0 = time.process_time()
        t0, epoch0 = time.perf_counter(), time.time()
        result = commission(plant=preset, write=True, out=out, progress=progress)
        returned = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        to_result = (out / "result.json").stat().st_mtime - epoch0
        experiment = _rows(out / "trace.csv")
        cycles = experiment + _rows(out / "verification.csv")
    return {"preset": preset, "experiment_cycles": experiment, "cycles": cycles,
            "experiment_wall_s": dates["analysis"] - dates["first"], "to_result_s": to_result,
            "returned_s": returned, "cpu_s": cpu, "machine_s": experiment * result.sample_time_s}


def commission_process(preset: str) -> dict:
    """(c): ``commission run --simulate --plant PRESET --yes`` as a process: wall s, CPU s
    (its plot worker's included), cycles, how it ended."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "commissioning.cli", "run", "--simulate", "--plant", preset,
               "--yes", "--out", str(out)]
        env = dict(os.environ, MPLBACKEND="Agg")
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=COMMISSION_TIMEOUT_S,
                              env=env, check=False)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        ending = "exit 0"
        if proc.returncode != 0:
            last = (proc.stderr.strip() or proc.stdout.strip()).splitlines()[-1:] or ["?"]
            ending = f"exit {proc.returncode}: {last[0].split(' (outputs in')[0][:160]}"
        experiment = _rows(out / "trace.csv")
        cycles = experiment + _rows(out / "verification.csv")
    return {"preset": preset, "wall_s": wall, "cpu_s": r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime,
            "experiment_cycles": experiment, "cycles": cycles, "ending": ending}


def _load() -> str:
    return "load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()) if hasattr(os, "getloadavg") else "load ?"


def measure(presets=PRESETS, repeats: int = REPEATS, process: bool = True) -> str:
    """The report's lines: per preset (a), (b), (c) and the targets, and the machine's load."""
    lines = [f"Machine: {os.cpu_count()} cores, {_load()} at the start."]
    for preset in presets:
        from commissioning.errors import CommissioningError

        runs, bares, failed = [], [], []
        for _ in range(repeats):  # alternately: the run, then the bare loop of its cycles
            try:
                runs.append(simulated_run(preset))
            except CommissioningError as exc:  # a loaded machine can stall a run past a timeout
                failed.append(str(exc).split(" (data so far")[0][:140])
                continue
            bares.append(bare_lockstep_rate(runs[-1]["experiment_cycles"]))
        if failed:
            lines.append(f"{preset}: {len(failed)} of {repeats} runs failed, left out: {'; '.join(failed)}")
        if not runs:
            continue
        bare = max(bares)
        rates = [r["experiment_cycles"] / r["experiment_wall_s"] for r in runs]
        run_rates = [r["cycles"] / r["to_result_s"] for r in runs]
        walls = [r["to_result_s"] / r["machine_s"] for r in runs]
        r0 = runs[0]

        def each(key: str, runs: list = runs) -> str:
            return ", ".join(f"{r[key]:.2f}" for r in runs)

        a, b, w = max(rates) / bare, max(run_rates) / bare, min(walls)
        lines.append(
            f"{preset}: bare python-can lockstep loop of {r0['experiment_cycles']} cycles "
            f"{bare:,.0f} cycles/s (best of {repeats}: {', '.join(f'{x:,.0f}' for x in bares)}).")
        lines.append(
            f"  (a) experiment {r0['experiment_cycles']} cycles at "
            f"{', '.join(f'{x:,.0f}' for x in rates)} cycles/s (wall "
            f"{each('experiment_wall_s')} s): best / bare {a:.2f} "
            f"(target >= {RATE_TARGET}: {'met' if a >= RATE_TARGET else 'NOT met'}).")
        lines.append(
            f"  (b) run, bus open to result.json: {r0['cycles']} cycles in "
            f"{each('to_result_s')} s (returned after the figures: "
            f"{each('returned_s')} s; CPU of this process "
            f"{each('cpu_s')} s): best rate / bare {b:.2f}; wall / "
            f"machine time ({r0['machine_s']:.2f} s) {', '.join(f'{x:.2f}' for x in walls)}, best "
            f"{w:.2f} (target <= {WALL_TARGET}: {'met' if w <= WALL_TARGET else 'NOT met'}).")
        if process:
            try:
                p = commission_process(preset)
            except (OSError, subprocess.TimeoutExpired) as exc:
                lines.append(f"  (c) process not measured ({type(exc).__name__}: {exc})")
            else:
                lines.append(
                    f"  (c) process `commission run --simulate --plant {preset} --yes` ({p['ending']}): "
                    f"{p['cycles']} cycles in {p['wall_s']:.2f} s (CPU {p['cpu_s']:.2f} s, the plot "
                    f"worker's included): rate / bare {p['cycles'] / p['wall_s'] / bare:.2f}; wall / "
                    f"machine time {p['wall_s'] / (p['experiment_cycles'] * r0['machine_s'] / r0['experiment_cycles']):.2f}.")
    lines.append(f"Machine: {_load()} at the end.")
    return "\n".join(f"- {line}" if not line.startswith("  ") else f"  - {line.strip()}" for line in lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", default=",".join(PRESETS), help="plants, comma-separated")
    parser.add_argument("--repeats", type=int, default=REPEATS, help="runs and bare loops per plant")
    parser.add_argument("--no-process", action="store_true", help="skip (c), the commission subprocess")
    args = parser.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    print(measure(tuple(p for p in args.presets.split(",") if p), max(1, args.repeats), not args.no_process))
    return 0


if __name__ == "__main__":
    sys.exit(main())
