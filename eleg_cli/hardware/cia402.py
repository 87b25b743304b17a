"""The CiA 402 drive state machine: controlwords the host sends, states the statusword shows,
and the transitions an (emulated) drive makes (CiA 402 figure 'state machine')."""

from enum import IntEnum

from numba import njit

# controlwords
SHUTDOWN = 0x0006
SWITCH_ON = 0x0007
ENABLE_OPERATION = 0x000F
DISABLE_VOLTAGE = 0x0000
QUICK_STOP = 0x0002
DISABLE_OPERATION = 0x0007
FAULT_RESET = 0x0080
MODE_CST = 10  # 0x6060: cyclic synchronous torque


class State(IntEnum):
    """States with the statusword bits (low byte) that show them."""

    NOT_READY = 0x00
    SWITCH_ON_DISABLED = 0x40
    READY_TO_SWITCH_ON = 0x21
    SWITCHED_ON = 0x23
    OPERATION_ENABLED = 0x27
    QUICK_STOP_ACTIVE = 0x07
    FAULT = 0x08


@njit(cache=True)
def state_code(status: int) -> int:
    """The `State` value a statusword (or its low byte) shows, −1 if it shows none (compiled:
    the host's tick checks every drive's state with it)."""
    if status & 0x4F == 0x40:
        return 0x40  # SWITCH_ON_DISABLED
    if status & 0x4F == 0x08 or status & 0x4F == 0x0F:
        return 0x08  # FAULT
    masked = status & 0x6F
    if masked == 0x21 or masked == 0x23 or masked == 0x27 or masked == 0x07:
        return masked  # READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP_ACTIVE
    if status & 0x4F == 0x00:
        return 0x00  # NOT_READY
    return -1


def state_of(status: int) -> State | None:
    """The state a statusword (or its low byte) shows; None if it shows none."""
    code = state_code(status)
    return None if code < 0 else State(code)


@njit(cache=True)
def next_state_code(state: int, controlword: int, previous_controlword: int) -> int:
    """The `State` value of a drive in `state` after it receives `controlword` (compiled: an
    emulated bridge's cycle steps its drives with it)."""
    if state == 0x08:  # FAULT
        if controlword & FAULT_RESET and not previous_controlword & FAULT_RESET:
            return 0x40  # SWITCH_ON_DISABLED
        return state
    low = controlword & 0x0F
    if low & 0x02 == 0:  # disable voltage
        return 0x40
    if low & 0x04 == 0:  # quick stop: from OPERATION_ENABLED to QUICK_STOP_ACTIVE
        return 0x07 if state == 0x27 else 0x40
    if low == 0x06:  # shutdown: READY_TO_SWITCH_ON, but not from NOT_READY
        return 0x21 if state != 0x00 else state
    if low == 0x07:  # switch on / disable operation: SWITCHED_ON from three states
        return 0x23 if state == 0x21 or state == 0x27 or state == 0x23 else state
    if low == 0x0F:  # enable operation: OPERATION_ENABLED from SWITCHED_ON
        return 0x27 if state == 0x23 or state == 0x27 else state
    return state


def next_state(state: State, controlword: int, previous_controlword: int) -> State:
    """The drive's state after it receives `controlword` in `state`."""
    return State(next_state_code(int(state), controlword, previous_controlword))


def path_to(target: State) -> list[int]:
    """Controlwords that walk a drive from switch on disabled to `target`."""
    steps = {
        State.READY_TO_SWITCH_ON: [SHUTDOWN],
        State.SWITCHED_ON: [SHUTDOWN, SWITCH_ON],
        State.OPERATION_ENABLED: [SHUTDOWN, SWITCH_ON, ENABLE_OPERATION],
    }
    return steps[target]
