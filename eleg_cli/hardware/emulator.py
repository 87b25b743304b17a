"""An emulated eLeg: one canopen `LocalNode` per drive (with the project's EDS), the CiA 402
state machine, TPDOs answered and RPDOs applied on SYNC, drive-side watchdogs, faults on
demand, and a plant injected from outside (this package knows no physics model).

Frames of every bus are handled on one thread (select() over the buses' sockets, or one inbox
fed by a reader per bus), so a tick sees all buses at once. An RPDO sent after SYNC k is taken
by its drive at SYNC k + 1 and acts from then on, as a CiA 402 drive's synchronous RPDO does:
the host's commands reach the leg one period after the measurements they answer. The plant's
move to SYNC k + 1 is computed as soon as every drive commanded has its RPDO (at SYNC k + 1 at
the latest), and once SYNC k + 1 has arrived on every bus every drive answers with its TPDOs.

* step-locked: the plant advances one control period per tick; deterministic (CI tests).
* real-time: the plant advances as many periods as the wall clock says have passed since the
  last tick, and the drives fault on their own when SYNC or the host heartbeat stops.
"""

import contextlib
import queue
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import can
import canopen
import numpy as np
from canopen.sdo import SdoAbortedError
from numba import njit

from eleg_cli.config.hardware import IMU, Hardware, Node, Scaling, eds_path
from eleg_cli.control.records import Applied, ControlOutput, Measurements
from eleg_cli.errors import ConfigError
from eleg_cli.hardware import cia402, protocol
from eleg_cli.hardware.can_bus import HOST_NODE_ID, open_buses
from eleg_cli.hardware.channels import CHANNELS, FIRST_ESB, IMU_CHANNEL, N_CHANNELS, VALUES, WIDTHS
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.realtime import check_cpu, pin_thread, without_gc_pauses
from eleg_cli.hardware.slcan_adapter import AdapterError, SlcanAdapter
from eleg_cli.kernel_cache import compiled_call
from eleg_cli.names import JOINTS

EMCY_GENERIC = 0x1000
EMCY_HEARTBEAT = 0x8130  # life guard / heartbeat error
EMCY_SYNC_LOST = 0x8240  # unexpected SYNC data length / SYNC lost (manufacturer use)


class Plant(Protocol):
    """What the emulator drives (the simulation backend fits): sensors, drives, integration."""

    def observe(self) -> Measurements: ...

    def actuate(self, out: ControlOutput) -> Applied: ...

    def advance(self) -> None: ...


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
        new = cia402.next_state(self.state, controlword, self.controlword)
        if self.refuses_enable and new == State.OPERATION_ENABLED:
            new = self.state
        if not (self.stuck and self.state == State.FAULT):
            self.state = new
        self.controlword = controlword

    def current_A(self, rated_A: float) -> float:
        if self.state != State.OPERATION_ENABLED:
            return 0.0
        return self.torque_permille * rated_A / 1000.0


def drive_counts(
    role: str,
    meas: Measurements,
    applied: Applied,
    scaling: Scaling,
    esb_slots: tuple[str, ...],
    offset: float = 0.0,
) -> tuple[int, ...] | None:
    """What a drive reports, in counts (protocol.py and the EDS give the scaling): PB joint,
    motor, joint rate, motor rate, current; ESB slider, tendon force, slider rate, current; the
    IMU its pitch. `offset` (rad or m) is added to the position (a sensor spike). None for an
    ESB drive without a tendon in this config."""
    s = scaling
    if role == IMU:
        return (protocol.int32((meas.foot_pitch_rad + offset) * s.imu_counts_per_rad),)
    slot, branch = role.split("_")
    if branch == "pb":
        j = JOINTS.index(slot)
        return (
            protocol.int32((meas.q_rad[j] + offset) * s.joint_counts_per_rad),
            protocol.int32(meas.motor_rad[j] * s.motor_counts_per_rad),
            protocol.int16(meas.qd_radps[j] * s.velocity_counts_per_radps),
            protocol.int16(meas.motor_radps[j] * s.velocity_counts_per_radps),
            protocol.int16(applied.i_pb_A[j] * s.current_counts_per_A),
        )
    if slot not in esb_slots:
        return None
    e = esb_slots.index(slot)
    return (
        protocol.int32((meas.slider_m[e] + offset) * s.slider_counts_per_m),
        protocol.int32(meas.tendon_force_N[e] * s.force_counts_per_N),
        protocol.int16(meas.slider_mps[e] * s.slider_velocity_counts_per_mps),
        protocol.int16(applied.i_esb_A[e] * s.current_counts_per_A),
    )


