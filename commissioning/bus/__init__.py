"""The bus bridge to a CANopen CiA 402 drive (docs/drive-interface.md).

::

    from commissioning.bus import open_bus, DriveSession

    with open_bus(interface="virtual", channel="x") as bus, DriveSession(bus, node_id=1) as drive:
        info = drive.connect()
        axis = drive.torque_axis()      # a commissioning.axis.Axis in cyclic synchronous torque (10)
        axis.apply(0.1)
        drive.safe_stop()

Modules: :mod:`.network` (python-can bus, canopen network, traffic log), :mod:`.cia402`
(state machine as data), :mod:`.pdo` (the DBC's frames compiled for the hot path),
:mod:`.sdo` (SDO access), :mod:`.watch` (NMT, heartbeat, EMCY), :mod:`.identify` (the
identity, the profile it chooses and what it needs read), :mod:`.cycle_time` (the cycle object), :mod:`.cyclic`
(one SYNC cycle and its check), :mod:`.power` (CiA 402 enable and safe stop),
:mod:`.torque_axis` (the method's axis in CST), :mod:`.velocity_step` (the step in CSV),
:mod:`.tuning` (the tuning writer), :mod:`.parameters` (parameter list, DCF), :mod:`.session`
(the session, putting them together). No numerics of the method here.
"""

from .cia402 import Command, Mode, State
from .limits import DriveLimits
from .network import TrafficLog, open_bus
from .identify import DriveInfo
from .session import DriveSession
from .torque_axis import CanTorqueAxis

__all__ = ["CanTorqueAxis", "Command", "DriveInfo", "DriveLimits", "DriveSession", "Mode", "State",
           "TrafficLog", "open_bus"]
