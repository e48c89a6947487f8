"""What the commands share: opening the drive (real or simulated), printing, asking, writing + checking.

Every function here raises only :class:`~commissioning.errors.CommissioningError` subclasses for
the failures an operator can meet; the CLI turns them into one line and an exit code.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import math
import sys
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

from .. import outputs
from ..config import Settings
from ..errors import CommissioningError, ParameterWriteError, UsageError

#: TPDO timeout on a python-can virtual bus, s: the drive there is simulated in this process, where
#: a loaded machine can delay its thread well past the bridge's default for a real bus.
VIRTUAL_TPDO_TIMEOUT_S = 1.0


@dataclasses.dataclass
class Console:
    """Where the commands talk: the report on ``out`` (stdout), notes and progress on ``err``."""

    out: TextIO = dataclasses.field(default_factory=lambda: sys.stdout)
    err: TextIO = dataclasses.field(default_factory=lambda: sys.stderr)

    def say(self, text: str = "") -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def note(self, text: str) -> None:
        self.err.write(text + "\n")
        self.err.flush()


def prepare_out(out_dir: Path, console: Console, log_file: Path | None = None,
                log_file_name: str = "--log-file") -> None:
    """Make the output folder now (fail before the experiment, not after), clear old outputs.

    A bus log (``log_file``, named ``log_file_name`` in the message) that would be one of the
    output files is refused (UsageError).
    """
    if log_file is not None:
        log = Path(log_file).resolve()
        if log.parent == Path(out_dir).resolve() and log.name in outputs.OUTPUT_NAMES:
            raise UsageError(f"{log_file_name} {log_file} is one of the outputs written in {out_dir}: "
                             "give another name or folder")
    removed = outputs.prepare_out_dir(out_dir)
    if removed:
        console.note(f"replacing the outputs of an earlier run in {out_dir}")


def default_out_dir(command: str) -> Path:
    """``commission-<command>-<UTC timestamp>`` in the working folder."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return Path(f"commission-{command}-{stamp}")


def _fmt(value: Any) -> str:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return ", ".join(f"{f.name} {_fmt(getattr(value, f.name))}" for f in dataclasses.fields(value))
    if isinstance(value, Mapping):
        return ", ".join(f"{k} {_fmt(v)}" for k, v in value.items())
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, int) and not isinstance(value, bool) and value > 255:
        return f"0x{value:X}"
    return str(value)


@dataclasses.dataclass(frozen=True)
class Connection:
    """Which drive to open and how.

    Either the built-in simulated drive on a private virtual bus (``plant`` given: a preset
    name, a plant file or a ``sim.plant.PlantParameters``), or a drive on a python-can bus:
    ``bus`` (open, the caller's: it is not shut down here) or one opened from ``interface``,
    ``channel`` and ``bitrate`` (python-can's own configuration fills what is not given).
    ``session_options`` go to :class:`commissioning.bus.DriveSession` as they are.
    """

    interface: str | None = None
    channel: Any = None
    bitrate: int | None = None
    node_id: int = 1
    bus: Any = None
    plant: Any = None
    pacing: str | None = None
    tpdo_timeout_s: float | None = None
    log_file: str | Path | None = None
    session_options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    plant_option: str = "plant"  # how the caller names the plant, for the messages
    eds: str | Path | None = None  # the drive's EDS/DCF (None: the profile's own)
    profile: Any = None  # drive profile name, TOML path or DriveProfile (None: by identity 0x1018)

    @property
    def simulated(self) -> bool:
        return self.plant is not None

    @classmethod
    def from_settings(cls, s: Settings) -> Connection:
        """The connection ``commission`` options describe (``--simulate`` serves ``--plant``)."""
        session = {k: v for k, v in (("store_pdo_mapping", s.store_pdo_mapping or None),
                                     ("rated_torque_nm", s.rated_torque),
                                     ("increments_per_rev", s.increments_per_rev),
                                     ("torque_constant_nm_per_a", s.torque_constant)) if v is not None}
        return cls(interface=s.interface, channel=s.channel, bitrate=s.bitrate, node_id=s.node_id,
                   plant=s.plant if s.simulated else None, pacing=s.pacing,
                   tpdo_timeout_s=s.tpdo_timeout, log_file=s.log_file, plant_option="--plant",
                   eds=s.eds, profile=s.profile, session_options=session)


