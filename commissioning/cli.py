"""``commission``: the command line. Parses options and reports errors; the work is in ``commands/``.

``commission [OPTIONS]`` is ``commission run [OPTIONS]``. Every failure the tool knows of is a
:class:`~commissioning.errors.CommissioningError`: it is printed as one line on stderr and exits
with the code of its class (``errors.py``); click's own usage errors print one line and exit 2.
``--debug`` also prints the traceback. SIGTERM is handled like Ctrl-C: the axis is stopped,
the outputs written, exit 130; signals after the first are ignored until that is done.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from typing import Any

import click

from .config import build_settings
from .errors import CommissioningError, InterruptedByOperator

PROG = "commission"

# The method's matrices and the simulated drive's are tiny: BLAS threads only contend for the
# cores (an expm of the simulator's tables took 15 ms instead of 0.02 ms on a loaded 2-core
# machine). Before numpy loads (this module does not load it); the environment still wins.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")


class _DefaultRunGroup(click.Group):
    """A group whose default command is ``run``, with one-line error reports."""

    default_command = "run"

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if not args or (args[0] not in self.commands and args[0] not in ("--help", "-h", "--version")):
            args = [self.default_command] + list(args)
        return super().parse_args(ctx, args)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        argv = list(sys.argv[1:] if args is None else args)
        debug = "--debug" in argv
        try:
            with _signals_as_one_interrupt(), _library_logging(debug):
                rv = super().main(argv, prog_name or PROG, complete_var, standalone_mode=False, **extra)
        except click.exceptions.Exit as exc:  # pragma: no cover - click returns it when not standalone
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            if debug:
                traceback.print_exc()
            click.echo(f"{PROG}: error: {_one_line(exc.format_message())}", err=True)
            sys.exit(exc.exit_code)
        except click.Abort as exc:
            # click turns a KeyboardInterrupt that leaves a command (one before the command's
            # own handling, e.g. while importing) into Abort: still the documented line
            text = EARLY_INTERRUPT if isinstance(exc.__context__, KeyboardInterrupt) else "aborted"
            click.echo(f"{PROG}: error: {text}", err=True)
            sys.exit(InterruptedByOperator.exit_code)
        except CommissioningError as exc:
            if debug:
                traceback.print_exc()
            click.echo(f"{PROG}: error: {_one_line(str(exc)) or type(exc).__name__}", err=True)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt:  # outside a command's own handling (e.g. while parsing)
            click.echo(f"{PROG}: error: {EARLY_INTERRUPT}", err=True)
            sys.exit(InterruptedByOperator.exit_code)
        except Exception as exc:  # a bug of ours: still one line, the traceback only on request
            if debug:
                traceback.print_exc()
            what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            what += "".join(f"; {n}" for n in getattr(exc, "__notes__", ()))  # where the data went
            click.echo(f"{PROG}: internal error: {_one_line(what)} "
                       "(run with --debug for the traceback)", err=True)
            sys.exit(1)
        if standalone_mode:
            sys.exit(rv if isinstance(rv, int) else 0)
        return rv


def _one_line(text: str) -> str:
    return " ".join(text.split())


@contextlib.contextmanager
def _library_logging(debug: bool):
    """Library log records (python-can, canopen, ours) go to stderr only with --debug.

    Without it a NullHandler on the root logger keeps Python's last-resort handler from
    printing warnings between the report and the one-line error: every failure that matters
    reaches the user as an exception.
    """
    root = logging.getLogger()
    if debug:
        handler: logging.Handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        old_level = root.level
        root.setLevel(logging.DEBUG if os.environ.get("COMMISSION_DEBUG_ALL") else logging.INFO)
    else:
        handler = logging.NullHandler()
        old_level = root.level
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)


#: The line for an interrupt that came before any drive was enabled (exit 130).
EARLY_INTERRUPT = "interrupted: no drive was enabled; nothing was recorded yet"


@contextlib.contextmanager
def _signals_as_one_interrupt():
    """SIGINT and SIGTERM raise one KeyboardInterrupt in the main thread; later ones are ignored.

    The first signal starts the stop path (safe stop, disable, write what was recorded, one
    line); a second Ctrl-C 50 ms later must not break it off half-way, so until the command
    has ended every further signal is only counted.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    state = {"signals": 0}

    def handler(signum, frame):
        state["signals"] += 1
        if state["signals"] == 1:
            raise KeyboardInterrupt(f"signal {signum}")

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            # after a stop, signals still on their way must not kill the exit (exit 130, not -2)
            signal.signal(sig, signal.SIG_IGN if state["signals"] else old)