@njit(cache=True, inline="always")
def _saturated(value, bits):
    """A count rounded half to even and saturated to a signed field of `bits` (protocol.int16,
    protocol.int32)."""
    top = (1 << (bits - 1)) - 1
    return max(-top - 1, min(top, int(np.rint(value))))


@njit(cache=True)
def counts_into(meas, applied, per_unit, esb_index, counts):
    """What every channel reports, in counts, one row per channel (channels.py; `drive_counts`
    compiled, for a tick's worth at once): `per_unit` the counts per SI unit in the order of
    channels.JOINT ..., `esb_index` each channel's ESB slot (−1: none)."""
    for j in range(3):
        counts[j, 0] = _saturated(meas.q_rad[j] * per_unit[0], 32)
        counts[j, 1] = _saturated(meas.motor_rad[j] * per_unit[1], 32)
        counts[j, 2] = _saturated(meas.qd_radps[j] * per_unit[2], 16)
        counts[j, 3] = _saturated(meas.motor_radps[j] * per_unit[2], 16)
        counts[j, 4] = _saturated(applied.i_pb_A[j] * per_unit[6], 16)
    for c in range(3, 5):
        e = esb_index[c]
        if e >= 0:
            counts[c, 0] = _saturated(meas.slider_m[e] * per_unit[3], 32)
            counts[c, 1] = _saturated(meas.tendon_force_N[e] * per_unit[4], 32)
            counts[c, 2] = _saturated(meas.slider_mps[e] * per_unit[5], 16)
            counts[c, 3] = _saturated(applied.i_esb_A[e] * per_unit[6], 16)
    counts[5, 0] = _saturated(meas.foot_pitch_rad * per_unit[7], 32)


class SensorCounts:
    """What the channels of an emulated leg report, in counts: `counts_into` for a tick at
    once (per channel a tuple of its counts, None for an ESB drive without a tendon here)."""

    def __init__(self, scaling: Scaling, esb_slots: tuple[str, ...]):
        s = scaling
        self.per_unit = np.array(
            [s.joint_counts_per_rad, s.motor_counts_per_rad, s.velocity_counts_per_radps]
            + [s.slider_counts_per_m, s.force_counts_per_N, s.slider_velocity_counts_per_mps]
            + [s.current_counts_per_A, s.imu_counts_per_rad]
        )
        self.esb_index = np.full(N_CHANNELS, -1, np.int64)
        for e, slot in enumerate(esb_slots):
            self.esb_index[CHANNELS.index(f"{slot}_esb")] = e
        self.rows = np.zeros((N_CHANNELS, VALUES), np.int64)
        self.present = [
            c < FIRST_ESB or c == IMU_CHANNEL or e >= 0 for c, e in enumerate(self.esb_index)
        ]
        self._call = None

    def __call__(self, meas: Measurements, applied: Applied) -> list[tuple[int, ...] | None]:
        if self._call is None:  # its types stay those of the first call: skip numba's dispatch
            self._call = compiled_call(
                counts_into, meas, applied, self.per_unit, self.esb_index, self.rows
            )
        self._call(meas, applied, self.per_unit, self.esb_index, self.rows)
        return [
            tuple(row[: WIDTHS[c]]) if self.present[c] else None
            for c, row in enumerate(self.rows.tolist())
        ]