@dataclasses.dataclass
class OpenDrive:
    """A connected drive session and what was learnt on connecting."""

    drive: Any  # commissioning.bus.DriveSession
    info: Any  # commissioning.bus.DriveInfo
    plant_motor_inertia: float | None  # Jm of the simulated plant, None on a real drive
    description: str


@contextlib.contextmanager
def open_drive(c: Connection, console: Console) -> Iterator[OpenDrive]:
    """Start the simulated drive when asked, open the bus, connect to the drive at ``c.node_id``.

    The session is closed (drive left disabled, bus shut down unless it is the caller's)
    however the block ends.
    """
    from ..bus import DriveSession, open_bus

    with contextlib.ExitStack() as stack:
        plant_jm = None
        interface = c.interface
        if c.simulated:
            if c.bus is not None:
                raise UsageError(f"{c.plant_option}: the simulated drive opens its own virtual bus; "
                                 "give no bus with it")
            if c.interface not in (None, "virtual"):
                raise UsageError(f"the simulated drive runs on a virtual bus; it cannot use interface "
                                 f"{c.interface}")
            channel = c.channel or f"commission-sim-{uuid.uuid4().hex[:8]}"
            plant_jm, plant_name = _start_simulator(c, channel, stack)
            interface = "virtual"
            where = f"simulated drive ({plant_name} plant) on virtual bus {channel!r}"
        elif c.bus is not None:
            bus = c.bus
            where = f"{getattr(bus, 'channel_info', None) or type(bus).__name__} bus"
        else:
            # python-can's environment (CAN_INTERFACE, ...) and config files fill what is not
            # given; socketcan when they name no interface either
            if interface is None and not _python_can_configures("interface"):
                interface = "socketcan"
            channel = c.channel
            name = interface or "configured"
            where = f"{name} bus {channel!r}" if channel else f"{name} bus"
        if c.simulated or c.bus is None:
            bus = open_bus(interface, channel, c.bitrate)
            stack.callback(_shutdown, bus)
        log_file = str(c.log_file) if c.log_file is not None else None
        extra = dict(c.session_options)
        if c.tpdo_timeout_s is not None:
            extra["tpdo_timeout_s"] = c.tpdo_timeout_s
        elif _is_virtual(bus, interface):
            # an in-process drive on a virtual bus: a late TPDO means a busy CPU, not a lost drive
            extra.setdefault("tpdo_timeout_s", VIRTUAL_TPDO_TIMEOUT_S)
        sessions: list[Any] = []  # the session, once made (for the note after the close)
        stack.callback(lambda: sessions and _say_limits_left(sessions[0], console))  # after the close
        drive = stack.enter_context(DriveSession(bus, node_id=c.node_id, pacing=c.pacing, log_file=log_file,
                                                 eds_path=c.eds, profile=c.profile, **extra))
        sessions.append(drive)
        console.note(f"connecting to node {c.node_id} on the {where} ({drive.pacing} pacing)")
        info = drive.connect()
        yield OpenDrive(drive, info, plant_jm, where)


def _say_limits_left(drive: Any, console: Console) -> None:
    """Say so when the session could not write back the drive's own limits on closing."""
    left = getattr(drive, "limits_left", None)
    if left:
        console.note(f"warning: {left}")


