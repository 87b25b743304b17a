"""The CANopen backend: the eLeg's drives over python-can, commissioned with canopen, then
driven by a raw-frame cyclic exchange on the loop's thread (HARDWARE.md).

Commissioning (before anything moves): the bus budget; every node found over SDO and its
identity checked; PDO mapping, SYNC watchdog, heartbeats and the CiA 402 mode configured; NMT
start; the state machine walked to Switched On (a dry run stops there) or Operation Enabled.
Then canopen's notifier is stopped and each tick is: SYNC → TPDOs (stale ones rejected by the
SYNC counter echo) → control → RPDOs, with period, lateness and round trip recorded.
"""

import contextlib
import struct
import time
from dataclasses import dataclass

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from eleg_cli.config.hardware import IMU, eds_path
from eleg_cli.hardware import cia402, protocol
from eleg_cli.hardware.can_bus import HOST_NODE_ID, open_buses
from eleg_cli.hardware.channels import CHANNELS
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.cyclic import BUS_ERROR, EMCY, CommissioningError, CyclicBackend
from eleg_cli.hardware.host_tick import host_tick


@dataclass
class Drive:
    role: str
    branch: str  # pb | esb | imu (the foot's IMU: it only reports)
    index: int  # into the joint or ESB arrays
    bus: str
    node_id: int
    channel: int  # its row in the host's counts (channels.CHANNELS)
    remote: canopen.RemoteNode | None = None
    fresh: bool = False
    tp1: tuple | None = None
    tp2: tuple | None = None