def plant_commands(
    drives: dict[str, Cia402Drive], scaling: Scaling, esb_slots: tuple[str, ...]
) -> ControlOutput:
    """The currents the drives deliver to the plant (none unless Operation Enabled)."""
    s = scaling
    i_pb = np.array([drives[f"{j}_pb"].current_A(s.pb_rated_current_A) for j in JOINTS])
    i_esb = np.array([drives[f"{e}_esb"].current_A(s.esb_rated_current_A) for e in esb_slots])
    return ControlOutput(i_pb, i_esb, np.zeros(3), np.zeros(3))


class EmulatedDrive(Cia402Drive):
    """One CAN drive: its LocalNode (SDO, NMT, EMCY) and the RPDO latched until SYNC."""

    def __init__(self, node: Node, od_path: Path, network: canopen.Network, faults: Faults):
        super().__init__(node.role, faults)
        self.bus = node.bus
        self.node_id = node.node_id
        self.local = canopen.LocalNode(node.node_id, str(od_path))
        network.add_node(self.local)
        self.latched: tuple[int, int] | None = None
        self.mode = 0
        if node.role in faults.identity:
            self.local.data_store.setdefault(0x1018, {})[2] = faults.identity[node.role].to_bytes(
                4, "little"
            )
        self.local.add_read_callback(self._read)
        self.local.add_write_callback(self._write)
        self.reject_mapping = node.role in faults.reject_mapping

    def _read(self, index, subindex, od):
        if index == 0x6041:
            return int(self.state)
        if index == 0x6061:
            return self.mode
        return None

    def _write(self, index, subindex, od, data):
        if index == 0x6040:
            self.command(int.from_bytes(data, "little"))
        elif index == 0x6060:
            self.mode = int.from_bytes(data, "little", signed=True)
        elif index in (0x1600, 0x1A00, 0x1A01) and self.reject_mapping and subindex > 0:
            raise SdoAbortedError(0x06040041)  # object cannot be mapped

    def fault(self) -> None:
        self.state = State.FAULT
        self.local.emcy.send(EMCY_GENERIC, 0x01)

    def apply_latched(self) -> None:
        if self.latched is not None:
            controlword, torque = self.latched
            self.command(controlword)
            self.torque_permille = torque
            self.latched = None
        if self.state == State.QUICK_STOP_ACTIVE:
            self.state = State.SWITCH_ON_DISABLED


