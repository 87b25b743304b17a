"""The serial bridge's frames, layout version 1 (README, "The serial frame layout").

A microcontroller sits between the host and the five drives (and the foot's IMU) and speaks one
binary frame each way per tick over a serial line. On the wire a frame is
COBS(payload + CRC) followed by one 0x00 delimiter; the payload starts with the layout version
and the frame type; the CRC is CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF) of the
payload, little-endian. All fields are little-endian.

host → bridge  HELLO    (no body)
               SETUP    <II    cycle period (µs), watchdog (µs)
               CYCLE    <HH5h  sequence, CiA 402 controlword (every drive), target torque of
                               each drive in ‰ of its rated current (CHANNELS order)
bridge → host  IDENTITY <IIBB  vendor id, product code, channels fitted (bit per CHANNELS
                               entry), firmware version
               SETUP_OK <B     0 accepted, else a SETUP_REFUSED reason
               STATE    <HB5BHB sequence echoed, fresh channels (bit each), statusword low
                               byte of each drive, EMCY code (0: none), its channel;
                               then per PB <iihhh: joint, motor (counts), joint rate, motor
                               rate, current; per ESB <iihh: slider, tendon force, slider
                               rate, current; then <i foot pitch
"""

import binascii
import struct
from dataclasses import dataclass

import numpy as np
from cobs import cobs
from numba import njit

from eleg_cli.hardware.channels import CHANNELS, DRIVES, N_CHANNELS, WIDTHS  # noqa: F401
from eleg_cli.names import ESB_SLOTS, JOINTS

VERSION = 1
DELIMITER = b"\x00"
HELLO, SETUP, CYCLE = 0x01, 0x02, 0x03
IDENTITY, SETUP_OK, STATE = 0x81, 0x82, 0x83
# the bridge's channels are channels.CHANNELS, in frame order: a bit of the masks and a slot of
# CYCLE and STATE each
SERIAL_BUS = "serial"  # the link's name in the bus report, the bus-error counts and --fault
# where a STATE's fields start (after the sequence number at 0)
FRESH, STATUS, EMCY_CODE, EMCY_CHANNEL, VALUES = 1, 2, 2 + DRIVES, 3 + DRIVES, 4 + DRIVES
NO_EMCY_CHANNEL = 0xFF
SETUP_REFUSED = {1: "cycle period not supported", 2: "watchdog out of range"}

HEADER = struct.Struct("<BB")
CRC = struct.Struct("<H")
BODIES = {
    HELLO: struct.Struct("<"),
    SETUP: struct.Struct("<II"),
    CYCLE: struct.Struct(f"<HH{DRIVES}h"),
    IDENTITY: struct.Struct("<IIBB"),
    SETUP_OK: struct.Struct("<B"),
    STATE: struct.Struct(f"<HB{DRIVES}BHB" + "iihhh" * len(JOINTS) + "iihh" * len(ESB_SLOTS) + "i"),
}


class FrameError(ValueError):
    """Bytes between two delimiters that are not a frame of this layout (corrupted, truncated,
    or another version)."""


@dataclass(frozen=True)
class Frame:
    kind: int  # HELLO, SETUP, CYCLE, IDENTITY, SETUP_OK or STATE
    fields: tuple


def encode(kind: int, *fields) -> bytes:
    """One frame on the wire, delimiter included."""
    payload = HEADER.pack(VERSION, kind) + BODIES[kind].pack(*fields)
    return cobs.encode(payload + CRC.pack(binascii.crc_hqx(payload, 0xFFFF))) + DELIMITER


def decode(chunk: bytes) -> Frame:
    """The frame in `chunk` (the bytes between two delimiters); FrameError saying what is wrong."""
    try:
        raw = cobs.decode(chunk)
    except cobs.DecodeError as e:
        raise FrameError(f"bad COBS framing ({e})") from None
    if len(raw) < HEADER.size + CRC.size:
        raise FrameError(f"{len(raw)} bytes is shorter than any frame")
    payload, (crc,) = raw[:-2], CRC.unpack(raw[-2:])
    if binascii.crc_hqx(payload, 0xFFFF) != crc:
        raise FrameError("CRC mismatch")
    version, kind = HEADER.unpack_from(payload)
    if version != VERSION:
        raise FrameError(f"frame layout version {version}; this eleg speaks version {VERSION}")
    body = BODIES.get(kind)
    if body is None:
        raise FrameError(f"unknown frame type 0x{kind:02X}")
    if len(payload) != HEADER.size + body.size:
        raise FrameError(
            f"type 0x{kind:02X} has {len(payload) - HEADER.size} body bytes, not {body.size}"
        )
    return Frame(kind, body.unpack_from(payload, HEADER.size))


