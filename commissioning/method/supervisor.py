"""The experiment's supervisor: whatever the plan says, torque, speed and travel stay in limits.

Every cycle the supervisor turns the planned torque into the commanded one, from the last
measurement:

- torque: clipped to +-tau_bar;
- speed: a torque that pushes along the motion is reduced so that the speed ``speed_cycles``
  ahead stays below ``speed_margin * speed_limit``, at the acceleration tau / J_inst with
  J_inst the inertia the last cycle showed (last torque over the last speed change, never
  below the nameplate Jm): a delayed proportional approach, without overshoot when J_inst is
  the true inertia (4 cycles); a torque that brakes is never reduced;
- speed, whatever else drives it: the acceleration the last cycle measured beyond what the
  torque of the last two cycles can give the motor alone (tau / Jm, the most it can; a rigid
  axis without load never shows more) is driven by something else; when the speed,
  extrapolated ``latency_cycles`` ahead at that acceleration, would pass
  ``speed_margin * speed_limit``, it brakes with the full torque (a ``speed-brake`` event).
  On a two-mass axis the motor speed is not the speed of the whole: after the torque is cut
  the spring gives back to the motor the energy it stored, and the motor speed goes on rising
  at zero torque (JL = Jm = 2e-4 kg m^2, K = 12 Nm/rad, dip 243 rad/s: the plan cut the torque
  at 222 rad/s, a rigid-body speed of 295 rad/s, and the motor reached 304 rad/s 12 cycles
  later, +24 rad/s a cycle at zero torque). The limit on the torque cannot see that;
- travel: when the distance to the travel limit (``travel_margin * position_limit`` from the
  start point) is within the braking distance v^2 / (2 a_b) + |v| t_latency, with
  a_b = (tau_bar - |L|) / J_brake and J_brake the inertia measured on this move (impulse over
  speed gained while accelerating, which friction only makes larger), it brakes with the full
  torque (never more than stops J_brake within a cycle) until the speed reverses or the axis is
  at rest (``rest_speed_rad_s``), then holds zero torque for the rest of the move. From rest
  the direction is that of the torque, not the sign of the noise: a push whose reach passes the
  margin is cut, a resting axis is never braked.
- from rest the speed guard acts along the torque's direction too.

Limits within which no move can proceed (a full-torque cycle already passes the travel margin,
or the speed guard would cut the plan's steps below half the torque) are refused before the
experiment, with the figure (:meth:`Supervisor.refuse_infeasible`, UsageError).

Acting is not an error: each action is recorded as an event. Only a measurement beyond the
limits themselves is (:meth:`Supervisor.check` raises LimitTripError).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ..errors import LimitTripError, UsageError
from .limits import Limits


@dataclass
class Supervisor:
    """Per-cycle guard of the experiment (see the module docstring).

    Parameters
    ----------
    limits : Limits
    sample_time_s : float
    start_position_rad : float
        The travel limit is measured from here.
    speed_margin, travel_margin : float
        Fractions of the limits kept.
    latency_cycles : float
        Cycles between a measurement and the end of the cycle commanded from it (the
        measurement is a cycle mean, the torque has its lag, then a full cycle).
    rest_speed_rad_s : float
        At or below this |speed| the axis is at rest (the experiment's motion threshold, from
        the standstill noise): the supervisor's braking stops there (it never pushes a resting
        axis), and a torque from rest is guarded along its own direction.
    """

    limits: Limits
    sample_time_s: float
    start_position_rad: float = 0.0
    speed_margin: float = 0.9
    travel_margin: float = 0.95
    latency_cycles: float = 2.5
    speed_cycles: float = 4.0
    load_torque_nm: float = 0.0
    rest_speed_rad_s: float = 0.0
    hold_torque_nm: float = 0.0
    events: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.new_move("start")
        self.j_brake = self.limits.motor_inertia_kg_m2
        self._acted_in_move: set[str] = set()

    # --- moves -------------------------------------------------------------------------
    def new_move(self, phase: str) -> None:
        """A move starts from rest: reset the braking state and the inertia estimate."""
        self.phase = phase
        self.braking = 0.0  # sign of the velocity being braked, 0 if not braking
        self.hold_zero = False
        self._impulse = 0.0
        self._v0: float | None = None
        self._direction = 0.0
        self._v_prev: float | None = None
        self._tau_prev = 0.0  # torque of the cycle before the last measured one
        self._acted_in_move = set()

    @property
    def acted(self) -> bool:
        return bool(self.events)

    def _event(self, kind: str, time_s: float, **info: Any) -> None:
        if kind in self._acted_in_move:
            return
        self._acted_in_move.add(kind)
        self.events.append(dict(kind=kind, phase=self.phase, time_s=time_s, **info))

    # --- the guard -----------------------------------------------------------------------
    def command(self, planned_nm: float, time_s: float, velocity_rad_s: float,
                position_rad: float, last_torque_nm: float) -> float:
        """Torque to command this cycle, Nm, given the planned one and the last measurement."""
        lim = self.limits
        ts = self.sample_time_s
        v = velocity_rad_s
        hold = self.hold_torque_nm
        tau = self._clip(planned_nm)
        last_net = last_torque_nm - hold  # what accelerates the axis beyond the held load
        # inertia seen on this move (impulse / speed gained while the torque pushes along)
        direction = math.copysign(1.0, v) if v else 0.0
        if self._v0 is None or direction != self._direction:
            self._v0, self._impulse, self._direction = v, 0.0, direction  # a new motion
        else:
            self._impulse += last_net * ts
        dv = v - self._v0
        if abs(dv) > 0.5 and last_net * v > 0 and self._impulse * dv > 0:
            self.j_brake = max(lim.motor_inertia_kg_m2, abs(self._impulse / dv))
        jm = lim.motor_inertia_kg_m2
        j_inst = jm
        accel_measured = None if self._v_prev is None else (v - self._v_prev) / ts
        tau_before, self._tau_prev = self._tau_prev, last_torque_nm
        if self._v_prev is not None and abs(last_net) > 0.05 * lim.torque_nm:
            accel = accel_measured
            if accel * last_net > 0:
                j_inst = min(max(jm, abs(last_net / accel)), 10.0 * jm)
        self._v_prev = v
        at_rest = abs(v) <= self.rest_speed_rad_s
        if self.braking:
            if v * self.braking <= 0.0 or at_rest:  # stopped: braking more would push it back
                self.braking = 0.0
                self.hold_zero = True
            else:
                return self._clip(hold - self.braking * self._brake_nm(v))
        # speed, whatever else drives it (the spring of a two-mass axis giving back its energy,
        # a load): the measured acceleration beyond the most the torque of the last two cycles
        # (cycle means, the torque's lag) gives the motor alone, extrapolated over the latency
        if accel_measured is not None and v != 0.0:
            s = math.copysign(1.0, v)
            pushed = max(0.0, s * last_net, s * (tau_before - hold)) / jm
            rising = accel_measured * s - pushed
            vmax = self.speed_margin * lim.speed_rad_s
            ahead = abs(v) + rising * self.latency_cycles * ts
            if rising > 0.0 and ahead > vmax:
                self._event("speed-brake", time_s, velocity_rad_s=v, planned_nm=planned_nm,
                            commanded_nm=-s * lim.torque_nm, predicted_rad_s=ahead)
                return -s * lim.torque_nm
        if self.hold_zero:
            # zero torque for the rest of the move, unless the axis heads for the travel limit
            # again (a nearly frictionless two-mass axis: the load's spring pulls the stopped
            # motor on; without this check it drifted to -500 rad of a 500 rad limit)
            tau = hold
            if at_rest or v * (position_rad - self.start_position_rad) <= 0.0:
                return hold
        # travel: brake when the braking distance reaches the margin; at rest the direction is
        # the push's (the sign of the noise is no direction), and a push is cut, never braked
        net = tau - hold  # the push beyond the held load
        s = math.copysign(1.0, v) if not at_rest else (math.copysign(1.0, net) if net else 0.0)
        if s:
            travel = (position_rad - self.start_position_rad) * s  # along the motion
            room = self.travel_margin * lim.position_rad - travel
            decel = max(lim.torque_nm - abs(self.load_torque_nm), 0.1 * lim.torque_nm) / self.j_brake
            latency = (self.latency_cycles + 1.0) * ts
            coast = v * v / (2.0 * decel) + abs(v) * latency
            reach = coast + abs(net) / lim.motor_inertia_kg_m2 * latency**2
            if reach >= room and at_rest:
                allowed = max(0.0, (room - coast) * lim.motor_inertia_kg_m2 / latency**2)
                self._event("travel", time_s, position_rad=position_rad, velocity_rad_s=v,
                            braking_distance_rad=reach, planned_nm=planned_nm,
                            commanded_nm=hold + math.copysign(allowed, net))
                net = math.copysign(min(abs(net), allowed), net)
                tau = hold + net
            elif reach >= room:
                self.braking = s
                self._event("travel", time_s, position_rad=position_rad, velocity_rad_s=v,
                            braking_distance_rad=reach, inertia_kg_m2=self.j_brake)
                return self._clip(hold - s * self._brake_nm(v))
        # speed: limit a torque along the motion (from rest: along the push)
        if net * v > 0 or (at_rest and net):
            vmax = self.speed_margin * lim.speed_rad_s
            allowed = (vmax - abs(v)) * j_inst / (self.speed_cycles * ts)
            allowed = max(0.0, allowed)
            if abs(net) > allowed:
                self._event("speed", time_s, velocity_rad_s=v, planned_nm=planned_nm,
                            commanded_nm=hold + math.copysign(allowed, net))
                tau = hold + math.copysign(allowed, net)
        return tau

    def _clip(self, torque_nm: float) -> float:
        return max(-self.limits.torque_nm, min(self.limits.torque_nm, torque_nm))

    def refuse_infeasible(self) -> None:
        """Refuse, before anything moves, limits within which the experiment cannot proceed.

        - speed: from rest the speed guard lets through ``speed_margin * speed_limit * Jm /
          (speed_cycles * Ts)``; when that is under half the torque limit the plan's
          full-torque moves would be cut to a crawl (and then wait out their coast, 100 s at
          5 rad/s over 500 rad);
        - travel: from rest a torque tau moves the motor ``tau / Jm * ((latency_cycles + 1)
          Ts)^2`` before a brake can act; when that of the torque limit passes the travel
          margin, not one full-torque cycle fits.

        Raises
        ------
        UsageError
            With the figure and the limit that would do.
        """
        lim = self.limits
        ts, jm, tau = self.sample_time_s, lim.motor_inertia_kg_m2, lim.torque_nm
        vmax = self.speed_margin * lim.speed_rad_s
        from_rest = vmax * jm / (self.speed_cycles * ts)
        if from_rest < tau / 2.0:
            need = tau / 2.0 * self.speed_cycles * ts / (jm * self.speed_margin)
            raise UsageError(
                f"the speed limit {lim.speed_rad_s:g} rad/s is too low for the torque limit {tau:g} Nm: "
                f"{tau:g} Nm on the motor inertia {jm:g} kg m^2 passes {vmax:.4g} rad/s within "
                f"{vmax * jm / tau / ts:.2g} cycles of {ts * 1e3:g} ms, so the experiment's moves would be cut "
                f"to {from_rest:.3g} Nm; give --speed-limit {need:.3g} or more, or --torque-limit "
                f"{2.0 * from_rest:.3g} or less")
        latency = (self.latency_cycles + 1.0) * ts
        reach = tau / jm * latency**2
        room = self.travel_margin * lim.position_rad
        if reach > room:
            raise UsageError(
                f"the travel limit {lim.position_rad:g} rad is too short for the torque limit {tau:g} Nm: "
                f"{tau:g} Nm on the motor inertia {jm:g} kg m^2 moves the axis {reach:.3g} rad before "
                f"a brake can act ({self.latency_cycles + 1.0:g} cycles of {ts * 1e3:g} ms); give "
                f"--position-limit {reach / self.travel_margin:.3g} or more, or --torque-limit "
                f"{room * jm / latency**2:.3g} or less")

    def _brake_nm(self, velocity_rad_s: float) -> float:
        """Braking torque, Nm: the full torque, but no more than stops the inertia of this move
        within one cycle (more would push the axis back the other way)."""
        return min(self.limits.torque_nm, self.j_brake * abs(velocity_rad_s) / self.sample_time_s)

    def check(self, torque_nm: float, velocity_rad_s: float, position_rad: float) -> None:
        """Raise LimitTripError if a measurement is beyond a limit (the guard failed)."""
        lim = self.limits
        if abs(torque_nm) > lim.torque_nm * (1 + 1e-12):
            raise LimitTripError(f"torque {torque_nm:.4g} Nm beyond the limit {lim.torque_nm:g} Nm")
        if abs(velocity_rad_s) > lim.speed_rad_s:
            raise LimitTripError(
                f"speed {velocity_rad_s:.4g} rad/s beyond the limit {lim.speed_rad_s:g} rad/s "
                f"in phase {self.phase}")
        travel = position_rad - self.start_position_rad
        if abs(travel) > lim.position_rad:
            raise LimitTripError(
                f"travel {travel:.4g} rad beyond the limit {lim.position_rad:g} rad in phase {self.phase}")
