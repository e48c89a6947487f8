"""The time-domain replay check: a right model explains the motion, a wrong one does not."""

import numpy as np
import pytest

from commissioning.method import validation
from sim.physics import PlantSimulator
from sim.plant import dc_gain, load_plant, time_constant

TS = 1e-3


def recorded_move(plant):
    """A three-trait move on the real physics: a 20 ms torque pulse, coast, the opposite pulse."""
    sim = PlantSimulator(plant, TS, seed=4)
    torque = np.concatenate([np.full(20, 10.0), np.zeros(800), np.full(20, -10.0), np.zeros(800)])
    velocity = np.array([sim.step(t).velocity_rad_s for t in torque])
    return torque, velocity


def test_true_model_replays_within_a_few_percent():
    plant = load_plant("rigid")
    rec = recorded_move(plant)
    err = validation.replay_error([rec], dc_gain(plant), time_constant(plant), plant.Kf, 0.0, TS)
    assert err < 0.1  # te and the encoder noise are not in the model: 6 % here


@pytest.mark.parametrize("tp_factor", [0.4, 2.5])
def test_a_wrong_time_constant_is_caught(tp_factor):
    plant = load_plant("rigid")
    rec = recorded_move(plant)
    err = validation.replay_error([rec], dc_gain(plant), tp_factor * time_constant(plant),
                                  plant.Kf, 0.0, TS)
    assert err > 0.3


def test_replay_stays_stuck_below_stiction():
    v = validation.replay_velocity(np.full(50, 0.04), 31.25, 0.0175, 0.05, 0.0, TS)
    assert np.all(v == 0.0)
    v = validation.replay_velocity(np.full(50, 0.06), 31.25, 0.0175, 0.05, 0.0, TS)
    assert v[-1] > 0.0
