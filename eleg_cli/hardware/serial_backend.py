"""The serial backend: the eLeg's drives behind a microcontroller bridge on a serial line
(pyserial), one CYCLE frame out and one STATE frame back per tick (serial_frames.py).

Commissioning: the link budget; HELLO → IDENTITY (vendor, product, the channels fitted, the
frame layout version) checked against the config; SETUP (cycle period, the bridge's watchdog)
accepted; the CiA 402 walk to Switched On with CYCLE frames. Each tick then takes the STATE
that echoes the last CYCLE's sequence number (the sensors one period after that CYCLE, sampled
by the bridge at its next tick), runs the controllers and sends their commands in one CYCLE,
which the bridge's drives take at its next tick (a period after the measurements they answer):
the timing of SYNC, TPDOs and RPDOs on CAN, with one frame each way. Frames that fail their
CRC or their COBS framing are counted and dropped; a drive without fresh feedback for
`stale_ticks_max` ticks trips the run.
"""

import os
import select
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import serial

from eleg_cli.config.hardware import IMU, Hardware
from eleg_cli.config.schema import Config
from eleg_cli.control.records import Applied, ControlOutput, Measurements
from eleg_cli.hardware import cia402, protocol, serial_frames
from eleg_cli.hardware.budget import check_budget
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.cyclic import BUS_ERROR, EMCY, CommissioningError, CyclicBackend
from eleg_cli.hardware.realtime import check_cpu
from eleg_cli.hardware.serial_frames import CHANNELS, CYCLE, DRIVES, STATE, FrameReader
from eleg_cli.names import ESB_SLOTS, JOINTS

SERIAL_BUS = "serial"  # the link's name in the bus report, the bus-error counts and --fault
STATUS, EMCY_CODE, EMCY_CHANNEL, VALUES = 2, 2 + DRIVES, 3 + DRIVES, 4 + DRIVES  # STATE fields
PB_FIELDS, ESB_FIELDS = 5, 4


class LinkError(CommissioningError):
    """The serial port cannot be opened, or the bridge does not answer."""


@dataclass
class Channel:
    """One drive (or the IMU) behind the bridge, as the run reports it."""

    role: str
    branch: str  # pb | esb | imu
    index: int  # into the joint or ESB arrays
    channel: int  # its place in CHANNELS (frame order)
    bus: str = SERIAL_BUS
    fresh: bool = False
    stale_ticks: int = 0
    offset: int = field(init=False)  # where its values start in a STATE frame's fields

    def __post_init__(self):
        self.offset = state_offset(self.channel)

    @property
    def node_id(self) -> int:
        return self.channel + 1  # the bridge's channels, numbered from 1 in the report


def state_offset(channel: int) -> int:
    """Where a channel's values start in a STATE frame's fields."""
    pbs = min(channel, len(JOINTS))
    esbs = min(max(channel - len(JOINTS), 0), len(ESB_SLOTS))
    return VALUES + PB_FIELDS * pbs + ESB_FIELDS * esbs


