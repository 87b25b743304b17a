"""What both emulators are made of (the CAN emulator, emulator.py, and the serial bridge,
serial_emulator.py): the plant they are given, faults on demand and their checks, a CiA 402
drive's state machine and torque, the counts their channels report, and the currents their
drives deliver. No physics: the plant is injected."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numba import njit

from eleg_cli.config.hardware import Hardware, Scaling
from eleg_cli.control.records import (
    SENSED_ESB,
    SENSED_FOOT_PITCH,
    SENSED_I_PB,
    SENSED_MOTOR,
    SENSED_MOTOR_RATE,
    SENSED_Q,
    SENSED_QD,
    Applied,
    ControlOutput,
    Measurements,
    sensed_size,
    write_sensed,
)
from eleg_cli.errors import ConfigError
from eleg_cli.hardware import cia402
from eleg_cli.hardware.channels import (
    CHANNELS,
    DRIVES,
    FIRST_ESB,
    IMU_CHANNEL,
    N_CHANNELS,
    VALUES,
    WIDTHS,
)
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.realtime import check_cpu
from eleg_cli.kernel_cache import compiled_call
from eleg_cli.names import JOINTS

EMCY_GENERIC = 0x1000
EMCY_HEARTBEAT = 0x8130  # life guard / heartbeat error
EMCY_SYNC_LOST = 0x8240  # unexpected SYNC data length / SYNC lost (manufacturer use)
# the states the compiled drive steps test (cia402.State's values, as numba's constants)
FAULT, OPERATION_ENABLED = int(State.FAULT), int(State.OPERATION_ENABLED)
QUICK_STOP_ACTIVE, SWITCH_ON_DISABLED = int(State.QUICK_STOP_ACTIVE), int(State.SWITCH_ON_DISABLED)


class Plant(Protocol):
    """What the emulator drives (the simulation backend fits): sensors, drives, integration."""

    def observe(self) -> Measurements: ...

    def actuate(self, out: ControlOutput) -> Applied: ...

    def advance(self) -> None: ...

    def period(self, due: int, out: ControlOutput, sensed: np.ndarray) -> None:
        """`due` periods, the sensors and the delivered currents into `sensed` (control.records'
        flat layout; skipped when empty), then the drives take `out`: a bridge's cycle."""


@dataclass
class Faults:
    """Faults on demand, by role and tick (ticks counted from the first SYNC)."""

    silent: dict[str, int] = field(default_factory=dict)  # role → tick it stops answering
    drop_every: int = 0  # drop every n-th TPDO2 of every drive (0: never)
    late_s: float = 0.0  # delay every TPDO by this long (real-time soak tests)
    emcy: dict[str, int] = field(default_factory=dict)  # role → tick it sends an EMCY
    drive_fault: dict[str, int] = field(default_factory=dict)  # role → tick it enters FAULT
    spike: dict[str, tuple[int, float]] = field(default_factory=dict)  # role → (tick, rad or m)
    bus_silent: dict[str, int] = field(default_factory=dict)  # bus → tick it goes quiet
    bus_off: dict[str, int] = field(default_factory=dict)  # bus → tick its controller reports
    error_warning: dict[str, int] = field(default_factory=dict)  # bus → tick of an error warning
    no_heartbeat: dict[str, int] = field(default_factory=dict)  # role → tick its heartbeat stops
    reject_mapping: set[str] = field(default_factory=set)  # roles whose PDO mapping is refused
    stuck_in_fault: set[str] = field(default_factory=set)  # roles that start in FAULT for good
    refuse_enable: set[str] = field(default_factory=set)  # roles that never enable operation
    identity: dict[str, int] = field(default_factory=dict)  # role → wrong product code
    corrupt_every: int = 0  # serial bridge: change a byte of every n-th STATE frame
    truncate_every: int = 0  # serial bridge: cut every n-th STATE frame short


def refuse_unknown(targets: dict[str, dict], known: list[str], what: str, hw_file: Path) -> None:
    """A ConfigError for a fault aimed at a bus or node the hardware config does not have."""
    for kind, target in targets.items():
        for name in target:
            if name not in known:
                raise ConfigError(
                    "--fault", f"{kind}: {name!r} is not a {what} of {hw_file}: {', '.join(known)}"
                )


