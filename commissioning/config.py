"""Operator options of ``commission``: command line, ``--config FILE`` (TOML), defaults, checks.

Precedence: an option given on the command line wins over the same key in the config file,
which wins over the default. A config file may hold any option of the command line, spelled
as on the command line without the dashes (``torque-limit = 5.0``; ``torque_limit`` works too),
plus an optional ``[tuning]`` table passed to :class:`commissioning.method.TuningOptions`::

    interface = "socketcan"
    channel = "can0"
    node-id = 3
    torque-limit = 5.0      # Nm
    speed-limit = 200.0     # rad/s
    position-limit = 100.0  # rad, travel from the start point
    motor-inertia = 2.8e-4  # kg m^2 (nameplate)
    max-step = 150.0        # rad/s
    out = "results/axis3"

Limits (:func:`resolve_limits`, the rules in :mod:`commissioning.limit_merge`): a limit given
must be a positive finite number and no looser than the drive's own (0x6072 torque, 0x6080
speed, 0x607D software position limits); a limit not given is the drive's own. Every violation
is a :class:`~commissioning.errors.UsageError` with a one-line message naming the option.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import UsageError
from .limit_merge import CLI_NAMES, MAX_SAMPLE_TIME_S, check_positive, merge_limits

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Largest config file read, bytes.
MAX_CONFIG_BYTES = 1_000_000


@dataclass
class Settings:
    """Every option of ``commission`` after merging the command line, the config file and defaults.

    Units: torque Nm, speed rad/s, position rad (travel from the start point), inertia kg m^2,
    sample time s. ``None`` means "not given": read from the drive (limits, sample time) or
    from the simulated plant (motor inertia).
    """

    simulate: bool | None = None
    plant: str = "elastic"
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    node_id: int = 1
    torque_limit: float | None = None
    speed_limit: float | None = None
    position_limit: float | None = None
    motor_inertia: float | None = None
    sample_time: float | None = None
    max_step: float | None = None
    pacing: str | None = None
    tpdo_timeout: float | None = None
    out: Path | None = None
    log_file: Path | None = None
    yes: bool = False
    dry_run: bool = False
    keep_on_failure: bool = False
    eds: Path | None = None
    profile: str | None = None
    store_pdo_mapping: bool = False
    rated_torque: float | None = None
    increments_per_rev: float | None = None
    torque_constant: float | None = None
    paper_mode: bool = False
    pi_rule: str | None = None  # TuningOptions.pi_rule ("stiff" | "paper")
    robustness: str | None = None  # TuningOptions.robustness ("low" | "normal" | "high")
    debug: bool = False
    tuning: dict[str, Any] = field(default_factory=dict)

    @property
    def bus_given(self) -> bool:
        """True when the operator named a bus (interface, channel or bitrate)."""
        return any(v is not None for v in (self.interface, self.channel, self.bitrate))

    @property
    def simulated(self) -> bool:
        """Run against the built-in simulated drive: --simulate, or no bus option at all."""
        if self.simulate is not None:
            return self.simulate
        return not self.bus_given


_FLOAT_KEYS = ("torque_limit", "speed_limit", "position_limit", "motor_inertia", "sample_time",
               "max_step", "tpdo_timeout", "rated_torque", "increments_per_rev",
               "torque_constant")
_INT_KEYS = ("bitrate", "node_id")
_BOOL_KEYS = ("simulate", "yes", "dry_run", "keep_on_failure", "paper_mode", "debug", "store_pdo_mapping")
_STR_KEYS = ("plant", "interface", "channel", "pacing", "pi_rule", "robustness", "profile")
_PATH_KEYS = ("out", "log_file", "eds")
_KNOWN = set(_FLOAT_KEYS + _INT_KEYS + _BOOL_KEYS + _STR_KEYS + _PATH_KEYS + ("tuning",))
_PACINGS = ("realtime", "lockstep")


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML config file into a dict of option names (underscored).

    Raises
    ------
    UsageError
        The file is missing, is not TOML, names an unknown option or has a value of the wrong type.
    """
    from .json_fields import check_nesting

    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise UsageError(f"config file {path} is {size} bytes: too large (at most {MAX_CONFIG_BYTES})")
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except OSError as exc:
        raise UsageError(f"cannot read config file {path}: {exc.strerror or exc}") from exc
    except RecursionError:
        raise UsageError(f"config file {path} is nested too deeply") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"config file {path} is not valid TOML: {exc}") from exc
    check_nesting(data, f"config file {path}")
    values: dict[str, Any] = {}
    for raw_key, value in data.items():
        key = raw_key.replace("-", "_")
        if key not in _KNOWN:
            raise UsageError(f"config file {path}: unknown option {raw_key!r}")
        values[key] = _coerce(key, value, f"config file {path}: option {raw_key!r}")
    return values


