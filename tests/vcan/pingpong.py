#!/usr/bin/env python3
"""Lockstep ping-pong rate over SocketCAN between two processes.

    tests/vcan/run-in-vm -- python tests/vcan/pingpong.py --seconds 5

The master process plays the commissioning side of a CANopen SYNC loop: each
cycle it sends SYNC (0x080) and an RPDO (0x201, 8 bytes), then waits for the
echo process (the "drive") to answer with a TPDO (0x181) carrying the cycle
number.  One cycle = 3 frames.  Prints cycles/s and the round-trip latency
(median, 99th percentile, max).  --raw uses plain CAN_RAW sockets instead of
python-can, to separate python-can's overhead from the kernel/emulation cost.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import time

SYNC, RPDO, TPDO, READY, STOP = 0x080, 0x201, 0x181, 0x7E0, 0x7E1
FMT = "=IB3x8s"  # struct can_frame: can_id, len, pad, data


class RawBus:
    """Minimal CAN_RAW bus with the subset of python-can's API used here."""

    def __init__(self, channel: str):
        self.s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.s.bind((channel,))

    def send(self, can_id: int, data: bytes = b"") -> None:
        self.s.send(struct.pack(FMT, can_id, len(data), data.ljust(8, b"\0")))

    def recv(self, timeout: float | None) -> tuple[int, bytes] | None:
        self.s.settimeout(timeout)
        try:
            frame = self.s.recv(16)
        except TimeoutError:
            return None
        can_id, n, data = struct.unpack(FMT, frame)
        return can_id & socket.CAN_EFF_MASK, data[:n]

    def close(self) -> None:
        self.s.close()


class CanBus:
    def __init__(self, channel: str):
        import can

        self.can = can
        self.bus = can.Bus(interface="socketcan", channel=channel)

    def send(self, can_id: int, data: bytes = b"") -> None:
        self.bus.send(self.can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def recv(self, timeout: float | None) -> tuple[int, bytes] | None:
        m = self.bus.recv(timeout=timeout)
        return None if m is None else (m.arbitration_id, bytes(m.data))

    def close(self) -> None:
        self.bus.shutdown()


def open_bus(args) -> RawBus | CanBus:
    return RawBus(args.channel) if args.raw else CanBus(args.channel)


def echo(args) -> int:
    bus = open_bus(args)
    bus.send(READY)
    got_sync = False
    while True:
        f = bus.recv(timeout=30)
        if f is None or f[0] == STOP:
            break
        if f[0] == READY:  # master asking whether we are there yet
            bus.send(READY)
        elif f[0] == SYNC:
            got_sync = True
        elif f[0] == RPDO and got_sync:
            got_sync = False
            bus.send(TPDO, f[1][:4])
    bus.close()
    return 0


def master(args) -> int:
    cmd = [sys.executable, os.path.abspath(__file__), "--echo", "--channel", args.channel] + (["--raw"] if args.raw else [])
    t_spawn = time.monotonic()
    bus = open_bus(args)
    child = subprocess.Popen(cmd)
    try:
        # Wait until the echo process has its socket open.
        while True:
            f = bus.recv(timeout=1.0)
            if f is not None and f[0] == READY:
                break
            if child.poll() is not None:
                print("pingpong: echo process exited early", file=sys.stderr)
                return 1
            if time.monotonic() - t_spawn > 60:
                print("pingpong: echo process not ready after 60 s", file=sys.stderr)
                return 1
            bus.send(READY)
        startup = time.monotonic() - t_spawn
        while (f := bus.recv(timeout=0.2)) is not None:  # drain extra READYs
            pass

        lat = []
        n = 0
        lost = 0
        t0 = time.monotonic()
        end = t0 + args.seconds
        while time.monotonic() < end and (args.cycles == 0 or n < args.cycles):
            t1 = time.perf_counter()
            bus.send(SYNC)
            bus.send(RPDO, struct.pack("<I", n) + b"\x11\x22\x33\x44")
            while True:
                f = bus.recv(timeout=1.0)
                if f is None:
                    lost += 1
                    break
                if f[0] == TPDO and struct.unpack("<I", f[1][:4])[0] == n:
                    lat.append(time.perf_counter() - t1)
                    break
            n += 1
        elapsed = time.monotonic() - t0
        bus.send(STOP)
    finally:
        try:
            child.wait(timeout=30)
        except subprocess.TimeoutExpired:
            child.kill()
        bus.close()

    lat.sort()
    pct = lambda p: lat[min(len(lat) - 1, int(p * len(lat)))] * 1000 if lat else float("nan")
    res = {
        "api": "raw CAN_RAW" if args.raw else "python-can socketcan",
        "channel": args.channel,
        "cycles": n,
        "lost": lost,
        "seconds": round(elapsed, 3),
        "cycles_per_s": round(len(lat) / elapsed, 1) if elapsed else 0.0,
        "rtt_ms_median": round(pct(0.5), 3),
        "rtt_ms_p99": round(pct(0.99), 3),
        "rtt_ms_max": round(lat[-1] * 1000, 3) if lat else None,
        "echo_startup_s": round(startup, 2),
    }
    print(f"pingpong ({res['api']}, {res['channel']}): {res['cycles_per_s']} cycles/s "
          f"(SYNC+RPDO -> TPDO), rtt median {res['rtt_ms_median']} ms, p99 {res['rtt_ms_p99']} ms, "
          f"max {res['rtt_ms_max']} ms, {n} cycles, {lost} lost, echo started in {res['echo_startup_s']} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0 if lat and lost == 0 else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--channel", default=os.environ.get("VCAN_CHANNEL", "vcan0"))
    ap.add_argument("--seconds", type=float, default=5.0, help="how long to run (default 5)")
    ap.add_argument("--cycles", type=int, default=0, help="stop after this many cycles (default: no limit)")
    ap.add_argument("--raw", action="store_true", help="plain CAN_RAW sockets instead of python-can")
    ap.add_argument("--json", help="also write the results to this file")
    ap.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not hasattr(socket, "AF_CAN") or not os.path.exists(f"/sys/class/net/{args.channel}"):
        print(f"pingpong: {args.channel} not available", file=sys.stderr)
        return 2
    return echo(args) if args.echo else master(args)


if __name__ == "__main__":
    sys.exit(main())
