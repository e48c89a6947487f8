#!/usr/bin/env python3
"""Smoke test for a SocketCAN vcan interface (run it where vcan0 exists).

    tests/vcan/run-in-vm --share OUT -- python tests/vcan/smoke.py --out OUT

Checks, on the given channel (default vcan0):
  1. two python-can buses (interface="socketcan"): one sends, the other
     receives, both ways, standard and extended identifiers;
  2. ``candump -l`` running beside them captures the frames to a log file in
     --out.
Prints one line per step with its time, writes OUT/smoke-result.json, and
exits 0 when everything passed, 1 when a check failed, 2 when the channel is
not available.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

T0 = time.monotonic()


def log(msg: str) -> None:
    print(f"[smoke +{time.monotonic() - T0:6.2f}s] {msg}", flush=True)


def unavailable_reason(channel: str) -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    if not os.path.exists(f"/sys/class/net/{channel}"):
        return f"no network interface {channel} (/sys/class/net/{channel} missing)"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.close()
    except OSError as exc:
        return f"cannot open a CAN_RAW socket: {exc}"
    return None


def receivers(channel: str) -> int:
    """Number of CAN receivers registered on channel that match all frames."""
    try:
        with open("/proc/net/can/rcvlist_all") as f:
            return sum(1 for line in f if line.split()[:1] == [channel])
    except OSError:
        return -1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--channel", default=os.environ.get("VCAN_CHANNEL", "vcan0"))
    ap.add_argument("--out", help="folder for the candump log and smoke-result.json (default: a temporary folder)")
    args = ap.parse_args()

    reason = unavailable_reason(args.channel)
    if reason:
        print(f"smoke: {args.channel} not available: {reason}", file=sys.stderr)
        return 2

    out = args.out or tempfile.mkdtemp(prefix="vcan-smoke-")
    os.makedirs(out, exist_ok=True)
    result: dict = {"channel": args.channel, "checks": {}, "timings_s": {}}
    failures: list[str] = []

    def check(name: str, ok: bool, detail: str = "") -> None:
        result["checks"][name] = {"ok": ok, "detail": detail}
        log(f"{'PASS' if ok else 'FAIL'} {name}{': ' + detail if detail else ''}")
        if not ok:
            failures.append(name)

    # candump first, so it sees every frame we send.
    candump = shutil.which("candump")
    dump = None
    if candump is None:
        check("candump installed", False, "candump not on PATH (Debian package can-utils)")
    else:
        for old in glob.glob(os.path.join(out, "candump-*.log")):
            os.unlink(old)
        before = receivers(args.channel)
        t = time.monotonic()
        dump = subprocess.Popen([candump, "-l", args.channel], cwd=out,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        # Ready once its CAN_RAW socket is registered on the channel.
        while before >= 0 and receivers(args.channel) <= before and time.monotonic() - t < 10:
            if dump.poll() is not None:
                break
            time.sleep(0.02)
        result["timings_s"]["candump_start"] = round(time.monotonic() - t, 3)
        log(f"candump -l started in {result['timings_s']['candump_start']:.2f}s (pid {dump.pid})")

    t = time.monotonic()
    import can

    result["timings_s"]["import_can"] = round(time.monotonic() - t, 3)
    log(f"imported python-can {can.__version__} in {result['timings_s']['import_can']:.2f}s")

    sent = []
    t = time.monotonic()
    with can.Bus(interface="socketcan", channel=args.channel) as a, \
            can.Bus(interface="socketcan", channel=args.channel) as b:
        result["timings_s"]["open_buses"] = round(time.monotonic() - t, 3)
        cases = [
            ("A->B standard id", a, b, can.Message(arbitration_id=0x123, data=bytes.fromhex("deadbeef"), is_extended_id=False)),
            ("B->A standard id", b, a, can.Message(arbitration_id=0x321, data=bytes(range(8)), is_extended_id=False)),
            ("A->B extended id", a, b, can.Message(arbitration_id=0x1ABCDE0F, data=b"\x01\x02", is_extended_id=True)),
        ]
        t = time.monotonic()
        for name, tx, rx, msg in cases:
            t1 = time.monotonic()
            tx.send(msg, timeout=2)
            sent.append(msg)
            got = rx.recv(timeout=5)
            dt = time.monotonic() - t1
            ok = (got is not None and got.arbitration_id == msg.arbitration_id
                  and got.is_extended_id == msg.is_extended_id and bytes(got.data) == bytes(msg.data))
            check(name, ok, f"{got} ({dt * 1000:.1f} ms)" if got is not None else "nothing received in 5 s")
        # The sender must not see its own frame (receive_own_messages=False).
        own = a.recv(timeout=0.1)
        check("no echo of own frames", own is None or own.arbitration_id != 0x123, str(own) if own else "")
        result["timings_s"]["roundtrips"] = round(time.monotonic() - t, 3)

    if dump is not None:
        t = time.monotonic()
        dump.send_signal(signal.SIGINT)  # candump flushes and closes its log on SIGINT
        try:
            _, err = dump.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            dump.kill()
            _, err = dump.communicate()
        logs = sorted(glob.glob(os.path.join(out, "candump-*.log")))
        text = pathlib.Path(logs[-1]).read_text() if logs else ""
        want = [f"{m.arbitration_id:08X}" if m.is_extended_id else f"{m.arbitration_id:03X}" for m in sent]
        lines = text.splitlines()
        found = [w for w in want if any(f" {args.channel} {w}#" in line for line in lines)]
        detail = (f"{os.path.basename(logs[-1])}: {len(lines)} frames, e.g. {lines[0]!r}" if lines
                  else f"no log written (candump rc={dump.returncode}, stderr={err.decode(errors='replace').strip()!r})")
        check("candump -l captured the frames", len(found) == len(want), detail)
        result["candump_log"] = logs[-1] if logs else None
        result["timings_s"]["candump_stop"] = round(time.monotonic() - t, 3)

    result["timings_s"]["total"] = round(time.monotonic() - T0, 3)
    result["ok"] = not failures
    with open(os.path.join(out, "smoke-result.json"), "w") as f:
        json.dump(result, f, indent=2)
    log(f"{'OK' if not failures else 'FAILED: ' + ', '.join(failures)} (results in {out})")
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
