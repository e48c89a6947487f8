"""pytest plugin: a simulated CiA 402 drive on a private python-can virtual bus for your tests.

Installed with the package (entry point ``pytest11``), it gives every test the fixtures

- ``sim_drive``: one :class:`SimulatedDrive` serving on its own virtual channel for the test;
- ``sim_drive_factory``: ``sim_drive_factory(plant="rigid", node_id=3, ...)`` for more of them.

Choose the drive with a marker, or parametrise the fixture indirectly::

    @pytest.mark.sim_drive(plant="rigid", node_id=3, seed=7, travel_rad=100.0)
    def test_rigid(sim_drive): ...

    @pytest.mark.parametrize("sim_drive", [{"plant": "rigid"}, {"plant": "elastic"}], indirect=True)
    def test_both(sim_drive): ...

Options: ``plant`` (a preset name, a TOML/JSON file, a mapping of the plant's symbols or a
``sim.plant.PlantParameters``; default ``"elastic"``), ``node_id`` (1), ``seed`` (1, the speed
noise), ``travel_rad`` (software position limits 0x607D at +-travel, written by SDO as a
machine builder would; default None: off, so the master must be given a travel limit),
``sample_time_s`` (the drive's power-on cycle). A master reaches the drive at
``interface="virtual", channel=sim_drive.channel``; :meth:`SimDriveHandle.read` reads an object
through a separate SDO client on its own bus. Without the installed entry point, load it with
``pytest -p sim.pytest_plugin``.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import pytest

#: Keyword arguments the marker and the factory accept, with their defaults.
DEFAULTS: dict[str, Any] = {"plant": "elastic", "node_id": 1, "seed": 1, "travel_rad": None,
                            "sample_time_s": None}


#: SDO answer timeout of the fixture's own client, s: the drive runs in the test's process, where
#: a loaded machine can delay its thread well past canopen's 0.3 s default.
SDO_TIMEOUT_S = 2.0


@dataclass
class SimDriveHandle:
    """A simulated drive serving on a private virtual bus.

    Attributes
    ----------
    interface, channel : str
        Where a master finds it: ``can.Bus(interface=..., channel=...)``.
    node_id : int
    plant : sim.plant.PlantParameters
        Its physics (``plant.Jm`` the motor inertia, kg m^2; ``plant.Bm`` the viscous
        friction, Nm s/rad: the true static gain is ``1 / plant.Bm``).
    drive : sim.drive.SimulatedDrive
    """

    interface: str
    channel: str
    node_id: int
    plant: Any
    drive: Any

    @property
    def bus_options(self) -> dict[str, Any]:
        """``interface``, ``channel`` and ``node_id``, as :func:`commissioning.commission` takes them."""
        return {"interface": self.interface, "channel": self.channel, "node_id": self.node_id}

    def read(self, index: int, subindex: int = 0) -> Any:
        """Object ``index:subindex`` read by SDO from a separate client on its own bus (raw value)."""
        return _with_sdo_client(self, lambda node: _variable(node, index, subindex).raw)

    def write(self, index: int, subindex: int, value: Any) -> None:
        """Write object ``index:subindex`` by SDO from a separate client on its own bus (raw value)."""
        def set_raw(node):
            _variable(node, index, subindex).raw = value

        _with_sdo_client(self, set_raw)


def _variable(node: Any, index: int, subindex: int) -> Any:
    import canopen

    entry = node.sdo[index]
    return entry if isinstance(entry, canopen.sdo.SdoVariable) else entry[subindex]


def _with_sdo_client(handle: SimDriveHandle, fn: Callable[[Any], Any]) -> Any:
    import canopen

    from sim import EDS_PATH

    network = canopen.Network()
    network.connect(interface=handle.interface, channel=handle.channel)
    try:
        node = network.add_node(handle.node_id, str(EDS_PATH))
        node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
        return fn(node)
    finally:
        network.disconnect()


def _start(options: Mapping[str, Any]) -> SimDriveHandle:
    from sim.drive import SimulatedDrive
    from sim.plant import PlantParameters, load_plant

    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise TypeError(f"sim_drive: unknown option {unknown[0]!r} (known: {', '.join(DEFAULTS)})")
    o = {**DEFAULTS, **options}
    plant = o["plant"] if isinstance(o["plant"], PlantParameters) else load_plant(o["plant"])
    channel = f"sim-drive-{uuid.uuid4().hex[:12]}"
    drive = SimulatedDrive(plant, channel, interface="virtual", node_id=o["node_id"], seed=o["seed"],
                           sample_time_s=o["sample_time_s"])
    handle = SimDriveHandle("virtual", channel, int(o["node_id"]), plant, drive)
    if o["travel_rad"] is not None:
        try:  # 0x607D in the drive's position unit, 1e-5 rad (docs/drive-interface.md)
            steps = round(float(o["travel_rad"]) * 1e5)
            handle.write(0x607D, 1, -steps)
            handle.write(0x607D, 2, steps)
        except BaseException:
            drive.close()
            raise
    return handle


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "sim_drive(plant='elastic', node_id=1, seed=1, travel_rad=None, sample_time_s=None): "
                   "the simulated drive the sim_drive fixture serves")


@pytest.fixture
def sim_drive_factory() -> Iterator[Callable[..., SimDriveHandle]]:
    """``make(**options) -> SimDriveHandle``: simulated drives, each on its own virtual bus,
    closed when the test ends."""
    handles: list[SimDriveHandle] = []

    def make(**options: Any) -> SimDriveHandle:
        handle = _start(options)
        handles.append(handle)
        return handle

    yield make
    for handle in reversed(handles):
        handle.drive.close()


@pytest.fixture
def sim_drive(request: pytest.FixtureRequest, sim_drive_factory) -> SimDriveHandle:
    """A simulated drive on a private virtual bus; options from ``@pytest.mark.sim_drive(...)``
    and indirect parametrisation (a dict; it wins over the marker)."""
    options: dict[str, Any] = {}
    marker = request.node.get_closest_marker("sim_drive")
    if marker is not None:
        if marker.args:
            raise TypeError("sim_drive marker: give its options by name, e.g. plant='rigid'")
        options.update(marker.kwargs)
    param = getattr(request, "param", None)
    if param is not None:
        if not isinstance(param, Mapping):
            raise TypeError(f"sim_drive parameter: a dict of options, got {param!r}")
        options.update(param)
    return sim_drive_factory(**options)
