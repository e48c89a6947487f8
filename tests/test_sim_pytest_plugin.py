"""The pytest plugin (``sim.pytest_plugin``) as a user's test suite sees it: run by pytester.

The entry point ``pytest11`` is only registered by an install, so the inner runs load the
plugin with ``-p sim.pytest_plugin``, as a checkout does. Each inner run is a process of its own,
as a user's suite is: an in-process run puts sys.modules back afterwards, dropping the numpy it
imported first, and the next numpy import of this process then fails ("cannot load module more
than once per process").
"""

from __future__ import annotations

import pytest

pytest_plugins = ["pytester"]

USERS_TESTS = '''
import can
import pytest


def test_default_drive(sim_drive):
    assert sim_drive.interface == "virtual" and sim_drive.node_id == 1
    assert sim_drive.plant.K is not None                  # the elastic preset
    assert sim_drive.read(0x6041) & 0x4F == 0x40         # SWITCH ON DISABLED, by SDO
    assert sim_drive.read(0x607D, 1) == 0                # software position limits off


@pytest.mark.sim_drive(plant="rigid", node_id=7, travel_rad=50.0)
def test_marker_chooses_the_drive(sim_drive):
    assert sim_drive.node_id == 7 and sim_drive.plant.K is None
    assert sim_drive.read(0x607D, 2) == 50 * 100000
    with can.Bus(interface="virtual", channel=sim_drive.channel) as bus:   # its own bus ...
        bus.send(can.Message(arbitration_id=0x000, data=[0x80, 7], is_extended_id=False))
        boot = bus.recv(2.0)                                               # ... answers
        while boot is not None and boot.arbitration_id != 0x707:
            boot = bus.recv(2.0)
    assert boot is not None


@pytest.mark.parametrize("sim_drive", [{"node_id": 2}, {"node_id": 3}], indirect=True)
def test_indirect_parametrisation(sim_drive):
    assert sim_drive.read(0x1018, 1) > 0 and sim_drive.node_id in (2, 3)


def test_factory_gives_private_buses(sim_drive_factory):
    a, b = sim_drive_factory(), sim_drive_factory(node_id=1, plant="rigid")
    assert a.channel != b.channel
    a.write(0x2100, 1, 0.25)
    assert a.read(0x2100, 1) == 0.25 and b.read(0x2100, 1) == 0.0   # one drive, not the other


def test_unknown_option_is_an_error(sim_drive_factory):
    with pytest.raises(TypeError, match="unknown option 'plnt'"):
        sim_drive_factory(plnt="rigid")
'''


def test_users_tests_get_a_simulated_drive(pytester: pytest.Pytester):
    pytester.makepyfile(test_users=USERS_TESTS)
    result = pytester.runpytest_subprocess("-p", "sim.pytest_plugin", "-q")
    result.assert_outcomes(passed=6)


def test_the_marker_is_registered(pytester: pytest.Pytester):
    """--strict-markers accepts @pytest.mark.sim_drive: the plugin registers it."""
    pytester.makepyfile(test_m='''
import pytest

@pytest.mark.sim_drive(plant="rigid")
def test_x():
    pass
''')
    pytester.runpytest_subprocess("-p", "sim.pytest_plugin", "--strict-markers", "-q").assert_outcomes(passed=1)
