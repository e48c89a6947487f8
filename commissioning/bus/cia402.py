"""CiA 402 power drive state machine, master side, as data.

States are recognised from the statusword 0x6041 with the masks of CiA 402 (table
:data:`STATUSWORD_PATTERNS`); the master moves the drive with the controlword 0x6040 commands of
:class:`Command`; :data:`TRANSITIONS` lists the transitions of the standard the master can
command (numbered as in CiA 402-2, figure "state machine"). :func:`next_command` walks that
table towards a target state. No bus code here: :mod:`commissioning.bus.session` sends the
commands.
"""

from __future__ import annotations

import enum
from collections import deque

from canopen.profiles.p402 import State402


class State(enum.Enum):
    """Power drive states (the value is the name the tool prints)."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


class Mode(enum.IntEnum):
    """Modes of operation 0x6060 / 0x6061 that the tool uses."""

    NO_MODE = 0
    CYCLIC_SYNCHRONOUS_VELOCITY = 9
    CYCLIC_SYNCHRONOUS_TORQUE = 10


class Command(enum.IntEnum):
    """Controlword 0x6040 device-control commands (bits 0-3 and 7), canopen's values."""

    DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE
    QUICK_STOP = State402.CW_QUICK_STOP
    SHUTDOWN = State402.CW_SHUTDOWN
    SWITCH_ON = State402.CW_SWITCH_ON  # also "disable operation" (same bits)
    ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
    FAULT_RESET = State402.CW_SWITCH_ON_DISABLED  # bit 7: acts on the rising edge


#: (mask, value) of the statusword for each state, CiA 402-2 table "statusword" (canopen's
#: ``State402.SW_MASK``; its state names are this module's :class:`State` values).
STATUSWORD_PATTERNS: dict[State, tuple[int, int]] = {State(name): pattern
                                                     for name, pattern in State402.SW_MASK.items()}

#: Statusword bits the session checks on the hot path.
SW_FAULT = 0x0008
SW_OPERATION_ENABLED_MASK, SW_OPERATION_ENABLED = STATUSWORD_PATTERNS[State.OPERATION_ENABLED]

#: Transitions canopen's table has that the master does not command: the drive's own (0, 1, 14)
#: and 16, QUICK STOP ACTIVE back to OPERATION ENABLED (a quick stop is a stop: the tool goes
#: on through SWITCH ON DISABLED, transition 12).
_NOT_COMMANDED = frozenset({("START", "NOT READY TO SWITCH ON"), ("NOT READY TO SWITCH ON", "SWITCH ON DISABLED"),
                            ("FAULT REACTION ACTIVE", "FAULT"), ("QUICK STOP ACTIVE", "OPERATION ENABLED")})

#: Transitions the master commands: (from, to) -> controlword command (CiA 402 numbers 2-12
#: and 15), from canopen's ``State402.TRANSITIONTABLE``.
TRANSITIONS: dict[tuple[State, State], Command] = {
    (State(a), State(b)): Command(cw) for (a, b), cw in State402.TRANSITIONTABLE.items()
    if (a, b) not in _NOT_COMMANDED}

#: States the drive leaves by itself (transitions 0, 1, 14): the master only waits.
TRANSIENT_STATES = frozenset({State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE})


class UnknownStatusword(ValueError):
    """A statusword that matches no state pattern."""


def decode_state(statusword: int) -> State:
    """The state a statusword reports; :class:`UnknownStatusword` if none matches."""
    for state, (mask, value) in STATUSWORD_PATTERNS.items():
        if statusword & mask == value:
            return state
    raise UnknownStatusword(f"statusword 0x{statusword:04X} matches no CiA 402 state")


def _first_steps() -> dict[tuple[State, State], Command]:
    """For every pair (start, target) with a commanded path, the first command of a shortest one."""
    table: dict[tuple[State, State], Command] = {}
    for target in State:
        # breadth-first search backwards from the target over TRANSITIONS
        dist = {target: 0}
        queue = deque([target])
        while queue:
            s = queue.popleft()
            for (a, b), cmd in TRANSITIONS.items():
                if b == s and a not in dist:
                    dist[a] = dist[s] + 1
                    table[(a, target)] = cmd
                    queue.append(a)
    return table


#: (current, target) -> first command of a shortest commanded path; built from TRANSITIONS.
FIRST_STEP: dict[tuple[State, State], Command] = _first_steps()


def next_command(current: State, target: State) -> Command | None:
    """The controlword command that moves ``current`` one step towards ``target``.

    ``None`` when ``current`` is ``target`` (hold it: send the command that keeps it), when the
    drive must leave ``current`` by itself (:data:`TRANSIENT_STATES`), or when no commanded path
    exists.
    """
    if current == target or current in TRANSIENT_STATES:
        return None
    return FIRST_STEP.get((current, target))


#: Command that keeps a drive in each state the master may want to hold.
HOLD: dict[State, Command] = {
    State.SWITCH_ON_DISABLED: Command.DISABLE_VOLTAGE,
    State.READY_TO_SWITCH_ON: Command.SHUTDOWN,
    State.SWITCHED_ON: Command.SWITCH_ON,
    State.OPERATION_ENABLED: Command.ENABLE_OPERATION,
}
