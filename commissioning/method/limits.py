"""Operator inputs (the limits of the method, README "What the tool does") and the options of the procedure.

Only :class:`Limits` are decisions of a person (torque, speed, travel, largest set-point step,
motor inertia); :class:`TuningOptions` hold the method's own constants with the paper's values
as defaults (eq. 1 ``n_steps``, eqs. 3-5 ``n_grid``, ``omega_min_rad_s``, ``omega_max_rad_s``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..errors import UsageError


def _positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UsageError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise UsageError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Limits:
    """The operator's limits (Table 1 of the paper for its plants).

    Parameters
    ----------
    torque_nm : float
        Torque limit tau_bar, Nm; the experiment never commands more.
    speed_rad_s : float
        Speed limit, rad/s (motor side).
    position_rad : float
        Travel limit from the start point, rad (motor side), both directions.
    max_step_rad_s : float
        Largest velocity set-point step the application commands, rad/s (eq. 13);
        must not exceed ``speed_rad_s``. None: not given, the analysis uses what the axis
        can do (:mod:`commissioning.method.request`) and its result's limits hold that step.
    motor_inertia_kg_m2 : float
        Nameplate motor inertia Jm, kg m^2 (the plan assumes 2 Jm, eq. 2).
    """

    torque_nm: float
    speed_rad_s: float
    position_rad: float
    max_step_rad_s: float | None
    motor_inertia_kg_m2: float

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "max_step_rad_s" and self.max_step_rad_s is None:
                continue  # not given: the analysis uses what the axis can do
            object.__setattr__(self, f.name, _positive(f.name, getattr(self, f.name)))
        if self.max_step_rad_s is not None and self.max_step_rad_s > self.speed_rad_s:
            raise UsageError(
                f"max_step_rad_s ({self.max_step_rad_s:g}) must not exceed speed_rad_s "
                f"({self.speed_rad_s:g})")

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Limits:
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [n for n in names if n not in d]
        if missing:
            raise UsageError(f"limits: missing {missing[0]!r}")
        return cls(**{n: d[n] for n in names})


PI_RULES = ("stiff", "paper")
ROBUSTNESS_LEVELS = ("low", "normal", "high")  # the keys of margins.ROBUSTNESS
#: Upper bounds of the counts and durations (the paper's values are 20000, 200, 2, 0.5 s, 0.1 s,
#: 3 s): far beyond them an option is a typo, and the staircase or the grid would not fit in memory.
_MAX_COUNT = {"n_steps": 1_000_000, "n_grid": 10_000, "hold_samples": 1000}
MAX_STAIRCASE_SAMPLES = 4_000_000  # 100 x the paper's n_steps x hold_samples
_MAX_SECONDS = {"noise_window_s": 60.0, "rest_window_s": 60.0, "max_rest_s": 600.0}


@dataclass(frozen=True)
class TuningOptions:
    """Constants of the method (paper values by default).

    Parameters
    ----------
    paper_mode : bool
        True: the paper's rules as printed (K_f at the first sample above 1.5 times the noise,
        positive direction only, no load separation). False (default): the onset of motion is
        back-extrapolated in both directions and a constant load torque is separated.
    n_steps : int
        N_steps of eq. 1: the staircase step is ``torque_nm / n_steps``.
    n_grid : int
        N of eqs. 3-5: the grid has ``n_grid + 1`` frequencies.
    omega_min_rad_s, omega_max_rad_s : float
        Grid bounds, rad/s; ``omega_max_rad_s=None`` means pi / (5 Ts) (our reading of the
        garbled "5Ts" of eq. 15).
    hold_samples : int
        Samples each staircase step is held.
    noise_window_s : float
        Duration of the standstill velocity-noise measurement, s. Its peak is theta_dot_noise;
        0.5 s makes it stable enough that the paper's single-sample rule does not fire on noise
        (with 0.2 s it did in 6 of 100 seeds on the rigid preset, none with 0.5 s).
    rest_window_s : float
        The axis is at rest when its speed stayed below the rest threshold this long, s.
    max_rest_s : float
        Longest wait for rest after a move, s (then the experiment goes on with a warning).
    min_coherence : float
        A grid point counts as reliable when its coherence over the records is at least this
        and it is not in a spectral zero of the excitation. The reliable points below half the
        -3 dB point and an eighth of the first anti-resonance give the rigid-body
        reference 1/H = (1 + j omega tp)/k that the model is checked against.
    max_fit_uncertainty : float
        Largest acceptable relative 1-sigma of that reference's k and tp (propagated from the
        points' coherence over the records and their signal-to-noise ratio).
    max_fit_deviation : float
        Largest acceptable relative difference between the model's k and tp and the
        reference's (k only in paper mode with a resonance: its tp is the -3 dB point).
    max_replay_error : float
        Largest acceptable RMS error, as a fraction of the RMS measured velocity, of the
        identified model (with its friction) replayed on the recorded excitation torque.
    speed_margin, travel_margin : float
        Fractions of the speed and travel limits the supervisor keeps the axis within.
    pi_rule : str
        Default mode's PI: ``"stiff"`` (the largest integral gain Kp/Ti the margins allow on the
        measured loop, with a set-point filter for the largest step) or ``"paper"`` (eq. 13,
        Kp = tau_bar / delta_theta_dot_max, Ti = tp, no set-point filter). Paper mode always
        uses eq. 13.
    robustness : str
        The margins the stiff PI keeps: ``"low"`` (GM 8 dB, PM 40 deg, Ms 1.8), ``"normal"``
        (GM 10 dB, PM 45 deg, Ms 1.6) or ``"high"`` (GM 12 dB, PM 50 deg, Ms 1.4).
    max_torque_ripple : float
        The stiff PI keeps the RMS torque the measured speed noise puts through the PI and the
        filters within this fraction of the torque limit.
    """

    paper_mode: bool = False
    n_steps: int = 20000
    n_grid: int = 200
    omega_min_rad_s: float = 0.1
    omega_max_rad_s: float | None = None
    hold_samples: int = 2
    noise_window_s: float = 0.5
    rest_window_s: float = 0.1
    max_rest_s: float = 3.0
    min_coherence: float = 0.9
    # the benchmark's seven plants (preset noise, and 10x, 100x on rigid/elastic): tp below
    # 0.4 % (1 sigma); a random torque disturbance of 0.05 Nm RMS below 5 rad/s: 4-6 %
    max_fit_uncertainty: float = 0.03
    # the same plants: k within 0.1 %, tp within 1-3.5 % of the reference (which has the te lag
    # in it, +1.4 % on Table 1); the rigid-body fit that took the excitation-notch point at
    # 3.77 rad/s at face value was 25-33 % off on the "flexible" plant
    max_fit_deviation: float = 0.1
    # the preset plants replay within 6 % (rigid) and 9 % (elastic, below half the first dip;
    # 28 % over the whole band, where the first-order model ignores the two-mass transient);
    # a model that is wrong by tens of percent replays > 100 %
    max_replay_error: float = 0.5
    speed_margin: float = 0.9
    travel_margin: float = 0.95
    pi_rule: str = "stiff"
    robustness: str = "normal"
    max_torque_ripple: float = 0.01

    def __post_init__(self) -> None:
        if self.pi_rule not in PI_RULES:
            raise UsageError(f"pi_rule must be one of {', '.join(PI_RULES)}, got {self.pi_rule!r}")
        if self.robustness not in ROBUSTNESS_LEVELS:
            raise UsageError(f"robustness must be one of {', '.join(ROBUSTNESS_LEVELS)}, "
                             f"got {self.robustness!r}")
        if not isinstance(self.paper_mode, bool):
            raise UsageError(f"paper_mode must be true or false, got {self.paper_mode!r}")
        for name in ("n_steps", "n_grid", "hold_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise UsageError(f"{name} must be a positive integer, got {v!r}")
            if v > _MAX_COUNT[name]:
                raise UsageError(f"{name} = {v} is out of range (at most {_MAX_COUNT[name]})")
        if self.n_grid < 10:
            raise UsageError(f"n_grid must be at least 10, got {self.n_grid}")
        if self.n_steps * self.hold_samples > MAX_STAIRCASE_SAMPLES:
            raise UsageError(f"n_steps x hold_samples = {self.n_steps * self.hold_samples} cycles per "
                             f"staircase is out of range (at most {MAX_STAIRCASE_SAMPLES})")
        for name in ("omega_min_rad_s", "noise_window_s", "rest_window_s", "max_rest_s",
                     "max_replay_error", "max_fit_uncertainty", "max_fit_deviation",
                     "max_torque_ripple"):
            v = _positive(name, getattr(self, name))
            if name in _MAX_SECONDS and v > _MAX_SECONDS[name]:
                raise UsageError(f"{name} = {v:g} s is out of range (at most {_MAX_SECONDS[name]:g} s)")
        if self.omega_max_rad_s is not None:
            _positive("omega_max_rad_s", self.omega_max_rad_s)
            if self.omega_max_rad_s <= self.omega_min_rad_s:
                raise UsageError("omega_max_rad_s must be above omega_min_rad_s")
        for name in ("min_coherence", "speed_margin", "travel_margin"):
            v = _positive(name, getattr(self, name))
            if v > 1:
                raise UsageError(f"{name} must be in (0, 1], got {v!r}")

    def omega_max(self, sample_time_s: float) -> float:
        """Upper grid frequency, rad/s: the option, or pi / (5 Ts)."""
        if self.omega_max_rad_s is not None:
            return float(self.omega_max_rad_s)
        return math.pi / (5.0 * sample_time_s)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TuningOptions:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise UsageError(f"options: unknown key {unknown[0]!r}")
        return cls(**dict(d))