# --- options -------------------------------------------------------------------------------

def _bus_options(f: Callable) -> Callable:
    for opt in reversed([
        click.option("--simulate/--no-simulate", default=None,
                     help="Use the built-in simulated drive on a virtual bus (the default when no bus "
                          "option is given)."),
        click.option("--plant", default=None, metavar="NAME|FILE",
                     help="Plant of the simulated drive: rigid, elastic (default) or a TOML/JSON file."),
        click.option("--interface", default=None, help="python-can interface (default socketcan)."),
        click.option("--channel", default=None, help="python-can channel, e.g. can0 or vcan0."),
        click.option("--bitrate", type=int, default=None, help="Bus bitrate, bit/s."),
        click.option("--node-id", type=click.IntRange(1, 127), default=None, help="Drive node id (default 1)."),
        click.option("--pacing", type=click.Choice(["realtime", "lockstep"]), default=None,
                     help="SYNC by the clock (real drives) or as fast as the drive answers "
                          "(default: lockstep on a virtual bus, realtime otherwise)."),
        click.option("--tpdo-timeout", type=float, default=None, metavar="S",
                     help="How long to wait for the drive's TPDOs after a SYNC before stopping, s "
                          "(default 0.1 s realtime; 1 s on a virtual bus or in lockstep)."),
        click.option("--log-file", type=click.Path(dir_okay=False), default=None,
                     help="Record the bus traffic (.log candump, .asc, .blf, ...)."),
        click.option("--yes", is_flag=True, default=None, help="Write into the drive without asking."),
        click.option("--dry-run", is_flag=True, default=None, help="Never write into the drive."),
        click.option("--keep-on-failure", is_flag=True, default=None,
                     help="Store the new parameters even when the verification step fails (default: "
                          "write the previous ones back, store nothing)."),
        click.option("--eds", type=click.Path(dir_okay=False), default=None, metavar="FILE",
                     help="The drive's EDS or DCF (default: the drive profile's own)."),
        click.option("--profile", default=None, metavar="NAME|FILE",
                     help="Drive profile: a shipped name (sim, cia402, ...) or a TOML file (default: "
                          "chosen by the drive's identity 0x1018, else cia402)."),
        click.option("--store-pdo-mapping", is_flag=True, default=None,
                     help="Store the PDO mapping the tool set up (0x1010:02) instead of writing the "
                          "drive's own back when done."),
        click.option("--rated-torque", type=float, default=None, metavar="NM",
                     help="The motor's rated torque, Nm, where the drive gives none (0x6076 = 0)."),
        click.option("--increments-per-rev", type=float, default=None, metavar="N",
                     help="Encoder increments per motor revolution, where the drive gives none (0x608F)."),
        click.option("--torque-constant", type=float, default=None, metavar="NM_PER_A",
                     help="The motor's torque constant, Nm/A, for a profile whose gains are in current "
                          "(akd, copley)."),
    ]):
        f = opt(f)
    return f


