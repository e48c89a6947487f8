"""The master-side CiA 402 table: every state pair, the statusword patterns."""

from __future__ import annotations

import itertools

import pytest

from commissioning.bus import cia402
from commissioning.bus.cia402 import Command, State
from sim import cia402 as sim_cia402

#: A canonical statusword per state (CiA 402-2, with "voltage enabled" where it belongs).
CANONICAL = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0023,
    State.OPERATION_ENABLED: 0x0027,
    State.QUICK_STOP_ACTIVE: 0x0007,
    State.FAULT_REACTION_ACTIVE: 0x000F,
    State.FAULT: 0x0008,
}


@pytest.mark.parametrize("state", list(State))
def test_decode_state_of_each_pattern_with_noise_bits(state):
    word = CANONICAL[state]
    assert cia402.decode_state(word) is state
    # bits outside the mask (voltage enabled, remote, target reached, internal limit) do not matter
    mask = cia402.STATUSWORD_PATTERNS[state][0]
    assert cia402.decode_state(word | (0xFFFF & ~mask & ~0x0080)) is state


def test_patterns_are_exclusive():
    for word in range(0x80):
        matches = [s for s, (m, v) in cia402.STATUSWORD_PATTERNS.items() if word & m == v]
        assert len(matches) <= 1, (hex(word), matches)


def test_unknown_statusword():
    with pytest.raises(cia402.UnknownStatusword):
        cia402.decode_state(0x0001)  # ready to switch on bit without "quick stop": no state


# --- the standard's table, as CiA 402-2 prints it (independent of canopen and of sim/) ------
#: Commanded transitions: number -> (from, to, controlword bits 0-3 and 7 of the command).
STANDARD = {
    2: (State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, 0x06),  # shutdown
    3: (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, 0x07),  # switch on
    4: (State.SWITCHED_ON, State.OPERATION_ENABLED, 0x0F),  # enable operation
    5: (State.OPERATION_ENABLED, State.SWITCHED_ON, 0x07),  # disable operation
    6: (State.SWITCHED_ON, State.READY_TO_SWITCH_ON, 0x06),  # shutdown
    7: (State.READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, 0x00),  # disable voltage
    8: (State.OPERATION_ENABLED, State.READY_TO_SWITCH_ON, 0x06),  # shutdown
    9: (State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED, 0x00),  # disable voltage
    10: (State.SWITCHED_ON, State.SWITCH_ON_DISABLED, 0x00),  # disable voltage
    11: (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, 0x02),  # quick stop
    12: (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED, 0x00),  # disable voltage
    15: (State.FAULT, State.SWITCH_ON_DISABLED, 0x80),  # fault reset (rising edge of bit 7)
}
#: 16 (QUICK STOP ACTIVE -> OPERATION ENABLED, enable operation) is in the standard but the
#: master never commands it: a quick stop ends through SWITCH ON DISABLED.
NOT_COMMANDED = {16}


def test_the_masters_transitions_are_the_standards():
    assert {(a, b): int(c) for (a, b), c in cia402.TRANSITIONS.items()} == {
        (a, b): cw for n, (a, b, cw) in STANDARD.items() if n not in NOT_COMMANDED}


def test_the_masters_table_is_canopens():
    """canopen's BaseNode402 table (canopen/profiles/p402.py), less what the drive does by itself
    and transition 16."""
    from canopen.profiles.p402 import State402

    theirs = {(State(a), State(b)): cw for (a, b), cw in State402.TRANSITIONTABLE.items()
              if a != "START" and State(a) not in cia402.TRANSIENT_STATES}
    ours = {(a, b): int(c) for (a, b), c in cia402.TRANSITIONS.items()}
    assert ours == {k: v for k, v in theirs.items()
                    if k != (State.QUICK_STOP_ACTIVE, State.OPERATION_ENABLED)}


# --- the master's table against the device's (sim/cia402.py), every state pair -----------
def _device_state(state: State) -> sim_cia402.DeviceState:
    return sim_cia402.DeviceState[state.name]


def _device_step(state: State, command: Command, previous_cw: int) -> State:
    """The state the simulated drive goes to when the master sends ``command`` in ``state``."""
    dev = _device_state(state)
    decoded = sim_cia402.decode_command(int(command), previous_cw, dev)
    return State[sim_cia402.next_state(dev, decoded).name]


def _drive(start: State, target: State) -> list[State]:
    """The master commands, the device obeys: states visited until target or no command."""
    path, state, previous_cw = [start], start, 0x00
    for _ in range(len(State)):
        cmd = cia402.next_command(state, target)
        if cmd is None:
            break
        state = _device_step(state, cmd, previous_cw)
        previous_cw = int(cmd)
        path.append(state)
    return path


@pytest.mark.parametrize("start,target", list(itertools.product(State, State)))
def test_every_state_pair_against_the_device(start, target):
    path = _drive(start, target)
    if start in cia402.TRANSIENT_STATES or start is target:
        assert path == [start]  # the drive leaves it by itself / is there; the master waits
    elif target in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE, State.FAULT):
        assert path == [start]  # states only the drive enters: nothing to command
    else:
        assert path[-1] is target, path
        assert len(set(path)) == len(path), path  # no loops: each command moved the device
        # and each step is the one the master's table expects of that command
        for a, b in zip(path, path[1:]):
            assert cia402.TRANSITIONS[(a, b)] is cia402.next_command(a, target)


@pytest.mark.parametrize("pair", list(cia402.TRANSITIONS))
def test_each_master_transition_is_the_devices(pair):
    a, b = pair
    previous = 0x00 if a is State.FAULT else int(cia402.HOLD.get(a, 0))
    assert _device_step(a, cia402.TRANSITIONS[pair], previous) is b


def test_the_device_has_no_commanded_transition_the_master_does_not_know():
    master = {(a.name, b.name) for a, b in cia402.TRANSITIONS}
    device = {(a.name, b.name) for (a, _c), (b, n) in sim_cia402.TRANSITIONS.items()
              if n not in NOT_COMMANDED and n != 34}  # 3+4 in one command: the master goes step by step
    assert device == master


def test_the_paths_the_session_uses():
    assert _drive(State.SWITCH_ON_DISABLED, State.OPERATION_ENABLED) == [
        State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED]
    assert _drive(State.FAULT, State.OPERATION_ENABLED)[1] is State.SWITCH_ON_DISABLED
    assert cia402.next_command(State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED) is Command.DISABLE_VOLTAGE
    assert cia402.next_command(State.QUICK_STOP_ACTIVE, State.OPERATION_ENABLED) is Command.DISABLE_VOLTAGE


@pytest.mark.parametrize("state,cmd", list(cia402.HOLD.items()))
def test_hold_commands_keep_the_device_where_it_is(state, cmd):
    assert _device_step(state, cmd, int(cmd)) is state


@pytest.mark.parametrize("state", list(State))
def test_the_devices_statusword_decodes_to_its_state(state):
    dev = _device_state(state)
    for flags in itertools.product((False, True), repeat=3):
        word = sim_cia402.statusword(dev, target_reached=flags[0], internal_limit=flags[1],
                                     warning=flags[2])
        assert cia402.decode_state(word) is state, hex(word)
