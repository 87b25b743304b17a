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
* real-time: the plant follows the wall clock (a SYNC moves it by the periods passed since the
  instant it has reached, so SYNCs read together after this process was held up move it once),
  and the drives fault on their own when SYNC or the host heartbeat stops.
"""

import contextlib
import queue
import select
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import canopen
from canopen.sdo import SdoAbortedError

from eleg_cli.config.hardware import IMU, Node, eds_path
from eleg_cli.control.records import Applied, ControlOutput, Measurements
from eleg_cli.hardware import protocol
from eleg_cli.hardware.can_bus import HOST_NODE_ID, open_buses
from eleg_cli.hardware.channels import CHANNELS
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.emulated_drive import (
    EMCY_GENERIC,
    EMCY_HEARTBEAT,
    EMCY_SYNC_LOST,
    Cia402Drive,
    EmulatedLeg,
    Faults,
    check_faults,
    plant_commands,
)
from eleg_cli.hardware.realtime import pin_thread, without_gc_pauses
from eleg_cli.hardware.slcan_adapter import AdapterError, SlcanAdapter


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


class Emulator(EmulatedLeg):
    """The emulated leg on the buses of a hardware config; `run()` until `stop()` is true."""

    def _check_faults(self, hw_file: Path) -> None:
        check_faults(self.faults, self.hw, hw_file)

    def _setup(self, hw_file: Path, buses: dict[str, can.BusABC] | None = None) -> None:
        """`buses`: opened by the caller (tests), else from the config now."""
        hw = self.hw
        self.applied: Applied | None = None  # the currents of the last period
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
        self.last_tick_time: float | None = None
        self.plant_time: float | None = None  # real time: the instant the plant has reached
        self.last_host_heartbeat: float | None = None
        self.prepared: dict | None = None  # the next SYNC's readings, once computed
        self.expected: set[str] = set()  # drives commanded in the last tick
        self.commanded: set[str] = set()  # drives commanded so far in this tick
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
        behind = self._periods_behind(now)
        for _ in range(behind):  # the leg moved on under the held commands in the meantime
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
        if self.ticks > 0 and self._steps_ahead():
            self.plant.advance()
        for d in self.drives.values():
            d.apply_latched()
        self._inject_faults()
        self.prepared = self._readings(self.plant.observe())  # the current of the last period
        self.applied = self.plant.actuate(self._commands())

    def _steps_ahead(self) -> bool:
        """Whether the plant moves one period now, ahead of the next SYNC: always when
        step-locked; in real time unless it is already a period ahead of the wall clock (SYNCs
        and RPDOs read together after this process was held up: the SYNC that came first
        caught the plant up, and the others are answered at that instant)."""
        if self.step_locked:
            return True
        if self.plant_time is None or self.plant_time > time.monotonic() + 0.5 * self.period_s:
            return False
        self.plant_time += self.period_s
        return True

    def _periods_behind(self, now: float) -> int:
        """Real time, at a SYNC: the periods the wall clock is ahead of the plant (the host was
        late, or this process was held up), by which the plant moves on; the first SYNC starts
        the plant's clock. 0 when step-locked."""
        if self.step_locked:
            return 0
        if self.plant_time is None:
            self.plant_time = now
            return 0
        behind = max(round((now - self.plant_time) / self.period_s), 0)
        self.plant_time += behind * self.period_s
        return behind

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
                counts = self.sensor_counts.spiked(d.role, spike)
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
                self.last_tick_time = self.plant_time = now
                self.prepared = None
