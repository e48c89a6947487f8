"""Holding an overhauling load (a hoist whose gravity exceeds the stiction) before the experiment.

Knows nothing of the bus: it runs on the experiment's one-cycle ``step(torque_nm)``, which
returns the measurement (and records it, phase ``hold``).

At zero torque such an axis falls at once. :class:`Holder` is started when the standstill
finds the position leaving its start (:func:`fall_detected`, :data:`FALL_DETECT_COUNTS` counts
of the position or :data:`FALL_DETECT_RAD`) and, with ``u`` the torque against the fall:

1. **catch**: ``u`` grows by :data:`CATCH_GROWTH` a cycle, from ``Jm a0`` (a0 the fall's
   acceleration at zero torque: the load torque is at least that), until the fall's speed
   stops growing; then by :data:`STOP_GROWTH` a cycle until the fall stops. A load beyond the
   torque limit (the fall still accelerates at the limit) is refused there, with the figure;
2. **settle**: ``u`` is set to the torque the fall's own data give as the edge of holding
   (the fit of ``J a = T0 - u`` on the fall: T0 = load - Coulomb friction), and moved
   by a speed PI against any motion until the axis stays still (a creep left after
   :data:`CREEP_AFTER_S` is ramped against at :data:`CREEP_RATE_SHARE` of the torque limit per
   second);
3. **scan**: ``u`` rises at the same rate until the axis moves against the load, then falls
   until it moves with it: the torques between hold it (the stiction band, load +- stiction);
   the holding torque is the middle, where the axis then comes to rest.

The bound on the fall (:class:`FallBound`) is named at the detection, from the growth of the
catch and the fall's acceleration: the torque reaches the load within
``log(tau_bar / (Jm a0)) / log(CATCH_GROWTH)`` cycles (any load the limit can hold, on any
inertia of at least Jm), the speed grows at most ``a0`` meanwhile (+ the latency), and the
stop's growth then brings it to rest within a number of cycles fixed by ``a0`` alone. A fall
beyond it is refused (IdentificationError, with the figures), the drive then stopped.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import IdentificationError

#: The standstill sees a fall when the position left its start by this many position counts ...
FALL_DETECT_COUNTS = 8
#: ... and at least this, rad (an axis whose position resolution is not known: 27 counts of a
#: 24-bit encoder)
FALL_DETECT_RAD = 1e-5
#: Growth of the catching torque per cycle while the fall still accelerates ...
CATCH_GROWTH = 1.25
#: ... and once it decelerates, until it stops.
STOP_GROWTH = 1.02
#: Rate of the settle and scan ramps, as a share of the torque limit per second.
SCAN_RATE_SHARE = 0.1
#: Cycles between a measurement and the end of the cycle commanded from it, plus the cycle the
#: speed needs to show a change (the bound's latency).
LATENCY_CYCLES = 4
#: The bound takes the acceleration measured at the detection within this factor.
ACCEL_FACTOR = 2.0
#: The settling PI's closed loop, cycles (its Kp = J / (SETTLE_CYCLES Ts)).
SETTLE_CYCLES = 4
#: Still this many cycles: at rest.
REST_CYCLES = 20
#: A settle still creeping along the fall after this long, s, ramps its torque against the creep
#: at :data:`CREEP_RATE_SHARE` of the torque limit per second besides the PI: on a viscous axis the
#: PI's integral, on the inertia, closes in Bm / ki cycles (Bm 1.65 Nm s/rad: the creep's time
#: constant was 9 s, and a load 1.7 x its friction was not held within 30 s) ...
CREEP_AFTER_S = 0.5
#: ... at this share of the torque limit per second (a tenth of the scan's)
CREEP_RATE_SHARE = 0.01
#: A holding torque beyond this share of the torque limit is refused: the experiment's moves and
#: the supervisor's brakes have only the rest of it along the load (a two-mass hoist held at 0.56
#: of the limit passed the speed limit on its spring's swing, braking with 0.44 of it)
HOLD_MAX_SHARE = 0.5
#: The speed, with its growth over :data:`LATENCY_CYCLES`, reaching this share of the speed limit
#: either way gets the whole torque limit against the motion at once, whatever the phase: the
#: catch and the scans are sized for the load, not for the limit (a soft-spring hoist, K 0.2
#: Nm/rad, ran against its fall at 302 rad/s of a 300 rad/s limit, pushed by the scan's 1.7 Nm)
SPEED_GUARD_SHARE = 0.8
#: Settled again at most this many times when the axis slips in the standstill after the hold.
MAX_SETTLES = 3
#: Longest hold phase, s of machine time.
MAX_HOLD_S = 30.0


def detect_distance_rad(position_resolution_rad: float | None) -> float:
    """Displacement at which the standstill sees a fall, rad."""
    return max(FALL_DETECT_RAD, FALL_DETECT_COUNTS * (position_resolution_rad or 0.0))


def fall_detected(positions_rad: list[float], distance_rad: float) -> bool:
    """True when the position left its first value by more than ``distance_rad`` and the last
    two moves went the same way (a count of jitter is no fall)."""
    if len(positions_rad) < 3:
        return False
    d = positions_rad[-1] - positions_rad[0]
    if abs(d) <= distance_rad:
        return False
    s = math.copysign(1.0, d)
    return (positions_rad[-1] - positions_rad[-2]) * s > 0 and (positions_rad[-2] - positions_rad[-3]) * s >= 0


@dataclass(frozen=True)
class FallBound:
    """The most the load may fall before it is held: ``speed_rad_s`` and ``travel_rad`` from
    the start, named at the detection from ``accel_rad_s2`` (the fall's acceleration measured
    then, rad/s^2), the catch's growth per cycle and the torque limit (``catch_cycles`` and
    ``stop_cycles``, the longest the catch and the stop may last)."""

    speed_rad_s: float
    travel_rad: float
    accel_rad_s2: float
    catch_cycles: int
    stop_cycles: int
    detected_after_s: float
    detected_speed_rad_s: float
    detected_travel_rad: float
    renamed: int = 0
    first: FallBound | None = None  # the bound named at the detection, when renamed since

    def to_dict(self) -> dict:
        d = asdict(self)
        if self.first is None:
            d.pop("first")
        return d


def fall_bound(accel_rad_s2: float, speed_rad_s: float, travel_rad: float, elapsed_s: float,
               torque_nm: float, motor_inertia_kg_m2: float, sample_time_s: float) -> FallBound:
    """The :class:`FallBound` for a fall detected after ``elapsed_s`` at ``speed_rad_s`` and
    ``travel_rad`` (magnitudes), accelerating at ``accel_rad_s2`` at zero torque."""
    ts = sample_time_s
    a_hi = ACCEL_FACTOR * accel_rad_s2
    u0 = motor_inertia_kg_m2 * accel_rad_s2 / ACCEL_FACTOR
    n_catch = LATENCY_CYCLES + max(0, math.ceil(math.log(max(torque_nm / u0, 1.0)) / math.log(CATCH_GROWTH)))
    v_peak = abs(speed_rad_s) + a_hi * n_catch * ts
    # after the speed's peak the torque is at least the load's T0 and grows by STOP_GROWTH a
    # cycle: the deceleration is at least a0 (STOP_GROWTH^j - 1), whatever the inertia
    a_lo = accel_rad_s2 / ACCEL_FACTOR
    n_stop, lost = 0, 0.0
    while lost < v_peak and n_stop < 100000:
        n_stop += 1
        lost += a_lo * (STOP_GROWTH**n_stop - 1.0) * ts
    n_stop += LATENCY_CYCLES
    travel = abs(travel_rad) + v_peak * (n_catch + n_stop) * ts
    return FallBound(float(v_peak), float(travel), float(accel_rad_s2), int(n_catch), int(n_stop),
                     float(elapsed_s), float(abs(speed_rad_s)), float(abs(travel_rad)))


@dataclass
class HoldRecord:
    """What holding the load found (result.json ``hold``): the holding torque (Nm, signed as
    commanded), the stiction band scanned (``band_low_nm``, ``band_high_nm``), the fall's fit
    (``fall_t0_nm``: load minus Coulomb friction, ``inertia_kg_m2``), the bound and the fall
    measured (speed rad/s, travel rad from the start), the phase's duration (s), and how many
    times the axis was settled (``settled``)."""

    holding_torque_nm: float
    band_low_nm: float
    band_high_nm: float
    fall_t0_nm: float
    inertia_kg_m2: float | None
    bound: FallBound
    fall_speed_rad_s: float
    fall_travel_rad: float
    duration_s: float
    settled: int = 1  # times the settling PI brought it to rest (more: it slipped in the standstill)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["bound"] = self.bound.to_dict()
        return d


#: ``step(torque_nm) -> (velocity_rad_s, position_rad)``: one cycle of the experiment.
Step = Callable[[float], tuple[float, float]]


class Holder:
    """Catch, settle and scan (see the module docstring) from the fall the standstill saw.

    Parameters
    ----------
    step : Step
    positions_rad : list of float
        The standstill's positions so far (the first is the start).
    torque_nm, speed_rad_s, position_rad : float
        The limits: torque (Nm), speed (rad/s) and travel from the start (rad).
    motor_inertia_kg_m2, sample_time_s : float
    detect_rad : float
        Displacement that counts as motion.
    """

    def __init__(self, step: Step, positions_rad: list[float], torque_nm: float, speed_rad_s: float,
                 position_rad: float, motor_inertia_kg_m2: float, sample_time_s: float, detect_rad: float):
        self.step_fn = step
        self.ts = float(sample_time_s)
        self.tau_bar = float(torque_nm)
        self.speed_limit = float(speed_rad_s)
        self.travel_limit = float(position_rad)
        self.jm = float(motor_inertia_kg_m2)
        self.detect = float(detect_rad)
        self.x = [float(p) for p in positions_rad]
        self.u = [0.0] * len(self.x)  # torque against the fall of each sample
        self.start = self.x[0]
        self.s = math.copysign(1.0, self.x[-1] - self.start)  # the fall's direction
        n = len(self.x) - 1
        t = n * self.ts
        d = abs(self.x[-1] - self.start)
        v = self._speed(-1)
        # the fall from rest at the start (the first cycle at zero torque): d = a t^2 / 2; or the
        # last cycle's, where it grows (a spring winding up)
        a0 = max(2.0 * d / t**2, v / t, (v - self._speed(-2)) / self.ts if n >= 2 else 0.0)
        self.a0 = a0
        self.bound = fall_bound(a0, v, d, t, self.tau_bar, self.jm, self.ts)
        self.fall_speed = max(abs(self._speed(k)) for k in range(1, len(self.x)))
        self.fall_travel = d
        self.held_at = None  # index where the fall stopped

    # --- measurements ----------------------------------------------------------------
    def _speed(self, k: int) -> float:
        """Speed along the fall from the positions (cycle mean), rad/s."""
        if k < 0:
            k += len(self.x)
        if k <= 0:
            return 0.0
        return (self.x[k] - self.x[k - 1]) * self.s / self.ts

    def _cycle(self, u: float) -> None:
        guard = self._speed_guard()
        if guard:
            u = guard * self.tau_bar
        u = max(-self.tau_bar, min(self.tau_bar, u))
        _, x = self.step_fn(-self.s * u)
        self.x.append(float(x))
        self.u.append(u)
        if len(self.x) * self.ts > MAX_HOLD_S:
            raise IdentificationError(
                f"the load was not held within {MAX_HOLD_S:g} s of trying (the axis keeps moving "
                "at every torque tried): no standstill for the experiment")
        if self.held_at is None:  # the fall, and its bound
            v = abs(self._speed(-1))
            fell = abs(self.x[-1] - self.start)
            self.fall_speed = max(self.fall_speed, v)
            self.fall_travel = max(self.fall_travel, fell)
            b = self.bound
            if v > b.speed_rad_s or fell > b.travel_rad:
                raise IdentificationError(
                    f"the load was not held within the bound named at its detection: it fell "
                    f"{fell:.4g} rad at up to {self.fall_speed:.4g} rad/s (bound {b.travel_rad:.4g} rad, "
                    f"{b.speed_rad_s:.4g} rad/s, from its {b.accel_rad_s2:.4g} rad/s^2 at zero torque)")
        travel = abs(self.x[-1] - self.start)
        if travel > self.travel_limit or abs(self._speed(-1)) > self.speed_limit:
            raise IdentificationError(
                f"holding the load: travel {travel:.4g} rad, speed {abs(self._speed(-1)):.4g} rad/s beyond "
                f"the limits ({self.travel_limit:g} rad, {self.speed_limit:g} rad/s)")

    def _speed_guard(self) -> float:
        """+1 (the whole torque against the fall) or -1 (along it) when the speed, grown at its
        last acceleration over the latency, reaches :data:`SPEED_GUARD_SHARE` of the speed
        limit either way (a motor swinging on a soft spring runs against the fall too); else 0."""
        v = self._speed(-1)
        a = (v - self._speed(-2)) / self.ts if len(self.x) >= 3 else 0.0
        ahead = v + a * LATENCY_CYCLES * self.ts
        if max(abs(v), abs(ahead)) < SPEED_GUARD_SHARE * self.speed_limit:
            return 0.0
        return math.copysign(1.0, v if v != 0.0 else ahead)

    # --- the phases --------------------------------------------------------------------
    def run(self) -> HoldRecord:
        """Hold the load; IdentificationError (its ``hold`` attribute: the bound and the fall so
        far) when it cannot be held within the bound or the limits."""
        try:
            return self._run()
        except IdentificationError as exc:
            exc.hold = dict(bound=self.bound.to_dict(), fall_speed_rad_s=float(self.fall_speed),
                            fall_travel_rad=float(self.fall_travel),
                            duration_s=float((len(self.x) - 1) * self.ts))
            raise

    def _run(self) -> HoldRecord:
        n0 = len(self.x)
        self._catch()
        t0_nm, inertia = self._fit_fall(n0)
        # between the fall's T0 (the load minus the friction, low by the torque's lag on the
        # fast catch) and the torque that stopped it (above T0)
        u = min(max(0.5 * (t0_nm + self.u[self.held_at]), 0.0), self.tau_bar)
        u = self._settle(u, inertia)
        hi = self._scan(u, +1.0)
        lo = self._scan(hi, -1.0)
        # the middle of the band, where the settling PI brings the axis to rest once more
        hold = self._settle(0.5 * (lo + hi), inertia)
        self._inertia, self._hold = inertia, hold
        return HoldRecord(holding_torque_nm=float(-self.s * hold), band_low_nm=float(-self.s * lo),
                          band_high_nm=float(-self.s * hi), fall_t0_nm=float(-self.s * t0_nm),
                          inertia_kg_m2=inertia, bound=self.bound,
                          fall_speed_rad_s=float(self.fall_speed), fall_travel_rad=float(self.fall_travel),
                          duration_s=float((len(self.x) - 1) * self.ts))

    def settle_again(self, positions_rad: list[float], record: HoldRecord) -> HoldRecord:
        """The axis moved again at the holding torque (the samples since, ``positions_rad``: a
        load swinging on its springs slipped the motor): the settling PI once more from there;
        the record with the torque it ends at."""
        self.x.extend(float(p) for p in positions_rad)
        self.u.extend([self._hold] * len(positions_rad))
        self._hold = self._settle(self._hold, self._inertia)
        return dataclasses.replace(record, holding_torque_nm=float(-self.s * self._hold),
                                   settled=record.settled + 1,
                                   duration_s=float((len(self.x) - 1) * self.ts))

    def _catch(self) -> None:
        u = self.jm * self.a0 / ACCEL_FACTOR
        v_prev = self._speed(-1)
        growing, v_top = True, math.inf
        while True:
            u = min(self.tau_bar, u * (CATCH_GROWTH if growing else STOP_GROWTH))
            self._cycle(u)
            v = self._speed(-1)
            if v <= 0.0:  # stopped (or turned back)
                self.held_at = len(self.x) - 1
                return
            if growing:
                self._follow_acceleration((v - v_prev) / self.ts)
            if growing and v < v_prev:
                growing, v_top = False, v_prev
            elif not growing and v > v_top:
                growing = True  # it fell faster again: the slowing was a spring's swing, not the load held
            n_limit = self._at_limit_cycles()
            if u >= self.tau_bar and n_limit > LATENCY_CYCLES:
                self._check_heavy(v, self._speed(-1 - n_limit), n_limit)
            v_prev = v

    def _follow_acceleration(self, accel_rad_s2: float) -> None:
        """While the catch's torque is below the load, a fall accelerating beyond the bound's
        factor over the acceleration it was named for (the motor of a two-mass axis, pulled
        through the spring winding up) names the bound again for it (``bound.renamed``)."""
        b = self.bound
        if accel_rad_s2 > ACCEL_FACTOR * b.accel_rad_s2:
            n = len(self.x) - 1
            new = fall_bound(accel_rad_s2, self._speed(-1), abs(self.x[-1] - self.start), n * self.ts,
                             self.tau_bar, self.jm, self.ts)
            self.bound = dataclasses.replace(new, renamed=b.renamed + 1, first=b.first or b)

    def _at_limit_cycles(self) -> int:
        n = 0
        for u in reversed(self.u):
            if u < self.tau_bar:
                break
            n += 1
        return n

    def _check_heavy(self, v: float, v_start: float, n_limit: int) -> None:
        """At the torque limit (for ``n_limit`` cycles, from ``v_start``) the fall still
        accelerates, or decelerates too little to stop within the bound: the load is beyond the
        limit (IdentificationError with the figures). The mean over those cycles: a two-mass
        motor swings on its spring from one cycle to the next."""
        decel = (v_start - v) / (n_limit * self.ts)
        fell = abs(self.x[-1] - self.start)
        ahead = math.inf if decel <= 0 else v * v / (2.0 * decel)
        if fell + ahead <= self.bound.travel_rad:
            return
        what = (f"still accelerates at {-decel:.4g} rad/s^2" if decel <= 0 else
                f"decelerates at only {decel:.4g} rad/s^2 from {v:.4g} rad/s: {ahead:.4g} rad more "
                f"before it stops, beyond the {self.bound.travel_rad:.4g} rad bound")
        raise IdentificationError(
            f"the load is too heavy for the {self.tau_bar:g} Nm torque limit: against it at the limit "
            f"the axis {what} (it fell at {self.a0:.4g} rad/s^2 at zero torque); it fell {fell:.4g} rad "
            f"at up to {self.fall_speed:.4g} rad/s before the drive was stopped")

    def _fit_fall(self, n0: int) -> tuple[float, float | None]:
        """T0 (Nm) and J (kg m^2) of ``J a = T0 - u`` on the catch while the axis fell."""
        end = self.held_at if self.held_at is not None else len(self.x) - 1
        a, u = [], []
        for k in range(max(2, n0 - 3), end):
            v1, v0 = self._speed(k), self._speed(k - 1)
            if v1 > 0 and v0 > 0:
                a.append((v1 - v0) / self.ts)
                u.append(0.5 * (self.u[k] + self.u[k - 1]))
        if len(a) >= 3 and np.ptp(u) > 0:
            slope, icpt = np.polyfit(np.asarray(u), np.asarray(a), 1)
            if slope < 0:
                inertia = -1.0 / slope
                return float(icpt * inertia), float(inertia)
        return float(self.u[end]), None

    def _settle(self, u: float, inertia: float | None) -> float:
        """From ``u``, a speed PI until the axis stays still; the torque of its integral then.

        Kp = Jm / (SETTLE_CYCLES Ts): at high frequency a two-mass motor is Jm alone, so the
        loop closes there at most at 1 / (SETTLE_CYCLES Ts) (on the inertia the fall showed it
        crossed at 1600 rad/s on a 6.5 Jm three-mass axis and never settled); Ti = 4 J /
        Kp with J the inertia the fall showed (Jm when it showed none): the PI's zero a
        quarter of the whole axis's crossover."""
        j = max(inertia or self.jm, self.jm)
        kp = self.jm / (SETTLE_CYCLES * self.ts)
        ki = kp * self.ts / (4.0 * j / kp)
        creep_after = len(self.x) + int(round(CREEP_AFTER_S / self.ts))
        creep = CREEP_RATE_SHARE * self.tau_bar * self.ts
        while not self._still():
            v = self._speed(-1)
            u = min(self.tau_bar, max(0.0, u + ki * v))
            if len(self.x) >= creep_after:  # still creeping: against it, at the creep rate
                moved = (self.x[-1] - self.x[-REST_CYCLES]) * self.s
                if abs(moved) > 0.25 * self.detect:
                    u = min(self.tau_bar, max(0.0, u + math.copysign(creep, moved)))
            self._cycle(min(self.tau_bar, max(0.0, u + kp * v)))
        return u

    def _still(self) -> bool:
        """The position stayed within a quarter of the motion distance for :data:`REST_CYCLES`
        cycles (a slow creep is no rest: its friction is the sliding one)."""
        if len(self.x) <= REST_CYCLES:
            return False
        last = self.x[-REST_CYCLES:]
        return max(last) - min(last) <= 0.25 * self.detect

    def _scan(self, u: float, direction: float) -> float:
        """Ramp ``u`` up (``direction`` +1) until the axis rises, or down until it falls; the
        torque where it moved."""
        rate = SCAN_RATE_SHARE * self.tau_bar * self.ts
        low = high = self.x[-1] * self.s  # the extremes along the fall since the scan began
        while True:
            d = self.x[-1] * self.s
            low, high = min(low, d), max(high, d)
            if direction > 0 and d < high - self.detect or direction < 0 and d > low + self.detect:
                return u
            if direction > 0 and u >= self.tau_bar or direction < 0 and u <= 0.0:
                return u  # holds from the limit or from zero: that end of the band
            u = min(self.tau_bar, max(0.0, u + direction * rate))
            self._cycle(u)

