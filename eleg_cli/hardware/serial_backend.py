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
from dataclasses import dataclass

import numpy as np
import serial
from numba import njit

from eleg_cli.config.hardware import IMU
from eleg_cli.hardware import cia402, serial_frames
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.cyclic import BUS_ERROR, CommissioningError, CyclicBackend
from eleg_cli.hardware.host_tick import EMCY_CODE as EMCY_FLAG
from eleg_cli.hardware.host_tick import host_tick
from eleg_cli.hardware.serial_frames import (  # noqa: F401 - the STATE's fields, re-exported
    CHANNELS,
    EMCY_CHANNEL,
    EMCY_CODE,
    SERIAL_BUS,
    STATUS,
    VALUES,
    take_state,
    write_cycle,
)
from eleg_cli.kernel_cache import compiled_call

RX_BYTES = 1 << 16  # the host's receive buffer: a STATE is 87 bytes
SEQUENCE, LENGTH, CONTROLWORD = range(3)  # SerialBackend.cycle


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

    @property
    def node_id(self) -> int:
        return self.channel + 1  # the bridge's channels, numbered from 1 in the report


@njit(cache=True)
def serial_tick(cycle, raw, tx, k, refs, scale, now_s, h, ctl, out, row):
    """The host's tick behind the bridge: host_tick on the STATE's counts already in `h`, then
    the next CYCLE (sequence, the controlword and torques) on the wire in `tx`, its length in
    cycle[LENGTH]. Returns host_tick's (code, index)."""
    code, index = host_tick(k, refs, scale, now_s, h, ctl, out, row)
    cycle[SEQUENCE] = (cycle[SEQUENCE] + 1) & 0xFFFF
    cycle[LENGTH] = write_cycle(cycle[SEQUENCE], cycle[CONTROLWORD], h.permille, raw, tx)
    return code, index


class SerialBackend(CyclicBackend):
    """A leg whose five drives (and IMU) sit behind one serial bridge (real, or `eleg emulate`)."""

    def _drive(self, role: str, branch: str, index: int) -> Channel:
        return Channel(role, branch, index, CHANNELS.index(role))

    def _setup(self) -> None:
        self.port: serial.Serial | None = None
        self.reader = serial_frames.FrameReader()  # commissioning's frames (HELLO, SETUP)
        self.rx = np.zeros(RX_BYTES, np.uint8)  # the tick's bytes in, decoded compiled
        self.rx_bytes = 0
        self.raw = np.zeros(2 * serial_frames.STATE_PAYLOAD, np.uint8)  # a frame's payload
        self.tx = np.zeros(2 * serial_frames.wire_bytes(serial_frames.CYCLE), np.uint8)
        self.cycle = np.array([0, 0, cia402.ENABLE_OPERATION], np.int64)
        self.found = False  # whether the last receive had its STATE
        self.hold_word = cia402.SWITCH_ON  # the controlword of a CYCLE that only asks for a STATE
        self.outstanding = False  # a CYCLE was sent whose STATE the next receive takes
        self._take = compiled_call(take_state, self.rx, 0, self.raw, 0, self.host)
        self._write_cycle = compiled_call(write_cycle, 0, 0, self.host.permille, self.raw, self.tx)

    def _tick_function(self):
        return serial_tick

    def _tick_head(self) -> tuple:
        return self.cycle, self.raw, self.tx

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
            for frame in self._frames(deadline):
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
        self.hold_word = cia402.SWITCH_ON

    def _cycle_states(self, controlword: int) -> dict[str, State | None]:
        """One CYCLE with `controlword` and no torque; the drives' states it answers with."""
        self.hold_word = controlword
        self.observe(self.hw.timing.commissioning_timeout_s)
        if not self.found:
            raise LinkError(f"the serial bridge on {self.hw.serial.port} stopped answering CYCLE")
        drives = [d for d in self.drives if d.branch != IMU]
        return {d.role: cia402.state_of(int(self.host.status[d.channel])) for d in drives}

    # --- the cyclic exchange ----------------------------------------------------------------
    def _receive(self, deadline: float) -> None:
        """The STATE that answers the last CYCLE, into the host's counts (until `deadline`;
        when no CYCLE is outstanding, one with no torque and the held controlword asks for it).
        Without it every channel is stale this tick."""
        if not self.outstanding:
            self._send(self.hold_word)
        self.outstanding = False
        if not self.found and self._given_up():  # (one that answered last tick never is)
            deadline = 0.0  # a bridge given up on is not waited for: the stop must not stall
        self.found = self._await_state(deadline)
        if not self.found:
            self.host.fresh[:] = 0
            self.host.flags[EMCY_FLAG] = 0

    def _await_state(self, deadline: float) -> bool:
        """Read until the STATE of this sequence number is decoded (older ones are stale and
        dropped; frames that do not decode are counted as bus errors of the link). What has
        arrived is read first, without a select (the answer is usually there at the tick);
        past the deadline, what is there then is the last look."""
        fd, view = self.port.fileno(), memoryview(self.rx)
        readable = False  # select said so: then nothing to read means the other end is gone
        while True:
            try:
                read = os.readv(fd, [view[self.rx_bytes :]])
            except BlockingIOError:
                read = 0  # nothing yet (pyserial's port reads 0 bytes then, or raises this)
            except OSError as e:
                return self._lost(f"reading the serial bridge failed: {e}", deadline)
            if read == 0 and readable:
                return self._lost("the serial bridge closed the line", deadline)
            if read and self._decode(read):
                return True
            left = deadline - time.perf_counter()
            readable = left > 0 and bool(select.select([fd], [], [], left)[0])
            if not readable:
                return False

    def _decode(self, read: int) -> bool:
        """The `read` new bytes with those kept: whether they held the STATE awaited."""
        self.rx_bytes += read
        kept, taken, errors = self._take(
            self.rx, self.rx_bytes, self.raw, self.cycle[SEQUENCE], self.host
        )
        self.rx_bytes = kept
        if kept == RX_BYTES:  # a buffer of bytes without a delimiter: no frame of ours
            self.rx_bytes, errors = 0, errors + 1
        if errors:
            self.bus_errors[SERIAL_BUS] = self.bus_errors.get(SERIAL_BUS, 0) + errors
        return bool(taken)

    def _lost(self, failure: str, deadline: float) -> bool:
        """The link failed: a bus error trip, and this tick waits out its deadline."""
        self._trip(BUS_ERROR, -1, failure)
        time.sleep(max(deadline - time.perf_counter(), 0.0))
        return False

    def _frames(self, deadline: float) -> list:
        """Commissioning: the frames completed by what arrives until `deadline` (at least one
        read); frames that do not decode are counted as bus errors of the link."""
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

    def _send(self, controlword: int) -> None:
        """One CYCLE with the next sequence number, `controlword` and `host.permille`."""
        self.cycle[SEQUENCE] = (self.cycle[SEQUENCE] + 1) & 0xFFFF
        n = self._write_cycle(
            self.cycle[SEQUENCE], controlword, self.host.permille, self.raw, self.tx
        )
        self._write(self.tx[:n])
        self.outstanding = True

    def _send_tick(self) -> None:
        """The CYCLE the compiled tick encoded."""
        self._write(self.tx[: self.cycle[LENGTH]])
        self.outstanding = True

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

    def disable(self) -> None:
        super().disable()
        self.hold_word = cia402.DISABLE_VOLTAGE  # a CYCLE that only asks for a STATE, from now

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None