def _coerce(key: str, value: Any, where: str) -> Any:
    if key in _FLOAT_KEYS:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UsageError(f"{where} must be a number, got {value!r}")
        return float(value)
    if key in _INT_KEYS:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UsageError(f"{where} must be an integer, got {value!r}")
        return value
    if key in _BOOL_KEYS:
        if not isinstance(value, bool):
            raise UsageError(f"{where} must be true or false, got {value!r}")
        return value
    if key in _STR_KEYS:
        if not isinstance(value, str):
            raise UsageError(f"{where} must be a string, got {value!r}")
        return value
    if key in _PATH_KEYS:
        if not isinstance(value, str) or not value:
            raise UsageError(f"{where} must be a path string, got {value!r}")
        return Path(value)
    if key == "tuning":
        if not isinstance(value, dict):
            raise UsageError(f"{where} must be a table")
        return {k.replace("-", "_"): v for k, v in value.items()}
    raise UsageError(f"{where}: unknown option")  # pragma: no cover - guarded by _KNOWN


def build_settings(cli_values: Mapping[str, Any], config_path: str | Path | None = None) -> Settings:
    """Merge the command line (``None`` = not given) over the config file over the defaults.

    Checks every value that can be checked without a drive (:func:`check_settings`).
    """
    merged: dict[str, Any] = {}
    if config_path is not None:
        merged.update(load_config_file(config_path))
    for key, value in cli_values.items():
        if key not in _KNOWN:
            continue
        if value is None or (key in _BOOL_KEYS and value is False):
            continue  # a flag left off does not override `yes = true` in the config file
        if key in _PATH_KEYS and str(value) == "":
            raise UsageError(f"--{key.replace('_', '-')} must name a path, got ''")
        merged[key] = Path(value) if key in _PATH_KEYS else value
    settings = Settings(**merged)
    check_settings(settings)
    return settings


#: Upper bounds of the options that have one (a figure past them is a typo, not a machine).
MAX_MOTOR_INERTIA_KG_M2 = 10.0  # the largest servo motors are ~0.5 kg m^2
MAX_TPDO_TIMEOUT_S = 60.0
MAX_BITRATE = 10_000_000  # CAN FD data phase


def _at_most(name: str, value: float | None, bound: float, unit: str) -> None:
    if value is not None and value > bound:
        raise UsageError(f"{name} {value:g} {unit} is out of range (at most {bound:g} {unit})")