class Emulator:
    """The emulated leg on the buses of a hardware config; `run()` until `stop()` is true."""

    def __init__(
        self,
        hw: Hardware,
        hw_file: Path,
        plant: Plant,
        esb_slots: tuple[str, ...],
        step_locked: bool = True,
        faults: Faults | None = None,
        buses: dict[str, can.BusABC] | None = None,
    ):
        self.hw = hw
        self.plant = plant
        self.esb_slots = esb_slots
        self.step_locked = step_locked
        self.faults = faults or Faults()
        f = self.faults
        by_bus = {
            "bus-silent": f.bus_silent,
            "bus-off": f.bus_off,
            "error-warning": f.error_warning,
        }
        refuse_unknown(by_bus, [b.name for b in hw.buses], "bus", hw_file)
        by_role = {
            "silent": f.silent,
            "emcy": f.emcy,
            "drive-fault": f.drive_fault,
            "spike": f.spike,
            "no-heartbeat": f.no_heartbeat,
        }
        refuse_unknown(by_role, [n.role for n in hw.nodes], "node", hw_file)
        self.period_s = 1.0 / hw.timing.rate_Hz
        check_cpu(hw.timing.emulator_cpu, f"{hw_file}: timing.emulator_cpu")
        self.own_buses = buses is None
        # an slcan bus is an emulated adapter on a pty: the host opens its link, we the other end
        slcan = [b for b in hw.buses if b.interface == "slcan"] if buses is None else []
        self.adapters = []
        for b in slcan:
            try:
                self.adapters.append(SlcanAdapter(Path(b.channel)))
            except AdapterError as e:
                self._close_adapters()
                raise AdapterError(f"{hw_file}: bus {b.name}: channel: {e}") from None
        ports = {b.name: a.port for b, a in zip(slcan, self.adapters, strict=True)}
        self.buses: dict[str, can.BusABC] = {}
        try:
            self.buses = buses or open_buses(hw, hw_file, ports)
            # no notifier: this class reads the buses itself
            self.networks = {name: canopen.Network(bus) for name, bus in self.buses.items()}
            self.drives = {
                n.role: EmulatedDrive(n, eds_path(hw_file, n), self.networks[n.bus], self.faults)
                for n in hw.nodes
            }
        except BaseException:  # what was opened is closed: no bus or adapter outlives a refusal
            self._close_buses()
            raise
        self.by_id = {(d.bus, d.node_id): d for d in self.drives.values()}
        self.inbox: queue.Queue = queue.Queue()
        self.sync_seen: dict[str, int | None] = {name: None for name in self.buses}
        self.ticks = 0
        self.last_tick_time: float | None = None
        self.last_host_heartbeat: float | None = None
        self.applied: Applied | None = None
        self.sensor_counts = SensorCounts(hw.scaling, esb_slots)
        self.prepared: dict | None = None  # the next SYNC's readings, once computed
        self.expected: set[str] = set()  # drives commanded in the last tick
        self.commanded: set[str] = set()  # drives commanded so far in this tick
        self.running = True
        self._readers = [
            threading.Thread(target=self._read, args=(name, bus), daemon=True)
            for name, bus in self.buses.items()
        ]

    # --- frames in -------------------------------------------------------------------------
    def _read(self, name: str, bus: can.BusABC) -> None:
        while self.running:
            try:
                msg = bus.recv(timeout=0.05)
            except can.CanError:
                continue
            if msg is not None and not msg.is_error_frame:
                self.inbox.put((name, msg))

    def run(self, stop: Callable[[], bool] = lambda: False) -> None:
        """Serve until `stop()`; then close the buses this emulator opened.

        Buses with a file descriptor (udp_multicast, socketcan, slcan) are read on this thread
        with select(): no hand-over between threads, whose GIL switches would cost the host a
        deadline. Others (python-can `virtual`) are read by one thread each, through the inbox.
        """
        pin_thread(self.hw.timing.emulator_cpu)
        fds = self._filenos()
        if fds is None:
            for r in self._readers:
                r.start()
        try:
            with without_gc_pauses() if not self.step_locked else contextlib.nullcontext():
                self._serve(fds, stop)
        finally:
            self.close()

    def _serve(self, fds, stop: Callable[[], bool]) -> None:
        while self.running and not stop():
            if fds is None:
                self._serve_inbox()
            else:
                self._serve_select(fds)
            self._housekeeping()

    def _filenos(self) -> dict[int, tuple[str, can.BusABC]] | None:
        fds = {}
        for name, bus in self.buses.items():
            try:
                fds[bus.fileno()] = (name, bus)
            except NotImplementedError:
                return None
        return fds

    def _serve_select(self, fds: dict[int, tuple[str, can.BusABC]]) -> None:
        ready, _, _ = select.select(list(fds), [], [], 0.01)
        for fd in ready:
            name, bus = fds[fd]
            with contextlib.suppress(can.CanError):
                while (msg := bus.recv(timeout=0)) is not None:
                    if not msg.is_error_frame:
                        self._dispatch(name, msg)

    def _serve_inbox(self) -> None:
        try:
            bus, msg = self.inbox.get(timeout=0.01)
        except queue.Empty:
            return
        self._dispatch(bus, msg)

    def close(self) -> None:
        self.running = False
        for r in self._readers:
            if r.is_alive():
                r.join(timeout=1.0)
        self._close_buses()

    def _close_buses(self) -> None:
        if self.own_buses:
            for bus in self.buses.values():
                bus.shutdown()
            self.buses = {}
        self._close_adapters()

    def _close_adapters(self) -> None:
        for adapter in self.adapters:
            adapter.close()
        self.adapters = []

    def _dispatch(self, bus: str, msg: can.Message) -> None:
        cob = msg.arbitration_id
        data = bytes(msg.data)
        if cob == protocol.NMT:
            for d in self.drives.values():
                if d.bus == bus:
                    d.local.nmt.on_command(cob, data, msg.timestamp)
        elif cob == protocol.SYNC:
            self.sync_seen[bus] = data[0] if data else 0
            counters = set(self.sync_seen.values())
            if len(counters) == 1 and None not in counters:
                self._tick(counters.pop())
                for name in self.sync_seen:
                    self.sync_seen[name] = None
        elif protocol.RPDO1 < cob <= protocol.RPDO1 + 0x7F:
            d = self.by_id.get((bus, cob - protocol.RPDO1))
            if d is not None and len(data) == protocol.RPDO1_LAYOUT.size:
                self._latch(d, data)
        elif protocol.SDO_RX < cob <= protocol.SDO_RX + 0x7F:
            d = self.by_id.get((bus, cob - protocol.SDO_RX))
            if d is not None:
                d.local.sdo.on_request(cob, data, msg.timestamp)
        elif cob == protocol.HEARTBEAT + HOST_NODE_ID:
            self.last_host_heartbeat = time.monotonic()

    # --- the tick ---------------------------------------------------------------------------
    def _tick(self, counter: int) -> None:
        """SYNC on every bus: answer with the state of this instant (prepared ahead when the
        tick's commands came in early), then count the tick."""
        now = time.monotonic()
        if self.prepared is None:
            self._prepare()
        if not self.step_locked and self.last_tick_time is not None and self.ticks > 0:
            # the host was late: the leg moved on under the held commands in the meantime
            behind = round((now - self.last_tick_time) / self.period_s) - 1
            for _ in range(max(0, behind)):
                self.plant.advance()
            if behind > 0:
                self.prepared = self._readings(self.plant.observe())
        self.last_tick_time = now
        readings, self.prepared = self.prepared, None
        if self.faults.late_s:
            time.sleep(self.faults.late_s)
        for d in self.drives.values():
            self._answer(d, readings, counter)
        self.ticks += 1
        self.expected = self.commanded
        self.commanded = set()

    def _prepare(self) -> None:
        """The next SYNC, computed ahead: the plant moves one period under the torques the
        drives took at the last SYNC, the drives take the RPDOs latched since, and they sample
        (so a command acts from the SYNC after it was sent, as on a CiA 402 drive). Done once
        every drive commanded last tick has its command, so that a SYNC costs only the frames
        (or at the SYNC, if a command is missing)."""
        if self.applied is None:
            self.applied = self.plant.actuate(self._commands())  # zero: nothing enabled yet
        if self.ticks > 0:
            self.plant.advance()
        for d in self.drives.values():
            d.apply_latched()
        self._inject_faults()
        self.prepared = self._readings(self.plant.observe())  # the current of the last period
        self.applied = self.plant.actuate(self._commands())

    def _latch(self, d: "EmulatedDrive", data: bytes) -> None:
        d.latched = protocol.RPDO1_LAYOUT.unpack(data)
        self.commanded.add(d.role)
        if self.prepared is None and self.expected and self.expected <= self.commanded:
            self._prepare()

    def _commands(self) -> ControlOutput:
        return plant_commands(self.drives, self.hw.scaling, self.esb_slots)

    def _inject_faults(self) -> None:
        f, k = self.faults, self.ticks
        for role, tick in f.no_heartbeat.items():
            if tick == k:  # canopen's NMT slave produces the heartbeat (0x1017); stop it
                self.drives[role].local.nmt.stop_heartbeat()
        for bus, tick in f.bus_silent.items():
            if tick == k:
                for d in self.drives.values():
                    if d.bus == bus:
                        d.local.nmt.stop_heartbeat()
        for errors, error_id, data in (
            (f.bus_off, protocol.ERR_BUSOFF, b""),
            (f.error_warning, protocol.ERR_CRTL, b"\x00\x0c"),  # rx and tx warning level
        ):
            for bus, tick in errors.items():
                if tick == k:  # as SocketCAN reports its controller's state
                    frame = can.Message(arbitration_id=error_id, data=data, is_error_frame=True)
                    self.buses[bus].send(frame)
        for role, tick in f.emcy.items():
            if tick == k:
                self.drives[role].local.emcy.send(EMCY_GENERIC, 0x01)
        for role, tick in f.drive_fault.items():
            if tick == k:
                self.drives[role].fault()

    def _readings(self, meas: Measurements) -> dict[str, tuple]:
        """Each answering drive's TPDO1 and the first three TPDO2 fields, in counts (the
        statusword and the SYNC echo are added at the SYNC); the IMU's pitch."""
        f, k = self.faults, self.ticks
        out = {}
        rows = self.sensor_counts(meas, self.applied)
        for d in self.drives.values():
            counts = rows[CHANNELS.index(d.role)]
            spike_tick, spike = f.spike.get(d.role, (-1, 0.0))
            if spike_tick == k:
                counts = drive_counts(
                    d.role, meas, self.applied, self.hw.scaling, self.esb_slots, spike
                )
            if counts is None:  # no tendon here: the drive stays unused
                continue
            if d.role == IMU:
                out[d.role] = counts[0]
            elif d.role.endswith("_pb"):
                q, m, qd, md, amps = counts
                out[d.role] = (protocol.TPDO1_LAYOUT.pack(q, m), (qd, md, amps))
            else:
                p, force, pd, amps = counts
                out[d.role] = (protocol.TPDO1_LAYOUT.pack(p, force), (pd, amps, 0))
        return out

    def _answer(self, d: EmulatedDrive, readings: dict, counter: int) -> None:
        f, k = self.faults, self.ticks
        if k >= f.silent.get(d.role, 1 << 62) or k >= f.bus_silent.get(d.bus, 1 << 62):
            return
        if d.local.nmt.state != "OPERATIONAL" or d.role not in readings:
            return
        bus = self.buses[d.bus]
        if d.role == IMU:
            pitch = protocol.IMU_TPDO1_LAYOUT.pack(readings[d.role], counter)
            cob = protocol.TPDO1 + d.node_id
            bus.send(can.Message(arbitration_id=cob, data=pitch, is_extended_id=False))
            return
        tp1, (a, b, c) = readings[d.role]
        tp2 = protocol.TPDO2_LAYOUT.pack(a, b, c, int(d.state) & 0xFF, counter)
        bus.send(
            can.Message(arbitration_id=protocol.TPDO1 + d.node_id, data=tp1, is_extended_id=False)
        )
        if not (f.drop_every and (k + 1) % f.drop_every == 0):
            bus.send(
                can.Message(
                    arbitration_id=protocol.TPDO2 + d.node_id, data=tp2, is_extended_id=False
                )
            )

    # --- watchdogs and heartbeats -----------------------------------------------------------
    def _housekeeping(self) -> None:
        now = time.monotonic()
        t = self.hw.timing
        if self.step_locked:
            return
        sync_lost = (
            self.last_tick_time is not None and now - self.last_tick_time > t.sync_watchdog_s
        )
        host_lost = (
            self.last_host_heartbeat is not None
            and now - self.last_host_heartbeat > t.heartbeat_timeout_s
        )
        if sync_lost or host_lost:
            for d in self.drives.values():
                if d.state == State.OPERATION_ENABLED:
                    d.state = State.FAULT
                    d.local.emcy.send(EMCY_SYNC_LOST if sync_lost else EMCY_HEARTBEAT, 0x10)
            if sync_lost:
                # a leg whose drives are off still falls under gravity: keep integrating
                self.applied = self.plant.actuate(self._commands())
                self.plant.advance()
                self.last_tick_time = now
                self.prepared = None
