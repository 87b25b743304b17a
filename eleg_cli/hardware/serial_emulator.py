"""An emulated serial bridge: the microcontroller `eleg run-hardware` talks to over a serial
line, on a pty reached at the hardware config's `serial.port` (a link this emulator makes),
with the five CiA 402 drives and the foot's IMU behind it and a plant injected from outside.

Each CYCLE frame is one tick: the plant moves one period under the torques the drives hold (in
real time, as many periods as the wall clock has moved on since the plant's last step), the
drives take the CYCLE's controlword and torques, and one STATE answers with the sequence number
echoed and the sensors sampled then, which the host reads at its next tick: the timing of the
CAN emulator's SYNC, TPDOs and RPDOs, a command acting one period after the measurements it
answers. In real time the bridge's watchdog (SETUP) puts every enabled drive in FAULT when
CYCLE frames stop, as a microcontroller must when its host dies, and of CYCLE frames that
arrive together (this process was held up: the machine stalls a few milliseconds now and then)
only the last is answered: the host takes only the STATE that echoes its last CYCLE, and
answering the others first would delay that one past the host's wait. Frames that do not
decode are counted and ignored. Faults on demand as `Faults` lists them, plus corrupted and
truncated STATE frames.
"""

import contextlib
import os
import select
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numba import njit

from eleg_cli.config.hardware import IMU
from eleg_cli.errors import ConfigError
from eleg_cli.hardware import serial_frames
from eleg_cli.hardware.channels import CHANNELS, DRIVES, WIDTHS
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.emulated_drive import (
    EMCY_GENERIC,
    EMCY_SYNC_LOST,
    DriveBank,
    EmulatedLeg,
    counts_into,
    refuse_unknown,
    take_cycle,
)
from eleg_cli.hardware.pty_link import claim_link, raw_pty, release_link
from eleg_cli.hardware.realtime import pin_thread, without_gc_pauses
from eleg_cli.hardware.serial_frames import NO_EMCY_CHANNEL, SERIAL_BUS, FrameReader
from eleg_cli.kernel_cache import compiled_call

BRIDGE = "bridge"  # the --fault target of the bridge itself (identity, reject-mapping)
FIRMWARE = 1
CAN_ONLY = ("bus-off", "error-warning", "no-heartbeat")


