"""The cyclic CANopen exchange of the eLeg drives: COB-IDs, PDO layouts as pre-compiled
`struct`s, and the conversions between counts and SI units (documented in the EDS and README).

Per tick, on each bus: the host sends SYNC (with a one-byte counter); each drive answers with
TPDO1 and TPDO2 (TPDO2 echoes the SYNC counter, so stale frames are recognised); the host
sends each drive an RPDO1 with the controlword and the target torque (‰ of the rated torque,
i.e. of the rated current), which the drive applies at the next SYNC. On every bus the RPDOs of
tick k precede SYNC k + 1, so a drive (or the emulator) that has seen SYNC k + 1 has them.

PB drive  TPDO1 <ii>    output encoder 0x2000, motor position after the gear 0x6064
          TPDO2 <hhhBB> joint rate 0x2001, motor rate 0x2002, current 0x2003, status 0x2005,
                        SYNC echo 0x2006
ESB drive TPDO1 <ii>    slider position 0x6064, tendon force 0x2010
          TPDO2 <hhhBB> slider rate 0x2002, current 0x2003, reserved 0x2004, status, echo
RPDO1     <Hh>          controlword 0x6040, target torque 0x6071
IMU       TPDO1 <iB>    foot pitch 0x2100, SYNC echo 0x2006 (no RPDO: it only reports)
"""

import struct
from dataclasses import dataclass

NMT = 0x000
SYNC = 0x080
EMCY = 0x080  # + node id
TPDO1 = 0x180
TPDO2 = 0x280
RPDO1 = 0x200
SDO_TX = 0x580
SDO_RX = 0x600
HEARTBEAT = 0x700

TPDO1_LAYOUT = struct.Struct("<ii")
TPDO2_LAYOUT = struct.Struct("<hhhBB")
RPDO1_LAYOUT = struct.Struct("<Hh")
SYNC_LAYOUT = struct.Struct("<B")
IMU_TPDO1_LAYOUT = struct.Struct("<iB")

# PDO mapping entries (index << 16 | subindex << 8 | bits) written at commissioning
PB_TPDO1_MAP = (0x20000020, 0x60640020)
ESB_TPDO1_MAP = (0x60640020, 0x20100020)
PB_TPDO2_MAP = (0x20010010, 0x20020010, 0x20030010, 0x20050008, 0x20060008)
ESB_TPDO2_MAP = (0x20020010, 0x20030010, 0x20040010, 0x20050008, 0x20060008)
RPDO1_MAP = (0x60400010, 0x60710010)
IMU_TPDO1_MAP = (0x21000020, 0x20060008)

# bits on the wire of a classical CAN data frame with an 11-bit id: 44 fixed + 8 per data byte,
# plus the worst case of bit stuffing (one stuff bit per 4 bits of the 34 + 8n stuffable bits)
FRAME_OVERHEAD_BITS = 44 + 3  # + interframe space


# error frames, as SocketCAN reports them (linux/can/error.h): the class in the id, details in data
ERR_CRTL = 0x004  # controller problem, data[1] says which
ERR_BUSOFF = 0x040
ERR_CRTL_PASSIVE = 0x10 | 0x20  # data[1]: receive or transmit error counter above 127


def error_frame_fault(arbitration_id: int, data: bytes) -> str | None:
    """What an error frame means for the run: "bus-off" or "error-passive" (HARDWARE.md: both
    stop the leg), or None for what the bus recovers from by itself (a corrupted frame, an
    error counter above the warning level, a controller back to error-active)."""
    if arbitration_id & ERR_BUSOFF:
        return "bus-off"
    if arbitration_id & ERR_CRTL and len(data) > 1 and data[1] & ERR_CRTL_PASSIVE:
        return "error-passive"
    return None


def frame_bits(data_bytes: int) -> int:
    """Worst-case bits on a classical CAN bus of one 11-bit-id frame with `data_bytes` bytes."""
    stuffable = 34 + 8 * data_bytes
    return FRAME_OVERHEAD_BITS + 8 * data_bytes + (stuffable - 1) // 4


def int16(value: float) -> int:
    """Saturate to the int16 range (a reading beyond it is reported at the limit)."""
    return max(-32768, min(32767, int(round(value))))


def int32(value: float) -> int:
    return max(-(2**31), min(2**31 - 1, int(round(value))))


@dataclass(frozen=True)
class Feedback:
    """One drive's decoded TPDO1 + TPDO2 of one tick, in SI units."""

    position: float  # PB: joint angle (rad); ESB: slider position (m)
    secondary: float  # PB: motor angle after the gear (rad); ESB: tendon force (N)
    rate: float  # PB: joint rate (rad/s); ESB: slider rate (m/s)
    secondary_rate: float  # PB: motor rate (rad/s); ESB: 0
    current_A: float
    status: int  # statusword low byte
    sync_echo: int
