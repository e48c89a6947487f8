"""Phase (ii) plan: the three-traits law of motion of eq. 2 for both torque amplitudes.

Each move is planned frictionless on an assumed inertia 2 Jm: accelerate with +A for t_a,
coast at zero torque for t_tot - 2 t_a, decelerate with -A for t_a, so that a trapezoidal speed
with peak ``speed_rad_s`` covers ``position_rad`` (the paper's eq. 2).

The default mode ends every move at rest (:func:`brake_torque`): an axis still moving
:data:`BRAKE_AFTER_S` after the law is brought to rest by a proportional brake within A. Friction and viscous drag take speed during the coast,
so the planned deceleration drives the axis back; a nearly pure inertia with Coulomb friction
then coasted backwards at up to 20 rad/s at zero torque, its record cut while still moving
(Jtot 4-7 % off). The law itself is the plan's (its deceleration, on a damped axis already at
rest, is a second pulse of the excitation: cutting it where the speed turns took a short-tp
axis's dip/peak and verification off). Paper mode: zero torque until rest, as printed.
"""

from __future__ import annotations

import math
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


#: Default mode: after the law, the proportional brake ``-Jm / (BRAKE_CYCLES Ts) x speed``
#: (within the amplitude) until rest: on the motor inertia, as the hold's settling loop (a
#: two-mass motor is Jm alone at high frequency, so its loop gain per cycle is at most
#: 1 / BRAKE_CYCLES, whatever the load).
BRAKE_CYCLES = 4.0
#: The brake acts only on an axis still moving this long after the law, s: one that friction and
#: viscous drag stop by themselves is left to them (braked at once, two campaign hoists, a
#: frictional rigid one and a two-mass one, came out with tp 4 % and 60 % off: the brake's
#: full-torque pulses at low speed, where the friction compensation is least sure)
BRAKE_AFTER_S = 0.3


def brake_torque(velocity_rad_s: float, amplitude_nm: float, motor_inertia_kg_m2: float,
                 sample_time_s: float, rest_speed_rad_s: float) -> float:
    """The brake that ends a move at rest, Nm (around the holding torque): zero at or below the
    rest speed, else ``-Jm / (BRAKE_CYCLES Ts) x speed`` within +-``amplitude_nm``."""
    if abs(velocity_rad_s) <= rest_speed_rad_s:
        return 0.0
    kb = motor_inertia_kg_m2 / (BRAKE_CYCLES * sample_time_s)
    return -math.copysign(min(abs(amplitude_nm), kb * abs(velocity_rad_s)), velocity_rad_s)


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


# --- the adaptive plan (default mode) -----------------------------------------------------------
#: Default mode: the short first move that measures the axis for the plan (after the staircases).
PROBE = "probe"
#: The probe pushes this long, s (at least a period of the lowest resonance of a servo axis,
#: 40 rad/s: the motor of a two-mass axis shows Jm alone at first, the whole inertia only once
#: the spring has passed the push on), then brakes with the opposite torque until it stops
#: (at most :data:`PROBE_BRAKE_FACTOR` pushes long).
PROBE_PUSH_S = 0.16
PROBE_BRAKE_FACTOR = 3.0
#: The push is sized so that the motor alone (Jm) would reach this share of the speed limit at
#: its end, and at least :data:`PROBE_FRICTION_FACTOR` times the friction and load.
PROBE_SPEED_SHARE = 0.3
PROBE_FRICTION_FACTOR = 4.0
#: The measured plan aims at these shares of the speed and travel limits (the supervisor keeps
#: 0.9 and 0.95) ...
PLAN_SPEED_SHARE = 0.85
PLAN_TRAVEL_SHARE = 0.8
#: ... on an axis this much lighter and less damped than the probe showed (its misestimate).
PLAN_MARGIN = 0.1
#: Longest acceleration of a measured plan, in time constants tp (95 % of the steady speed).
PLAN_MAX_TP = 3.0


def probe_torque(torque_nm: float, speed_rad_s: float, motor_inertia_kg_m2: float,
                 friction_nm: float) -> float:
    """The probe's push, Nm (see :data:`PROBE_SPEED_SHARE`), at most half of ``torque_nm``."""
    a = PROBE_SPEED_SHARE * speed_rad_s * motor_inertia_kg_m2 / PROBE_PUSH_S
    return float(min(torque_nm / 2.0, max(a, PROBE_FRICTION_FACTOR * abs(friction_nm))))


@dataclass(frozen=True)
class ProbeFit:
    """What the probe showed: ``inertia_kg_m2`` J, ``damping_nm_s`` B (viscous, Nm s/rad), from
    ``n_points`` samples, with ``friction_nm`` c the Coulomb friction and load along the push
    (the staircases'): J omega(t) + B (theta(t) - theta_0) + c t = the torque's impulse up to t."""

    inertia_kg_m2: float
    damping_nm_s: float
    friction_nm: float
    n_points: int

    def to_dict(self) -> dict[str, float]:
        return dict(inertia_kg_m2=self.inertia_kg_m2, damping_nm_s=self.damping_nm_s,
                    friction_nm=self.friction_nm, n_points=self.n_points)