def _start_simulator(c: Connection, channel: str, stack: contextlib.ExitStack) -> tuple[float, str]:
    """The simulated drive on a virtual ``channel`` (closed with ``stack``); (its plant's Jm, name).

    The only place the tool builds a simulator (it never imports ``sim`` to talk to a drive);
    the drive presents ``c.eds`` / ``c.profile`` when they are given.
    """
    from sim.drive import SimulatedDrive
    from sim.plant import PlantParameters, load_plant

    if isinstance(c.plant, PlantParameters):
        plant, plant_name = c.plant, "given"
    else:
        try:
            plant = load_plant(c.plant)
        except ValueError as exc:  # sim.plant.PlantError
            raise UsageError(f"{c.plant_option}: {exc}") from exc
        plant_name = str(c.plant)
    presents = {}
    if c.eds is not None:
        presents["eds"] = str(c.eds)
    if c.profile is not None:
        presents["profile"] = c.profile if isinstance(c.profile, str) else getattr(c.profile, "path", c.profile)
    stack.enter_context(SimulatedDrive(interface="virtual", channel=channel, node_id=c.node_id, plant=plant,
                                       **presents))
    return float(plant.Jm), plant_name


def _is_virtual(bus: Any, interface: str | None) -> bool:
    """A python-can virtual bus: named so, or the caller's own (not a test wrapper around one)."""
    import can

    return interface == "virtual" or isinstance(bus, can.interfaces.virtual.VirtualBus)


def _python_can_configures(key: str) -> bool:
    """True when python-can's environment variables or config files set ``key``."""
    import can.util

    try:
        return bool(can.util.load_environment_config().get(key) or can.util.load_file_config().get(key))
    except Exception:  # a broken config file: let python-can report it when the bus opens
        return True


def _shutdown(bus: Any) -> None:
    shutdown = getattr(bus, "shutdown", None)
    if shutdown is not None:
        shutdown()


def show_drive(console: Console, info: Any) -> None:
    console.say("Drive")
    for name in ("device_name", "identity", "profile", "nmt_state", "state", "limits", "sample_time_s",
                 "resolutions"):
        if hasattr(info, name):
            value = getattr(info, name)
            if name == "limits" and dataclasses.is_dataclass(value):
                value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value) if f.name != "untrusted"}
            console.say(f"  {name.replace('_', ' '):<14} {_fmt(value)}")
    for why in (getattr(getattr(info, "limits", None), "untrusted", None) or {}).values():
        console.say(f"  not a limit    {why}")


#: CiA 402 0x6502 "supported drive modes": bit 7 cyclic synchronous position, bit 8 velocity,
#: bit 9 torque (bit k is mode k + 1 of 0x6060).
CSV_MODE_BIT, CST_MODE_BIT = 1 << 8, 1 << 9


def check_drive_modes(info: Any, verifies: bool, dry_run: str = "--dry-run") -> None:
    """Refuse, before anything moves or is written, a drive whose 0x6502 names no cyclic
    synchronous torque (the experiment's mode) or, when the tuning is to be written and checked
    (``verifies``), no cyclic synchronous velocity (the verification step's). A drive that
    gives no 0x6502 (or 0: a CiA 402 drive that names no mode at all says nothing) is taken
    at its profile's word."""
    modes = getattr(info, "supported_modes", None)
    if not modes:
        return
    if not modes & CST_MODE_BIT:
        raise UsageError(f"0x6502 = 0x{modes:08X}: the drive names no cyclic synchronous torque (bit 9), "
                         "the mode the experiment runs in; it cannot be commissioned with this tool")
    if verifies and not modes & CSV_MODE_BIT:
        raise UsageError(f"0x6502 = 0x{modes:08X}: the drive names no cyclic synchronous velocity (bit 8), "
                         "the mode the verification step runs in, so nothing written could be checked: "
                         f"give {dry_run} (the parameters are in the outputs)")


def _step_text(step_rad_s: float | None) -> str:
    return "what the axis can do" if step_rad_s is None else f"{step_rad_s:g} rad/s"


def show_limits(console: Console, limits: Any) -> None:
    console.say("Limits used")
    console.say(f"  torque {limits.torque_nm:g} Nm, speed {limits.speed_rad_s:g} rad/s, "
                f"travel {limits.position_rad:g} rad, largest step {_step_text(limits.max_step_rad_s)}, "
                f"motor inertia {limits.motor_inertia_kg_m2:g} kg m^2")


