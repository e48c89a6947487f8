"""A fine velocity from the position, where the drive's velocity object is coarse.

Pure functions on recorded traces. Many drives give 0x606C in rpm (0.105 rad/s a count, 30x
coarser than a servo axis's velocity noise) while 0x6064 counts 2^16..2^20 increments a
revolution. The position's backward difference is the mean velocity over each cycle, as the
drive's own is, quantised at one position count per cycle: ``position_resolution / Ts``. Where
that is finer than the velocity object's resolution, the analysis uses it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def velocity_from_position(position_rad: np.ndarray, sample_time_s: float) -> np.ndarray:
    """Mean velocity over each cycle, rad/s: ``(x[k] - x[k-1]) / Ts`` (the first sample repeats
    the second's; a trace of one sample gives 0)."""
    x = np.asarray(position_rad, dtype=float)
    if x.size < 2:
        return np.zeros_like(x)
    v = np.empty_like(x)
    v[1:] = np.diff(x) / sample_time_s
    v[0] = v[1]
    return v


def position_velocity_resolution(position_resolution_rad: float, sample_time_s: float) -> float:
    """Resolution of :func:`velocity_from_position`, rad/s: one position count per cycle."""
    return position_resolution_rad / sample_time_s


def finer_velocity(velocity_rad_s: np.ndarray, position_rad: np.ndarray, sample_time_s: float,
                   resolutions: Mapping[str, float] | None) -> tuple[np.ndarray, str | None]:
    """The finer of the recorded velocity and the one from the position.

    Parameters
    ----------
    resolutions : mapping or None
        ``velocity_rad_s`` and ``position_rad``: SI per count of the drive's objects (None or
        missing: the recorded velocity is kept).

    Returns
    -------
    (velocity, note)
        ``note`` is None when the recorded velocity is kept, else one line saying what was used.
    """
    v = np.asarray(velocity_rad_s, dtype=float)
    res = dict(resolutions or {})
    v_res, x_res = res.get("velocity_rad_s"), res.get("position_rad")
    if not v_res or not x_res:
        return v, None
    from_position = position_velocity_resolution(x_res, sample_time_s)
    if from_position >= v_res / 2:  # not clearly finer: keep the drive's own
        return v, None
    note = (f"velocity from the position ({from_position:.3g} rad/s a count per cycle) instead of the "
            f"drive's velocity object ({v_res:.3g} rad/s a count)")
    return velocity_from_position(position_rad, sample_time_s), note