class SerialEmulator(EmulatedLeg):
    """The emulated bridge at `hw.serial.port`; `run()` until `stop()` is true. Per CYCLE,
    Python reads and writes the pty and makes three compiled calls: the drives take the
    CYCLE, the plant steps and samples (`Plant.period`), the STATE is encoded."""

    whole_cycles = True

    def _check_faults(self, hw_file: Path) -> None:
        f = self.faults
        for kind, target in zip(
            CAN_ONLY, (f.bus_off, f.error_warning, f.no_heartbeat), strict=True
        ):
            if target:
                raise ConfigError("--fault", f"{kind} is a CAN fault; {hw_file} is a serial bridge")
        refuse_unknown({"bus-silent": f.bus_silent}, [SERIAL_BUS], "bus", hw_file)
        by_channel = {"silent": f.silent, "emcy": f.emcy, "spike": f.spike}
        refuse_unknown(by_channel, list(CHANNELS), "channel", hw_file)
        # a drive's state machine: the IMU has none (aimed at it, these would do nothing)
        by_drive = {
            "drive-fault": f.drive_fault,
            "stuck-fault": f.stuck_in_fault,
            "refuse-enable": f.refuse_enable,
        }
        refuse_unknown(by_drive, list(CHANNELS[:DRIVES]), "drive", hw_file)
        # the bridge answers HELLO and SETUP for all its channels at once
        of_bridge = {"identity": f.identity, "reject-mapping": f.reject_mapping}
        refuse_unknown(
            of_bridge, [BRIDGE], "target (one bridge answers for every channel)", hw_file
        )

    def _setup(self, hw_file: Path) -> None:
        self.link = Path(self.hw.serial.port)
        self.master, self.slave = raw_pty()
        try:
            claim_link(self.link, self.slave)
        except BaseException:
            self._close_fds()
            raise
        self.drives = DriveBank(self.faults, self.hw.scaling, self.esb_slots)
        self.reader = FrameReader()
        self.frame_errors = 0  # frames from the host that did not decode
        self.watchdog_s: float | None = None  # from SETUP
        self.last_cycle_time: float | None = None
        self.plant_time: float | None = None  # real time: the instant the plant has reached
        self.spiked: set[str] = set()  # the channels whose spike was sent
        self.emcy = (0, NO_EMCY_CHANNEL)  # reported once, in the next STATE
        self.fault_ticks = bool(self.faults.emcy or self.faults.drive_fault)
        # a STATE frame encoded compiled, from the counts as they are (no fault alters them)
        counts = self.sensor_counts
        self.answering = sum(1 << c for c, here in enumerate(counts.present) if here)
        self.not_sampled = np.zeros(0)  # a CYCLE left unanswered samples nothing
        self.raw = np.zeros(2 * serial_frames.STATE_PAYLOAD, np.uint8)
        self.tx = np.zeros(2 * serial_frames.wire_bytes(serial_frames.STATE), np.uint8)
        c = self.commands
        bank = self.drives.arrays()
        self._take_cycle = compiled_call(
            take_cycle, *bank, 0, (0,) * DRIVES, 0, c.i_pb_A, c.i_esb_A
        )
        self._take = lambda word, permille, faulted: self._take_cycle(
            *bank, word, permille, faulted, c.i_pb_A, c.i_esb_A
        )
        counted = (counts.sensed, counts.per_unit, counts.esb_index, counts.rows)
        example = (0, 0, self.drives.state, 0, 0, *counted, self.raw, self.tx)
        self._answer_cycle = compiled_call(answer_cycle, *example)
        self._answer = lambda sequence, emcy: self._answer_cycle(
            sequence, self.answering, self.drives.state, *emcy, *counted, self.raw, self.tx
        )

    def run(self, stop: Callable[[], bool] = lambda: False) -> None:
        """Serve until `stop()`; then remove the link."""
        pin_thread(self.hw.timing.emulator_cpu)
        try:
            with without_gc_pauses() if not self.step_locked else contextlib.nullcontext():
                while self.running and not stop():
                    ready, _, _ = select.select([self.master], [], [], 0.01)
                    if ready:
                        self.feed(os.read(self.master, 4096))
                    self._watchdog()
        finally:
            self.close()

    def feed(self, data: bytes) -> None:
        """Bytes from the host: every frame they complete is handled."""
        frames, errors = self.reader.feed(data)
        self.frame_errors += len(errors)
        cycles = [f for f in frames if f.kind == serial_frames.CYCLE]
        for frame in frames:
            if frame.kind == serial_frames.CYCLE:
                self._cycle(*frame.fields, answer=self.step_locked or frame is cycles[-1])
            else:
                self._handle(frame)

    def close(self) -> None:
        self.running = False
        release_link(self.link)
        self._close_fds()

    def _close_fds(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self.master = self.slave = -1

    def _send(self, kind: int, *fields) -> None:
        with contextlib.suppress(OSError):  # nobody listening: the host is gone
            os.write(self.master, serial_frames.encode(kind, *fields))

    def _handle(self, frame: serial_frames.Frame) -> None:
        s, f = self.hw.serial, self.faults
        if frame.kind == serial_frames.HELLO:
            fitted = (1 << DRIVES) - 1
            if self.hw.foot_pitch.source == "imu":
                fitted |= 1 << CHANNELS.index(IMU)
            product = f.identity.get(BRIDGE, s.product_code)
            self._send(serial_frames.IDENTITY, s.vendor_id, product, fitted, FIRMWARE)
        elif frame.kind == serial_frames.SETUP:
            period_us, watchdog_us = frame.fields
            result = 0
            if BRIDGE in f.reject_mapping or period_us != round(self.period_s * 1e6):
                result = 1
            elif watchdog_us == 0:
                result = 2
            else:
                self.watchdog_s = watchdog_us * 1e-6
            self._send(serial_frames.SETUP_OK, result)

    def _cycle(self, sequence: int, controlword: int, *permille: int, answer: bool = True) -> None:
        """One tick, the bridge's cycle with its drives: the drives take this CYCLE's
        controlword and torques (which act from now on: one period after the measurements
        they answer, as on CiA 402 drives), the plant moves one period (in real time, the
        periods due) under the torques they took at the last cycle and is sampled then, with
        the current of that period, and the STATE answers with those sensors and the drives'
        new states (the host reads it at its next tick); `answer` False: a CYCLE the host has
        already followed with another, taken by the drives and left unanswered."""
        now = time.monotonic()
        self.last_cycle_time = now
        due = self._periods_due(now)
        self._take(controlword, permille, self._inject_faults() if self.fault_ticks else 0)
        self.plant.period(
            due, self.commands, self.sensor_counts.sensed if answer else self.not_sampled
        )
        k, self.ticks = self.ticks, self.ticks + 1
        if answer:
            self._reply(sequence, k)

    def _periods_due(self, now: float) -> int:
        """The periods the plant moves on at this CYCLE: none at the first (it samples the leg
        as it rests), then one each when step-locked; in real time as many as have passed
        since the instant it has reached (the host was late, or this process was held up: the
        leg moved on under the held torques meanwhile), none for a CYCLE that came within half
        a period of the last."""
        if self.ticks == 0:
            self.plant_time = now
            return 0
        if self.step_locked:
            return 1
        due = max(round((now - self.plant_time) / self.period_s), 0)
        self.plant_time += due * self.period_s
        return due

    def _reply(self, sequence: int, k: int) -> None:
        f = self.faults
        if k >= f.bus_silent.get(SERIAL_BUS, 1 << 62):
            return
        if f.drop_every and (k + 1) % f.drop_every == 0:
            return
        frame = self._state_frame(sequence, k)
        if f.corrupt_every and (k + 1) % f.corrupt_every == 0:
            frame = corrupted(frame)
        elif f.truncate_every and (k + 1) % f.truncate_every == 0:
            frame = frame[: len(frame) // 2] + serial_frames.DELIMITER
        if f.late_s:
            time.sleep(f.late_s)
        with contextlib.suppress(OSError):
            os.write(self.master, frame)

    def _state_frame(self, sequence: int, k: int) -> bytes:
        """The STATE answering CYCLE `sequence` at tick k, on the wire: encoded compiled from
        what was sensed, unless a fault changes what a channel reports (a silent channel, a
        spike), whose values `_values` composes."""
        emcy, self.emcy = self.emcy, (0, NO_EMCY_CHANNEL)  # reported once
        if self.faults.silent or self.faults.spike:
            self.sensor_counts.count()
            fresh, values = self._values(k)
            status = (self.drives.state & 0xFF).tolist()
            fields = (sequence, fresh, *status, *emcy, *values)
            return serial_frames.encode(serial_frames.STATE, *fields)
        return self.tx[: self._answer(sequence, emcy)].tobytes()

    def _values(self, k: int) -> tuple[int, list[int]]:
        """A STATE's fresh channels and values at tick k under a silent or spike fault."""
        f = self.faults
        fresh, values = 0, []
        sampled = self.sensor_counts.tuples()
        for c, role in enumerate(CHANNELS):
            counts = sampled[c]
            spike_tick, spike = f.spike.get(role, (-1, 0.0))
            if 0 <= spike_tick <= k and role not in self.spiked:  # at its tick or next answer
                counts = self.sensor_counts.spiked(role, spike)
                self.spiked.add(role)
            answers = k < f.silent.get(role, 1 << 62)
            if counts is not None and answers:
                fresh |= 1 << c
                values.extend(counts)
            else:
                values.extend((0,) * WIDTHS[c])
        return fresh, values

    def _inject_faults(self) -> int:
        """The faults on demand at this tick: an EMCY to report, and the drives that enter
        FAULT now (a bit each, for `take_cycle`)."""
        f, k, faulted = self.faults, self.ticks, 0
        for role, tick in f.emcy.items():
            if tick == k:
                self.emcy = (EMCY_GENERIC, CHANNELS.index(role))
        for role, tick in f.drive_fault.items():
            if tick == k and CHANNELS.index(role) < DRIVES:
                faulted |= 1 << CHANNELS.index(role)
                self.emcy = (EMCY_GENERIC, CHANNELS.index(role))
        return faulted

    def _watchdog(self) -> None:
        """Real time: CYCLE frames stopped for the SETUP watchdog → every enabled drive to
        FAULT (the plant falls on under no torque)."""
        if self.step_locked or self.watchdog_s is None or self.last_cycle_time is None:
            return
        now = time.monotonic()
        if now - self.last_cycle_time <= self.watchdog_s:
            return
        state = self.drives.state
        for c in range(DRIVES):
            if state[c] == State.OPERATION_ENABLED:
                state[c] = State.FAULT
                self.emcy = (EMCY_SYNC_LOST, c)
        zero = self.commands
        zero.i_pb_A[:], zero.i_esb_A[:] = 0.0, 0.0
        self.plant.period(0, zero, self.not_sampled)  # no torque from now on
        self.plant.period(1, zero, self.sensor_counts.sensed)
        self.last_cycle_time = self.plant_time = now


@njit(cache=True)
def answer_cycle(sequence, fresh, state, emcy_code, emcy_channel, sensed, per_unit, esb_index,
                 rows, raw, tx):  # fmt: skip
    """The STATE frame that answers a CYCLE, on the wire in tx; its length: what was sensed in
    counts (emulated_drive.counts_into), then the frame (serial_frames.write_state)."""
    counts_into(sensed, per_unit, esb_index, rows)
    return serial_frames.write_state(sequence, fresh, state, emcy_code, emcy_channel, rows, raw, tx)


def corrupted(frame: bytes) -> bytes:
    """The frame with one byte of its middle changed (never into a delimiter)."""
    out = bytearray(frame)
    i = len(out) // 2
    flipped = out[i] ^ 0x5A
    out[i] = flipped if flipped else 0xA5
    return bytes(out)