def set_sample_time(opened: OpenDrive, want: float | None) -> float:
    """Set the drive's cycle (0x1006) to ``want`` s (None: leave it); return the cycle in use."""
    current = float(opened.info.sample_time_s)
    if want is None or math.isclose(want, current, rel_tol=1e-9, abs_tol=1e-9):
        return current
    try:
        opened.drive.set_sample_time(want)
    except ParameterWriteError as exc:
        raise UsageError(f"the drive does not accept a sample time of {want:g} s "
                         f"({exc})") from exc
    return float(want)


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


def show_result(console: Console, r: Any) -> None:
    """The plan, the identified model, the filters, the gains, the margins, the peaks seen, of a
    :class:`~commissioning.method.Result`."""
    f = r.friction
    if f.kf is not None:
        console.say(f"Friction        Kf {f.kf:.4g} Nm"
                    + (f" (paper rule {f.kf_paper:.4g} Nm)" if f.kf_paper is not None else ""))
    hold = getattr(r, "hold", None)
    if hold:
        fall = ""
        if hold.get("bound"):
            b = hold["bound"]
            fall = (f"; it fell {hold['fall_travel_rad']:.3g} rad at up to {hold['fall_speed_rad_s']:.3g} rad/s "
                    f"before held (bound {b['travel_rad']:.3g} rad, {b['speed_rad_s']:.3g} rad/s)")
        console.say(f"Hold            holding torque {hold['holding_torque_nm']:.4g} Nm (a load beyond the "
                    f"stiction){fall}")
    if r.excitation.levels:
        console.say("Plan (three-trait torque steps)")
        for lv in r.excitation.levels:
            console.say(f"  amplitude {lv.amplitude_nm:.4g} Nm, accel bound {lv.accel_bound_rad_s2:.5g} "
                        f"rad/s^2: t_tot {lv.t_tot:.4f} s, alpha {lv.alpha:.4f}, t_a {lv.t_a:.4g} s")
    m = r.model
    has_model = m.k is not None
    if has_model:
        console.say(f"Model           k/(tp s + 1): k {m.k:.5g} rad/s/Nm, tp {_num(m.tp):.5g} s")
    res = r.resonances
    for x in res:
        console.say(f"Resonance       anti-resonance {_num(x.omega_a):.5g} rad/s, resonance {_num(x.omega_r):.5g} "
                    f"rad/s, R {_num(x.R):.4g}, F {_num(x.F):.4g}")
        if x.omega_pole is not None:
            console.say(f"  fitted modes  load (zero) {_num(x.omega_zero):.5g} rad/s, damping {_num(x.zeta_zero):.3g}; "
                        f"coupled (pole) {x.omega_pole:.5g} rad/s, damping {_num(x.zeta_pole):.3g}")
    quads = r.biquads
    choice = r.filters
    bare = choice.without_filters_rad_s if choice is not None else None
    filtered = choice.with_filters_rad_s if choice is not None else None
    if quads:
        console.say("Filters" + (f"         predicted ringing of motor and load {bare:.3g} rad/s without, "
                                 f"{_num(filtered):.3g} with" if bare is not None else ""))
        for b in quads:
            console.say(f"  {b.kind:<10} {b.omega_rad_s:.5g} rad/s: b {b.b0:.6g} {b.b1:.6g} "
                        f"{b.b2:.6g}, a 1 {b.a1:.6g} {b.a2:.6g}")
    elif not res and has_model:
        console.say("Filters         none (no resonance found)")
    elif res and choice is not None and str(choice.mode or "").endswith("stiff PI"):
        console.say("Filters         none: no filter within the margins raises the integral gain")
    elif res and bare is not None:
        console.say(f"Filters         none: predicted ringing of motor and load {bare:.3g} rad/s, "
                    "and no filter within the margins lowers it by a fifth")
    elif res:
        console.say("Filters         none (the two-mass model did not fit: see the warnings)")
    pi = r.pi
    if pi.kp is not None:
        console.say(f"Gains           Kp {pi.kp:.6g} Nm/(rad/s), Ti {_num(pi.ti):.6g} s"
                    + (" (eq. 13)" if pi.rule == "paper" else ""))
        if pi.rule == "stiff":
            console.say(f"  stiff PI      integral gain Kp/Ti {_num(pi.integral_gain_nm_rad):.4g} Nm/rad, the "
                        f"largest within the margins ({pi.robustness}); torque ripple from the "
                        f"speed noise {1e3 * _num(pi.torque_ripple_nm):.3g} mNm RMS")
    sp = r.setpoint_filter
    if sp is not None and sp.biquads:
        mode = sp.notch_mode
        console.say(f"Set-point filter lag {1e3 * sp.lag_s:.3g} ms"
                    + (f", notch on the load's mode {mode['omega_rad_s']:.4g} rad/s" if mode else "")
                    + f": largest step predicted to peak at {sp.peak_torque_nm:.3g} Nm, overshoot "
                    f"{sp.overshoot:.1%}")
        for b in sp.biquads:
            console.say(f"  {b.kind:<14} b {b.b0:.6g} {b.b1:.6g} {b.b2:.6g}, a 1 {b.a1:.6g} {b.a2:.6g}")
    placement = (getattr(r, "extra", None) or {}).get("filter_placement") or {}
    for where, rec in placement.items():
        for p in rec.get("placed", []):
            console.say(f"  placed        {p['kind']} into the drive's {where} slot {p['slot']!r} ({p['form']})")
        for miss in rec.get("not_placed", []):
            console.say(f"  NOT placed    ({where}) {miss['reason']}: left out of the drive's parameters, "
                        "the margins and the prediction")
    mg = r.margins
    if mg is not None:
        console.say("Margins         " + _margins_line(mg))
        if mg.without_filters is not None:
            console.say("  without filters " + _margins_line(mg.without_filters))
    pk, lim = r.peaks, r.limits
    if pk.torque_nm is not None:
        console.say(f"Peaks seen      |torque| {pk.torque_nm:.4g} of {lim.torque_nm:g} Nm, "
                    f"|speed| {_num(pk.speed_rad_s):.4g} of {lim.speed_rad_s:g} rad/s, "
                    f"|travel| {_num(pk.travel_rad):.4g} of {lim.position_rad:g} rad")
    for w in r.warnings:
        console.say(f"Warning         {w}")


