"""Plant models of the paper (Section 3), their parameters and their truth.

The symbols are the paper's (Giacomelli et al., IFAC 2018, Section 3), in SI units:

- ``Jm``  motor inertia, kg m^2
- ``JL``  load inertia (load side of the gear), kg m^2
- ``Kf``  Coulomb friction at the motor, Nm; also the stiction level unless ``Ks`` is given
- ``Ks``  breakaway (static) friction at the motor, Nm, ``>= Kf`` (optional, default ``Kf``)
- ``Bm``  viscous friction at the motor, Nm s/rad
- ``i``   gear ratio (motor angle / load angle)
- ``te``  electrical (torque) lag time constant, s
- ``K``, ``C``   stiffness (Nm/rad) and damping (Nm s/rad) of the transmission, load side;
  present for the two-mass elastic plant (eq. 18)
- ``J2``, ``K2``, ``C2``  a third mass behind a second elastic stage (a three-mass plant)
- ``noise``  RMS of the Gaussian velocity measurement noise, rad/s
- ``tau_load``  constant load torque seen at the motor shaft (a hoist's gravity), Nm
- ``encoder_bits``  encoder resolution, bits per motor revolution

The linear part of every plant is the state-space model returned by :func:`linear_model`;
the truth used by tests and benchmarks (DC gain, time constant, FRF, dip and peak) is
computed from it, never from undamped textbook formulas.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import optimize

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib


class PlantError(ValueError):
    """A plant description is incomplete or has an invalid value."""


@dataclass(frozen=True)
class PlantParameters:
    """Physical parameters of a simulated axis (SI units, see the module docstring)."""

    Jm: float
    JL: float
    Kf: float
    Bm: float
    i: float
    te: float
    K: float | None = None
    C: float | None = None
    J2: float | None = None
    K2: float | None = None
    C2: float | None = None
    Ks: float | None = None
    noise: float = 0.0
    tau_load: float = 0.0
    encoder_bits: int = 24

    def __post_init__(self) -> None:
        _validate(dataclasses.asdict(self))

    @property
    def elastic(self) -> bool:
        """True for the two- or three-mass plant (eq. 18), False for the rigid one (eq. 14)."""
        return self.K is not None

    @property
    def three_mass(self) -> bool:
        return self.J2 is not None

    @property
    def total_inertia(self) -> float:
        """Jtot = Jm + JL/i^2 (+ J2/i^2), kg m^2, reflected to the motor."""
        load = self.JL + (self.J2 or 0.0)
        return self.Jm + load / self.i**2

    @property
    def breakaway_torque(self) -> float:
        """Torque the motor must exceed to start moving, Nm (Ks, or Kf if Ks is unset)."""
        return self.Kf if self.Ks is None else self.Ks

    @property
    def encoder_step_rad(self) -> float:
        """Angle of one encoder count, rad."""
        return 2.0 * math.pi / 2**self.encoder_bits

    def replace(self, **changes: Any) -> PlantParameters:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


_REQUIRED = ("Jm", "JL", "Kf", "Bm", "i", "te")
_OPTIONAL = ("K", "C", "J2", "K2", "C2", "Ks", "noise", "tau_load", "encoder_bits")
_STRICTLY_POSITIVE = {"Jm", "i", "te", "K", "J2", "K2"}
_SIGNED = {"tau_load"}  # gravity may pull either way
#: Largest |value| of each key: far beyond the servo axes this simulator is for (Table 1 has
#: Jm 2.8e-4, JL 0.007, K 100), where the experiment's plan or the integration would not fit in
#: memory or time. A plant past them is refused with the figure.
_MAX = {"Jm": 1.0, "JL": 1e3, "J2": 1e3, "Kf": 1e3, "Ks": 1e3, "Bm": 1e3, "i": 1e3, "te": 0.1,
        "K": 1e9, "C": 1e6, "K2": 1e9, "C2": 1e6, "noise": 100.0, "tau_load": 1e3, "encoder_bits": 32}
#: Smallest torque lag, s: the drive cycle integrates it exactly, but below a microsecond it is
#: no servo amplifier.
_MIN_TE = 1e-6
#: Largest plant file read, bytes; deepest nesting of its tables and lists.
MAX_PLANT_BYTES = 100_000
MAX_PLANT_NESTING = 8


def _validate(values: Mapping[str, Any]) -> None:
    unknown = sorted(set(values) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise PlantError(f"unknown plant key {unknown[0]!r} (known: {', '.join(_REQUIRED + _OPTIONAL)})")
    for key in _REQUIRED:
        if values.get(key) is None:
            raise PlantError(f"plant key {key!r} is missing")
    for key, value in values.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise PlantError(f"plant key {key!r} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise PlantError(f"plant key {key!r} must be finite, got {value!r}")
        if abs(value) > _MAX[key]:
            raise PlantError(f"plant key {key!r} = {value:g} is out of range (|{key}| <= {_MAX[key]:g})")
        if key in _SIGNED:
            continue
        if key in _STRICTLY_POSITIVE and value <= 0:
            raise PlantError(f"plant key {key!r} must be positive, got {value!r}")
        if value < 0:
            raise PlantError(f"plant key {key!r} must not be negative, got {value!r}")
    if values["te"] < _MIN_TE:
        raise PlantError(f"plant key 'te' = {values['te']:g} is out of range (te >= {_MIN_TE:g} s)")
    if (values.get("K") is None) != (values.get("C") is None):
        raise PlantError("plant keys 'K' and 'C' go together (elastic plant)")
    third = [values.get(k) is None for k in ("J2", "K2", "C2")]
    if any(third) and not all(third):
        raise PlantError("plant keys 'J2', 'K2' and 'C2' go together (three-mass plant)")
    if not all(third) and values.get("K") is None:
        raise PlantError("a three-mass plant (J2, K2, C2) also needs 'K' and 'C'")
    if values.get("JL", 0) == 0 and values.get("K") is not None:
        raise PlantError("plant key 'JL' must be positive for an elastic plant")
    ks = values.get("Ks")
    if ks is not None and ks < values["Kf"]:
        raise PlantError(f"plant key 'Ks' ({ks}) must be at least 'Kf' ({values['Kf']})")
    bits = values.get("encoder_bits", 24)
    if int(bits) != bits or not 8 <= bits <= 32:
        raise PlantError(f"plant key 'encoder_bits' must be an integer in 8..32, got {bits!r}")


# Table 1 of the paper; noise 3 mrad/s RMS as in its simulations.
_TABLE1 = dict(Jm=2.8e-4, JL=0.0070, Kf=0.05, Bm=0.032, i=5.0, te=2.5e-4, noise=3e-3)
PRESETS: dict[str, dict[str, float]] = {
    "rigid": dict(_TABLE1),
    "elastic": dict(_TABLE1, K=100.0, C=0.3),
}


def load_plant(source: str | Path | Mapping[str, Any]) -> PlantParameters:
    """Return the plant named ``source`` (a preset), read from a TOML/JSON file, or from a dict.

    Raises
    ------
    PlantError
        With a one-line message naming the offending key or file.
    """
    if isinstance(source, Mapping):
        return _from_mapping(source, "plant")
    text = str(source)
    if text in PRESETS:
        return PlantParameters(**PRESETS[text])
    path = Path(text)
    if not path.is_file():
        raise PlantError(f"no plant preset or file named {text!r} (presets: {', '.join(PRESETS)})")
    try:
        if path.stat().st_size > MAX_PLANT_BYTES:
            raise PlantError(f"plant file {path} is larger than {MAX_PLANT_BYTES} bytes: not a plant")
        text = path.read_text(encoding="utf-8-sig")
        if _nesting(text) > MAX_PLANT_NESTING:
            raise PlantError(f"plant file {path} is nested too deeply (a plant is a flat table)")
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            data = tomllib.loads(text)
    except (ValueError, OSError, RecursionError) as exc:  # JSON/TOML decode errors are ValueErrors
        if isinstance(exc, PlantError):
            raise
        raise PlantError(f"cannot read plant file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise PlantError(f"plant file {path} must hold a table of keys")
    return _from_mapping(data, str(path))


def _nesting(text: str) -> int:
    """The deepest run of opening brackets in ``text`` (a bound on its nesting, without parsing)."""
    depth = deepest = 0
    for ch in text:
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth = max(0, depth - 1)
    return deepest


def _from_mapping(data: Mapping[str, Any], where: str) -> PlantParameters:
    try:
        _validate(data)
        return PlantParameters(**dict(data))
    except PlantError as exc:
        raise PlantError(f"{where}: {exc}") from None


# --- the linear model and its truth -----------------------------------------------------

def linear_model(plant: PlantParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Frictionless linear model dx/dt = A x + B u + Bf f, with u the commanded torque.

    Returns ``(A, B, Bf, n)``: ``B`` is the input of the commanded torque, ``Bf`` the input of
    a torque acting on the motor shaft after the lag (friction, load), ``n`` the state size.
    State order: ``[theta, omega, tau_r]`` (rigid) or
    ``[theta, omega, thetaL, omegaL, (theta2, omega2,) tau_r]`` (elastic), motor side angles in
    rad, speeds in rad/s, ``tau_r`` the applied torque after the lag in Nm.
    """
    p = plant
    if not p.elastic:
        A = np.array([
            [0.0, 1.0, 0.0],
            [0.0, -p.Bm / p.total_inertia, 1.0 / p.total_inertia],
            [0.0, 0.0, -1.0 / p.te],
        ])
        B = np.array([0.0, 0.0, 1.0 / p.te])
        Bf = np.array([0.0, 1.0 / p.total_inertia, 0.0])
        return A, B, Bf, 3
    n = 7 if p.three_mass else 5
    A = np.zeros((n, n))
    tr = n - 1  # index of tau_r
    # eq. 18 with dtheta = theta/i - thetaL: motor
    A[0, 1] = 1.0
    A[1, 0] = -p.K / (p.i**2 * p.Jm)
    A[1, 1] = (-p.Bm - p.C / p.i**2) / p.Jm
    A[1, 2] = p.K / (p.i * p.Jm)
    A[1, 3] = p.C / (p.i * p.Jm)
    A[1, tr] = 1.0 / p.Jm
    # load: JL thetaL'' = K dtheta + C dtheta' (- second stage)
    A[2, 3] = 1.0
    A[3, 0] = p.K / (p.i * p.JL)
    A[3, 1] = p.C / (p.i * p.JL)
    A[3, 2] = -p.K / p.JL
    A[3, 3] = -p.C / p.JL
    if p.three_mass:
        A[3, 2] -= p.K2 / p.JL
        A[3, 3] -= p.C2 / p.JL
        A[3, 4] = p.K2 / p.JL
        A[3, 5] = p.C2 / p.JL
        A[4, 5] = 1.0
        A[5, 2] = p.K2 / p.J2
        A[5, 3] = p.C2 / p.J2
        A[5, 4] = -p.K2 / p.J2
        A[5, 5] = -p.C2 / p.J2
    A[tr, tr] = -1.0 / p.te
    B = np.zeros(n)
    B[tr] = 1.0 / p.te
    Bf = np.zeros(n)
    Bf[1] = 1.0 / p.Jm
    return A, B, Bf, n