def _limit_options(f: Callable) -> Callable:
    for opt in reversed([
        click.option("--torque-limit", type=float, default=None, metavar="NM",
                     help="Torque limit, Nm (default: the drive's 0x6072)."),
        click.option("--speed-limit", type=float, default=None, metavar="RAD_S",
                     help="Speed limit, rad/s (default: the drive's 0x6080)."),
        click.option("--position-limit", type=float, default=None, metavar="RAD",
                     help="Travel limit from the start point, rad (default: from the drive's 0x607D)."),
        click.option("--motor-inertia", type=float, default=None, metavar="KG_M2",
                     help="Motor inertia, kg m^2 (nameplate; required on a real drive)."),
        click.option("--sample-time", type=float, default=None, metavar="S",
                     help="Velocity-loop cycle Ts, s (default: the drive's 0x1006)."),
        click.option("--max-step", type=float, default=None, metavar="RAD_S",
                     help="Largest set-point step the application commands, rad/s "
                          "(default: what the axis can do, sized from the identified model: at "
                          "most 2/3 of the speed limit, within the torque and travel limits)."),
    ]):
        f = opt(f)
    return f


def _common_options(f: Callable) -> Callable:
    for opt in reversed([
        click.option("--out", type=click.Path(file_okay=False), default=None, metavar="DIR",
                     help="Output folder (default: commission-<command>-<UTC time>)."),
        click.option("--config", "config_file", type=click.Path(), default=None, metavar="FILE",
                     help="TOML file holding any of these options (the command line wins)."),
        click.option("--paper-mode", is_flag=True, default=None,
                     help="The paper's rules exactly (no refinements)."),
        click.option("--pi-rule", type=click.Choice(["stiff", "paper"]), default=None,
                     help="Default mode's PI: the stiffest the margins allow, with a set-point "
                          "filter for the largest step (stiff, the default), or eq. 13, "
                          "Kp = torque limit / largest step (paper)."),
        click.option("--robustness", type=click.Choice(["low", "normal", "high"]), default=None,
                     help="Margins the stiff PI keeps: low GM 8 dB, PM 40 deg, Ms 1.8; normal "
                          "(default) 10 dB, 45 deg, 1.6; high 12 dB, 50 deg, 1.4."),
        click.option("--debug", is_flag=True, default=None, help="Show tracebacks."),
    ]):
        f = opt(f)
    return f


def _settings(values: dict[str, Any]):
    config_file = values.pop("config_file", None)
    return build_settings(values, config_file)


@click.group(cls=_DefaultRunGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="servo-commissioning", prog_name=PROG)
def main() -> None:
    """Tune a servo drive's velocity loop over CANopen (Giacomelli et al., IFAC 2018).

    With no command, runs `commission run` (its options: `commission run --help`); with no bus
    option, against the built-in simulated drive. Exit codes: 0 done, 2 bad usage, 3 no drive, 4 bus error, 5 timeout, 6 drive fault,
    7 limit trip, 8 identification failed, 9 verification failed, 10 parameter write failed,
    11 output not writable, 130 interrupted.
    """


@main.command("run")
@_bus_options
@_limit_options
@_common_options
def run_cmd(**values: Any) -> None:
    """Identify the axis, tune the loop, write it into the drive, check it (the default command)."""
    from .commands.run import run

    run(_settings(values))


@main.command("analyze")
@click.argument("path", type=click.Path())
@_limit_options
@_common_options
@click.option("--node-id", type=click.IntRange(1, 127), default=None, help="Node id for the DCF (default 1).")
@click.option("--profile", default=None, metavar="NAME|FILE",
              help="Drive profile whose filter slots the design fills: a shipped name or a TOML file "
                   "(default: the earlier run's, where it is a shipped one).")
@click.option("--torque-constant", type=float, default=None, metavar="NM_PER_A",
              help="The motor's torque constant, Nm/A, for a profile whose gains are in current "
                   "(their integer steps).")
def analyze_cmd(path: str, **values: Any) -> None:
    """Re-run the analysis offline on a recorded trace (an output folder or a CSV); no bus."""
    from .commands.analyze import analyze_path

    analyze_path(path, _settings(values))


@main.command("apply")
@click.argument("folder", type=click.Path())
@_bus_options
@_limit_options
@_common_options
def apply_cmd(folder: str, **values: Any) -> None:
    """Write an earlier result's parameters into a drive (same checks, read-back, store)."""
    from .commands.apply import apply_result

    apply_result(folder, _settings(values))


if __name__ == "__main__":  # pragma: no cover
    main()
