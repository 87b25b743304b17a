"""Each bus's load before anything moves: frames per tick from the PDO layout, bits per frame
from classical CAN framing, against the configured limit (HARDWARE.md, "Bus budget"); for a
serial bridge, the bytes of its busier direction per tick against the baud rate."""

from dataclasses import dataclass

from eleg_cli.config.hardware import IMU, Hardware
from eleg_cli.errors import ElegError
from eleg_cli.hardware import protocol, serial_frames


class BusBudgetError(ElegError):
    """A bus would be loaded above the configured limit."""

    exit_code = 2


@dataclass(frozen=True)
class BusLoad:
    bus: str
    drives: int
    bits_per_tick: int
    load: float  # fraction of the bitrate


DRIVE_BITS = 2 * protocol.frame_bits(8) + protocol.frame_bits(protocol.RPDO1_LAYOUT.size)
IMU_BITS = protocol.frame_bits(protocol.IMU_TPDO1_LAYOUT.size)


def bits_per_tick(drives: int, imus: int = 0) -> int:
    """SYNC (1 byte) + per drive TPDO1 (8) + TPDO2 (8) + RPDO1 (4) + per IMU its TPDO1 (5)."""
    return protocol.frame_bits(1) + drives * DRIVE_BITS + imus * IMU_BITS


# a serial line carries 10 bits per byte (8N1) each way at once: the busier direction counts
SERIAL_BITS = 10 * max(
    serial_frames.wire_bytes(serial_frames.STATE), serial_frames.wire_bytes(serial_frames.CYCLE)
)


def serial_load(hw: Hardware) -> BusLoad:
    return BusLoad(
        "serial",
        serial_frames.DRIVES,
        SERIAL_BITS,
        SERIAL_BITS * hw.timing.rate_Hz / hw.serial.baudrate,
    )


def bus_loads(hw: Hardware) -> list[BusLoad]:
    if hw.serial is not None:
        return [serial_load(hw)]
    out = []
    for bus in hw.buses:
        roles = [node.role for node in hw.nodes if node.bus == bus.name]
        n = sum(1 for r in roles if r != IMU)
        bits = bits_per_tick(n, len(roles) - n)
        rate = bus.data_bitrate_bps if bus.fd and bus.data_bitrate_bps else bus.bitrate_bps
        out.append(BusLoad(bus.name, n, bits, bits * hw.timing.rate_Hz / rate))
    return out


def check_budget(hw: Hardware, source: str) -> list[BusLoad]:
    """The loads, or a BusBudgetError naming each bus over the limit and what to change."""
    loads = bus_loads(hw)
    limit = hw.safety.bus_load_max
    over = [b for b in loads if b.load > limit]
    if over and hw.serial is not None:
        needed = SERIAL_BITS * hw.timing.rate_Hz / limit
        raise BusBudgetError(
            f"{source}: the serial link would be loaded {100 * over[0].load:.0f}% at "
            f"{hw.timing.rate_Hz:g} Hz ({SERIAL_BITS // 10} bytes per STATE frame), above "
            f"{100 * limit:.0f}%: raise serial.baudrate to at least {needed:.0f}, or lower "
            "timing.rate_Hz (and the controller's period with it)"
        )
    if over:
        worst = max(over, key=lambda b: b.load)
        imu_bits = worst.bits_per_tick - bits_per_tick(worst.drives)
        room = limit * _rate(hw, worst.bus) / hw.timing.rate_Hz - bits_per_tick(0) - imu_bits
        fits = max(int(room // DRIVE_BITS), 0)
        detail = ", ".join(f"{b.bus} {100 * b.load:.0f}% ({b.drives} drives)" for b in over)
        raise BusBudgetError(
            f"{source}: bus load above {100 * limit:.0f}% at {hw.timing.rate_Hz:g} Hz: {detail}. "
            f"At this rate a bus carries at most {fits} drives: split the drives over more "
            f"[[buses]], lower timing.rate_Hz (and the controller's period with it), or use "
            f"CAN-FD (fd = true, data_bitrate_bps)"
        )
    return loads


def _rate(hw: Hardware, name: str) -> int:
    bus = next(b for b in hw.buses if b.name == name)
    return bus.data_bitrate_bps if bus.fd and bus.data_bitrate_bps else bus.bitrate_bps
