"""``sim-drive``: serve a simulated CiA 402 drive on a CAN bus until SIGINT or SIGTERM.

    sim-drive --interface socketcan --channel vcan0 --node-id 1 --plant elastic --store s.json
    sim-drive --eds tests/data/eds/maxon_EPOS4_0110h_6551h.eds --profile epos4 --node-id 2

By default the drive is clocked by the master's SYNC (docs/drive-interface.md); by itself it
only answers SDO and NMT and sends its heartbeat. ``--clock realtime`` runs it on its own timer
every Ts instead (:mod:`sim.clock`), as a real drive. The python-can ``virtual`` interface only reaches
buses of the same process, so across processes use SocketCAN (vcan0).
"""

from __future__ import annotations

import os

# The drive's matrices are tiny: BLAS threads only contend for the cores (a table build went
# from 2 ms to 200 ms under load). Set before numpy loads; the environment still wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import signal
import sys
import threading

import can
import click

from commissioning.bus.timing import realtime_priority
from commissioning.errors import UsageError
from commissioning.profiles import load_profile, shipped_profiles

from .clock import CLOCKS
from .drive import SimulatedDrive
from .plant import PRESETS, PlantError, load_plant
from .presentation import DEFAULT_INCREMENTS_PER_REV, DEFAULT_RATED_TORQUE_NM, DEFAULT_TORQUE_CONSTANT_NM_PER_A

EXIT_USAGE = 2
EXIT_BUS = 4


@click.command(name="sim-drive",
               help="Serve a simulated CiA 402 drive on a CAN bus until SIGINT or SIGTERM.")
@click.option("--interface", default="socketcan", show_default=True, help="python-can interface.")
@click.option("--channel", default="vcan0", show_default=True, help="python-can channel.")
@click.option("--bitrate", type=int, default=None, help="Bit/s, for interfaces that need one.")
@click.option("--node-id", type=click.IntRange(1, 127), default=1, show_default=True,
              help="CANopen node id.")
@click.option("--plant", "plant_name", default="elastic", show_default=True,
              help=f"Plant preset ({', '.join(PRESETS)}) or a TOML/JSON file of the paper's symbols.")
@click.option("--seed", type=int, default=None, help="Seed of the velocity measurement noise.")
@click.option("--store", type=click.Path(dir_okay=False), default=None,
              help="JSON file keeping the values saved with 0x1010 across runs.")
@click.option("--eds", type=click.Path(dir_okay=False), default=None,
              help="A vendor EDS or DCF to present (default: our drive's).")
@click.option("--profile", "profile_name", default=None,
              help=f"Drive profile, shipped ({', '.join(shipped_profiles())}) or a TOML file "
                   "(default: sim; with --eds, the one the file's identity 0x1018 matches, else cia402).")
@click.option("--rated-torque", type=float, default=DEFAULT_RATED_TORQUE_NM, show_default=True,
              help="Nm, where the file's 0x6076 is 0 or absent.")
@click.option("--increments-per-rev", type=int, default=DEFAULT_INCREMENTS_PER_REV, show_default=True,
              help="Encoder increments per revolution, where the file gives no 0x608F.")
@click.option("--torque-constant", type=float, default=DEFAULT_TORQUE_CONSTANT_NM_PER_A,
              show_default=True, help="Nm/A, for gains in current units.")
@click.option("--clock", type=click.Choice(CLOCKS), default="lockstep", show_default=True,
              help="lockstep: one cycle per SYNC; realtime: the drive's own timer every Ts, "
                   "locked to the SYNC (a late RPDO or SYNC holds the old torque).")
@click.option("--sync-watchdog", type=click.FloatRange(min=0), default=1.0, show_default=True,
              help="In OPERATION ENABLED, no SYNC for this long faults the drive (EMCY 0x8130), s; 0: off.")
@click.option("--debug", is_flag=True, help="Show tracebacks.")
def cli(interface: str, channel: str, bitrate: int | None, node_id: int, plant_name: str,
        seed: int | None, store: str | None, eds: str | None, profile_name: str | None,
        rated_torque: float, increments_per_rev: int, torque_constant: float, clock: str,
        sync_watchdog: float, debug: bool) -> None:
    try:
        plant = load_plant(plant_name)
        profile = load_profile(profile_name) if profile_name else None  # None: by the file's identity
    except (PlantError, UsageError) as exc:
        click.echo(f"sim-drive: {exc}", err=True)
        sys.exit(EXIT_USAGE)
    drive_kwargs = dict(eds=eds, profile=profile, rated_torque_nm=rated_torque,
                        increments_per_rev=increments_per_rev, torque_constant_nm_per_a=torque_constant)
    bus_kwargs = {} if bitrate is None else {"bitrate": bitrate}
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        SimulatedDrive.check_arguments(**drive_kwargs)
        realtime_priority()  # a bad COMMISSION_REALTIME_PRIORITY is a usage error, not a bus one
    except ValueError as exc:
        click.echo(f"sim-drive: {exc}", err=True)
        sys.exit(EXIT_USAGE)
    try:
        drive = SimulatedDrive(plant, channel, interface=interface, node_id=node_id, seed=seed,
                               store_path=store, clock=clock, sync_watchdog_s=sync_watchdog or None,
                               **drive_kwargs, **bus_kwargs)
    except (can.CanError, OSError, ValueError) as exc:
        if debug:
            raise
        click.echo(f"sim-drive: cannot open {interface}:{channel}: {exc}", err=True)
        sys.exit(EXIT_BUS)
    with drive:
        click.echo(f"sim-drive: node {node_id} on {interface}:{channel}, plant {plant_name}, "
                   f"profile {drive.profile.name}{f', EDS {eds}' if eds else ''}; Ctrl-C stops")
        stop.wait()
    overruns = f", {drive.clock.overruns} overruns of its clock" if drive.clock is not None else ""
    click.echo(f"sim-drive: stopped after {drive.cycles} cycles{overruns}")


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``sim-drive``: exits 0, 2 (usage, bad plant) or 4 (bus)."""
    cli.main(args=argv, prog_name="sim-drive")


if __name__ == "__main__":
    main()