def probe_fit(torque_nm: np.ndarray, position_rad: np.ndarray, start_position_rad: float,
              hold_nm: float, friction_nm: float, sample_time_s: float) -> ProbeFit | None:
    """:class:`ProbeFit` of a probe record (its samples from the push on; ``start_position_rad``
    the position before it, at rest; torques around ``hold_nm``; ``friction_nm`` the friction
    and load along the push), or None when it shows none.

    The window is the push and the brake: up to the first sample back at the holding torque,
    where the speed (central difference of the position at each cycle's end) is still along
    the push. The integral form needs no acceleration: only the position, which is the same in
    the experiment and in the analysis of its trace.
    """
    tau = np.asarray(torque_nm, float) - hold_nm
    x = np.asarray(position_rad, float)
    ts = float(sample_time_s)
    if tau.size < 10 or tau[0] <= 0.0:
        return None
    back = np.flatnonzero(tau == 0.0)
    n = int(back[0]) if back.size else tau.size
    xs = np.concatenate([[start_position_rad], x[:n + 1]])  # xs[j + 1] = x_j
    j = np.arange(0, min(n, xs.size - 2))
    omega = (xs[j + 2] - xs[j]) / (2.0 * ts)
    keep = omega > 0
    if np.count_nonzero(keep) < 10:
        return None
    j = j[keep]
    # the friction and load along the push (the staircases'), known: over a push longer than tp
    # the speed is steady and c would trade off against B
    impulse = np.cumsum(tau[:n]) * ts - friction_nm * np.arange(1, n + 1) * ts
    a = np.column_stack([omega[keep], xs[j + 1] - start_position_rad])
    sol, *_ = np.linalg.lstsq(a, impulse[j], rcond=None)
    if sol[1] < 0:  # no measurable viscous friction
        sol = np.array([float(np.linalg.lstsq(a[:, :1], impulse[j], rcond=None)[0][0]), 0.0])
    if not sol[0] > 0:
        return None
    return ProbeFit(float(sol[0]), float(sol[1]), float(friction_nm), int(j.size))


def plan_levels_measured(torque_nm: float, speed_rad_s: float, position_rad: float,
                         fit: ProbeFit, motor_inertia_kg_m2: float) -> list[LevelPlan]:
    """The two levels of the default mode, both at A = ``torque_nm``: the first planned on the
    axis the probe showed, the second the paper's first level (on 2 Jm), or the first again
    where that is shorter (an axis lighter than 2 Jm).

    The first is planned on J/(1 + PLAN_MARGIN), B/(1 + PLAN_MARGIN) and no Coulomb friction
    (a lighter, freer axis than measured: it would go faster), so that an axis within the
    margin reaches at most :data:`PLAN_SPEED_SHARE` of the speed limit: the push lasts until
    v(t) = A/B (1 - exp(-t/tp)) reaches it (A t / J without viscous friction; at most
    :data:`PLAN_MAX_TP` tp), and the move's total time is eq. 2's for the mean acceleration of
    the push and :data:`PLAN_TRAVEL_SHARE` of the travel (the frictionless travel; friction
    only shortens it); its ``accel_bound_rad_s2`` is A over the planned inertia. The second
    keeps the paper's short push, whose spectrum reaches higher (A t_a sinc(omega t_a / 2)):
    with the longer push alone the elastic preset's peak came out 1.0-1.3 % low instead of
    0.6 %, and the paper's second level (A/2) can add no speed on a damped axis (A/(2B) is
    below the target on Table 1's).
    """
    j = fit.inertia_kg_m2 / (1.0 + PLAN_MARGIN)
    b = fit.damping_nm_s / (1.0 + PLAN_MARGIN)
    p = PLAN_TRAVEL_SHARE * position_rad
    v = PLAN_SPEED_SHARE * speed_rad_s
    amplitude = torque_nm
    if b > 0:
        v_ss, tp = amplitude / b, j / b
        if v >= v_ss * (1.0 - math.exp(-PLAN_MAX_TP)):
            t_a = PLAN_MAX_TP * tp
            v = v_ss * (1.0 - math.exp(-PLAN_MAX_TP))
        else:
            t_a = -tp * math.log(1.0 - v / v_ss)
    else:
        t_a = v * j / amplitude
    alpha, t_tot = three_traits(v / t_a, v, p)
    measured = LevelPlan(amplitude, amplitude / j, t_tot, alpha, alpha * t_tot)
    paper = plan_levels(torque_nm, speed_rad_s, position_rad, motor_inertia_kg_m2)[0]
    return [measured, paper if paper.t_a < measured.t_a else measured]