def load_torque_input(plant: PlantParameters) -> np.ndarray:
    """Input vector of the constant load torque ``tau_load`` (Nm at the motor shaft).

    On the rigid plant it acts on the motor; on the elastic plants it acts on the load
    (``i * tau_load`` at the load shaft), so at rest the motor sees ``tau_load`` through
    the transmission, as it would on a hoist.
    """
    A, B, Bf, n = linear_model(plant)
    if not plant.elastic:
        return -Bf
    v = np.zeros(n)
    v[3] = -plant.i / plant.JL
    return v


def frf(plant: PlantParameters, omega_rad_s: np.ndarray) -> np.ndarray:
    """True frequency response torque -> motor velocity (rad/s per Nm), frictionless, no noise.

    Parameters
    ----------
    omega_rad_s : array, shape (m,)
        Angular frequencies, rad/s.
    """
    A, B, _, n = linear_model(plant)
    w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
    # (j w I - A) x = B at every frequency at once (one LAPACK solve per frequency, as a loop would)
    m = 1j * w.reshape(-1, 1, 1) * np.eye(n) - A
    x = np.linalg.solve(m, np.broadcast_to(np.asarray(B, complex), (w.size, n))[..., None])
    return x[:, 1, 0].reshape(w.shape)


def dc_gain(plant: PlantParameters) -> float:
    """Static gain torque -> velocity, (rad/s)/Nm: 1/Bm (infinite without viscous friction)."""
    return math.inf if plant.Bm == 0 else 1.0 / plant.Bm


