"""The ``--simulate`` wiring: the one place the tool builds a simulated drive.

The tool never imports ``sim`` to talk to a drive (a drive is described by its profile); this
module alone does, to put a simulator on a private virtual bus for ``--simulate`` and the
library's ``plant=`` (tests/test_tool_imports.py pins it).
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING

from ..errors import UsageError

if TYPE_CHECKING:
    from .connect import Connection


def start_simulator(c: Connection, channel: str, stack: contextlib.ExitStack) -> tuple[float, str]:
    """The simulated drive on a virtual ``channel`` (closed with ``stack``); (its plant's Jm, name).

    The only place the tool builds a simulator (it never imports ``sim`` to talk to a drive);
    the drive presents ``c.eds`` / ``c.profile`` when they are given.
    """
    from sim.drive import SimulatedDrive
    from sim.plant import PlantParameters, load_plant

    if isinstance(c.plant, PlantParameters):
        plant, plant_name = c.plant, "given"
    else:
        try:
            plant = load_plant(c.plant)
        except ValueError as exc:  # sim.plant.PlantError
            raise UsageError(f"{c.plant_option}: {exc}") from exc
        plant_name = str(c.plant)
    presents = {}
    if c.eds is not None:
        presents["eds"] = str(c.eds)
    if c.profile is not None:
        presents["profile"] = c.profile if isinstance(c.profile, str) else getattr(c.profile, "path", c.profile)
    stack.enter_context(SimulatedDrive(interface="virtual", channel=channel, node_id=c.node_id, plant=plant,
                                       **presents))
    return float(plant.Jm), plant_name