@njit(cache=True)
def drive_command(state, controlword, previous, stuck, refuses_enable):
    """A drive's state after a controlword (cia402), when it may be stuck in FAULT for good or
    refuse to enable operation (faults on demand)."""
    new = cia402.next_state_code(state, controlword, previous)
    if refuses_enable and new == OPERATION_ENABLED:
        return state
    if stuck and state == FAULT:
        return state
    return new


@njit(cache=True, inline="always")
def drive_current(state, torque_permille, rated_A):
    """The current a drive delivers: its torque command in ‰ of rated, none unless enabled."""
    return torque_permille * rated_A / 1000.0 if state == OPERATION_ENABLED else 0.0


class Cia402Drive:
    """An emulated drive's CiA 402 state machine and torque command (‰ of rated current),
    with the faults that concern it: stuck in FAULT, refusing to enable."""

    def __init__(self, role: str, faults: Faults):
        self.role = role
        self.stuck = role in faults.stuck_in_fault
        self.state = State.FAULT if self.stuck else State.SWITCH_ON_DISABLED
        self.refuses_enable = role in faults.refuse_enable
        self.controlword = 0
        self.torque_permille = 0

    def command(self, controlword: int) -> None:
        new = drive_command(
            int(self.state), controlword, self.controlword, self.stuck, self.refuses_enable
        )
        self.state = State(new)
        self.controlword = controlword

    def current_A(self, rated_A: float) -> float:
        return drive_current(int(self.state), self.torque_permille, rated_A)


class DriveBank:
    """The bridge's five drives (channels.CHANNELS order) as arrays, for `take_cycle`: state
    (State values), last controlword, torque (‰), and the faults on demand that concern them;
    `esb_drive[e]` the drive of ESB slot e; `rated_A` each drive's rated current."""

    def __init__(self, faults: Faults, scaling: Scaling, esb_slots: tuple[str, ...]):
        roles = CHANNELS[:DRIVES]
        self.stuck = np.array([r in faults.stuck_in_fault for r in roles])
        self.refuses_enable = np.array([r in faults.refuse_enable for r in roles])
        self.state = np.where(self.stuck, int(State.FAULT), int(State.SWITCH_ON_DISABLED))
        self.controlword = np.zeros(len(roles), np.int64)
        self.torque_permille = np.zeros(len(roles), np.int64)
        pb, esb = scaling.pb_rated_current_A, scaling.esb_rated_current_A
        self.rated_A = np.array([pb if r.endswith("_pb") else esb for r in roles])
        self.esb_drive = np.array([CHANNELS.index(f"{e}_esb") for e in esb_slots], np.int64)

    def arrays(self) -> tuple:
        """What `take_cycle` takes before the CYCLE's own values."""
        return (self.state, self.controlword, self.torque_permille, self.stuck,
                self.refuses_enable, self.rated_A, self.esb_drive)  # fmt: skip


@njit(cache=True)
def take_cycle(state, last_word, torque, stuck, refuses, rated_A, esb_drive, controlword,
               permille, faulted, i_pb, i_esb):  # fmt: skip
    """The drives take a CYCLE: its controlword and their torques (‰); a drive in QUICK STOP
    ACTIVE stops, then disables; those in the `faulted` bit mask (faults on demand) enter
    FAULT; then the currents they deliver, per joint and ESB slot, into `i_pb`, `i_esb`."""
    for d in range(state.shape[0]):
        state[d] = drive_command(state[d], controlword, last_word[d], stuck[d], refuses[d])
        last_word[d] = controlword
        torque[d] = permille[d]
        if state[d] == QUICK_STOP_ACTIVE:
            state[d] = SWITCH_ON_DISABLED
        if faulted >> d & 1:
            state[d] = FAULT
    for j in range(3):
        i_pb[j] = drive_current(state[j], torque[j], rated_A[j])
    for e in range(esb_drive.shape[0]):
        d = esb_drive[e]
        i_esb[e] = drive_current(state[d], torque[d], rated_A[d])


@njit(cache=True, inline="always")
def _saturated(value, bits):
    """A count rounded half to even and saturated to a signed field of `bits` (protocol.int16,
    protocol.int32)."""
    top = (1 << (bits - 1)) - 1
    return max(-top - 1, min(top, int(np.rint(value))))