def time_constant(plant: PlantParameters) -> float:
    """Mechanical time constant Jtot/Bm, s, of the first-order model the method fits."""
    return math.inf if plant.Bm == 0 else plant.total_inertia / plant.Bm


def frf_extrema(plant: PlantParameters, omega_min: float = 1.0, omega_max: float = 1e4
                ) -> list[tuple[float, float]]:
    """The (dip, peak) pairs of |FRF|: list of ``(omega_antiresonance, omega_resonance)``, rad/s.

    Local minima and maxima of the true magnitude, refined to 1e-9 relative; empty for a rigid
    plant. Ordered by frequency.
    """
    w = np.logspace(math.log10(omega_min), math.log10(omega_max), 20000)
    mag = np.log(np.abs(frf(plant, w)))
    d = np.diff(mag)
    minima = [k for k in range(1, len(d)) if d[k - 1] < 0 <= d[k]]
    maxima = [k for k in range(1, len(d)) if d[k - 1] > 0 >= d[k]]

    def refine(k: int, sign: float) -> float:
        res = optimize.minimize_scalar(
            lambda lw: sign * math.log(abs(frf(plant, np.array([math.exp(lw)]))[0])),
            bracket=(math.log(w[k - 1]), math.log(w[k]), math.log(w[k + 1])),
            tol=1e-12,
        )
        return float(math.exp(res.x))

    dips = [refine(k, 1.0) for k in minima]
    peaks = [refine(k, -1.0) for k in maxima]
    pairs = []
    for dip in dips:
        above = [p for p in peaks if p > dip]
        if above:
            pairs.append((dip, min(above)))
    return pairs