def wire_bytes(kind: int) -> int:
    """The most bytes one frame of `kind` takes on the wire (COBS adds one per 254, plus one,
    plus the delimiter)."""
    raw = HEADER.size + BODIES[kind].size + CRC.size
    return raw + raw // 254 + 1 + len(DELIMITER)


class FrameReader:
    """Splits a byte stream into frames: `feed(bytes)` returns the frames it completed and the
    errors of what could not be decoded (each a FrameError); a partial frame waits for more."""

    def __init__(self):
        self.buffer = b""

    def feed(self, data: bytes) -> tuple[list[Frame], list[FrameError]]:
        *chunks, self.buffer = (self.buffer + data).split(DELIMITER)
        frames, errors = [], []
        for chunk in chunks:
            if not chunk:  # two delimiters in a row: a sender resynchronising
                continue
            try:
                frames.append(decode(chunk))
            except FrameError as e:
                errors.append(e)
        return frames, errors

    def reset(self) -> None:
        self.buffer = b""


# --- compiled: the tick's frames without Python (the host's and the emulated bridge's) ----------
CRC_TABLE = np.array([binascii.crc_hqx(bytes([b]), 0) for b in range(256)], np.int64)
HEAD, CRC_BYTES = HEADER.size, CRC.size  # plain ints for the compiled code
CYCLE_PAYLOAD = HEADER.size + BODIES[CYCLE].size
STATE_PAYLOAD = HEADER.size + BODIES[STATE].size
# (offset in the STATE payload, bytes, signed) of each channel's values, CHANNELS order
_sizes = {"i": 4, "h": 2}
_layout, _at = [], HEADER.size + struct.calcsize(f"<HB{DRIVES}BHB")
for _fmt in ["iihhh"] * len(JOINTS) + ["iihh"] * len(ESB_SLOTS) + ["i"]:
    _offsets = [_at + sum(_sizes[c] for c in _fmt[:k]) for k in range(len(_fmt))]
    _layout.append([(o, _sizes[f]) for o, f in zip(_offsets, _fmt, strict=True)])
    _at += struct.calcsize("<" + _fmt)
WIDTHS_ARRAY = np.array(WIDTHS, np.int64)
STATE_VALUES = np.zeros((N_CHANNELS, max(WIDTHS), 2), np.int64)  # offset, size
for _c, _fields in enumerate(_layout):
    STATE_VALUES[_c, : len(_fields)] = _fields
assert _at == STATE_PAYLOAD and [len(f) for f in _layout] == list(WIDTHS)


@njit(cache=True)
def crc16(buf, start, end):
    """CRC-16/CCITT-FALSE of buf[start:end] (as binascii.crc_hqx(…, 0xFFFF))."""
    crc = 0xFFFF
    for i in range(start, end):
        crc = ((crc << 8) & 0xFFFF) ^ CRC_TABLE[((crc >> 8) ^ buf[i]) & 0xFF]
    return crc


@njit(cache=True)
def cobs_decode(src, start, end, dst):
    """COBS-decode src[start:end] (one frame, no delimiter) into dst; its length, or −1 for
    bytes that are no COBS packet (a zero inside, a block cut short)."""
    i, n = start, 0
    while i < end:
        code = src[i]
        if code == 0 or i + code > end:
            return -1
        i += 1
        for _ in range(code - 1):
            if i >= end:
                return -1
            dst[n] = src[i]
            n += 1
            i += 1
        if code < 0xFF and i < end:
            dst[n] = 0
            n += 1
    return n


@njit(cache=True)
def cobs_encode(src, n, dst):
    """COBS-encode src[:n] into dst and append the delimiter; the bytes written."""
    code_at, out, code = 0, 1, 1
    for i in range(n):
        b = src[i]
        if b == 0:
            dst[code_at] = code
            code_at, out, code = out, out + 1, 1
        else:
            dst[out] = b
            out += 1
            code += 1
            if code == 0xFF and i + 1 < n:
                dst[code_at] = code
                code_at, out, code = out, out + 1, 1
    dst[code_at] = code
    dst[out] = 0
    return out + 1


@njit(cache=True, inline="always")
def get_le(buf, at, size, signed):
    """A little-endian integer of `size` bytes at buf[at]."""
    v = 0
    for i in range(size):
        v |= np.int64(buf[at + i]) << (8 * i)
    if signed and v >= np.int64(1) << (8 * size - 1):
        v -= np.int64(1) << (8 * size)
    return v


@njit(cache=True, inline="always")
def put_le(buf, at, size, value):
    for i in range(size):
        buf[at + i] = (value >> (8 * i)) & 0xFF