@njit(cache=True)
def counts_into(sensed, per_unit, esb_index, counts):
    """What every channel reports, in counts (protocol.py and the EDS give the scaling), one
    row per channel (channels.py: PB joint, motor, joint rate, motor rate, current; ESB slider,
    tendon force, slider rate, current; the IMU its pitch), for a tick at once, from what was
    `sensed` (control.records' flat layout): `per_unit` the counts per SI unit in the order of
    channels.JOINT ..., `esb_index` each channel's ESB slot (−1: none)."""
    for j in range(3):
        counts[j, 0] = _saturated(sensed[SENSED_Q + j] * per_unit[0], 32)
        counts[j, 1] = _saturated(sensed[SENSED_MOTOR + j] * per_unit[1], 32)
        counts[j, 2] = _saturated(sensed[SENSED_QD + j] * per_unit[2], 16)
        counts[j, 3] = _saturated(sensed[SENSED_MOTOR_RATE + j] * per_unit[2], 16)
        counts[j, 4] = _saturated(sensed[SENSED_I_PB + j] * per_unit[6], 16)
    for c in range(3, 5):
        e = esb_index[c]
        if e >= 0:
            b = SENSED_ESB + 4 * e
            counts[c, 0] = _saturated(sensed[b] * per_unit[3], 32)
            counts[c, 1] = _saturated(sensed[b + 1] * per_unit[4], 32)
            counts[c, 2] = _saturated(sensed[b + 2] * per_unit[5], 16)
            counts[c, 3] = _saturated(sensed[b + 3] * per_unit[6], 16)
    counts[5, 0] = _saturated(sensed[SENSED_FOOT_PITCH] * per_unit[7], 32)


class SensorCounts:
    """What the channels of an emulated leg report, in counts: `counts_into` from `sensed`
    (what the plant's `period` writes, or `fill` from measurements) into `rows`, per channel
    a tuple of its counts (None for an ESB drive without a tendon here). Compiled now, so that
    an emulator does not spend its first frames in the compiler; `example` (measurements,
    applied): `fill` compiled for their types too."""

    def __init__(self, scaling: Scaling, esb_slots: tuple[str, ...], example=None):
        s = scaling
        self.per_unit = np.array(
            [s.joint_counts_per_rad, s.motor_counts_per_rad, s.velocity_counts_per_radps]
            + [s.slider_counts_per_m, s.force_counts_per_N, s.slider_velocity_counts_per_mps]
            + [s.current_counts_per_A, s.imu_counts_per_rad]
        )
        self.esb_index = np.full(N_CHANNELS, -1, np.int64)
        for e, slot in enumerate(esb_slots):
            self.esb_index[CHANNELS.index(f"{slot}_esb")] = e
        self.sensed = np.zeros(sensed_size(len(esb_slots)))
        self.rows = np.zeros((N_CHANNELS, VALUES), np.int64)
        self.present = [
            c < FIRST_ESB or c == IMU_CHANNEL or e >= 0 for c, e in enumerate(self.esb_index)
        ]
        self._count = compiled_call(counts_into, *self._args(self.sensed, self.rows))
        self._write = None
        if example is not None:
            self._write = compiled_call(write_sensed, *example, self.sensed)

    def _args(self, sensed: np.ndarray, rows: np.ndarray) -> tuple:
        return sensed, self.per_unit, self.esb_index, rows

    def __call__(self, meas: Measurements, applied: Applied) -> list[tuple[int, ...] | None]:
        self.fill(meas, applied)
        return self.tuples()

    def fill(self, meas: Measurements, applied: Applied) -> None:
        """The measurements and currents into `sensed`, then every channel's counts."""
        write = self._write or write_sensed  # dispatched by type when not compiled ahead
        write(meas, applied, self.sensed)
        self.count()

    def count(self) -> None:
        """Every channel's counts into `rows` from `sensed` as it is (compiled, no Python
        objects: an emulator's frame can be encoded from them as they are)."""
        self._count(*self._args(self.sensed, self.rows))

    def tuples(self) -> list[tuple[int, ...] | None]:
        """`rows` per channel as a tuple of its counts (None for an ESB without a tendon)."""
        return [
            tuple(row[: WIDTHS[c]]) if self.present[c] else None
            for c, row in enumerate(self.rows.tolist())
        ]

    def spiked(self, role: str, offset: float) -> tuple[int, ...] | None:
        """What `role` reports with `offset` (rad or m) added to the position last sensed: a
        sensor glitch (None for an ESB drive without a tendon here)."""
        c = CHANNELS.index(role)
        if not self.present[c]:
            return None
        if c == IMU_CHANNEL:
            position = SENSED_FOOT_PITCH
        elif c < FIRST_ESB:
            position = SENSED_Q + c
        else:
            position = SENSED_ESB + 4 * self.esb_index[c]
        sensed, rows = self.sensed.copy(), self.rows.copy()
        sensed[position] += offset
        self._count(*self._args(sensed, rows))
        return tuple(rows[c, : WIDTHS[c]].tolist())


