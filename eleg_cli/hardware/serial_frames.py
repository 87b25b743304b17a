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

from cobs import cobs

from eleg_cli.names import ESB_SLOTS, JOINTS

VERSION = 1
DELIMITER = b"\x00"
HELLO, SETUP, CYCLE = 0x01, 0x02, 0x03
IDENTITY, SETUP_OK, STATE = 0x81, 0x82, 0x83
# the bridge's channels, in frame order: a bit of the masks and a slot of CYCLE and STATE each
CHANNELS = (*(f"{j}_pb" for j in JOINTS), *(f"{e}_esb" for e in ESB_SLOTS), "imu")
DRIVES = len(CHANNELS) - 1  # the IMU only reports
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