@njit(cache=True, inline="always")
def checked_payload(raw, n, kind, size):
    """0 if raw[:n] is a whole frame of `kind` (CRC, version, type, length), 1 if it is a good
    frame of another type, −1 if it is no frame of this layout."""
    if n < HEAD + CRC_BYTES:
        return -1
    crc = raw[n - 2] | (np.int64(raw[n - 1]) << 8)
    if crc16(raw, 0, n - 2) != crc or raw[0] != VERSION:
        return -1
    if raw[1] != kind:
        return 1
    return 0 if n - 2 == size else -1


@njit(cache=True, inline="always")
def take_frames(rx, n, kind, size, raw, sequence, on_frame, sink):
    """Every whole frame in rx[:n]: a frame of `kind` whose sequence number (its first field)
    is `sequence` (−1: any) goes to `on_frame(raw, sink)`; the bytes of an unfinished frame
    move to the front of rx. Returns (bytes kept, frames taken, frames that did not decode)."""
    start, taken, errors = 0, 0, 0
    for i in range(n):
        if rx[i] != 0:
            continue
        if i > start:  # two delimiters in a row: a sender resynchronising
            m = cobs_decode(rx, start, i, raw)
            ok = -1 if m < 0 else checked_payload(raw, m, kind, size)
            if ok < 0:
                errors += 1
            elif ok == 0 and (sequence < 0 or get_le(raw, HEAD, 2, False) == sequence):
                on_frame(raw, sink)
                taken += 1
        start = i + 1
    kept = n - start
    for i in range(kept):
        rx[i] = rx[start + i]
    return kept, taken, errors


@njit(cache=True, inline="always")
def state_into_host(raw, h):
    """A STATE payload's fresh bits, drive statuses, EMCY and counts into a HostState."""
    at = HEAD + 2
    fresh = raw[at]
    for c in range(N_CHANNELS):
        h.fresh[c] = (fresh >> c) & 1
    for c in range(DRIVES):
        h.status[c] = raw[at + 1 + c]
    h.flags[2] = get_le(raw, at + 1 + DRIVES, 2, False)  # host_tick.EMCY_CODE
    h.flags[3] = raw[at + 3 + DRIVES]  # host_tick.EMCY_CHANNEL
    for c in range(N_CHANNELS):
        for f in range(WIDTHS_ARRAY[c]):
            h.counts[c, f] = get_le(raw, STATE_VALUES[c, f, 0], STATE_VALUES[c, f, 1], True)


@njit(cache=True)
def take_state(rx, n, raw, sequence, h):
    """`take_frames` of the STATE answering CYCLE `sequence`, into the HostState `h`."""
    return take_frames(rx, n, STATE, STATE_PAYLOAD, raw, sequence, state_into_host, h)


@njit(cache=True)
def write_cycle(sequence, controlword, permille, raw, tx):
    """One CYCLE frame on the wire in tx; its length."""
    raw[0], raw[1] = VERSION, CYCLE
    put_le(raw, 2, 2, sequence)
    put_le(raw, 4, 2, controlword)
    for c in range(DRIVES):
        put_le(raw, 6 + 2 * c, 2, permille[c] & 0xFFFF)
    crc = crc16(raw, 0, CYCLE_PAYLOAD)
    put_le(raw, CYCLE_PAYLOAD, 2, crc)
    return cobs_encode(raw, CYCLE_PAYLOAD + 2, tx)


@njit(cache=True)
def write_state(sequence, fresh, status, emcy_code, emcy_channel, counts, raw, tx):
    """One STATE frame on the wire in tx, the bridge's answer; its length: the sequence echoed,
    the fresh channels (a bit each), each drive's statusword low byte, the EMCY and its channel,
    then each channel's row of `counts` (zeros for a channel that is not fresh)."""
    raw[0], raw[1] = VERSION, STATE
    put_le(raw, HEAD, 2, sequence)
    raw[HEAD + 2] = fresh
    for c in range(DRIVES):
        raw[HEAD + 3 + c] = status[c]
    put_le(raw, HEAD + 3 + DRIVES, 2, emcy_code)
    raw[HEAD + 5 + DRIVES] = emcy_channel
    for c in range(N_CHANNELS):
        on = (fresh >> c) & 1
        for f in range(WIDTHS_ARRAY[c]):
            value = counts[c, f] if on else 0
            put_le(raw, STATE_VALUES[c, f, 0], STATE_VALUES[c, f, 1], value)
    put_le(raw, STATE_PAYLOAD, 2, crc16(raw, 0, STATE_PAYLOAD))
    return cobs_encode(raw, STATE_PAYLOAD + 2, tx)
