"""The CiA 402 power state machine of the drive, kept as data: states, statusword bits, commands.

Device side (the drive decides); canopen's ``BaseNode402`` is the master side of the same table.
Transition numbers are those of CiA 402 (IEC 61800-7-201), figure "state machine".
"""

from __future__ import annotations

import enum


class DeviceState(enum.Enum):
    """Power states; the value is the statusword pattern of bits 0-3, 5, 6."""

    NOT_READY_TO_SWITCH_ON = 0x00
    SWITCH_ON_DISABLED = 0x40
    READY_TO_SWITCH_ON = 0x21
    SWITCHED_ON = 0x23
    OPERATION_ENABLED = 0x27
    QUICK_STOP_ACTIVE = 0x07
    FAULT_REACTION_ACTIVE = 0x0F
    FAULT = 0x08

    @property
    def torque_enabled(self) -> bool:
        """True where the drive applies the torque of its mode (not zero torque)."""
        return self is DeviceState.OPERATION_ENABLED


class DeviceCommand(enum.Enum):
    """Device-control commands decoded from controlword bits 0-3 (fault reset: bit 7 edge)."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"
    SWITCH_ON_ENABLE = "switch on + enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    DISABLE_OPERATION = "disable operation"
    ENABLE_OPERATION = "enable operation"
    FAULT_RESET = "fault reset"


# Statusword bits besides the state pattern.
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
CW_FAULT_RESET = 1 << 7

# (mask, value) on controlword bits 0-3, tried in order (CiA 402 table "device control commands").
# "Switch on" and "disable operation" share the pattern 0b0111; which one it is depends on the
# state (SWITCHED_ON from READY_TO_SWITCH_ON, or from OPERATION_ENABLED).
_PATTERNS: tuple[tuple[int, int, DeviceCommand], ...] = (
    (0b0010, 0b0000, DeviceCommand.DISABLE_VOLTAGE),  # bit 1 = 0
    (0b0110, 0b0010, DeviceCommand.QUICK_STOP),  # bit 1 = 1, bit 2 = 0
    (0b0111, 0b0110, DeviceCommand.SHUTDOWN),  # 0b x110
    (0b1111, 0b0111, DeviceCommand.SWITCH_ON),
    (0b1111, 0b1111, DeviceCommand.SWITCH_ON_ENABLE),
)

# (state, command) -> (next state, CiA 402 transition number). Absent pairs: no change.
TRANSITIONS: dict[tuple[DeviceState, DeviceCommand], tuple[DeviceState, int]] = {
    (DeviceState.SWITCH_ON_DISABLED, DeviceCommand.SHUTDOWN): (DeviceState.READY_TO_SWITCH_ON, 2),
    (DeviceState.READY_TO_SWITCH_ON, DeviceCommand.SWITCH_ON): (DeviceState.SWITCHED_ON, 3),
    (DeviceState.READY_TO_SWITCH_ON, DeviceCommand.SWITCH_ON_ENABLE): (DeviceState.OPERATION_ENABLED, 34),
    (DeviceState.READY_TO_SWITCH_ON, DeviceCommand.DISABLE_VOLTAGE): (DeviceState.SWITCH_ON_DISABLED, 7),
    (DeviceState.READY_TO_SWITCH_ON, DeviceCommand.QUICK_STOP): (DeviceState.SWITCH_ON_DISABLED, 7),
    (DeviceState.SWITCHED_ON, DeviceCommand.ENABLE_OPERATION): (DeviceState.OPERATION_ENABLED, 4),
    (DeviceState.SWITCHED_ON, DeviceCommand.SHUTDOWN): (DeviceState.READY_TO_SWITCH_ON, 6),
    (DeviceState.SWITCHED_ON, DeviceCommand.DISABLE_VOLTAGE): (DeviceState.SWITCH_ON_DISABLED, 10),
    (DeviceState.SWITCHED_ON, DeviceCommand.QUICK_STOP): (DeviceState.SWITCH_ON_DISABLED, 10),
    (DeviceState.OPERATION_ENABLED, DeviceCommand.DISABLE_OPERATION): (DeviceState.SWITCHED_ON, 5),
    (DeviceState.OPERATION_ENABLED, DeviceCommand.SHUTDOWN): (DeviceState.READY_TO_SWITCH_ON, 8),
    (DeviceState.OPERATION_ENABLED, DeviceCommand.DISABLE_VOLTAGE): (DeviceState.SWITCH_ON_DISABLED, 9),
    (DeviceState.OPERATION_ENABLED, DeviceCommand.QUICK_STOP): (DeviceState.QUICK_STOP_ACTIVE, 11),
    (DeviceState.QUICK_STOP_ACTIVE, DeviceCommand.DISABLE_VOLTAGE): (DeviceState.SWITCH_ON_DISABLED, 12),
    (DeviceState.QUICK_STOP_ACTIVE, DeviceCommand.ENABLE_OPERATION): (DeviceState.OPERATION_ENABLED, 16),
    (DeviceState.FAULT, DeviceCommand.FAULT_RESET): (DeviceState.SWITCH_ON_DISABLED, 15),
}


def decode_command(controlword: int, previous_controlword: int, state: DeviceState) -> DeviceCommand | None:
    """The command a controlword gives in ``state`` (None: no command pattern matched).

    Fault reset is the rising edge of bit 7 and takes precedence, as in CiA 402; while bit 7
    stays set the other bits are ignored.
    """
    if controlword & CW_FAULT_RESET:
        rising = not previous_controlword & CW_FAULT_RESET
        return DeviceCommand.FAULT_RESET if rising else None
    for mask, value, command in _PATTERNS:
        if controlword & mask == value:
            break
    else:
        return None
    if command is DeviceCommand.SWITCH_ON and state is DeviceState.OPERATION_ENABLED:
        return DeviceCommand.DISABLE_OPERATION
    if command is DeviceCommand.SWITCH_ON_ENABLE and state in (DeviceState.SWITCHED_ON, DeviceState.QUICK_STOP_ACTIVE):
        return DeviceCommand.ENABLE_OPERATION
    return command


def next_state(state: DeviceState, command: DeviceCommand | None) -> DeviceState:
    """The state after ``command`` in ``state`` (unchanged where the table has no transition)."""
    if command is None:
        return state
    return TRANSITIONS.get((state, command), (state, 0))[0]


def statusword(state: DeviceState, *, target_reached: bool = False, internal_limit: bool = False,
               warning: bool = False) -> int:
    """Statusword 0x6041 for ``state``: state pattern, voltage enabled, remote, flags."""
    word = state.value | SW_REMOTE
    if state not in (DeviceState.NOT_READY_TO_SWITCH_ON, DeviceState.SWITCH_ON_DISABLED, DeviceState.FAULT):
        word |= SW_VOLTAGE_ENABLED
    if target_reached:
        word |= SW_TARGET_REACHED
    if internal_limit:
        word |= SW_INTERNAL_LIMIT
    if warning:
        word |= SW_WARNING
    return word