def _margins_line(mg: Any) -> str:
    def num(value: Any, fmt: str) -> str:
        return format(value, fmt) if isinstance(value, (int, float)) and math.isfinite(value) else "n/a"

    return (f"gain {num(mg.gain_margin_db, '.3g')} dB, phase {num(mg.phase_margin_deg, '.3g')} deg, "
            f"Ms {num(mg.sensitivity_peak, '.3g')}, crossover {num(mg.crossover_rad_s, '.4g')} rad/s, phase crossover "
            f"{num(mg.phase_crossover_rad_s, '.4g')} rad/s, delay {num(mg.delay_s, '.3g')} s")


def may_write(s: Settings, console: Console, stdin: TextIO | None = None) -> bool:
    """Whether to write: --dry-run never, --yes always, else ask on a terminal, else not."""
    import click

    if s.dry_run:
        console.say("Dry run: nothing written to the drive.")
        return False
    if s.yes:
        return True
    stdin = stdin if stdin is not None else sys.stdin
    if stdin is None or not stdin.isatty():
        console.say("Not written: no terminal to ask on and no --yes (give --yes to write).")
        return False
    try:
        return click.confirm("Write these parameters into the drive and store them?", default=False)
    except click.Abort:  # Ctrl-C at the question: handled like any interrupt (outputs written)
        raise KeyboardInterrupt from None


