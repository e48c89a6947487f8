"""Phase (ii) plan: the three-traits law of motion of eq. 2 for both torque amplitudes.

Each move is planned frictionless on an assumed inertia 2 Jm: accelerate with +A for t_a,
coast at zero torque for t_tot - 2 t_a, decelerate with -A for t_a, so that a trapezoidal speed
with peak ``speed_rad_s`` covers ``position_rad`` (the paper's eq. 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LevelPlan:
    """One level of the excitation (eq. 2).

    Attributes
    ----------
    amplitude_nm : float
        Torque amplitude A, Nm.
    accel_bound_rad_s2 : float
        Acceleration bound theta_ddot_bar = A / (2 Jm), rad/s^2.
    t_tot : float
        Total time of the law, s.
    alpha : float
        t_a / t_tot.
    t_a : float
        Acceleration (and deceleration) time, s.
    """

    amplitude_nm: float
    accel_bound_rad_s2: float
    t_tot: float
    alpha: float
    t_a: float

    def to_dict(self) -> dict[str, float]:
        return dict(amplitude_nm=self.amplitude_nm, accel_bound_rad_s2=self.accel_bound_rad_s2,
                    t_tot=self.t_tot, alpha=self.alpha, t_a=self.t_a)

    @classmethod
    def from_dict(cls, d: dict) -> LevelPlan:
        return cls(d["amplitude_nm"], d["accel_bound_rad_s2"], d["t_tot"], d["alpha"], d["t_a"])


def three_traits(accel_bound_rad_s2: float, speed_rad_s: float, position_rad: float
                 ) -> tuple[float, float]:
    """Eq. 2: ``(alpha, t_tot)`` of the trapezoidal law with peak speed and travel given.

    alpha = v^2 / (v^2 + a p),  t_tot = (v^2 + a p) / (a v), with a the acceleration bound
    (rad/s^2), v the speed limit (rad/s) and p the travel limit (rad).
    """
    a, v, p = float(accel_bound_rad_s2), float(speed_rad_s), float(position_rad)
    den = v * v + a * p
    return v * v / den, den / (a * v)


def plan_levels(torque_nm: float, speed_rad_s: float, position_rad: float,
                motor_inertia_kg_m2: float) -> list[LevelPlan]:
    """The two levels of the paper: A = tau_bar on 2 Jm, then A = tau_bar/2 (bound tau_bar/(4 Jm))."""
    levels = []
    for amplitude in (torque_nm, torque_nm / 2.0):
        accel = amplitude / (2.0 * motor_inertia_kg_m2)
        alpha, t_tot = three_traits(accel, speed_rad_s, position_rad)
        levels.append(LevelPlan(amplitude, accel, t_tot, alpha, alpha * t_tot))
    return levels


#: Longest planned move, s of machine time (Table 1's take 1.6-1.7 s). A plan longer than this
#: comes from a motor inertia or limits no servo axis has, and would not fit in memory.
MAX_MOVE_S = 600.0


def check_plan(levels: list[LevelPlan]) -> None:
    """Refuse a plan whose moves would last longer than :data:`MAX_MOVE_S`, before any move.

    Raises
    ------
    UsageError
        With the figure and the inputs it comes from.
    """
    from ..errors import UsageError

    for lv in levels:
        if not lv.t_tot <= MAX_MOVE_S:
            raise UsageError(
                f"the excitation plan needs {lv.t_tot:.4g} s for one move at {lv.amplitude_nm:g} Nm "
                f"(acceleration bound {lv.accel_bound_rad_s2:.4g} rad/s^2 on the assumed 2 Jm): more "
                f"than {MAX_MOVE_S:g} s; check --motor-inertia, --torque-limit and --speed-limit")


def law_samples(level: LevelPlan, sample_time_s: float, sign: float = 1.0) -> np.ndarray:
    """The torque of one law of motion, one value per cycle, Nm.

    ``round(t_a / Ts)`` cycles of ``sign * A`` (at least one), zero torque up to
    ``round(t_tot / Ts)`` cycles minus the deceleration, then ``round(t_a / Ts)`` cycles of
    ``-sign * A``.
    """
    n_a = max(1, int(round(level.t_a / sample_time_s)))
    n_tot = max(2 * n_a, int(round(level.t_tot / sample_time_s)))
    out = np.zeros(n_tot)
    out[:n_a] = sign * level.amplitude_nm
    out[n_tot - n_a:] = -sign * level.amplitude_nm
    return out


def staircase(torque_limit_nm: float, n_steps: int, hold_samples: int, sign: float = 1.0,
              resolution_nm: float = 0.0) -> np.ndarray:
    """Eq. 1 staircase: steps of ``torque_limit_nm / n_steps`` held ``hold_samples`` cycles each,
    from the first step up to the limit, Nm (``n_steps * hold_samples`` values).

    With the drive's torque ``resolution_nm`` (Nm a count, 0: continuous) every step is a whole
    number of counts, at least one: the staircase then has fewer, larger steps where the
    limit over ``n_steps`` is finer than the drive can command.
    """
    step = torque_limit_nm / n_steps
    if resolution_nm > 0:
        step = max(1, round(step / resolution_nm)) * resolution_nm
        n_steps = max(1, int(torque_limit_nm // step + 1e-9))
    steps = np.arange(1, n_steps + 1) * step
    return sign * np.repeat(steps, hold_samples)


#: Phase labels of the experiment, in order (the analysis re-splits the trace by them).
NOISE = "noise"
#: An overhauling load being held before the noise window (commissioning.method.hold)
HOLD = "hold"
FRICTION_POS = "friction+"
FRICTION_NEG = "friction-"
EXCITATION_PHASES = ("excitation1+", "excitation1-", "excitation2+", "excitation2-")