class SerialBackend(CyclicBackend):
    """A leg whose five drives (and IMU) sit behind one serial bridge (real, or `eleg emulate`)."""

    def __init__(
        self,
        hw: Hardware,
        hw_file: Path,
        config: Config,
        esb_slots: tuple[str, ...],
        step_locked: bool = False,
    ):
        super().__init__(hw, hw_file, config, esb_slots, step_locked)
        self.loads = check_budget(hw, str(hw_file))
        check_cpu(hw.timing.loop_cpu, f"{hw_file}: timing.loop_cpu")
        self.drives = [Channel(f"{j}_pb", "pb", k, k) for k, j in enumerate(JOINTS)]
        for e, slot in enumerate(esb_slots):
            role = f"{slot}_esb"
            self.drives.append(Channel(role, "esb", e, CHANNELS.index(role)))
        if hw.foot_pitch.source == "imu":
            self.drives.append(Channel(IMU, IMU, 0, CHANNELS.index(IMU)))
        sc = hw.scaling  # SI units per count, in the order _measurements takes them
        per = (sc.joint_counts_per_rad, sc.motor_counts_per_rad, sc.velocity_counts_per_radps)
        per += (sc.slider_counts_per_m, sc.force_counts_per_N, sc.slider_velocity_counts_per_mps)
        per += (sc.current_counts_per_A, sc.imu_counts_per_rad)
        self.per_count = tuple(1.0 / x for x in per)
        self.port: serial.Serial | None = None
        self.reader = FrameReader()
        self.sequence = 0
        self.state: tuple | None = None  # the fields of this tick's STATE, if it came
        self.hold = cia402.SWITCH_ON  # the controlword of a CYCLE that only asks for a STATE
        self.outstanding = False  # a CYCLE was sent whose STATE the next observe() takes

    # --- commissioning ----------------------------------------------------------------------
    def open(self) -> None:
        link = self.hw.serial
        try:
            # non-blocking reads (the loop waits with select); a write that cannot leave
            # within the commissioning timeout means the bridge stopped reading
            self.port = serial.Serial(
                link.port,
                link.baudrate,
                timeout=0,
                write_timeout=self.hw.timing.commissioning_timeout_s,
            )
        except (serial.SerialException, OSError, ValueError) as e:
            raise LinkError(
                f"{self.hw_file}: serial.port {link.port} cannot be opened: {e}"
            ) from None
        self.port.reset_input_buffer()  # what an earlier host left unread

    def commission(self) -> None:
        """Identify the bridge, set it up and walk its drives to Switched On; LinkError or
        CommissioningError on the first problem. Nothing is enabled yet."""
        link, t = self.hw.serial, self.hw.timing
        where = f"the serial bridge on {link.port}"
        identity = self._request(serial_frames.HELLO, (), serial_frames.IDENTITY)
        if identity is None:
            raise LinkError(
                f"{where} does not answer HELLO: is it powered, connected and at "
                f"{link.baudrate} baud, and does it speak frame layout version "
                f"{serial_frames.VERSION}?"
            )
        vendor, product, fitted, firmware = identity
        if (vendor, product) != (link.vendor_id, link.product_code):
            raise CommissioningError(
                f"{where} is vendor 0x{vendor:08X} product 0x{product:08X} (firmware "
                f"{firmware}), the hardware config expects 0x{link.vendor_id:08X} / "
                f"0x{link.product_code:08X}"
            )
        missing = [d.role for d in self.drives if not fitted >> d.channel & 1]
        if missing:
            raise CommissioningError(f"{where} has no {', '.join(missing)} fitted")
        setup = (round(self.period_s * 1e6), round(t.sync_watchdog_s * 1e6))
        answer = self._request(serial_frames.SETUP, setup, serial_frames.SETUP_OK)
        if answer is None or answer[0] != 0:
            reason = (
                "no answer"
                if answer is None
                else serial_frames.SETUP_REFUSED.get(answer[0], f"reason {answer[0]}")
            )
            raise CommissioningError(
                f"{where} refused SETUP (cycle period {setup[0]} µs, watchdog {setup[1]} µs): "
                f"{reason}"
            )
        self._walk()

    def _request(self, kind: int, fields: tuple, answer: int) -> tuple | None:
        """Send one frame and wait (the commissioning timeout) for the answer of type `answer`."""
        self._write(serial_frames.encode(kind, *fields))
        deadline = time.perf_counter() + self.hw.timing.commissioning_timeout_s
        while True:
            for frame in self._receive(deadline):
                if frame.kind == answer:
                    return frame.fields
            if time.perf_counter() >= deadline:
                return None

    def _walk(self) -> None:
        """CiA 402 to Switched On with the controlwords of the walk, one CYCLE each (a drive in
        FAULT gets a fault reset first)."""
        states = self._cycle_states(cia402.DISABLE_VOLTAGE)
        if State.FAULT in states.values():
            self._cycle_states(cia402.FAULT_RESET)
            states = self._cycle_states(cia402.DISABLE_VOLTAGE)
            stuck = [role for role, s in states.items() if s == State.FAULT]
            if stuck:
                raise CommissioningError(
                    f"{', '.join(stuck)} behind the serial bridge is in FAULT and a fault reset "
                    "does not clear it: read the bridge's fault log, fix the cause, then try again"
                )
        for controlword in cia402.path_to(State.SWITCHED_ON):
            states = self._cycle_states(controlword)
        wrong = {role: s for role, s in states.items() if s != State.SWITCHED_ON}
        if wrong:
            shown = ", ".join(f"{r} {s.name if s else 'unknown'}" for r, s in wrong.items())
            raise CommissioningError(f"after the walk to SWITCHED_ON: {shown}")
        self.hold = cia402.SWITCH_ON

    def _cycle_states(self, controlword: int) -> dict[str, State | None]:
        """One CYCLE with `controlword` and no torque; the drives' states it answers with."""
        self.hold = controlword
        self.observe(self.hw.timing.commissioning_timeout_s)
        if self.state is None:
            raise LinkError(f"the serial bridge on {self.hw.serial.port} stopped answering CYCLE")
        drives = [d for d in self.drives if d.branch != IMU]
        return {d.role: cia402.state_of(self.state[STATUS + d.channel]) for d in drives}

    # --- the cyclic exchange ----------------------------------------------------------------
    def observe(self, timeout_s: float | None = None) -> Measurements:
        """The STATE that answers the last CYCLE (until the feedback timeout; when no CYCLE is
        outstanding, one with no torque and the held controlword asks for it); drives without
        fresh values keep their last."""
        start = self._start_tick()
        if not self.outstanding:
            self._send_cycle(self.hold, (0,) * DRIVES)
        self.outstanding = False
        timeout = timeout_s or (
            self.hw.timing.commissioning_timeout_s
            if self.step_locked
            else self.hw.timing.feedback_timeout_s
        )
        if all(d.stale_ticks >= self.hw.timing.stale_ticks_max for d in self.drives):
            timeout = 0.0  # a bridge given up on is not waited for: the stop must not stall
        self.state = self._await_state(start + timeout)
        self.timing[2] = time.perf_counter() - start
        self.meas = self._measurements(self.state)
        return self.meas

    def _send_cycle(self, controlword: int, permille: tuple[int, ...]) -> float:
        """One CYCLE with the next sequence number; returns when it left."""
        self.sequence = (self.sequence + 1) & 0xFFFF
        self._write(serial_frames.encode(CYCLE, self.sequence, controlword, *permille))
        self.outstanding = True
        return time.perf_counter()

    def _await_state(self, deadline: float) -> tuple | None:
        """The STATE of this sequence number (older ones are stale and dropped), or None."""
        while True:
            for frame in self._receive(deadline):
                if frame.kind == STATE and frame.fields[0] == self.sequence:
                    return frame.fields
            if time.perf_counter() >= deadline:
                return None

    def _receive(self, deadline: float) -> list:
        """The frames completed by what arrives until `deadline` (at least one read); frames
        that do not decode are counted as bus errors of the link."""
        try:
            left = max(deadline - time.perf_counter(), 0.0)
            ready, _, _ = select.select([self.port.fileno()], [], [], left)
            data = self.port.read(4096) if ready else b""
        except (serial.SerialException, OSError) as e:
            self._trip(BUS_ERROR, -1, f"reading the serial bridge failed: {e}")
            time.sleep(max(deadline - time.perf_counter(), 0.0))
            return []
        frames, errors = self.reader.feed(data)
        if errors:
            self.bus_errors[SERIAL_BUS] = self.bus_errors.get(SERIAL_BUS, 0) + len(errors)
        return frames

    def _write(self, data: bytes) -> None:
        """One frame out: straight to the port's descriptor (pyserial's write costs as much
        again), or through pyserial when the line's buffer is full (it waits, up to its
        write timeout)."""
        try:
            try:
                sent = os.write(self.port.fileno(), data)
            except BlockingIOError:
                sent = 0
            if sent < len(data):
                self.port.write(data[sent:])
        except (serial.SerialException, OSError) as e:
            self._trip(BUS_ERROR, -1, f"writing to the serial bridge failed: {e}")

    def _measurements(self, state: tuple | None) -> Measurements:
        """The STATE's counts in SI units, in plain floats until the arrays are made (this is
        on the tick's path)."""
        n = len(self.esb_slots)
        prev = self._previous()
        q, qd, m, md, p, pd, force = (a.tolist() for a in prev[:7])  # stale drives keep these
        pitch = prev.foot_pitch_rad
        applied = self.applied
        current = {
            "pb": applied.i_pb_A.tolist() if applied else [0.0] * 3,
            "esb": applied.i_esb_A.tolist() if applied else [0.0] * n,
        }
        fresh = state[1] if state is not None else 0
        if state is not None and state[EMCY_CODE]:  # first: it says why a drive faults
            channel = state[EMCY_CHANNEL]
            who = CHANNELS[channel] if channel < len(CHANNELS) else "the bridge"
            index = next((k for k, d in enumerate(self.drives) if d.channel == channel), -1)
            self._trip(EMCY, index, f"EMCY 0x{state[EMCY_CODE]:04X} from {who}")
        joint, motor, rate, slider, newton, speed, amp, rad = self.per_count
        for k, d in enumerate(self.drives):
            d.fresh = bool(fresh >> d.channel & 1)
            if not self._still_fresh(k, d):
                continue  # its last values stand
            at, i = d.offset, d.index
            if d.branch == IMU:
                pitch = state[at] * rad
                continue
            if d.branch == "pb":
                a, b, v, v2, amps = state[at : at + PB_FIELDS]
                q[i], m[i], qd[i], md[i] = a * joint, b * motor, v * rate, v2 * rate
            else:
                a, b, v, amps = state[at : at + ESB_FIELDS]
                p[i], force[i], pd[i] = a * slider, b * newton, v * speed
            current[d.branch][i] = amps * amp
            status = state[STATUS + d.channel]
            self._check_state(k, d.role, cia402.state_of(status), status)
        if self.enabled:
            self.enabling_ticks += 1
        self._measured_current = {branch: np.array(a) for branch, a in current.items()}
        q, qd, m, md, p, pd, force = (np.array(a) for a in (q, qd, m, md, p, pd, force))
        return Measurements(q, qd, m, md, p, pd, force, pitch)

    def actuate(self, out: ControlOutput, controlword: int = cia402.ENABLE_OPERATION) -> Applied:
        """Clamp the current commands and send them in this tick's CYCLE (‰ of the rated
        current); return what the drives reported they delivered, with v = R i + kₑ ω from the
        motor model."""
        cmd = {"pb": out.i_pb_A.tolist(), "esb": out.i_esb_A.tolist()}
        permille = [0] * DRIVES
        for d in self.drives:
            if d.branch != IMU:
                permille[d.channel] = protocol.int16(
                    self._permille(d.branch, cmd[d.branch][d.index])
                )
        self._commands_left(self._send_cycle(controlword, tuple(permille)))
        return self._applied()

    def disable(self) -> None:
        """Quick stop, then disable voltage, in the CYCLE frames (the drives hold nothing)."""
        zero = self.zero_output()
        for controlword in (cia402.QUICK_STOP, cia402.DISABLE_VOLTAGE):
            self.observe()
            self.actuate(zero, controlword=controlword)
        self.hold = cia402.DISABLE_VOLTAGE
        self.observe()  # the STATE after the last command
        self.enabled = False

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None