def drive_record(info: Any, node_id: int):
    """``result.drive``: which drive the result was made on (for ``commission apply``)."""
    from ..method.sections import DriveRecord

    limits = getattr(info, "limits", None)
    return DriveRecord(node_id=node_id, device_name=getattr(info, "device_name", ""),
                       identity=dict(getattr(info, "identity", {}) or {}),
                       limits=limits_dict(limits) if limits is not None else None,
                       sample_time_s=getattr(info, "sample_time_s", None),
                       profile=getattr(info, "profile", None) or None,
                       resolutions=dict(getattr(info, "resolutions", {}) or {}))


def check_same_model(result: Any, info: Any) -> None:
    """``commission apply``: the drive must be the same model (vendor, product) as the result's."""
    had = result.drive.identity if result.drive is not None else {}
    now = dict(getattr(info, "identity", {}) or {})
    for key in ("vendor_id", "product_code"):
        if key in had and key in now and had[key] != now[key]:
            raise UsageError(f"the result was made on a drive with {key} 0x{had[key]:X}; this one has "
                             f"0x{now[key]:X}: not an identical machine")


@dataclasses.dataclass
class Written:
    """What :func:`write_and_verify` did.

    Attributes
    ----------
    step : dict of lists
        The verification step as measured (``DriveSession.velocity_step``).
    onset_s : float
        Time of its onset, s.
    stored : bool
        The new parameters were stored (0x1010).
    drive_holds : str
        What the drive holds now, for the report and the exit message.
    """

    step: dict[str, list[float]]
    onset_s: float
    stored: bool
    drive_holds: str


def check_verification_step(prediction: Any, limits: Any, offset_rad: float = 0.0) -> Any:
    """The prediction of the verification step, checked before anything is written.

    The step must keep the operator's limits: its predicted peak speed plus the verification's
    overshoot tolerance within the speed limit, and the travel of the step and of the return to
    rest (bounded by that speed over twice the step's duration) within what is left of the
    travel limit after ``offset_rad`` (the axis' distance from the start point).

    Raises
    ------
    UsageError
        No usable prediction, or a step that would pass a limit (the figure in the message).
    """
    from ..verification import OVERSHOOT_ATOL

    if prediction is None:
        raise UsageError("the result has no predicted step to verify against ('prediction')")
    try:
        step = float(prediction.step_rad_s)
        time_s = [float(x) for x in prediction.time_s]
        velocity = [float(x) for x in prediction.velocity_rad_s]
        [float(x) for x in prediction.torque_nm]
    except (AttributeError, TypeError, ValueError) as exc:
        raise UsageError(f"the result's 'prediction' is incomplete or not numbers ({exc})") from exc
    if not (math.isfinite(step) and step != 0):
        raise UsageError(f"the result's prediction.step_rad_s must be a non-zero finite speed, got {step!r}")
    if len(time_s) < 2 or len(velocity) != len(time_s) or not all(map(math.isfinite, time_s + velocity)):
        raise UsageError("the result's prediction needs time_s and velocity_rad_s of one length (2 or more), "
                         "finite")
    duration = time_s[-1] - time_s[0]
    if not duration > 0:
        raise UsageError(f"the result's prediction.time_s must increase, spans {duration!r} s")
    peak = max(abs(v) for v in velocity) + OVERSHOOT_ATOL * abs(step)
    speed_limit = float(limits.speed_rad_s)
    if peak > speed_limit:
        raise UsageError(f"the verification step of {step:g} rad/s is predicted to reach {peak:.4g} rad/s "
                         f"(with the {OVERSHOOT_ATOL:.0%} overshoot tolerance), past the speed limit "
                         f"{speed_limit:g} rad/s: lower --max-step")
    travel = peak * 2.0 * (duration + time_s[0])
    room = float(limits.position_rad) - abs(offset_rad)
    if travel > room:
        raise UsageError(f"the verification step of {step:g} rad/s for {duration:g} s may travel {travel:.4g} rad, "
                         f"more than the {room:.4g} rad left of the travel limit {float(limits.position_rad):g} "
                         f"rad: lower --max-step (to about {max(room, 0.0) / (2.0 * duration) / (1 + OVERSHOOT_ATOL):.3g} "
                         "rad/s) or give more travel")
    return prediction