def plant_commands(
    drives: dict[str, Cia402Drive], scaling: Scaling, esb_slots: tuple[str, ...]
) -> ControlOutput:
    """The currents the drives deliver to the plant (none unless Operation Enabled)."""
    s = scaling
    i_pb = np.array([drives[f"{j}_pb"].current_A(s.pb_rated_current_A) for j in JOINTS])
    i_esb = np.array([drives[f"{e}_esb"].current_A(s.esb_rated_current_A) for e in esb_slots])
    return ControlOutput(i_pb, i_esb, np.zeros(3), np.zeros(3))


def check_faults(faults: Faults, hw: Hardware, hw_file: Path) -> None:
    """ConfigError for a CAN fault aimed at a bus or node the hardware config does not have."""
    f = faults
    by_bus = {"bus-silent": f.bus_silent, "bus-off": f.bus_off, "error-warning": f.error_warning}
    refuse_unknown(by_bus, [b.name for b in hw.buses], "bus", hw_file)
    by_role = {
        "silent": f.silent,
        "emcy": f.emcy,
        "drive-fault": f.drive_fault,
        "spike": f.spike,
        "no-heartbeat": f.no_heartbeat,
        **node_faults(f),
    }
    refuse_unknown(by_role, [n.role for n in hw.nodes], "node", hw_file)


def node_faults(f: Faults) -> dict[str, set | dict]:
    """The faults of commissioning, by kind: the nodes each is aimed at."""
    return {
        "reject-mapping": f.reject_mapping,
        "stuck-fault": f.stuck_in_fault,
        "refuse-enable": f.refuse_enable,
        "identity": f.identity,
    }


class EmulatedLeg:
    """What both emulators hold: the hardware config, the plant, the ESB slots, the pace
    (step-locked or real time), the faults on demand (checked against the config), the period,
    the CPU, the ticks served, the drives' current commands and the sensors in counts. A
    subclass adds `_check_faults` and `_setup` (its link), and serves with `run`;
    `whole_cycles`: it steps its plant by `Plant.period` alone, else by observe, actuate and
    advance."""

    whole_cycles = False

    def __init__(
        self,
        hw: Hardware,
        hw_file: Path,
        plant: Plant,
        esb_slots: tuple[str, ...],
        step_locked: bool = True,
        faults: Faults | None = None,
        **link,
    ):
        self.hw, self.plant, self.esb_slots = hw, plant, esb_slots
        self.step_locked = step_locked
        self.faults = faults or Faults()
        self._check_faults(hw_file)
        self.period_s = 1.0 / hw.timing.rate_Hz
        check_cpu(hw.timing.emulator_cpu, f"{hw_file}: timing.emulator_cpu")
        self.ticks = 0
        self.commands = ControlOutput(*(np.zeros(k) for k in (3, len(esb_slots), 3, 3)))
        example = None
        if not self.whole_cycles:  # measurements one by one: their counts compiled now too
            example = (plant.observe(), plant.actuate(self.commands))
        self.sensor_counts = SensorCounts(hw.scaling, esb_slots, example)
        self.running = True
        self._setup(hw_file, **link)

    def _check_faults(self, hw_file: Path) -> None:
        """ConfigError for a fault this emulator cannot have."""

    def _setup(self, hw_file: Path, **link) -> None:
        """The emulator's link, opened now (a refusal leaves nothing open)."""