def check_settings(s: Settings) -> None:
    """Checks that need no drive: positive finite limits, step within speed, known choices."""
    check_positive("--torque-limit", s.torque_limit, "Nm")
    check_positive("--speed-limit", s.speed_limit, "rad/s")
    check_positive("--position-limit", s.position_limit, "rad")
    check_positive("--motor-inertia", s.motor_inertia, "kg m^2")
    check_positive("--sample-time", s.sample_time, "seconds")
    check_positive("--max-step", s.max_step, "rad/s")
    check_positive("--tpdo-timeout", s.tpdo_timeout, "seconds")
    check_positive("--rated-torque", s.rated_torque, "Nm")
    check_positive("--increments-per-rev", s.increments_per_rev, "increments")
    check_positive("--torque-constant", s.torque_constant, "Nm/A")
    _at_most("--motor-inertia", s.motor_inertia, MAX_MOTOR_INERTIA_KG_M2, "kg m^2")
    _at_most("--sample-time", s.sample_time, MAX_SAMPLE_TIME_S, "s")
    _at_most("--tpdo-timeout", s.tpdo_timeout, MAX_TPDO_TIMEOUT_S, "s")
    for name in _STR_KEYS + _PATH_KEYS:
        value = getattr(s, name)
        if value is not None and "\0" in str(value):
            raise UsageError(f"--{name.replace('_', '-')} holds a NUL character")
    if s.max_step is not None and s.speed_limit is not None and s.max_step > s.speed_limit:
        raise UsageError(f"--max-step {s.max_step:g} rad/s is above --speed-limit "
                         f"{s.speed_limit:g} rad/s")
    if s.pacing is not None and s.pacing not in _PACINGS:
        raise UsageError(f"--pacing must be one of {', '.join(_PACINGS)}, got {s.pacing!r}")
    if not 1 <= s.node_id <= 127:
        raise UsageError(f"--node-id must be in 1..127, got {s.node_id}")
    if s.bitrate is not None and not 0 < s.bitrate <= MAX_BITRATE:
        raise UsageError(f"--bitrate must be in 1..{MAX_BITRATE} bit/s, got {s.bitrate}")
    if s.simulate and s.interface not in (None, "virtual"):
        raise UsageError(f"--simulate runs on a virtual bus; it cannot use --interface {s.interface}")
    if s.yes and s.dry_run:
        raise UsageError("--yes and --dry-run contradict each other: pick one")
    if s.eds is not None and not Path(s.eds).is_file():
        raise UsageError(f"--eds {s.eds}: no such file")
    if s.profile is not None:
        from .profiles import load_profile

        load_profile(s.profile)  # a bad profile is a usage error before any bus is opened


def settings_limits(s: Settings) -> dict[str, float | None]:
    """The limits the operator gave, keyed as :class:`commissioning.method.Limits` (None: not given)."""
    return {"torque_nm": s.torque_limit, "speed_rad_s": s.speed_limit, "position_rad": s.position_limit,
            "max_step_rad_s": s.max_step, "motor_inertia_kg_m2": s.motor_inertia}


def resolve_limits(s: Settings, drive_limits: Any, plant_motor_inertia: float | None = None,
                   default_travel_rad: float | None = None):
    """The operator's limits (``--torque-limit`` ...) checked against the drive's, missing ones
    filled from it: :func:`commissioning.limit_merge.merge_limits` in the command line's names."""
    return merge_limits(settings_limits(s), drive_limits, plant_motor_inertia, default_travel_rad,
                        names=CLI_NAMES)


def tuning_options(s: Settings, base: Mapping[str, Any] | None = None):
    """:class:`commissioning.method.TuningOptions` from ``--paper-mode`` and the ``[tuning]`` table.

    ``base`` (an earlier result's ``options``, for ``commission analyze``) is the starting point
    the config file and ``--paper-mode`` override.
    """
    return merge_tuning_options(base, tuning_overrides(s))


def tuning_overrides(s: Settings) -> dict[str, Any]:
    """The tuning options the operator set: the ``[tuning]`` table, and ``--paper-mode``,
    ``--pi-rule``, ``--robustness`` when given."""
    values = dict(s.tuning)
    if s.paper_mode:
        values["paper_mode"] = True
    for key in ("pi_rule", "robustness"):
        if getattr(s, key) is not None:
            values[key] = getattr(s, key)
    return values


def merge_tuning_options(base: Mapping[str, Any] | None, overrides: Mapping[str, Any] | None):
    """:class:`commissioning.method.TuningOptions` of ``base`` (None: the defaults) with
    ``overrides`` on top; an unknown or bad option is a UsageError naming it."""
    from .method import TuningOptions

    values = dict(base or {})
    values.update(overrides or {})
    values["paper_mode"] = bool(values.get("paper_mode", False))
    known = {f.name for f in dataclasses.fields(TuningOptions)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise UsageError(f"tuning options: unknown option {unknown[0]!r} "
                         f"(known: {', '.join(sorted(known))})")
    try:
        return TuningOptions(**values)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"tuning options: {exc}") from exc