def write_and_verify(opened: OpenDrive, result: Any, limits: Any, sample_time_s: float,
                     console: Console, keep_on_failure: bool = False, offset_rad: float = 0.0) -> Written:
    """Write PI and biquads and read them back, run the closed-loop velocity step, and store only
    when it passes (or ``keep_on_failure``); else write the previous parameters back.

    The step's prediction is checked against the limits first (:func:`check_verification_step`),
    before anything is written. The drive's max torque 0x6072 should already be lowered to the
    torque limit (``DriveSession.limit_torque``): its own loop then clips there; it is written
    back before the store (0x1010 stores 0x6072 too). Sets ``result.verification``.

    Raises
    ------
    ParameterWriteError
        Writing, reading back, storing or writing back failed (the message says what the drive
        holds).
    CommissioningError
        A fault during the step: the previous parameters were written back first (the
        exception's ``record`` holds the step so far, its message says what the drive holds).
    """
    from ..verification import step_onset, verify_step

    pred = check_verification_step(result.prediction, limits, offset_rad)
    drive = opened.drive
    sp = result.setpoint_filter
    previous = drive.write_tuning(float(result.pi.kp), float(result.pi.ti), filters=list(result.biquads),
                                  setpoint_filters=list(sp.biquads) if sp is not None else [])
    console.say("Written and read back (not stored yet).")
    duration = float(pred.time_s[-1]) - float(pred.time_s[0])
    with _put_back_on_failure(drive, previous, console):  # a fault or Ctrl-C: the loop is not checked
        step = drive.velocity_step(float(pred.step_rad_s), duration, sample_time_s)
    step = {k: [float(x) for x in v] for k, v in step.items()}
    v = verify_step(step, pred, sample_time_s, torque_limit_nm=float(limits.torque_nm))
    result.verification = v
    try:
        onset = step_onset(step["time_s"], step["setpoint_rad_s"], float(pred.step_rad_s))
    except ValueError:
        onset = float(step["time_s"][0]) if step["time_s"] else 0.0
    console.say(f"Verification    {'PASSED' if v.passed else 'FAILED'}: {v.reason}")
    passed, reason = v.passed, v.reason
    if v.passed and result.disturbance is not None:
        moved = step["position_rad"][-1] - step["position_rad"][0] if step.get("position_rad") else 0.0
        dv = _verify_disturbance(drive, result, limits, sample_time_s, console, previous,
                                 abs(offset_rad) + abs(moved))
        if dv is not None:
            v = dataclasses.replace(v, disturbance=dv)
            if not dv.passed:
                passed, reason = False, f"load-torque step: {dv.reason}"
                v = dataclasses.replace(v, passed=False, reason=reason)
            result.verification = v
    if not passed and not keep_on_failure:
        try:
            drive.restore_tuning(previous)
        except ParameterWriteError as exc:
            exc.record = step
            exc.args = (f"verification failed ({reason}); {exc}",) + exc.args[1:]
            raise
        holds = ("the drive holds its previous parameters again (written back and read back); "
                 "nothing was stored")
        console.say(f"Not stored      {holds}")
        return Written(step, onset, False, holds)
    try:
        drive.restore_limits()  # the drive's own 0x6072 and 0x607D back before 0x1010 stores them
    except ParameterWriteError as exc:  # never store the session's limits: nothing new either
        exc.record = step
        exc.args = (f"{exc}; {_put_back(drive, previous)}",) + exc.args[1:]
        raise
    drive.store_tuning(previous)
    if passed:
        holds = "the new parameters are stored"
        console.say("Stored (0x1010).")
    else:
        holds = "the new parameters are stored although the verification failed (--keep-on-failure)"
        console.say("Stored (0x1010) although the verification failed: --keep-on-failure.")
    return Written(step, onset, True, holds)


