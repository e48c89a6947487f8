"""Commission a drive in realtime at each cycle of a ladder, finest first, until one holds; one
process (the tool's Python API, imported once: under emulation an import of the tool costs a
minute), the drive in another. Prints one JSON line per cycle tried:

    python tests/vcan/realtime_ladder.py --channel vcan0 --out OUT --not-holding 3,5,6,8 0.001 0.002 0.004

Each line: ``{"cycle_ms", "exit" (0: held; else the tool's exit code), "seconds", "cycles",
"lost", "late" (the trace's flags), "message" (the tool's one line), "timing" (result.json's,
when there is one)}``. A cycle does not hold when the tool stops on the bus's timing
(one of the ``--not-holding`` exit codes); the next is tried after an NMT reset node of the drive (its power-on values
and what it stored: after a cycle that did not hold, the drive may keep the session's narrowed
0x607D, which the tool warns it could not put back). Any other failure ends the ladder.
Exit status 0 when every line was written.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from collections import Counter
from pathlib import Path

import can

from commissioning import commission
from commissioning.errors import CommissioningError

#: The motor inertia of the simulated drive's plants, kg m^2 (sim-drive's presets).
MOTOR_INERTIA_KG_M2 = 2.8e-4


def _flags(trace: Path) -> dict:
    if not trace.exists():
        return {"cycles": 0, "lost": 0, "late": 0}
    with trace.open() as f:
        flags = Counter(row.get("cycle", "") for row in csv.DictReader(f))
    return {"cycles": sum(flags.values()), "lost": flags["lost"], "late": flags["late"]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--interface", default="socketcan")
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--node-id", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--not-holding", required=True, help="exit codes that say the cycle did not hold")
    parser.add_argument("cycles_s", type=float, nargs="+")
    args = parser.parse_args()
    not_holding = {int(code) for code in args.not_holding.split(",")}
    for rung, ts in enumerate(args.cycles_s):
        if rung:
            with can.Bus(interface=args.interface, channel=args.channel) as bus:
                bus.send(can.Message(arbitration_id=0, data=[0x81, args.node_id], is_extended_id=False))
            time.sleep(1.0)  # the boot-up, then PRE-OPERATIONAL with its heartbeat
        out = args.out / f"out-{ts * 1e3:g}ms"
        # 10 Nm on the bare motor passes 283 of its 314 rad/s within the two cycles a brake needs
        # at 4 ms, and 5 Nm does at 8 ms: the tool refuses such limits (exit 2)
        torque_nm = 5.0 if ts <= 4e-3 else 2.0
        lines: list[str] = []
        t0 = time.monotonic()
        try:
            # under emulation the guest stalls now and then for tens of ms: --tpdo-timeout 0.5
            commission(args.interface, args.channel, args.node_id, write=True, out=out, sample_time_s=ts,
                       pacing="realtime", tpdo_timeout_s=0.5, report=lines.append,
                       limits={"motor_inertia_kg_m2": MOTOR_INERTIA_KG_M2, "position_rad": 500.0,
                               "torque_nm": torque_nm})
            code, message = 0, (lines[-1] if lines else "")
        except CommissioningError as exc:
            code, message = exc.exit_code, str(exc)
        took_s = time.monotonic() - t0
        (args.out / f"commission-{ts * 1e3:g}ms.txt").write_text("\n".join([*lines, message]) + "\n")
        timing = None
        if (out / "result.json").exists():
            timing = json.loads((out / "result.json").read_text()).get("timing")
        print(json.dumps({"cycle_ms": ts * 1e3, "exit": code, "seconds": round(took_s, 1),
                          **_flags(out / "trace.csv"), "message": message[:400], "timing": timing}), flush=True)
        if code not in not_holding:
            break


if __name__ == "__main__":
    main()