class CanopenBackend(CyclicBackend):
    """A leg of five CiA 402 drives on one or more CAN buses (real, or `eleg emulate`)."""

    def _setup(self, buses: dict[str, can.BusABC] | None = None) -> None:
        """`buses`: opened by the caller (tests), else from the config at `open`."""
        self.own_buses = buses is None
        self.buses = buses or {}
        self.networks: dict[str, canopen.Network] = {}
        self.counter = 0
        self.heartbeat_due = 0.0

    def _drive(self, role: str, branch: str, index: int) -> Drive:
        node = self.hw.node(role)
        if node is None:
            raise CommissioningError(f"{self.hw_file}: no node has role {role!r} in [[nodes]]")
        return Drive(role, branch, index, node.bus, node.node_id, CHANNELS.index(role))

    # --- commissioning ----------------------------------------------------------------------
    def open(self) -> None:
        if not self.buses:
            self.buses = open_buses(self.hw, self.hw_file)
        for name, bus in self.buses.items():
            network = canopen.Network(bus)
            network.connect()
            self.networks[name] = network

    def commission(self) -> None:
        """Find, check and configure every drive, walk CiA 402 to Switched On and start the
        nodes; CommissioningError on the first problem. Nothing is enabled yet."""
        t = self.hw.timing
        for d in self.drives:
            node = self.hw.node(d.role)
            remote = canopen.RemoteNode(d.node_id, str(eds_path(self.hw_file, node)))
            remote.sdo.RESPONSE_TIMEOUT = t.commissioning_timeout_s
            remote.sdo.MAX_RETRIES = 1  # one attempt: canopen counts the first as a retry
            self.networks[d.bus].add_node(remote)
            d.remote = remote
            where = f"{d.role} (node {d.node_id} on bus {d.bus})"
            try:
                vendor = int.from_bytes(d.remote.sdo.upload(0x1018, 1), "little")
                product = int.from_bytes(d.remote.sdo.upload(0x1018, 2), "little")
            except SdoCommunicationError:
                raise CommissioningError(
                    f"{where} does not answer over SDO within timing.commissioning_timeout_s = "
                    f"{t.commissioning_timeout_s:g} s: is it powered, wired and on this node id?"
                ) from None
            except SdoAbortedError as e:
                raise CommissioningError(
                    f"{where} refused to read its identity 0x1018 ({e})"
                ) from None
            if (vendor, product) != (node.vendor_id, node.product_code):
                raise CommissioningError(
                    f"{where} is vendor 0x{vendor:08X} product 0x{product:08X}, the hardware "
                    f"config expects 0x{node.vendor_id:08X} / 0x{node.product_code:08X}"
                )
            if d.branch == IMU:
                self._configure_imu(d, where)
            else:
                self._configure(d, where)
        for d in self.drives:
            if d.branch != IMU:
                self._walk(d, cia402.State.SWITCHED_ON)
        for network in self.networks.values():
            network.nmt.send_command(0x01)  # start every node: PDOs flow

    def _take_over(self) -> None:
        """From here on the loop's thread owns the buses, and heartbeats are watched."""
        for network in self.networks.values():
            network.notifier.stop()
            network.notifier = None
        for d in self.drives:
            self.host.heard[d.channel] = time.perf_counter()  # heartbeats watched from now

    def _read(self, d: Drive, index: int, sub: int, signed: bool = False) -> int:
        """An object of drive `d` over SDO; a CommissioningError naming it if the drive aborts
        the read or stops answering."""
        where = f"{d.role} (node {d.node_id} on bus {d.bus})"
        try:
            return int.from_bytes(d.remote.sdo.upload(index, sub), "little", signed=signed)
        except SdoAbortedError as e:
            raise CommissioningError(f"{where} refused to read 0x{index:04X}:{sub} ({e})") from None
        except SdoCommunicationError as e:
            raise CommissioningError(
                f"{where} stopped answering reading 0x{index:04X}:{sub} ({e})"
            ) from None

    def _write(self, d: Drive, index: int, sub: int, fmt: str, value: int, where: str) -> None:
        try:
            d.remote.sdo.download(index, sub, struct.pack(fmt, value))
        except SdoAbortedError as e:
            raise CommissioningError(
                f"{where} refused 0x{index:04X}:{sub} = 0x{value:X} ({e})"
            ) from None
        except SdoCommunicationError as e:
            raise CommissioningError(
                f"{where} stopped answering writing 0x{index:04X}:{sub} ({e})"
            ) from None

    def _configure(self, d: Drive, where: str) -> None:
        t = self.hw.timing
        tpdo1 = protocol.PB_TPDO1_MAP if d.branch == "pb" else protocol.ESB_TPDO1_MAP
        tpdo2 = protocol.PB_TPDO2_MAP if d.branch == "pb" else protocol.ESB_TPDO2_MAP
        for comm, mapping, entries, cob in (
            (0x1400, 0x1600, protocol.RPDO1_MAP, protocol.RPDO1),
            (0x1800, 0x1A00, tpdo1, protocol.TPDO1),
            (0x1801, 0x1A01, tpdo2, protocol.TPDO2),
        ):
            self._map(d, comm, mapping, entries, cob, where)
        self._write(d, 0x1006, 0, "<I", int(t.sync_watchdog_s * 1e6), where)
        beat_ms = int(t.heartbeat_timeout_s * 1e3)
        self._write(d, 0x1016, 1, "<I", (HOST_NODE_ID << 16) | beat_ms, where)
        self._write(d, 0x1017, 0, "<H", int(t.heartbeat_period_s * 1e3), where)
        self._write(d, 0x6060, 0, "<b", cia402.MODE_CST, where)
        mode = self._read(d, 0x6061, 0, signed=True)
        if mode != cia402.MODE_CST:
            raise CommissioningError(f"{where} reports mode {mode}, not {cia402.MODE_CST} (CST)")

    def _map(self, d: Drive, comm: int, mapping: int, entries, cob: int, where: str) -> None:
        """One PDO: disabled, synchronous (every SYNC), mapped to `entries`, enabled."""
        self._write(d, comm, 1, "<I", 0x80000000 | (cob + d.node_id), where)  # disable
        self._write(d, comm, 2, "<B", 1, where)  # synchronous, every SYNC
        self._write(d, mapping, 0, "<B", 0, where)
        for i, entry in enumerate(entries, start=1):
            self._write(d, mapping, i, "<I", entry, where)
        self._write(d, mapping, 0, "<B", len(entries), where)
        self._write(d, comm, 1, "<I", cob + d.node_id, where)  # enable

    def _configure_imu(self, d: Drive, where: str) -> None:
        """The IMU's one TPDO (foot pitch and SYNC echo, every SYNC) and its heartbeat."""
        self._map(d, 0x1800, 0x1A00, protocol.IMU_TPDO1_MAP, protocol.TPDO1, where)
        self._write(d, 0x1017, 0, "<H", int(self.hw.timing.heartbeat_period_s * 1e3), where)

    def _status(self, d: Drive) -> int:
        return self._read(d, 0x6041, 0)

    def _walk(self, d: Drive, target: State) -> None:
        where = f"{d.role} (node {d.node_id} on bus {d.bus})"
        state = cia402.state_of(self._status(d))
        if state == State.FAULT:
            self._write(d, 0x6040, 0, "<H", cia402.FAULT_RESET, where)
            self._write(d, 0x6040, 0, "<H", 0, where)
            if cia402.state_of(self._status(d)) == State.FAULT:
                raise CommissioningError(
                    f"{where} is in FAULT and a fault reset does not clear it: read its error "
                    "register (0x1001) and EMCY history, fix the cause, then try again"
                )
        for controlword in cia402.path_to(target):
            self._write(d, 0x6040, 0, "<H", controlword, where)
        state = cia402.state_of(self._status(d))
        if state != target:
            raise CommissioningError(f"{where} is in {state} after the walk to {target.name}")

    # --- the cyclic exchange ----------------------------------------------------------------
    def _receive(self, deadline: float) -> None:
        """SYNC on every bus, then each drive's TPDOs of this SYNC (until `deadline`), their
        counts into the host's state; drives that did not answer count as stale."""
        self.counter = self.counter % 240 + 1
        sync = protocol.SYNC_LAYOUT.pack(self.counter)
        for bus in self.buses.values():
            self._send_frame(bus, protocol.SYNC, sync)
        self._beat(time.perf_counter())
        for d in self.drives:
            d.fresh = False
            d.tp1 = None
        for name, bus in self.buses.items():
            self._receive_bus(name, bus, deadline)
        for name, bus in list(self.buses.items())[:-1]:  # what came in while a later bus was
            self._receive_bus(name, bus, 0.0)  # waited for (the last one was just drained)
        self._counts()

    def _send_frame(self, bus: can.BusABC, cob: int, data: bytes) -> None:
        try:
            bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        except can.CanError as e:
            self._trip(BUS_ERROR, -1, f"sending 0x{cob:03X} failed: {e}")

    def _beat(self, now: float) -> None:
        """The host's heartbeat, and at the same period each bus's controller state: some
        interfaces (PCAN, Kvaser) report error-passive and bus-off as python-can's
        `BusState`, not as error frames."""
        if now >= self.heartbeat_due:
            self.heartbeat_due = now + self.hw.timing.heartbeat_period_s
            for name, bus in self.buses.items():
                self._send_frame(bus, protocol.HEARTBEAT + HOST_NODE_ID, b"\x05")
                try:
                    state = bus.state
                except (can.CanError, NotImplementedError):  # a dead bus: its sends say so
                    continue
                if state != can.BusState.ACTIVE:
                    fault = "bus-off" if state == can.BusState.ERROR else "error-passive"
                    self._trip(BUS_ERROR, -1, f"{fault} on bus {name} (its controller's state)")

    def _receive_bus(self, name: str, bus: can.BusABC, deadline: float) -> None:
        """This tick's TPDOs of the bus's drives (until `deadline`), then whatever else is
        queued (heartbeats, EMCYs), so that nothing waits a tick to be seen."""
        # a drive already given up on is not waited for (a controlled stop must not stall)
        max_stale, stale = self.hw.timing.stale_ticks_max, self.host.stale
        waiting = {
            d.node_id: d
            for d in self.drives
            if d.bus == name and stale[d.channel] < max_stale and not d.fresh
        }
        by_id = {d.node_id: d for d in self.drives if d.bus == name}
        while waiting:
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            msg = bus.recv(timeout=left)  # blocking: polling measured worse in real time
            if msg is None:
                break
            self._handle(name, msg, by_id, waiting)
        while (msg := bus.recv(timeout=0)) is not None:
            self._handle(name, msg, by_id, waiting)

    def _handle(self, name: str, msg: can.Message, by_id: dict, waiting: dict) -> None:
        if msg.is_error_frame:  # bus-off and error-passive trip; the rest the bus recovers from
            fault = protocol.error_frame_fault(msg.arbitration_id, bytes(msg.data))
            if fault is not None:
                self._trip(BUS_ERROR, -1, f"{fault} on bus {name}")
            else:
                self.bus_errors[name] = self.bus_errors.get(name, 0) + 1
            return
        cob, data = msg.arbitration_id, bytes(msg.data)
        kind, d = cob & 0x780, by_id.get(cob & 0x7F)
        if d is None:
            return
        if kind == protocol.EMCY and data[:2] != b"\x00\x00":
            code = int.from_bytes(data[:2], "little")
            self._trip(EMCY, d.channel, f"EMCY 0x{code:04X} from {d.role}")
        elif kind == protocol.HEARTBEAT:
            self.host.heard[d.channel] = time.perf_counter()
        elif kind == protocol.TPDO1 and d.branch == IMU:
            if len(data) == protocol.IMU_TPDO1_LAYOUT.size:
                pitch, echo = protocol.IMU_TPDO1_LAYOUT.unpack(data)
                if echo == self.counter and d.node_id in waiting:
                    d.tp1 = (pitch,)
                    d.fresh = True
                    del waiting[d.node_id]
        elif kind == protocol.TPDO1 and len(data) == 8:
            d.tp1 = protocol.TPDO1_LAYOUT.unpack(data)
        elif kind == protocol.TPDO2 and len(data) == 8:
            values = protocol.TPDO2_LAYOUT.unpack(data)
            if values[4] == self.counter and d.tp1 is not None and d.node_id in waiting:
                d.tp2 = values
                d.fresh = True
                del waiting[d.node_id]

    def _counts(self) -> None:
        """This tick's TPDOs as rows of counts (channels.py): PB joint, motor, joint rate,
        motor rate, current; ESB slider, force, rate, current (its TPDO2: rate, current,
        reserved); the IMU's pitch."""
        h = self.host
        for d in self.drives:
            c = d.channel
            h.fresh[c] = d.fresh
            if not d.fresh:
                continue
            if d.branch == IMU:
                h.counts[c, 0] = d.tp1[0]
                continue
            rate, second, third, status, _ = d.tp2
            h.counts[c, 0], h.counts[c, 1] = d.tp1
            h.counts[c, 2], h.counts[c, 3] = rate, second
            h.counts[c, 4] = third
            if d.branch == "esb":  # TPDO2: rate, current, reserved
                h.counts[c, 3], h.counts[c, 4] = second, 0
            h.status[c] = status

    def _tick_function(self):
        return host_tick  # on CAN, Python packs the RPDOs' torques from h.permille

    def _tick_head(self) -> tuple:
        return ()

    def _send_tick(self) -> None:
        self._send(cia402.ENABLE_OPERATION)

    def _send(self, controlword: int) -> None:
        """Each drive's RPDO: `controlword` and its target torque from host.permille."""
        pack, permille = protocol.RPDO1_LAYOUT.pack, self.host.permille
        for d in self.drives:
            if d.branch != IMU:
                data = pack(controlword, permille[d.channel])
                self._send_frame(self.buses[d.bus], protocol.RPDO1 + d.node_id, data)

    def close(self) -> None:
        for network in self.networks.values():
            with contextlib.suppress(can.CanError):  # a dead bus: nothing left to tell it
                network.nmt.send_command(0x80)  # back to pre-operational
            if network.notifier is not None:
                network.notifier.stop()
        if self.own_buses:
            for bus in self.buses.values():
                bus.shutdown()
