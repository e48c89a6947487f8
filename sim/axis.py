"""The axis of :mod:`commissioning.axis` on the simulated physics, no bus: the plant stepped
directly one drive cycle per ``apply``, for fast tests and offline studies (the benchmarks, the
campaign). It belongs to the simulator: the tool itself never imports it."""

from __future__ import annotations

from commissioning.axis import Axis

from .physics import PlantSimulator


class SimulatedAxis(Axis):
    """The plant's physics stepped directly, no bus: for fast tests and offline studies.

    Parameters
    ----------
    plant : sim.plant.PlantParameters
    sample_time_s : float
    seed : int or None
        Seed of the measurement noise.
    """

    def __init__(self, plant, sample_time_s: float = 1e-3, seed: int | None = None):
        super().__init__(sample_time_s)
        self.simulator = PlantSimulator(plant, sample_time_s, seed=seed)

    def _apply(self, torque_nm: float) -> tuple[float, float]:
        m = self.simulator.step(torque_nm)
        return m.velocity_rad_s, m.position_rad