def _verify_disturbance(drive: Any, result: Any, limits: Any, sample_time_s: float,
                        console: Console, previous: dict, away_rad: float):
    """The load-torque step of ``result.disturbance`` on the drive (CSV, the torque offset
    of RPDO1), judged by :func:`commissioning.verification.verify_disturbance`; None (with a
    note) when its travel would not fit in what is left of the travel limit ``away_rad`` from
    the start."""
    from ..verification import verify_disturbance

    dist = result.disturbance
    if not getattr(drive, "csv_takes_torque_offset", True):
        console.say("Load-torque step not run: the drive's PDOs carry no torque that cyclic synchronous "
                    f"velocity adds to its loop (profile {drive.profile.name!r} maps its target torque, "
                    "which CSV ignores)")
        return None
    speed, settle, after = float(dist.speed_rad_s), float(dist.settle_s), float(dist.after_s)
    duration = settle + after
    hold = 0.1 * duration
    travel = abs(speed) * 1.2 * (2.0 * duration + hold)  # there, and back to rest
    if travel > float(limits.position_rad) - away_rad or abs(speed) * 1.2 > float(limits.speed_rad_s):
        console.say(f"Load-torque step not run: {travel:.4g} rad of travel at {speed:g} rad/s does not fit "
                    f"the {float(limits.position_rad) - away_rad:.4g} rad left")
        return None
    with _put_back_on_failure(drive, previous, console):
        rec = drive.velocity_step(speed, duration, sample_time_s, hold_s=hold,
                                  offset_nm=float(dist.offset_nm), offset_from_s=settle)
    rec = {k: [float(x) for x in v] for k, v in rec.items()}
    noise = float(result.noise.velocity_rms_rad_s or 0.0)
    dv = verify_disturbance(rec, dist, sample_time_s, noise)
    console.say(f"Load-torque step {'PASSED' if dv.passed else 'FAILED'}: {dv.reason}")
    return dv


@contextlib.contextmanager
def _put_back_on_failure(drive: Any, previous: dict, console: Console) -> Iterator[None]:
    """On any exception in the block (a fault, Ctrl-C), write the previous parameters back first;
    the error's message (or a note, for an interrupt) says what the drive now holds."""
    try:
        yield
    except BaseException as exc:
        note = _put_back(drive, previous)
        if isinstance(exc, CommissioningError):
            exc.args = (f"{exc}; {note}",) + exc.args[1:]
        else:
            console.note(note)
        raise


def _put_back(drive: Any, previous: dict) -> str:
    """Write the previous parameters back after a failed step; say what the drive holds."""
    return drive.roll_back_tuning(previous)


def compare_results(console: Console, earlier: Mapping[str, Any], now: Any, rtol: float) -> None:
    """Say whether a re-analysis (a Result) reproduced the earlier gains and model (result.json's
    dict) within ``rtol``."""
    pairs = [("pi", "kp"), ("pi", "ti"), ("model", "k"), ("model", "tp")]
    diffs = []
    for part, key in pairs:
        a, b = (earlier.get(part) or {}).get(key), getattr(getattr(now, part), key)
        if a is None or b is None:
            continue
        rel = abs(a - b) / max(abs(a), 1e-300)
        diffs.append((f"{part}.{key}", a, b, rel))
    if all(rel <= rtol for *_x, rel in diffs):
        console.say(f"Reproduced      the earlier result's gains and model (within {rtol:g} relative)")
    else:
        for name, a, b, rel in diffs:
            if rel > rtol or not math.isfinite(rel):
                console.say(f"Differs         {name}: earlier {a:.6g}, now {b:.6g} ({rel:.2%})")


def limits_dict(limits: Any) -> dict[str, float]:
    if dataclasses.is_dataclass(limits):
        return dataclasses.asdict(limits)
    return dict(vars(limits))
